"""Balance of the legs: the hips and ankles that keep the robot's centre of
mass over its feet (:func:`balance_legs`)."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validate import FloatArray
from ..errors import RetempoError

if TYPE_CHECKING:
    from ..robot import Robot
    from ..trajectory import JointTrajectory

from .kinematics import Kinematics, dls, rotvec

log = logging.getLogger(__name__)


_BALANCE_ITERATIONS = 12


def _leg_chains(kin: Kinematics, robot: Robot) -> tuple[int, list[int], list[int]] | None:
    """(base body, two foot bodies, leg joint indices), or ``None`` when the robot
    does not have exactly two legs: chains of joints outside ``upper_body`` that
    hang from the base body, each ending in a foot (the deepest body with a leg joint)."""
    driven = set(robot.indices(robot.upper_body).tolist())
    bodies = {b for name, b in kin.joint_body.items() if robot.joint_index(name) not in driven}
    if not bodies:
        return None
    roots = {kin.ancestors(b)[-1] for b in bodies}
    if len(roots) != 1:
        return None
    base = roots.pop()
    # Chains below the base made only of non-driven joints (grippers hang under the arms).
    legs = {
        b
        for b in bodies
        if all(
            robot.joint_index(kin.robot.joint_names[jt[0]]) not in driven
            for p in kin.path(base, b)
            for jt in kin.joints[p]
            if jt[0] >= 0
        )
    }
    feet = [b for b in legs if not any(b in kin.ancestors(o) for o in legs if o != b)]
    if len(feet) != 2:
        return None
    joints = sorted({j for f in feet for j in kin.path_joints(base, f)})
    return base, sorted(feet), joints


def balance_pose(kin: Kinematics, robot: Robot, q: FloatArray, iterations: int) -> FloatArray:
    """Re-solves the leg joints so that, with both feet flat and where they stand
    in ``rest_pose``, the whole-body centre of mass stays above the same point
    of the support as in ``rest_pose``: the base shifts horizontally (and the
    knees bend) to carry the upper body's weight, e.g. the hips go back when the
    chest bends forward, as the human's do. Static balance only: the
    ``rest_pose`` height, foot orientation and foot spacing are kept; the legs
    stay within their limits (best effort where they bind)."""
    chains = _leg_chains(kin, robot)
    if chains is None:
        log.info("retarget: robot %r has no two legs to balance with", robot.name)
        return q
    base, feet, legs = chains
    model = robot.model()
    robot_bodies = [b for b in range(1, model.nbody) if kin.ancestors(b)[-1] == base]
    mass = np.asarray(model.body_mass, dtype=np.float64)[robot_bodies]
    ipos = np.asarray(model.body_ipos, dtype=np.float64)[robot_bodies]
    total = float(mass.sum())
    if total <= 0.0:
        return q
    lower = np.asarray(robot.limits.lower, dtype=np.float64)
    upper = np.asarray(robot.limits.upper, dtype=np.float64)

    def measure(qq: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        rot, pos = kin.fk(base, robot_bodies, qq)
        com = sum(
            m * (pos[b] + rot[b] @ c) for b, m, c in zip(robot_bodies, mass, ipos, strict=True)
        )
        com = com / total
        feet_pos = np.stack([pos[f] for f in feet], axis=1)  # (N, 2, 3)
        feet_rot = np.stack([rot[f] for f in feet], axis=1)  # (N, 2, 3, 3)
        return com, feet_pos, feet_rot, feet_pos.mean(axis=1)

    rest = np.asarray(robot.rest_pose, dtype=np.float64)[None]
    com0, fpos0, frot0, mid0 = measure(rest)
    offset0 = (com0 - mid0)[0, :2]
    spacing0 = (fpos0[:, 0] - fpos0[:, 1])[0]
    height0 = mid0[0, 2]
    frot0t = np.swapaxes(frot0[0], -1, -2)

    def residual_at(frames: Any) -> Any:
        def residual(qq: FloatArray) -> FloatArray:
            com, fpos, frot, mid = measure(qq)
            # Feet level as in the rest pose (the base stays upright over flat feet).
            tilt = rotvec(frot0t[None] @ frot).reshape(qq.shape[0], 6)
            return np.concatenate(
                [
                    tilt,
                    fpos[:, 0] - fpos[:, 1] - spacing0,
                    (mid[:, 2] - height0)[:, None],
                    com[:, :2] - mid[:, :2] - offset0,
                ],
                axis=1,
            )

        return residual

    return dls(residual_at, q, legs, lower, upper, max(iterations, 1) * 3)


def balance_legs(
    trajectory: JointTrajectory, robot: Robot, *, iterations: int = 4
) -> JointTrajectory:
    """``trajectory`` over ``robot.joint_names`` with the legs re-solved as
    :func:`retarget` does with ``balance=True``: the whole-body centre of mass
    stays over the same point of the feet as in ``robot.rest_pose``, feet flat
    and in place. Joints the trajectory lacks start from ``rest_pose``; its
    other columns are kept. Use it after changing the upper body's timing (e.g.
    :func:`retempo.scale`), whose output holds the legs at rest [rad]."""
    from ..robot import Robot
    from ..trajectory import JointTrajectory

    if not isinstance(trajectory, JointTrajectory):
        raise RetempoError(
            f"balance_legs: trajectory must be a JointTrajectory, got {type(trajectory).__name__}"
        )
    if not isinstance(robot, Robot):
        raise RetempoError(f"balance_legs: robot must be a Robot, got {type(robot).__name__}")
    q = np.tile(np.asarray(robot.rest_pose, dtype=np.float64), (trajectory.n_frames, 1))
    index = {j: i for i, j in enumerate(robot.joint_names)}
    cols = [(index[j], k) for k, j in enumerate(trajectory.joint_names) if j in index]
    if not cols:
        raise RetempoError(f"balance_legs: no joint of the trajectory belongs to {robot.name!r}")
    pos = np.asarray(trajectory.positions, dtype=np.float64)
    for i, k in cols:
        q[:, i] = pos[:, k]
    q = balance_pose(Kinematics(robot), robot, q, iterations)
    return JointTrajectory(q, robot.joint_names, times=np.asarray(trajectory.times))
