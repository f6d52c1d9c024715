"""Retargeting human motion onto robots (issue 4, item 4).

The geometry checks measure the robot with MuJoCo's own forward kinematics
(``mj_kinematics``) and the human with :meth:`Motion.positions`, independently of
the retargeting code's internal kinematics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import retempo
from retempo import Motion, RetempoError
from retempo.retargeting import DEFAULT_NAME_MAPS, RetargetReport, balance_legs, detect_name_map

mujoco = pytest.importorskip("mujoco", reason="MuJoCo is not installed")

SHARED = Path(__file__).parents[1] / ".." / "shared"
CMU = SHARED / "data" / "cmu"
BVH = SHARED / "data" / "bvh"
ROBOTS = ("hrp2", "jvrc1")
SIDES = ("left", "right")


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"reference data not available: {path} is missing")
    return path


def _robot(name: str) -> retempo.Robot:
    if name not in retempo.robots():
        pytest.skip(
            f"robot plugin for {name!r} is not installed (pip install plugins/retempo-{name})"
        )
    return retempo.load_robot(name)


@pytest.fixture(scope="module")
def cmu_09() -> Motion:
    return retempo.load_motion(_need(CMU / "05_09.amc"), skeleton=_need(CMU / "05.asf"))


@pytest.fixture(scope="module")
def bvh_09() -> Motion:
    return retempo.load_motion(_need(BVH / "005_09.bvh"))


@pytest.fixture(scope="module")
def robots() -> dict[str, retempo.Robot]:
    return {name: _robot(name) for name in ROBOTS}


@pytest.fixture(scope="module")
def cmu_results(cmu_09, robots):
    return {name: retempo.retarget(cmu_09, r, report=True) for name, r in robots.items()}


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors [deg]."""
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _robot_geometry(robot: retempo.Robot, traj: retempo.JointTrajectory) -> dict[str, np.ndarray]:
    """Elbow bend and upper-arm/spine angle [deg] per frame, (frames, 2) for (left,
    right), from MuJoCo's forward kinematics. The spine is the ``torso`` segment."""
    model = robot.model()
    data = mujoco.MjData(model)
    adr = robot.qpos_indices(model)

    def bid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    segs = {k: (bid(a), bid(b)) for k, (a, b) in robot.segments.items()}
    n = traj.n_frames
    vec = {
        k: np.empty((n, 3))
        for k in ("torso", *[f"{s}_{p}" for s in SIDES for p in ("upper_arm", "forearm")])
    }
    for f in range(n):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = traj.positions[f]
        mujoco.mj_kinematics(model, data)
        for k in vec:
            a, b = segs[k]
            vec[k][f] = data.xpos[b] - data.xpos[a]
    bend = np.stack([_angle(vec[f"{s}_upper_arm"], vec[f"{s}_forearm"]) for s in SIDES], 1)
    spine = np.stack([_angle(vec[f"{s}_upper_arm"], vec["torso"]) for s in SIDES], 1)
    return {"bend": bend, "spine": spine}


def _human_geometry(motion: Motion, name_map: dict[str, str]) -> dict[str, np.ndarray]:
    """The same angles [deg] for the human: upper arm shoulder -> elbow, forearm
    elbow -> wrist, spine hips -> neck base."""
    p = motion.positions()
    j = {role: motion.index(name) for role, name in name_map.items()}
    spine_v = p[:, j["neck"]] - p[:, j["hips"]]
    bend, spine = [], []
    for s in SIDES:
        upper = p[:, j[f"{s}_elbow"]] - p[:, j[f"{s}_shoulder"]]
        fore = p[:, j[f"{s}_wrist"]] - p[:, j[f"{s}_elbow"]]
        bend.append(_angle(upper, fore))
        spine.append(_angle(upper, spine_v))
    return {"bend": np.stack(bend, 1), "spine": np.stack(spine, 1)}


