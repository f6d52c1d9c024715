"""retempo.simulate: PD tracking, ZMP from contact forces, falls and self-collisions
on the HRP-2 model; the support-polygon margin geometry."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import retempo
from retempo import JointTrajectory, RetempoError
from retempo.physics.simulation import support_margin

mujoco = pytest.importorskip("mujoco", reason="MuJoCo is not installed (pip install mujoco)")
pytest.importorskip(
    "retempo_hrp2", reason="the retempo-hrp2 plugin is not installed (make install)"
)

RATE = 200.0


@pytest.fixture(scope="module")
def hrp2():
    return retempo.load_robot("hrp2")


def held(robot, seconds: float, pose=None) -> JointTrajectory:
    pose = robot.rest_pose if pose is None else pose
    n = int(round(seconds * RATE)) + 1
    return JointTrajectory(np.tile(pose, (n, 1)), robot.joint_names, rate=RATE)


def with_motion(robot, seconds: float, moves) -> JointTrajectory:
    """Rest pose plus ``moves``: {joint: f(t) [rad] added to the rest value}."""
    t = np.arange(int(round(seconds * RATE)) + 1) / RATE
    q = np.tile(robot.rest_pose, (t.size, 1))
    for joint, f in moves.items():
        q[:, robot.joint_names.index(joint)] += f(t)
    return JointTrajectory(q, robot.joint_names, rate=RATE)


def bump(amplitude: float, period: float):
    """0 -> amplitude -> 0 with zero velocity at both ends, repeated."""
    return lambda t: amplitude * (1 - np.cos(2 * np.pi * t / period)) / 2


# -- standing, tracking, balance ---------------------------------------------------------


def test_standing_still_ten_seconds(hrp2):
    traj = held(hrp2, 10.0)
    res = retempo.simulate(traj, hrp2)
    assert isinstance(res, retempo.SimulationResult)
    n = traj.n_frames
    assert res.zmp.shape == (n, 2) and res.support_margin.shape == (n,)
    assert res.joint_names == hrp2.joint_names
    assert res.tracking_rmse.shape == (len(hrp2.joint_names),)
    assert not res.fell and res.fall_time is None
    # Position servos against gravity sag a little; nothing near a degree.
    assert res.tracking_rmse.max() < 0.015
    assert res.max_tracking_error < 0.02
    assert np.isfinite(res.zmp).all()
    assert np.mean(res.support_margin > 0) > 0.95
    # The base neither sinks nor drifts.
    assert np.ptp(res.base_height) < 0.01
    assert np.ptp(res.com[:, 0]) < 0.01 and np.ptp(res.com[:, 1]) < 0.01
    assert res.self_collisions == []


def test_arm_swing_tracks_within_limits(hrp2):
    moves = {
        "RARM_JOINT0": bump(-0.9, 1.0),
        "LARM_JOINT0": bump(-0.9, 1.0),
        "RARM_JOINT3": bump(-0.6, 0.5),
        "LARM_JOINT1": bump(0.5, 1.0),
        "CHEST_JOINT0": lambda t: 0.3 * np.sin(2 * np.pi * t / 1.5) ** 2,
    }
    traj = with_motion(hrp2, 3.0, moves)
    lim = hrp2.limits
    assert (traj.positions >= lim.lower).all() and (traj.positions <= lim.upper).all()
    for floating in (True, False):
        res = retempo.simulate(traj, hrp2, floating_base=floating)
        assert not res.fell
        assert res.floating_base is floating
        for joint in moves:
            assert res.rmse(joint) < 0.02, (floating, joint, res.rmse(joint))
        assert res.max_tracking_error < 0.08
        assert res.self_collisions == []
    # Swinging arms while standing keeps the ZMP in the feet.
    res = retempo.simulate(traj, hrp2)
    assert np.mean(res.support_margin > 0) > 0.9


def test_partial_trajectory_holds_the_other_joints(hrp2):
    arm = ["RARM_JOINT0", "RARM_JOINT3"]
    full = with_motion(hrp2, 2.0, {"RARM_JOINT0": bump(-0.8, 2.0)})
    part = full.subset(arm)
    # A column the robot does not have is ignored.
    extra = JointTrajectory(
        np.column_stack([part.positions, np.zeros(part.n_frames)]),
        [*arm, "NOT_A_JOINT"],
        rate=RATE,
    )
    res = retempo.simulate(extra, hrp2)
    assert res.joint_names == tuple(arm)
    assert res.tracking_rmse.shape == (2,)
    assert not res.fell and res.rmse("RARM_JOINT0") < 0.02
    with pytest.raises(RetempoError, match="NOT_A_JOINT"):
        res.rmse("NOT_A_JOINT")


def test_violent_leg_motion_throws_the_robot(hrp2):
    # Kick both hips forward and straighten the knees 0.3 s in: the robot goes down.
    step = {"RLEG_JOINT2": -1.6, "LLEG_JOINT2": -1.6, "RLEG_JOINT3": -0.8, "LLEG_JOINT3": -0.8}
    moves = {j: (lambda t, a=a: np.where(t > 0.3, a, 0.0)) for j, a in step.items()}
    traj = with_motion(hrp2, 2.0, moves)
    res = retempo.simulate(traj, hrp2)
    assert res.fell
    assert res.fall_time is not None and 0.3 <= res.fall_time <= 2.0
    # The same motion with the base held cannot fall.
    assert not retempo.simulate(traj, hrp2, floating_base=False).fell


@pytest.mark.parametrize(
    "pose",
    [
        {},
        # Bowing and reaching forward moves the centre of mass over the toes.
        {"CHEST_JOINT1": 0.35, "RARM_JOINT0": -1.2, "LARM_JOINT0": -1.2},
    ],
    ids=["rest", "bowing"],
)
def test_static_zmp_is_the_com_ground_projection(hrp2, pose):
    q = np.array(hrp2.rest_pose)
    for joint, value in pose.items():
        q[hrp2.joint_names.index(joint)] = value
    res = retempo.simulate(held(hrp2, 1.5, q), hrp2)
    assert not res.fell
    # Statically (the last half second), the centre of pressure is under the CoM.
    last = res.times >= res.times[-1] - 0.5
    gap = np.linalg.norm(res.zmp[last] - res.com[last, :2], axis=1)
    assert gap.max() < 0.02, gap.max()
    assert (res.support_margin[last] > 0).all()
    if pose:
        rest = retempo.simulate(held(hrp2, 1.5), hrp2)
        # The test is not trivial: the CoM (and the ZMP with it) moved forward.
        assert res.com[-1, 0] - rest.com[-1, 0] > 0.02
        assert res.zmp[-1, 0] - rest.zmp[-1, 0] > 0.02


def test_stabilizer_finds_the_ankles_and_holds_still(hrp2):
    """The stabiliser acts on HRP-2's ankle pitch/roll joints, keeps a still robot
    still (its rate feedback is filtered: unfiltered, contact vibration drove a
    7 cm ZMP oscillation here), is off with a held base and off by default."""
    sim = sys.modules["retempo.physics.simulation"]
    model = hrp2.model()
    data = mujoco.MjData(model)
    data.qpos[hrp2.qpos_indices(model)] = hrp2.rest_pose
    mujoco.mj_kinematics(model, data)
    setup = sim.Scene(mujoco, model, hrp2, hrp2.joint_names)
    setup.find_feet(data)
    stab = sim._Stabilizer(setup, data)
    assert stab.active
    pitch = sorted(hrp2.joint_names[r] for r in stab.pitch_rows)
    roll = sorted(hrp2.joint_names[r] for r in stab.roll_rows)
    assert pitch == ["LLEG_JOINT4", "RLEG_JOINT4"] and roll == ["LLEG_JOINT5", "RLEG_JOINT5"]
    res = retempo.simulate(held(hrp2, 3.0), hrp2, stabilizer=True)
    assert res.stabilizer and not res.fell
    assert np.ptp(res.zmp[:, 0]) < 0.01 and np.ptp(res.zmp[:, 1]) < 0.01
    assert res.max_tracking_error < 0.02
    held_base = retempo.simulate(held(hrp2, 0.5), hrp2, floating_base=False, stabilizer=True)
    assert not held_base.stabilizer
    assert not retempo.simulate(held(hrp2, 0.5), hrp2).stabilizer  # off by default


def test_clapping_hands_is_a_self_collision(hrp2):
    moves = {}
    for side, sign in (("R", 1.0), ("L", -1.0)):
        moves[f"{side}ARM_JOINT0"] = bump(-1.2, 3.0)
        moves[f"{side}ARM_JOINT3"] = bump(-2.0, 3.0)
        moves[f"{side}ARM_JOINT2"] = bump(sign * 1.3, 3.0)
    traj = with_motion(hrp2, 3.0, moves)
    res = retempo.simulate(traj, hrp2, floating_base=False)
    pairs = {(a, b) for _, a, b in res.self_collisions}
    assert ("LARM_LINK5", "RARM_LINK5") in pairs
    times = [t for t, _, _ in res.self_collisions]
    assert all(0.0 <= t <= traj.duration + 1e-6 for t in times)
    # The hands meet around the middle of the motion, not at its ends.
    assert 0.5 < min(times) < 1.5 < max(times) < 2.5
    # One record per pair and control tick.
    keys = [(round(t * RATE), a, b) for t, a, b in res.self_collisions]
    assert len(keys) == len(set(keys))


def test_bad_input(hrp2):
    with pytest.raises(RetempoError, match="none of its joints"):
        retempo.simulate(JointTrajectory(np.zeros((3, 1)), ["ELBOW"], rate=RATE), hrp2)
    with pytest.raises(RetempoError, match="trajectory"):
        retempo.simulate(np.zeros((3, 30)), hrp2)
    with pytest.raises(RetempoError, match="robot"):
        retempo.simulate(held(hrp2, 0.1), "hrp2")
    with pytest.raises(RetempoError, match="settle"):
        retempo.simulate(held(hrp2, 0.1), hrp2, settle=-1)


# -- support polygon geometry ----------------------------------------------------------------

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])


@given(
    st.floats(-2.0, 3.0, allow_nan=False),
    st.floats(-2.0, 3.0, allow_nan=False),
)
def test_margin_of_the_unit_square(x, y):
    m = support_margin([x, y], SQUARE)
    if 0 < x < 1 and 0 < y < 1:
        expected = min(x, 1 - x, y, 1 - y)
    else:
        expected = -math.hypot(max(0.0, -x, x - 1), max(0.0, -y, y - 1))
    assert m == pytest.approx(expected, abs=1e-9)


def test_margin_degenerate_supports():
    assert support_margin([0.0, 0.0], np.zeros((0, 2))) == -math.inf
    assert support_margin([np.nan, 0.0], SQUARE) == -math.inf
    assert support_margin([3.0, 4.0], [[0.0, 0.0]]) == pytest.approx(-5.0)
    # Two points, or collinear ones: the distance to the segment, never positive.
    seg = [[0.0, 0.0], [2.0, 0.0]]
    assert support_margin([1.0, 0.5], seg) == pytest.approx(-0.5)
    assert support_margin([3.0, 0.0], [*seg, [1.0, 0.0]]) == pytest.approx(-1.0)
    assert support_margin([1.0, 0.0], seg) == pytest.approx(0.0)


def test_import_retempo_does_not_load_mujoco():
    code = (
        "import os, sys, retempo; retempo.simulate; retempo.render;"
        " print('mujoco' in sys.modules, os.environ.get('MUJOCO_GL'))"
    )
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.split() == ["False", "None"]
