"""Behaviour frozen before the house moves (issue 17, item 7).

Each test hashes the output of one fixed run: `scale` where the velocity
limit binds, where the acceleration limit binds, and with
``policy="stretch"``, and the Performer's stream on a tempo ramp. Moving
code between modules must leave every hash unchanged. A change that alters a
result on purpose updates the hash in the same commit and says why there.

The values are rounded to 1e-9 before hashing, so that a harmless change in
the order of floating-point operations does not count as a new result.
"""

from __future__ import annotations

import hashlib

import numpy as np

import retempo
from retempo.examples import synthetic_dance


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        r = np.round(np.asarray(a, dtype=float), 9) + 0.0  # -0.0 and 0.0 alike
        h.update(np.ascontiguousarray(r).tobytes())
    return h.hexdigest()[:16]


def _dance(n_beats: int = 12):
    d = synthetic_dance(n_joints=4, n_beats=n_beats, seed=7)
    return d, retempo.JointTrajectory(d.positions, d.joint_names, times=d.times)


def _limits(names, vel, acc=None):
    n = len(names)
    a = None if acc is None else np.full(n, acc)
    return retempo.JointLimits(names, -np.full(n, 1.5), np.full(n, 1.5), np.full(n, vel), a)


def _scaled(result) -> str:
    t = result.trajectory.times
    return _digest(t, result.trajectory.positions, result.weights, result.keyposes)


def test_velocity_bound_scale_is_unchanged():
    d, traj = _dance()
    peak = np.abs(np.gradient(d.positions, d.times, axis=0)).max()
    lim = _limits(d.joint_names, 0.9 * 1.5 * peak)
    r = retempo.scale(traj, d.beats, speed=1.5, limits=lim, rate=100, keyposes=d.keypose_beats)
    assert r.report.max_velocity_ratio <= 1.0
    assert r.report.retained_energy[-1] < 1.0  # the limit binds
    assert _scaled(r) == "62a667868728930f"


def test_acceleration_bound_scale_is_unchanged():
    d, traj = _dance()
    acc = np.abs(np.gradient(np.gradient(d.positions, d.times, axis=0), d.times, axis=0)).max()
    lim = _limits(d.joint_names, 50.0, 0.5 * 1.5**2 * acc)
    r = retempo.scale(traj, d.beats, speed=1.5, limits=lim, rate=100, keyposes=d.keypose_beats)
    assert r.report.max_acceleration_ratio <= 1.0
    assert r.report.retained_energy[-1] < 1.0
    assert _scaled(r) == "b36b9742131f7c9a"


def test_stretch_scale_is_unchanged():
    d, traj = _dance(8)
    lim = _limits(d.joint_names, 1.0)
    r = retempo.scale(
        traj, d.beats, speed=2.0, limits=lim, rate=100, keyposes=d.keypose_beats, policy="stretch"
    )
    assert any(a["kind"] == "stretch" for a in r.report.adjustments)
    assert _scaled(r) == "b85cab7fdd694e66"


def test_performer_stream_on_a_tempo_ramp_is_unchanged():
    d, traj = _dance()
    peak = np.abs(np.gradient(d.positions, d.times, axis=0)).max()
    lim = _limits(d.joint_names, 1.3 * peak)
    heard = np.asarray(d.beats.times, dtype=float)
    gaps = np.diff(heard) / np.linspace(0.85, 1.2, heard.size - 1)
    heard = np.concatenate([[heard[0]], heard[0] + np.cumsum(gaps)])
    p = retempo.Performer(traj, d.beats, limits=lim, rate=100, keyposes=d.keypose_beats)
    rows = list(p.stream(heard))
    t = np.array([r[0] for r in rows])
    q = np.stack([r[1] for r in rows])
    assert _digest(t, q) == "36da14da708b0e2a"