def _check_geometry(motion, robot, traj, report, name_map) -> dict[str, float]:
    """Medians over frames where no joint of that arm is at a limit [deg]; asserts
    the issue's 10° criterion and returns the medians."""
    rob = _robot_geometry(robot, traj)
    hum = _human_geometry(motion, name_map)
    medians = {}
    for k, side in enumerate(SIDES):
        free = ~report.arm_limited(side)
        # Most frames must be reachable, or the check would say little.
        assert free.mean() > 0.5, (
            f"{robot.name} {side}: only {free.sum()} of {free.size} frames free"
        )
        for what in ("bend", "spine"):
            diff = np.abs(rob[what][free, k] - hum[what][free, k])
            medians[f"{side}_{what}"] = float(np.median(diff))
            assert medians[f"{side}_{what}"] < 10.0, (robot.name, side, what, medians)
    return medians


# -- CMU onto both robots ---------------------------------------------------------------


@pytest.mark.parametrize("name", ROBOTS)
def test_cmu_trajectory_contract(cmu_09, robots, cmu_results, name):
    robot = robots[name]
    traj, report = cmu_results[name]
    assert isinstance(traj, retempo.JointTrajectory)
    assert isinstance(report, RetargetReport)
    assert traj.joint_names == robot.joint_names
    assert traj.n_frames == cmu_09.n_frames
    np.testing.assert_allclose(traj.times, cmu_09.times, atol=1e-12)
    assert traj.rate == pytest.approx(cmu_09.fps)
    q = traj.positions
    lo, hi = np.asarray(robot.limits.lower), np.asarray(robot.limits.upper)
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    # Joints not solved for (legs, wrists, hands) hold the rest pose (with
    # balance=True the legs move, see test_legs_keep_the_centre_of_mass_over_the_feet).
    solved = set(report.joint_names)
    assert solved <= set(robot.upper_body)
    for j, name_j in enumerate(robot.joint_names):
        if name_j not in solved:
            np.testing.assert_array_equal(q[:, j], robot.rest_pose[j])
    # Arms, chest and neck do move.
    for side in SIDES:
        assert len(report.arm_joints[side]) >= 4
        for joint in report.arm_joints[side]:
            assert np.ptp(traj.column(joint)) > np.radians(10)


@pytest.mark.parametrize("name", ROBOTS)
def test_cmu_geometry_matches_human(cmu_09, robots, cmu_results, name):
    traj, report = cmu_results[name]
    medians = _check_geometry(cmu_09, robots[name], traj, report, DEFAULT_NAME_MAPS["cmu"])
    print(name, {k: round(v, 2) for k, v in medians.items()})
    # The reported segment directions agree with the human where nothing is clipped.
    err = report.direction_error
    assert err.shape == (cmu_09.n_frames, len(report.segment_names))
    for k, seg in enumerate(report.segment_names):
        if seg == "torso":
            continue
        side = seg.split("_")[0]
        free = ~report.arm_limited(side)
        assert np.median(err[free, k]) < 2.0, (seg, np.median(err[free, k]))
        assert np.median(err[:, k]) < 10.0, (seg, np.median(err[:, k]))
    assert np.median(err[:, report.segment_names.index("torso")]) < 10.0


@pytest.mark.parametrize("name", ROBOTS)
def test_report_limits(cmu_results, robots, name):
    traj, report = cmu_results[name]
    robot = robots[name]
    assert report.limit_reached.shape == (traj.n_frames, len(report.joint_names))
    frac = report.limit_fraction
    assert set(frac) == set(report.joint_names)
    assert all(0.0 <= v <= 1.0 for v in frac.values())
    assert max(frac.values()) <= report.overall_limit_fraction <= 1.0
    # limit_reached agrees with the trajectory itself.
    for k, joint in enumerate(report.joint_names):
        i = robot.joint_index(joint)
        q = traj.positions[:, i]
        # Retargets keep LIMIT_ROOM of the range inside the limits.
        span = robot.limits.upper[i] - robot.limits.lower[i]
        tol = 1e-6 + (1e-4 * span if np.isfinite(span) else 0.0)
        at = (q <= robot.limits.lower[i] + tol) | (q >= robot.limits.upper[i] - tol)
        np.testing.assert_array_equal(report.limit_reached[:, k], at)
    with pytest.raises(RetempoError, match="side"):
        report.arm_limited("middle")


