"""The retargeting solve (see the package documentation): chest, neck and arms
per frame, under the limits."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from .._validate import FloatArray
from ..errors import RetempoError

if TYPE_CHECKING:
    from ..motion import Motion
    from ..robot import Robot
    from ..trajectory import JointTrajectory

from .balance import balance_pose
from .branches import (
    SPEED_FACTOR,
    TRACK_PASSES,
    continuous_branch,
    euler_candidates,
    human_speed,
    track_jumps,
    wrap,
)
from .kinematics import (
    Arm,
    Kinematics,
    angle,
    clip_wrap,
    coordinate_axes,
    dls,
    keep_inside,
    lca,
    robot_torso_frame,
    rotvec,
    segment,
    torso_frame,
    triad,
    unit,
)
from .names import resolve_name_map
from .report import RetargetReport, build_report

log = logging.getLogger(__name__)


# Forearm weight falls to 0 as the elbow straightens: the yaw is then undefined.
_YAW_BEND_MIN = math.radians(15.0)


# Within this of gimbal lock [rad] the shoulder's first and last angles are re-solved.
_GIMBAL_MARGIN = math.radians(25.0)


# [s] Gaussian smoothing of the human input: removes the capture's frame-to-frame
# jitter (a few mrad at 120 fps) and keeps the dance's content (gain 0.93 at 5 Hz).
_SMOOTH_SIGMA = 0.0125


def retarget(
    motion: Motion,
    robot: Robot | str,
    *,
    report: bool = False,
    name_map: Mapping[str, str] | None = None,
    iterations: int = 4,
    balance: bool = False,
) -> JointTrajectory | tuple[JointTrajectory, RetargetReport]:
    """Maps a human motion onto a robot's upper body.

    Args:
        motion: The human motion (:func:`retempo.load_motion`).
        robot: A :class:`retempo.Robot` or a robot name.
        report: Also return a :class:`RetargetReport`.
        name_map: ``{role: joint name}`` for the roles :data:`ROLES`; roles left
            out come from the default map detected by name (CMU, CC_Base_*,
            mixamorig:*, generic BVH).
        iterations: DLS refinement iterations per solve.
        balance: Re-solve the legs (joints outside ``robot.upper_body``) so that the
            whole-body centre of mass stays over the same point of the feet as in
            ``robot.rest_pose``, with both feet flat and in place: the base shifts
            to carry the upper body, as the human's hips do when the trunk bends.
            ``False`` (the default, as the contract has it): the legs hold
            ``rest_pose``. A robot that must keep its balance through a whole
            dance needs ``True`` (see :func:`balance_legs` for a trajectory
            that already exists, such as the output of :func:`retempo.scale`).

    Every upper-body joint keeps :data:`LIMIT_ROOM` (1e-4) of its range away
    from its position limits.

    Returns:
        A :class:`retempo.JointTrajectory` over ``robot.joint_names`` [rad] at the
        motion's frames (``times = motion.times`` [s]); with ``report``, a
        ``(trajectory, report)`` pair.

    Raises:
        RetempoError: a required joint is missing from the skeleton (names the
            joint and the ``name_map`` role), the robot lacks the arm segments,
            or the skeleton is degenerate.
    """
    from ..motion import Motion
    from ..robot import REQUIRED_SEGMENTS, Robot, load_robot
    from ..trajectory import JointTrajectory

    if not isinstance(motion, Motion):
        raise RetempoError(f"retarget: motion must be a Motion, got {type(motion).__name__}")
    if isinstance(robot, str):
        robot = load_robot(robot)
    if not isinstance(robot, Robot):
        raise RetempoError(f"retarget: robot must be a Robot or a name, got {type(robot).__name__}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise RetempoError(f"iterations: must be an integer >= 0, got {iterations!r}")
    missing = [s for s in REQUIRED_SEGMENTS if s not in robot.segments]
    if missing:
        raise RetempoError(
            f"robot {robot.name!r}: has no segment {missing[0]!r}; retargeting needs "
            f"{', '.join(REQUIRED_SEGMENTS)}"
        )
    roles = resolve_name_map(motion, name_map)
    human = _human_geometry(motion, roles)
    kin = Kinematics(robot)
    q, rep = _solve(kin, robot, human, iterations)
    # The upper body, which scaling drives; held joints keep the rest pose.
    cols = [robot.joint_names.index(n) for n in robot.upper_body]
    q[:, cols] = keep_inside(q[:, cols], robot.limits.lower[cols], robot.limits.upper[cols])
    if balance:
        q = balance_pose(kin, robot, q, iterations)
    if motion.start_time == 0.0:
        traj = JointTrajectory(q, robot.joint_names, rate=motion.fps)
    else:
        traj = JointTrajectory(q, robot.joint_names, times=motion.times)
    if report:
        return traj, rep
    return traj


@dataclass
class Human:
    pelvis_frame: FloatArray  # (N, 3, 3) P_h
    torso_frame: FloatArray  # (N, 3, 3) T_h
    head_frame: FloatArray  # (N, 3, 3) H_h
    upper: dict[str, FloatArray]  # side -> (N, 3) unit direction in T_h
    fore: dict[str, FloatArray]
    fps: float


def _human_geometry(motion: Motion, roles: Mapping[str, int]) -> Human:
    from scipy.ndimage import gaussian_filter1d

    sigma = _SMOOTH_SIGMA * motion.fps  # [frames]

    def smooth(a: FloatArray) -> FloatArray:
        return gaussian_filter1d(a, sigma, axis=0, mode="nearest") if sigma > 0.25 else a

    pos = smooth(motion.positions())
    world = Rotation.from_quat(motion.world_rotations().reshape(-1, 4)).as_matrix()
    world = world.reshape(motion.n_frames, motion.n_joints, 3, 3)
    rest = _rest_positions(motion)

    def torso(p: FloatArray) -> FloatArray:
        return torso_frame(
            p[..., roles["hips"], :],
            p[..., roles["neck"], :],
            p[..., roles["left_shoulder"], :],
            p[..., roles["right_shoulder"], :],
            "human",
        )

    f0 = torso(rest)
    t = torso(pos)
    # Pelvis frame: vertical (the rest skeleton's up) and the pelvis heading. The
    # pelvis tilt is left out: a robot's base stays level, and a human pelvis is
    # tilted forward even when the trunk is upright.
    up = np.broadcast_to(f0[:, 2], (motion.n_frames, 3))
    heading = smooth(world[:, roles["hips"]] @ f0[:, 0])
    heading = heading - np.sum(heading * up, axis=-1, keepdims=True) * up
    heading = unit(heading, "human pelvis heading (pelvis facing straight up or down)")
    p_h = np.stack([heading, np.cross(up, heading), up], axis=-1)
    # Smoothed entries, back onto the nearest rotations.
    head = Rotation.from_matrix(smooth(world[:, roles["head"]].reshape(-1, 9)).reshape(-1, 3, 3))
    h_h = head.as_matrix() @ f0
    upper, fore = {}, {}
    tt = np.swapaxes(t, 1, 2)
    for side in ("left", "right"):
        s, e, w = (pos[:, roles[f"{side}_{k}"]] for k in ("shoulder", "elbow", "wrist"))
        upper[side] = (tt @ unit(e - s, f"human {side} upper arm")[..., None])[..., 0]
        fore[side] = (tt @ unit(w - e, f"human {side} forearm")[..., None])[..., 0]
    return Human(p_h, t, h_h, upper, fore, motion.fps)


def _rest_positions(motion: Motion) -> FloatArray:
    """(joints, 3) joint positions with every rotation the identity."""
    pos = np.zeros((motion.n_joints, 3))
    for j in range(1, motion.n_joints):
        pos[j] = pos[motion.parents[j]] + motion.offsets[j]
    return pos


@dataclass
class _Chains:
    """The robot's bodies and driven joints that the solve follows."""

    b_upper: dict[str, tuple[int, int]]
    b_fore: dict[str, tuple[int, int]]
    arm_tops: dict[str, int]
    pelvis: int
    chest: int
    neck: int
    head: int
    chest_joints: list[int]
    neck_joints: list[int]


