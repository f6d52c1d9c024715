"""The optional TOPP-RA baseline: it keeps the naive path and the limits, but
not the beat, and it says how to install toppra when it is missing."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

import retempo
from retempo.examples import synthetic_dance
from retempo.scaling import baselines

RATE = 100.0


@pytest.fixture(scope="module")
def case():
    """A 4-joint dance at 1.5x whose velocity limits are 60 % of the naive
    1.5x peak of each joint, so the limits bind."""
    pytest.importorskip("toppra")
    d = synthetic_dance(n_joints=4, n_beats=12, bpm=100, fps=60, seed=3)
    traj = retempo.JointTrajectory(d.positions, d.joint_names, times=d.times)
    peak = 1.5 * np.abs(d.velocities).max(axis=0)
    lim = retempo.JointLimits(d.joint_names, -np.inf, np.inf, 0.6 * peak)
    out = baselines.toppra(traj, d.beats, speed=1.5, limits=lim, rate=RATE)
    naive = baselines.naive(traj, d.beats, speed=1.5, limits=lim, rate=RATE)
    return d, traj, lim, out, naive


def test_velocity_limits_hold_on_the_samples(case):
    _, _, lim, out, naive = case
    v_naive = np.abs(np.diff(naive.positions, axis=0)) * RATE
    assert np.max(v_naive / lim.velocity) > 1.3  # the problem is real
    v = np.abs(np.diff(out.positions, axis=0)) * RATE
    assert np.max(v / lim.velocity) <= 1.0 + 1e-3, np.max(v / lim.velocity, axis=0)
    # Time-optimal: some joint runs at its limit.
    assert np.max(v / lim.velocity) > 0.98


def test_it_follows_the_naive_path(case):
    d, traj, lim, out, naive = case
    assert out.joint_names == naive.joint_names
    assert out.rate == RATE and out.times[0] == 0.0
    np.testing.assert_allclose(out.positions[0], naive.positions[0], atol=1e-9)
    np.testing.assert_allclose(out.positions[-1], naive.positions[-1], atol=1e-9)
    # The same set of postures both ways, against the path sampled 10x denser.
    dense = baselines.naive(traj, d.beats, speed=1.5, limits=lim, rate=10 * RATE).positions
    step = np.max(np.linalg.norm(np.diff(dense, axis=0), axis=1))
    away, _ = cKDTree(dense).query(out.positions)
    assert np.max(away) <= step + 1e-4
    back, _ = cKDTree(out.positions).query(naive.positions)
    out_step = np.max(np.linalg.norm(np.diff(out.positions, axis=0), axis=1))
    assert np.max(back) <= out_step + 1e-4
    # In order: the nearest path sample never moves back, except among the
    # near-identical postures where the path pauses (keyposes).
    _, idx = cKDTree(dense).query(out.positions)
    back_steps = np.flatnonzero(np.diff(idx) < 0)
    jump = np.linalg.norm(dense[idx[back_steps + 1]] - dense[idx[back_steps]], axis=1)
    assert np.all(jump <= 2 * step), jump.max()


def test_it_loses_the_beat_when_limits_bind(case):
    _, _, _, out, naive = case
    target = naive.times[-1] - naive.times[0]
    # 60 % of the peak speed cannot be met by a small slow-down.
    assert out.times[-1] > 1.05 * target


def test_loose_limits_go_faster_than_the_beat_and_acceleration_is_kept():
    pytest.importorskip("toppra")
    d = synthetic_dance(n_joints=3, n_beats=10, bpm=100, fps=60, seed=1)
    traj = retempo.JointTrajectory(d.positions, d.joint_names, times=d.times)
    peak = 1.5 * np.abs(d.velocities).max(axis=0)
    acc = np.full(3, 60.0)
    lim = retempo.JointLimits(d.joint_names, -np.inf, np.inf, 4.0 * peak, acc)
    out = baselines.toppra(traj, d.beats, speed=1.5, limits=lim, rate=RATE)
    naive = baselines.naive(traj, d.beats, speed=1.5, limits=lim, rate=RATE)
    a = np.abs(np.diff(out.positions, n=2, axis=0)) * RATE**2
    assert np.max(a / acc) <= 1.0 + 1e-3
    v = np.abs(np.diff(out.positions, axis=0)) * RATE
    assert np.max(v / lim.velocity) <= 1.0 + 1e-3
    # Time-optimal, so it is not tied to the beat in either direction.
    assert out.times[-1] != pytest.approx(naive.times[-1] - naive.times[0], rel=1e-2)


def test_robot_mode_holds_the_other_joints():
    pytest.importorskip("toppra")
    robot = retempo.load_robot("hrp2")
    names = list(robot.upper_body[:3])
    d = synthetic_dance(n_joints=3, n_beats=8, fps=60)
    sub = robot.limits.subset(names)
    traj = retempo.JointTrajectory(
        d.positions * 0.3 + (sub.lower + sub.upper) / 2, names, times=d.times
    )
    out = baselines.toppra(traj, d.beats, speed=1.2, robot=robot)
    assert out.joint_names == tuple(robot.joint_names)
    assert out.rate == robot.control_rate
    others = [i for i, n in enumerate(robot.joint_names) if n not in names]
    np.testing.assert_array_equal(
        out.positions[:, others],
        np.broadcast_to(robot.rest_pose[others], (len(out.times), len(others))),
    )


def test_missing_toppra_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "toppra", None)  # makes `import toppra` fail
    d = synthetic_dance(n_joints=2, n_beats=8)
    traj = retempo.JointTrajectory(d.positions, d.joint_names, times=d.times)
    lim = retempo.JointLimits(d.joint_names, -np.inf, np.inf, 1.0)
    with pytest.raises(retempo.RetempoError, match=r"pip install 'retempo\[compare\]'"):
        baselines.toppra(traj, d.beats, speed=1.5, limits=lim, rate=RATE)


def test_bad_arguments_name_the_argument():
    pytest.importorskip("toppra")
    d = synthetic_dance(n_joints=2, n_beats=8)
    traj = retempo.JointTrajectory(d.positions, d.joint_names, times=d.times)
    lim = retempo.JointLimits(d.joint_names, -np.inf, np.inf, 1.0)
    with pytest.raises(retempo.RetempoError, match="gridpoints"):
        baselines.toppra(traj, d.beats, speed=1.5, limits=lim, rate=RATE, gridpoints=1)
    with pytest.raises(retempo.RetempoError, match="refine"):
        baselines.toppra(traj, d.beats, speed=1.5, limits=lim, rate=RATE, refine=-1)
    with pytest.raises(retempo.RetempoError, match="speed= and target_beats="):
        baselines.toppra(traj, d.beats, limits=lim, rate=RATE)