@pytest.mark.parametrize("name", ROBOTS)
def test_no_jumps(cmu_results, name):
    """Angles are unwrapped and branch changes are tracked: no 2π (or π) jumps
    between frames at 120 fps."""
    traj, _ = cmu_results[name]
    step = np.abs(np.diff(traj.positions, axis=0))
    assert np.degrees(step.max()) < 10.0


def _human_arm_speed(motion: Motion, side: str, window: float) -> np.ndarray:
    """(frames - 1,) the faster of the upper arm's and forearm's angular speeds
    [rad/s] (world frame, raw capture), as a running maximum over ``window`` [s]."""
    from scipy.ndimage import maximum_filter1d

    cmu = DEFAULT_NAME_MAPS["cmu"]
    p = motion.positions()
    s, e, w = (p[:, motion.index(cmu[f"{side}_{k}"])] for k in ("shoulder", "elbow", "wrist"))
    speed = np.zeros(motion.n_frames - 1)
    for a, b in ((s, e), (e, w)):
        v = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
        step = np.arccos(np.clip(np.sum(v[1:] * v[:-1], axis=1), -1.0, 1.0))
        speed = np.maximum(speed, step * motion.fps)
    return maximum_filter1d(speed, int(window * motion.fps) | 1, mode="nearest")


def test_arm_speeds_follow_the_human(cmu_09, robots, cmu_results):
    """Near shoulder gimbal lock (05_09 at 4.75-5.0, 6.25-7.25, 8.75-9.25 s) the
    redundant shoulder joints must not swing between equivalent solutions much
    faster than the arm moves: every shoulder and elbow joint of HRP-2 stays within
    twice the faster of the human arm's local segment speed (within 0.125 s) and
    the joint's velocity limit, while the geometry criterion still holds."""
    robot = robots["hrp2"]
    traj, report = cmu_results["hrp2"]
    speed = np.abs(np.diff(traj.positions, axis=0)) * cmu_09.fps
    vel = np.asarray(robot.limits.velocity)
    for side in SIDES:
        human = _human_arm_speed(cmu_09, side, 0.25)
        for joint in report.arm_joints[side]:
            j = robot.joint_index(joint)
            bound = 2.0 * np.maximum(human, vel[j])
            worst = int(np.argmax(speed[:, j] / bound))
            assert speed[worst, j] <= bound[worst], (
                f"{joint} at {speed[worst, j]:.1f} rad/s at {traj.times[worst]:.2f} s; the "
                f"human {side} arm at {human[worst]:.1f} rad/s, limit {vel[j]:.2f} rad/s"
            )
    _check_geometry(cmu_09, robot, traj, report, DEFAULT_NAME_MAPS["cmu"])


def test_capture_jitter_is_removed(cmu_09, cmu_results):
    """The capture's frame-to-frame jitter (a few mrad at 120 fps) does not reach
    the joints: their second differences are mostly far below it."""
    traj, report = cmu_results["hrp2"]
    q = traj.positions[:, [traj.joint_names.index(j) for j in report.joint_names]]
    accel = np.abs(np.diff(q, 2, axis=0))
    assert np.median(accel) < 1e-3, np.median(accel)


# -- BVH --------------------------------------------------------------------------------