def _chains(kin: Kinematics, robot: Robot, driven: set[int]) -> _Chains:
    """Finds the chest (the lowest body both arms hang from), the pelvis, the
    neck and head, and the driven joints between them."""
    segs = robot.segments
    arm_tops: dict[str, int] = {}
    b_upper: dict[str, tuple[int, int]] = {}
    b_fore: dict[str, tuple[int, int]] = {}
    for s in ("left", "right"):
        b_upper[s] = (kin.body(segs[f"{s}_upper_arm"][0]), kin.body(segs[f"{s}_upper_arm"][1]))
        b_fore[s] = (kin.body(segs[f"{s}_forearm"][0]), kin.body(segs[f"{s}_forearm"][1]))
    if "torso" in segs:
        pelvis_b, neck_b = (kin.body(b) for b in segs["torso"])
    else:
        pelvis_b, neck_b = -1, -1
    chest = lca(kin, [b_upper["left"][0], b_upper["right"][0]] + ([neck_b] if neck_b > 0 else []))
    if chest <= 0:
        raise RetempoError(f"robot {robot.name!r}: the two arms share no chest body")
    if pelvis_b < 0:
        # No torso segment: the spine runs from the root to between the shoulders.
        pelvis_b = kin.ancestors(chest)[-1]
    for side in ("left", "right"):
        path = kin.path(chest, b_upper[side][0])
        arm_tops[side] = path[0] if path else b_upper[side][0]

    base_pelvis = pelvis_b
    chest_joints = [j for j in kin.path_joints(base_pelvis, chest) if j in driven]
    arm_subtrees = {arm_tops["left"], arm_tops["right"]}

    def below(b: int, top: int) -> bool:
        return top in kin.ancestors(b)

    # Neck: driven joints below the chest, not in an arm.
    neck_joints: list[int] = []
    head_b = -1
    for name, b in sorted(kin.joint_body.items(), key=lambda kv: kv[1]):
        j = robot.joint_index(name)
        if j not in driven or b == chest or not below(b, chest):
            continue
        if any(below(b, top) for top in arm_subtrees):
            continue
        if b in kin.path(chest, b):
            neck_joints.append(j)
            head_b = b if head_b < 0 or below(b, head_b) else head_b

    return _Chains(
        b_upper, b_fore, arm_tops, base_pelvis, chest, neck_b, head_b, chest_joints, neck_joints
    )


