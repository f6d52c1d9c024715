"""What a retarget achieved: :class:`RetargetReport`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._validate import FloatArray
from ..errors import RetempoError

if TYPE_CHECKING:
    from ..robot import Robot
    from .solve import Human

from .kinematics import (
    LIMIT_ROOM,
    LIMIT_TOL,
    Arm,
    Kinematics,
    angle,
    robot_torso_frame,
    segment,
)


@dataclass(frozen=True, eq=False)
class RetargetReport:
    """How closely a retargeted trajectory reproduces the human geometry.

    Attributes:
        segment_names: Segments of ``direction_error``: ``left_upper_arm``,
            ``left_forearm``, ``right_upper_arm``, ``right_forearm`` (in the torso
            frame) and ``torso`` (the spine, in the pelvis frame).
        direction_error: (frames, segments) angle between the human and the robot
            segment direction [deg].
        joint_names: The joints the retargeting solved for (chest, neck, arms).
        limit_reached: (frames, joints) True where a joint of ``joint_names`` sits
            at its position limit (the solution was clipped there).
        arm_joints: ``{"left": [...], "right": [...]}`` shoulder and elbow joints
            of each arm.
        human_bend, robot_bend: (frames, 2) elbow bend (angle between upper arm
            and forearm) [deg], columns (left, right).
        human_arm_spine, robot_arm_spine: (frames, 2) angle between upper arm and
            spine [deg], columns (left, right).
        tracked: (frames, 2) True where the arm (left, right) was solved by the
            speed-bounded tracker (no faster than the human arm moves) around a
            singularity or forced branch change instead of exactly per frame
            (the geometry may lag there).
    """

    segment_names: tuple[str, ...]
    direction_error: FloatArray
    joint_names: tuple[str, ...]
    limit_reached: NDArray[np.bool_]
    arm_joints: Mapping[str, tuple[str, ...]]
    human_bend: FloatArray
    robot_bend: FloatArray
    human_arm_spine: FloatArray
    robot_arm_spine: FloatArray
    tracked: NDArray[np.bool_]

    @property
    def limit_fraction(self) -> dict[str, float]:
        """Per joint: fraction of frames at a position limit."""
        frac = self.limit_reached.mean(axis=0) if len(self.limit_reached) else []
        return {j: float(f) for j, f in zip(self.joint_names, frac, strict=True)}

    @property
    def overall_limit_fraction(self) -> float:
        """Fraction of frames where at least one joint is at a position limit."""
        return float(self.limit_reached.any(axis=1).mean())

    def arm_limited(self, side: str) -> NDArray[np.bool_]:
        """(frames,) True where a shoulder or elbow joint of arm ``side``
        (``"left"``/``"right"``) is at a limit."""
        if side not in self.arm_joints:
            raise RetempoError(f"arm_limited: side must be 'left' or 'right', got {side!r}")
        cols = [self.joint_names.index(j) for j in self.arm_joints[side]]
        return np.asarray(self.limit_reached[:, cols].any(axis=1), dtype=bool)

    def median_error(self) -> dict[str, float]:
        """Median direction error over frames per segment [deg]."""
        med = np.median(self.direction_error, axis=0)
        return {s: float(e) for s, e in zip(self.segment_names, med, strict=True)}

    def summary(self) -> dict[str, Any]:
        """Medians [deg] and limit fractions, for logs and tables."""
        return {
            "median_direction_error_deg": self.median_error(),
            "overall_limit_fraction": self.overall_limit_fraction,
            "limit_fraction": {k: v for k, v in self.limit_fraction.items() if v > 0},
        }


def build_report(
    kin: Kinematics,
    robot: Robot,
    human: Human,
    q: FloatArray,
    solved: Sequence[int],
    arms: Mapping[str, Arm],
    pelvis: int,
    chest: int,
    neck: int,
    tops: Mapping[str, int],
    f0: FloatArray,
    b_upper: Mapping[str, tuple[int, int]],
    b_fore: Mapping[str, tuple[int, int]],
    lower: FloatArray,
    upper: FloatArray,
) -> RetargetReport:
    bodies = [
        *([neck] if neck >= 0 else []),
        tops["left"],
        tops["right"],
        *b_upper["left"],
        *b_fore["left"],
        *b_upper["right"],
        *b_fore["right"],
    ]
    _, pos = kin.fk(pelvis, bodies, q)
    t_r = robot_torso_frame(pos, pelvis, neck, tops["left"], tops["right"])
    trt = np.swapaxes(t_r, 1, 2)
    names = ["left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm", "torso"]
    err = np.empty((q.shape[0], len(names)))
    bend_h, bend_r, spine_h, spine_r = (np.empty((q.shape[0], 2)) for _ in range(4))
    up = np.array([0.0, 0.0, 1.0])
    for k, side in enumerate(("left", "right")):
        u_r = (trt @ segment(pos, b_upper[side])[..., None])[..., 0]
        f_r = (trt @ segment(pos, b_fore[side])[..., None])[..., 0]
        err[:, 2 * k] = angle(u_r, human.upper[side])
        err[:, 2 * k + 1] = angle(f_r, human.fore[side])
        bend_h[:, k] = angle(human.upper[side], human.fore[side])
        bend_r[:, k] = angle(u_r, f_r)
        spine_h[:, k] = angle(human.upper[side], up)
        spine_r[:, k] = angle(u_r, up)
    spine_robot = (f0.T @ t_r)[:, :, 2]
    spine_human = (np.swapaxes(human.pelvis_frame, 1, 2) @ human.torso_frame)[:, :, 2]
    err[:, 4] = angle(spine_robot, spine_human)
    cols = list(solved)
    qs = q[:, cols]
    span = upper[cols] - lower[cols]
    # At the limit: within the room the final trajectory keeps from it.
    tol = LIMIT_TOL + np.where(np.isfinite(span), LIMIT_ROOM * span, 0.0)
    reached = (qs <= lower[cols] + tol) | (qs >= upper[cols] - tol)
    jn = robot.joint_names
    return RetargetReport(
        segment_names=tuple(names),
        direction_error=np.degrees(err),
        joint_names=tuple(jn[j] for j in cols),
        limit_reached=reached,
        arm_joints={s: tuple(jn[j] for j in a.shoulder + a.elbow) for s, a in arms.items()},
        human_bend=np.degrees(bend_h),
        robot_bend=np.degrees(bend_r),
        human_arm_spine=np.degrees(spine_h),
        robot_arm_spine=np.degrees(spine_r),
        tracked=np.stack(
            [
                a.tracked if a.tracked is not None else np.zeros(q.shape[0], dtype=bool)
                for a in (arms["left"], arms["right"])
            ],
            axis=1,
        ),
    )