def test_bvh_character_creator(bvh_09, cmu_09, robots):
    assert detect_name_map(bvh_09) == DEFAULT_NAME_MAPS["character_creator"]
    robot = robots["hrp2"]
    traj, report = retempo.retarget(bvh_09, robot, report=True)
    assert traj.n_frames == bvh_09.n_frames and traj.rate == pytest.approx(bvh_09.fps)
    medians = _check_geometry(
        bvh_09, robot, traj, report, dict(DEFAULT_NAME_MAPS["character_creator"])
    )
    print("bvh hrp2", {k: round(v, 2) for k, v in medians.items()})
    # The BVH is the same take on another rig: the elbows agree with the CMU retarget.
    cmu60 = retempo.retarget(cmu_09.resample(bvh_09.fps), robot)
    n = min(cmu60.n_frames, traj.n_frames)
    for joint in ("LARM_JOINT3", "RARM_JOINT3"):
        diff = np.abs(cmu60.column(joint)[:n] - traj.column(joint)[:n])
        assert np.degrees(np.median(diff)) < 5.0, joint


# -- name maps ----------------------------------------------------------------------------


def _renamed(motion: Motion, rename: dict[str, str]) -> Motion:
    return Motion(
        [rename.get(n, n) for n in motion.joint_names],
        motion.parents,
        motion.offsets,
        motion.rotations,
        motion.root_positions,
        motion.fps,
        start_time=motion.start_time,
    )


def test_mixamo_and_generic_names_are_detected(cmu_09, robots):
    short = cmu_09.slice(0.0, 1.0)
    robot = robots["jvrc1"]
    expected = retempo.retarget(short, robot)
    cmu = DEFAULT_NAME_MAPS["cmu"]
    for rig in ("mixamo", "generic"):
        rename = {cmu[role]: DEFAULT_NAME_MAPS[rig][role] for role in cmu}
        motion = _renamed(short, rename)
        assert detect_name_map(motion) == DEFAULT_NAME_MAPS[rig]
        got = retempo.retarget(motion, robot)
        np.testing.assert_allclose(got.positions, expected.positions, atol=1e-9)


def test_name_map_option(cmu_09, robots):
    short = cmu_09.slice(2.0, 3.0)
    robot = robots["hrp2"]
    expected = retempo.retarget(short, robot)
    np.testing.assert_allclose(expected.times, short.times)
    motion = _renamed(short, {"lradius": "LeftElbowJoint"})
    with pytest.raises(RetempoError, match=r"lradius.*name_map"):
        retempo.retarget(motion, robot)
    got = retempo.retarget(motion, robot, name_map={"left_elbow": "LeftElbowJoint"})
    np.testing.assert_allclose(got.positions, expected.positions, atol=1e-9)


def test_missing_joint_error_names_joint_and_map(cmu_09, robots):
    names = cmu_09.joint_names
    keep = [i for i, n in enumerate(names) if n not in ("rwrist", "rhand", "rfingers", "rthumb")]
    parents = [keep.index(int(cmu_09.parents[i])) if i else -1 for i in keep]
    motion = Motion(
        [names[i] for i in keep],
        parents,
        cmu_09.offsets[keep],
        cmu_09.rotations[:10][:, keep],
        cmu_09.root_positions[:10],
        cmu_09.fps,
    )
    with pytest.raises(RetempoError) as exc:
        retempo.retarget(motion, robots["hrp2"])
    msg = str(exc.value)
    assert "rwrist" in msg and "right_wrist" in msg and "name_map" in msg
    with pytest.raises(RetempoError, match="'nowhere'.*left_elbow"):
        retempo.retarget(cmu_09.slice(0, 0.1), robots["hrp2"], name_map={"left_elbow": "nowhere"})
    with pytest.raises(RetempoError, match="unknown role 'tail'"):
        retempo.retarget(cmu_09.slice(0, 0.1), robots["hrp2"], name_map={"tail": "root"})


def test_bad_arguments(cmu_09, robots):
    with pytest.raises(RetempoError, match="Motion"):
        retempo.retarget("not a motion", robots["hrp2"])  # type: ignore[arg-type]
    with pytest.raises(RetempoError, match="iterations"):
        retempo.retarget(cmu_09.slice(0, 0.1), robots["hrp2"], iterations=-1)


# -- simulation -----------------------------------------------------------------------------