def _solve(
    kin: Kinematics, robot: Robot, human: Human, iterations: int
) -> tuple[FloatArray, RetargetReport]:
    n = human.torso_frame.shape[0]
    lower = np.asarray(robot.limits.lower, dtype=np.float64)
    upper = np.asarray(robot.limits.upper, dtype=np.float64)
    driven = set(robot.indices(robot.upper_body).tolist())
    rest = np.asarray(robot.rest_pose, dtype=np.float64)
    # Zero pose (clipped into the limits): where the torso/head frames are defined.
    zero = np.clip(np.zeros_like(rest), lower, upper)

    arms: dict[str, Arm] = {}
    ch = _chains(kin, robot, driven)
    b_upper, b_fore, arm_tops = ch.b_upper, ch.b_fore, ch.arm_tops
    base_pelvis, chest, neck_b, head_b = ch.pelvis, ch.chest, ch.neck, ch.head
    chest_joints, neck_joints = ch.chest_joints, ch.neck_joints

    q = np.tile(rest, (n, 1))
    for j in chest_joints + neck_joints:
        q[:, j] = zero[j]

    # Rest (zero-pose) frames of the robot.
    z1 = zero[None]
    tops = [arm_tops["left"], arm_tops["right"]] + ([neck_b] if neck_b >= 0 else [])
    rot0, pos0 = kin.fk(base_pelvis, [*tops, chest], z1)

    def robot_torso(pos: Mapping[int, FloatArray]) -> FloatArray:
        return robot_torso_frame(pos, base_pelvis, neck_b, arm_tops["left"], arm_tops["right"])

    f0 = robot_torso(pos0)[0]  # in the pelvis body frame == P_r

    # 1. Chest: P_r^T T_r(q) = P_h^T T_h.
    target_chest = np.swapaxes(human.pelvis_frame, 1, 2) @ human.torso_frame

    def chest_residual(frames: Any) -> Any:
        def residual(qq: FloatArray) -> FloatArray:
            _, pos = kin.fk(base_pelvis, tops, qq)
            rel = f0.T @ robot_torso(pos)
            return rotvec(np.swapaxes(rel, 1, 2) @ target_chest[frames])

        return residual

    q = dls(chest_residual, q, chest_joints, lower, upper, max(iterations, 1) * 2)
    rot, pos = kin.fk(base_pelvis, [*tops, chest], q)
    t_r = robot_torso(pos)  # (N, 3, 3) in the pelvis body frame
    # Torso frame in the chest body frame: where the arm and neck targets live.
    t_chest = np.swapaxes(rot[chest], 1, 2) @ t_r

    # 2. Neck: T_r^T H_r(q) = T_h^T H_h, with H_r = R_head(q) R_head(0)^T F_r0 in the chest frame.
    if neck_joints and head_b > 0:
        rc0, _ = kin.fk(chest, [head_b], z1)
        head0 = rc0[head_b][0]
        f0_chest = rot0[chest][0].T @ f0
        target_neck = np.swapaxes(human.torso_frame, 1, 2) @ human.head_frame

        def neck_residual(frames: Any) -> Any:
            def residual(qq: FloatArray) -> FloatArray:
                r, _ = kin.fk(chest, [head_b], qq)
                h_r = r[head_b] @ head0.T @ f0_chest
                rel = np.swapaxes(t_chest[frames], 1, 2) @ h_r
                return rotvec(np.swapaxes(rel, 1, 2) @ target_neck[frames])

            return residual

        q = dls(neck_residual, q, neck_joints, lower, upper, max(iterations, 1) * 2)

    # 3. Arms, in the chest body frame.
    for side in ("left", "right"):
        u_t = (t_chest @ human.upper[side][..., None])[..., 0]
        f_t = (t_chest @ human.fore[side][..., None])[..., 0]
        arm = _classify_arm(
            kin, robot, side, chest, arm_tops[side], b_upper[side], b_fore[side], driven, zero
        )
        arms[side] = arm
        q = _solve_arm(kin, arm, q, u_t, f_t, lower, upper, zero, iterations, human.fps)

    # Joints outside every chain stay at rest; wrap/clip what we solved.
    solved = chest_joints + neck_joints + [j for a in arms.values() for j in a.shoulder + a.elbow]
    for j in solved:
        q[:, j] = clip_wrap(q[:, j], lower[j], upper[j])

    rep = build_report(
        kin,
        robot,
        human,
        q,
        solved,
        arms,
        base_pelvis,
        chest,
        neck_b,
        arm_tops,
        f0,
        b_upper,
        b_fore,
        lower,
        upper,
    )
    return q, rep