def test_hrp2_simulation_does_not_fall(cmu_09, robots, cmu_results):
    """The whole 05_09 take (9.5 s) retargeted with the contract's defaults (legs
    held at the rest pose) and played at the original speed on HRP-2 with a free
    base and bare PD servos: the robot keeps its balance (self-collisions are
    allowed). Its arms pass shoulder gimbal lock three times."""
    robot = robots["hrp2"]
    traj, _ = cmu_results["hrp2"]
    assert traj.times[-1] - traj.times[0] > 9.0
    result = retempo.simulate(traj, robot)
    print(result)
    assert not result.stabilizer
    assert not result.fell, f"fell at {result.fall_time} s"


def test_hrp2_whole_take_stands_with_balancing_legs(cmu_09, robots):
    """The whole 05_09 take (9.5 s) at the original speed: with the legs keeping
    the centre of mass over the feet and the ankle stabiliser, HRP-2 stays up."""
    robot = robots["hrp2"]
    traj = retempo.retarget(cmu_09, robot, balance=True)
    assert traj.times[-1] - traj.times[0] > 9.0
    result = retempo.simulate(traj, robot, stabilizer=True)
    print(result)
    assert result.stabilizer and result.floating_base
    assert not result.fell, f"fell at {result.fall_time} s"
    assert result.zmp_inside_fraction > 0.8


def _static_balance(robot: retempo.Robot, traj: retempo.JointTrajectory, step: int = 6):
    """Per sampled frame, from MuJoCo's kinematics with the base fixed: the
    whole-body CoM minus the midpoint of the sole geoms (x, y) [m], the largest
    tilt of a sole from the first sole's rest orientation [rad], and the vector
    between the two soles [m]."""
    model = robot.model()
    data = mujoco.MjData(model)
    adr = robot.qpos_indices(model)
    soles = [
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in robot.metadata["foot_geoms"]
    ]
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, robot.metadata["root_body"])
    offset, tilt, spacing = [], [], []
    for q in traj.positions[::step]:
        data.qpos[:] = model.qpos0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        feet = np.array([data.geom_xpos[g] for g in soles])
        offset.append(data.subtree_com[root][:2] - feet.mean(axis=0)[:2])
        up = np.array([data.geom_xmat[g].reshape(3, 3)[:, 2] for g in soles])
        tilt.append(float(np.arccos(np.clip(up[:, 2], -1.0, 1.0)).max()))
        spacing.append(feet[0] - feet[1])
    return np.array(offset), np.array(tilt), np.array(spacing)


def test_legs_keep_the_centre_of_mass_over_the_feet(robots):
    """In 05_06 the dancer bows deeply at 0.5-1 s. With the legs held in half-sitting
    the bow carries HRP-2's centre of mass 10 cm forward, to 4 cm from the toe
    edge, so the smallest push tips the robot onto its toes (the first cause of
    its falls); the balancing legs keep it over the same point of the feet as in
    the rest pose, with the feet flat and where they stood."""
    robot = robots["hrp2"]
    motion = retempo.load_motion(_need(CMU / "05_06.amc"), skeleton=_need(CMU / "05.asf"))
    clip = motion.slice(0.0, 1.5)
    held = retempo.retarget(clip, robot)
    balanced = retempo.retarget(clip, robot, balance=True)
    rest = retempo.JointTrajectory(robot.rest_pose[None], robot.joint_names, rate=clip.fps)
    off0, _, spacing0 = _static_balance(robot, rest)
    off_held, _, _ = _static_balance(robot, held)
    off, tilt, spacing = _static_balance(robot, balanced)
    # The toe edge is half a sole length (0.217 m) ahead of the sole centre.
    assert (off_held[:, 0] - off0[0, 0]).max() > 0.08, "the clip does not bow"
    assert off_held[:, 0].max() > 0.217 / 2 - 0.05
    np.testing.assert_allclose(off, np.broadcast_to(off0, off.shape), atol=2e-3)
    assert tilt.max() < 1e-3
    np.testing.assert_allclose(spacing, np.broadcast_to(spacing0, spacing.shape), atol=1e-3)
    # Only the legs change; the upper body is the same solution.
    upper = robot.indices(robot.upper_body)
    np.testing.assert_array_equal(balanced.positions[:, upper], held.positions[:, upper])
    lo, hi = np.asarray(robot.limits.lower), np.asarray(robot.limits.upper)
    assert np.all(balanced.positions >= lo - 1e-9) and np.all(balanced.positions <= hi + 1e-9)
    # The same legs from the held trajectory afterwards (e.g. after retempo.scale).
    again = balance_legs(held.subset(robot.upper_body), robot)
    np.testing.assert_allclose(again.positions, balanced.positions, atol=1e-6)
    with pytest.raises(RetempoError, match="JointTrajectory"):
        balance_legs(held.positions, robot)  # type: ignore[arg-type]


# -- synthetic poses: directions, sides and axes ----------------------------------------------

# Robot axes (x forward, y left, z up) in the synthetic file's axes (Y-up, facing +Z).
_FILE = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]).T


def _posed_skeleton(poses: list[dict[str, tuple[np.ndarray, np.ndarray]]]) -> Motion:
    """A generic-named T-pose skeleton (Hips, Neck, Head, LeftArm, ...), posed so
    that each frame's upper arm and forearm point along the given robot-axis
    directions (upper, fore) per side."""
    from scipy.spatial.transform import Rotation

    names = ["Hips", "Neck", "Head"]
    parents = [-1, 0, 1]
    offsets = [[0.0, 1.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.1, 0.0]]
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        base = len(names)
        names += [f"{side}Arm", f"{side}ForeArm", f"{side}Hand"]
        parents += [1, base, base + 1]
        offsets += [[0.2 * sign, -0.05, 0.0], [0.3 * sign, 0.0, 0.0], [0.25 * sign, 0.0, 0.0]]
    rot = np.zeros((len(poses), len(names), 4))
    rot[..., 3] = 1.0
    for f, pose in enumerate(poses):
        for side, sign in (("Left", 1.0), ("Right", -1.0)):
            rest = np.array([sign, 0.0, 0.0])
            upper, fore = (_FILE @ np.asarray(d, dtype=float) for d in pose[side.lower()])
            r_u, _ = Rotation.align_vectors([upper], [rest])
            r_f, _ = Rotation.align_vectors([fore], [rest])
            i = names.index(f"{side}Arm")
            rot[f, i] = r_u.as_quat()
            rot[f, i + 1] = (r_u.inv() * r_f).as_quat()
    return Motion(names, parents, offsets, rot, np.tile([0.0, 1.0, 0.0], (len(poses), 1)), 1.0)


FWD, LEFT, UP = np.eye(3)


@pytest.mark.parametrize("name", ROBOTS)
def test_synthetic_arm_directions(robots, name):
    """Known poses land on the right arm with the right directions (the bend and
    arm/spine angles alone would not catch a mirrored or flipped mapping)."""
    out45 = (LEFT - UP) / np.sqrt(2.0)
    poses = [
        {"left": (FWD, UP), "right": (-UP, FWD)},  # left arm forward, forearm up
        {"left": (-UP, FWD), "right": (FWD, UP)},
        {"left": (out45, FWD), "right": (out45 * [1, -1, 1], FWD)},  # arms 45° out
    ]
    motion = _posed_skeleton(poses)
    assert detect_name_map(motion) == DEFAULT_NAME_MAPS["generic"]
    robot = robots[name]
    traj, report = retempo.retarget(motion, robot, report=True)
    model = robot.model()
    data = mujoco.MjData(model)
    adr = robot.qpos_indices(model)

    def direction(seg: str) -> np.ndarray:
        a, b = (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, x) for x in robot.segments[seg])
        v = data.xpos[b] - data.xpos[a]
        return v / np.linalg.norm(v)

    for f, pose in enumerate(poses):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = traj.positions[f]
        mujoco.mj_kinematics(model, data)
        for side in SIDES:
            upper, fore = pose[side]
            assert not report.arm_limited(side)[f], (f, side)
            assert _angle(direction(f"{side}_upper_arm"), upper) < 3.0, (f, side)
            assert _angle(direction(f"{side}_forearm"), fore) < 3.0, (f, side)