def _classify_arm(
    kin: Kinematics,
    robot: Robot,
    side: str,
    chest: int,
    top: int,
    upper_pair: tuple[int, int],
    fore_pair: tuple[int, int],
    driven: set[int],
    zero: FloatArray,
) -> Arm:
    chain = kin.path_joints(chest, fore_pair[1])
    chain = [j for j in chain if j in driven]
    rng = np.random.default_rng(0)
    probe = np.tile(zero, (4, 1))
    probe[1:] += rng.uniform(-0.3, 0.3, size=(3, zero.shape[0]))
    bodies = list(upper_pair) + list(fore_pair)
    _, p0 = kin.fk(chest, bodies, probe)
    shoulder, elbow, idle = [], [], []
    for j in chain:
        qp = probe.copy()
        qp[:, j] += 1e-3
        _, p1 = kin.fk(chest, bodies, qp)
        u0, u1 = segment(p0, upper_pair), segment(p1, upper_pair)
        f0, f1 = segment(p0, fore_pair), segment(p1, fore_pair)
        moves = max(np.abs(u1 - u0).max(), np.abs(f1 - f0).max()) > 1e-7
        bends = np.abs(angle(u1, f1) - angle(u0, f0)).max() > 1e-7
        # The elbow changes the bend; shoulder joints (and an upper-arm twist) move
        # the segments rigidly.
        if bends:
            elbow.append(j)
        elif moves:
            shoulder.append(j)
        else:
            idle.append(j)
    if not shoulder or not elbow:
        raise RetempoError(
            f"robot {robot.name!r}: no {'shoulder' if not shoulder else 'elbow'} joint moves the "
            f"{side} arm segments {robot.segments[f'{side}_upper_arm']} / "
            f"{robot.segments[f'{side}_forearm']}"
        )
    return Arm(side, chest, top, upper_pair, fore_pair, shoulder, elbow, idle)


def _solve_arm(
    kin: Kinematics,
    arm: Arm,
    q: FloatArray,
    u_t: FloatArray,
    f_t: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    zero: FloatArray,
    iterations: int,
    fps: float,
) -> FloatArray:
    q = q.copy()
    n = q.shape[0]
    bodies = list(arm.upper) + list(arm.fore)
    base = arm.base
    for j in arm.shoulder + arm.elbow:
        q[:, j] = zero[j]
    bend_t = angle(u_t, f_t)

    # Elbow: invert bend(q_elbow) on its monotonic branch (single elbow joint).
    if len(arm.elbow) == 1:
        e = arm.elbow[0]
        grid = (
            np.linspace(lower[e], upper[e], 721)
            if np.isfinite(lower[e] + upper[e])
            else (np.linspace(-math.pi, math.pi, 721))
        )
        qg = np.tile(zero, (grid.shape[0], 1))
        qg[:, e] = grid
        _, pg = kin.fk(base, bodies, qg)
        bend = angle(segment(pg, arm.upper), segment(pg, arm.fore))
        k = int(np.argmin(bend))
        left, right = bend[: k + 1][::-1], bend[k:]
        if right.shape[0] >= left.shape[0]:
            br, gr = right, grid[k:]
        else:
            br, gr = left, grid[: k + 1][::-1]
        br = np.maximum.accumulate(br)  # monotonic for np.interp
        q[:, e] = np.interp(bend_t, br, gr)

    # Shoulder: triad rotation decomposed on the shoulder axes, when they are coordinate axes.
    qz = q.copy()
    for j in arm.shoulder:
        qz[:, j] = zero[j]
    rz, pz = kin.fk(base, bodies, qz)
    u0, f0 = segment(pz, arm.upper), segment(pz, arm.fore)
    axes = []
    for j in arm.shoulder:
        b = kin.joint_body[kin.robot.joint_names[j]]
        r0, _ = kin.fk(base, [b], zero[None])
        (axis,) = [jt[1] for jt in kin.joints[b] if jt[0] == j]
        axes.append(r0[b][0] @ axis)
    euler = coordinate_axes(axes) if len(arm.shoulder) == 3 else None
    if euler is not None:
        seq, signs = euler
        lo, hi = lower[arm.shoulder], upper[arm.shoulder]
        rot = triad(u_t, f_t, f0) @ np.swapaxes(triad(u0, f0, f0), 1, 2)
        cand = euler_candidates(rot, seq, signs)
        ang = continuous_branch(cand, lo, hi, fps)
        # Where the human elbow is straight the forearm says nothing about the last
        # shoulder angle, and near gimbal lock only a sum of the first and last is
        # defined: take the last angle from the frames around, then re-solve the
        # first two exactly for it.
        twist_along_arm = abs(abs(np.dot(axes[2], u0[0] / np.linalg.norm(u0[0]))) - 1.0) < 1e-6
        ill = np.abs(np.cos(ang[:, 1])) < math.sin(_GIMBAL_MARGIN)
        if twist_along_arm:
            ill |= bend_t < _YAW_BEND_MIN
        if ill.any() and (~ill).any():
            t = np.arange(n)
            guess = np.stack([np.interp(t[ill], t[~ill], ang[~ill, k]) for k in range(3)], 1)
            third = Rotation.from_rotvec(np.outer(-guess[:, 2], axes[2])).as_matrix()
            sub = euler_candidates(rot[ill] @ third, seq, signs)
            # Keep the candidate nearest the guess (its third angle is ~0 by construction).
            dist = np.abs(wrap(sub[..., :2] - guess[None, :, :2])).sum(axis=-1)
            best = sub[np.argmin(dist, axis=0), np.arange(sub.shape[1])]
            ang[ill, :2] = guess[:, :2] + wrap(best[:, :2] - guess[:, :2])
            ang[ill, 2] = guess[:, 2]
        for k, j in enumerate(arm.shoulder):
            q[:, j] = clip_wrap(ang[:, k], lower[j], upper[j])

    w = np.clip(np.sin(bend_t) / math.sin(_YAW_BEND_MIN), 0.0, 1.0)[:, None]

    def residual_at(frames: Any) -> Any:
        def residual(qq: FloatArray) -> FloatArray:
            _, p = kin.fk(base, bodies, qq)
            u = unit(segment(p, arm.upper))
            f = unit(segment(p, arm.fore))
            return np.concatenate([u - u_t[frames], w[frames] * (f - f_t[frames])], axis=1)

        return residual

    cols = arm.shoulder + arm.elbow
    # Converged frames drop out, so extra iterations only cost where limits bind.
    iters = 3 * iterations if euler is not None else max(iterations, 1) * 5
    q = dls(residual_at, q, cols, lower, upper, iters)
    vel = np.asarray(kin.robot.limits.velocity, dtype=np.float64)[cols]
    cap = np.maximum(vel[None, :], SPEED_FACTOR * human_speed(u_t, f_t, fps)[:, None])
    tracked = np.zeros(n, dtype=bool)
    if iterations > 0:
        # A tracking run cut short by the next one leaves a jump: track again from there.
        for _ in range(TRACK_PASSES):
            q, done = track_jumps(q, cols, residual_at, lower, upper, fps, cap, iterations, tracked)
            if done:
                break
    arm.tracked = tracked
    return q