@st.composite
def _reachable_pose(draw, robot: retempo.Robot, arm_joints: dict[str, tuple[str, ...]]):
    """Arm joint angles [rad] drawn inside the limits (elbows bent), trunk upright."""
    # Zero pose (trunk upright), like the synthetic human.
    q = np.clip(np.zeros(robot.n_joints), robot.limits.lower, robot.limits.upper)
    for joints in arm_joints.values():
        for j in joints:
            i = robot.joint_index(j)
            lo, hi = robot.limits.lower[i], robot.limits.upper[i]
            if j == joints[-1]:  # the elbow: keep it bent
                hi = min(hi, lo + 0.8 * (hi - lo))
            q[i] = draw(st.floats(float(lo), float(hi), allow_nan=False))
    return q


def _robot_directions(robot: retempo.Robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """Segment directions in the robot's torso frame (columns forward, left, up:
    up along the ``torso`` segment, left from the right to the left shoulder)."""
    model = robot.model()
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[robot.qpos_indices(model)] = q
    mujoco.mj_kinematics(model, data)

    def pos(body: str) -> np.ndarray:
        return data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)].copy()

    segs = robot.segments
    up = pos(segs["torso"][1]) - pos(segs["torso"][0])
    up /= np.linalg.norm(up)
    lat = pos(segs["left_upper_arm"][0]) - pos(segs["right_upper_arm"][0])
    lat -= lat.dot(up) * up
    lat /= np.linalg.norm(lat)
    frame = np.stack([np.cross(lat, up), lat, up], axis=1)
    out = {}
    for seg in ("left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm"):
        v = pos(segs[seg][1]) - pos(segs[seg][0])
        out[seg] = frame.T @ (v / np.linalg.norm(v))
    return out


@pytest.mark.parametrize("name", ROBOTS)
def test_reachable_poses_are_reproduced(robots, name):
    """Property: any arm pose the robot can take (elbow bent) is reproduced from a
    human showing the same segment directions, to within 1° (a different but
    equivalent joint solution is fine)."""
    robot = robots[name]
    motion0 = _posed_skeleton([{"left": (-UP, FWD), "right": (-UP, FWD)}])
    _, rep0 = retempo.retarget(motion0, robot, report=True)

    @given(_reachable_pose(robot, dict(rep0.arm_joints)))
    @settings(deadline=None)
    def check(q: np.ndarray) -> None:
        want = _robot_directions(robot, q)
        pose = {s: (want[f"{s}_upper_arm"], want[f"{s}_forearm"]) for s in SIDES}
        traj, report = retempo.retarget(_posed_skeleton([pose]), robot, report=True)
        got = _robot_directions(robot, traj.positions[0])
        for seg, v in want.items():
            assert _angle(got[seg], v) < 1.0, (seg, _angle(got[seg], v), report.limit_reached)

    check()


def test_long_motion_retargets_every_frame(cmu_09, robots):
    """3 min at 120 fps (its speed is measured by benches, not here)."""
    reps = int(np.ceil(180.0 / cmu_09.duration))
    n = int(180 * cmu_09.fps)
    motion = Motion(
        cmu_09.joint_names,
        cmu_09.parents,
        cmu_09.offsets,
        np.concatenate([cmu_09.rotations] * reps)[:n],
        np.concatenate([cmu_09.root_positions] * reps)[:n],
        cmu_09.fps,
    )
    traj = retempo.retarget(motion, robots["hrp2"])
    assert traj.n_frames == n
    lim = robots["hrp2"].limits
    cols = [lim.names.index(j) for j in traj.joint_names]
    assert np.all(traj.positions >= lim.lower[cols]) and np.all(traj.positions <= lim.upper[cols])
