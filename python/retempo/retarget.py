"""Retargeting: human motion capture → robot upper-body joint trajectories.

:func:`retarget` reproduces the *geometry* of the human upper body, not its
joint angles (a human shoulder and a robot shoulder have different axes).

Frames (built the same way for the human and for the robot):

* **torso frame** ``T``: *up* runs from the pelvis to the base of the neck,
  *left* from the right shoulder to the left shoulder (made orthogonal to *up*),
  *forward* = left x up. Columns (forward, left, up), so with the robot's
  usual x-forward / z-up convention the robot's torso frame is the identity
  when it stands at its zero pose.
* **pelvis frame** ``P``: *up* is the vertical (human: the rest skeleton's up;
  robot: its base, which stands level), *forward* the heading of the pelvis
  (root/hips joint) in the horizontal plane. The pelvis tilt is left out on
  purpose: a human pelvis tilts forward even with an upright trunk, while a
  robot's base stays level.
* **head frame** ``H``: the head joint/body carries the torso frame of the rest
  (zero) pose rigidly.

Per frame:

1. *Chest/waist* joints: ``P_r^T T_r(q) = P_h^T T_h`` (orientation of the
   torso relative to the pelvis), by a batched damped least-squares (DLS)
   solve, clipped to the limits. *Neck*: ``T_r^T H_r(q) = T_h^T H_h``.
2. *Arms*: the human upper-arm (shoulder → elbow) and forearm (elbow → wrist)
   directions, expressed in the human torso frame, become targets in the
   robot's torso frame (after the chest solve, so a clipped chest does not
   change the angle between arm and spine). The elbow angle comes from the
   angle between upper arm and forearm (inverting the robot's bend-vs-angle
   curve); the shoulder rotation from the two directions (a triad), decomposed
   into the shoulder joints when their axes are coordinate axes at the zero
   pose (HRP-2, JVRC-1 and most humanoids); the shoulder yaw is thus set by
   the forearm direction. Of the two Euler solutions (and the 2π-shifts of each
   angle) a Viterbi pass picks the path that is continuous and within the
   limits. Where the elbow is nearly straight the yaw is undefined, and near
   gimbal lock only a sum of two shoulder angles is: there the last shoulder
   angle is interpolated in time from the frames around it. A few batched DLS
   iterations then refine all arm joints under the limits (this is also the
   whole solver for shoulders whose axes are not coordinate axes). Where the
   per-frame solution still moves a joint faster than the human arm moves
   (:data:`_SPEED_FACTOR` times its local segment angular speed, or the joint's
   velocity limit when that is higher: the arm passing shoulder gimbal lock,
   where only a sum of two angles is defined, or a limit forcing a branch
   change), a DLS tracker warm-started from the previous frame, with steps
   bounded to that speed, replaces it until it rejoins the per-frame solution:
   the redundancy is resolved by continuity, so the joints swing between
   equivalent solutions no faster than the human arm moves.
3. Wrists, forearm-twist joints and every joint outside the chains above stay at
   ``robot.rest_pose`` (the hand orientation is not retargeted). The human input
   is smoothed only against the capture's frame-to-frame jitter
   (:data:`_SMOOTH_SIGMA`); angles are unwrapped so they never jump by 2π.

Robot kinematics come from a batched forward kinematics of ``robot.model()``'s
body tree (the same equations as ``mujoco.mj_kinematics``).

Human joints are found through a *name map* ``{role: joint name}`` with the
roles :data:`ROLES`; defaults exist for CMU ASF skeletons, Character Creator
(``CC_Base_*``), Mixamo (``mixamorig:*``) and generic BVH rigs
(``Hips``/``Neck``/``LeftArm``/``LeftForeArm``/``LeftHand``...), detected by name.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ._validate import FloatArray
from .errors import RetempoError

if TYPE_CHECKING:
    from .motion import Motion
    from .robots import Robot
    from .trajectory import JointTrajectory

__all__ = [
    "DEFAULT_NAME_MAPS",
    "ROLES",
    "RetargetReport",
    "balance_legs",
    "detect_name_map",
    "retarget",
]

log = logging.getLogger(__name__)

ROLES = (
    "hips",
    "neck",
    "head",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
)
"""Human joints retargeting needs. ``hips``: pelvis joint (its rotation is the
pelvis frame, its position the bottom of the spine); ``neck``: base of the neck;
``head``: the head joint (its rotation is the head frame); ``*_shoulder``,
``*_elbow``, ``*_wrist``: the joints at the shoulder, elbow and wrist (the
upper arm runs from shoulder to elbow, the forearm from elbow to wrist)."""


def _bvh_map(prefix: str, hips: str, neck: str, arm: str, fore: str, hand: str) -> dict[str, str]:
    m = {"hips": f"{prefix}{hips}", "neck": f"{prefix}{neck}", "head": f"{prefix}Head"}
    for side, s in (("left", "Left"), ("right", "Right")):
        m[f"{side}_shoulder"] = f"{prefix}{s}{arm}"
        m[f"{side}_elbow"] = f"{prefix}{s}{fore}"
        m[f"{side}_wrist"] = f"{prefix}{s}{hand}"
    return m


DEFAULT_NAME_MAPS: Mapping[str, Mapping[str, str]] = {
    # CMU ASF: a joint sits at the start of its bone (lhumerus at the shoulder,
    # lradius at the elbow, lwrist at the wrist, lowerneck at the neck base).
    "cmu": {
        "hips": "root",
        "neck": "lowerneck",
        "head": "head",
        "left_shoulder": "lhumerus",
        "left_elbow": "lradius",
        "left_wrist": "lwrist",
        "right_shoulder": "rhumerus",
        "right_elbow": "rradius",
        "right_wrist": "rwrist",
    },
    "character_creator": {
        "hips": "CC_Base_Pelvis",
        "neck": "CC_Base_NeckTwist01",
        "head": "CC_Base_Head",
        "left_shoulder": "CC_Base_L_Upperarm",
        "left_elbow": "CC_Base_L_Forearm",
        "left_wrist": "CC_Base_L_Hand",
        "right_shoulder": "CC_Base_R_Upperarm",
        "right_elbow": "CC_Base_R_Forearm",
        "right_wrist": "CC_Base_R_Hand",
    },
    "mixamo": _bvh_map("mixamorig:", "Hips", "Neck", "Arm", "ForeArm", "Hand"),
    "generic": _bvh_map("", "Hips", "Neck", "Arm", "ForeArm", "Hand"),
}
"""Name maps tried, in order, by :func:`detect_name_map`."""

# Forearm weight falls to 0 as the elbow straightens: the yaw is then undefined.
_YAW_BEND_MIN = math.radians(15.0)
# Within this of gimbal lock [rad] the shoulder's first and last angles are re-solved.
_GIMBAL_MARGIN = math.radians(25.0)
# [s] Gaussian smoothing of the human input: removes the capture's frame-to-frame
# jitter (a few mrad at 120 fps) and keeps the dance's content (gain 0.93 at 5 Hz).
_SMOOTH_SIGMA = 0.0125
# An arm joint may move at most this many times the human arm's local segment
# angular speed (or at its velocity limit, when that is higher) [-]; faster
# per-frame steps (branch changes at singularities or limits) become transitions.
_SPEED_FACTOR = 1.0
# [s] Window of the running maximum of the human speed used for that bound.
_SPEED_WINDOW = 0.2
# [s] Longest task-space tracking after the last jump of a run while the tracked
# solution is no worse than the per-frame one, before heading back to the latter.
_TRACK_HORIZON = 2.0
_TRACK_DAMPING = 1e-2  # DLS damping while tracking: bounds the steps near singularities
_REJOIN_TOL_DEG = 2.0
_TRACK_PASSES = 6
_LIMIT_TOL = 1e-6  # [rad] a joint this close to a bound has reached its limit
_DLS_DAMPING = 1e-3
_FD_STEP = 1e-6  # [rad] finite-difference step for Jacobians
_CONVERGED = 1e-7  # [rad] a DLS step this small ends the iterations of a frame


# -- name maps -------------------------------------------------------------------------


def detect_name_map(motion: Motion) -> dict[str, str]:
    """The first map of :data:`DEFAULT_NAME_MAPS` whose joints are all in ``motion``
    (exact names, then case-insensitive).

    Raises:
        RetempoError: no default map fits; names the joints missing from the
            closest map and how to pass ``name_map=``.
    """
    names = motion.joint_names
    lower = {n.lower(): n for n in names}
    best: tuple[int, str, list[str]] | None = None
    for key, nmap in DEFAULT_NAME_MAPS.items():
        resolved: dict[str, str] = {}
        missing: list[str] = []
        for role, joint in nmap.items():
            if joint in names:
                resolved[role] = joint
            elif joint.lower() in lower:
                resolved[role] = lower[joint.lower()]
            else:
                missing.append(f"{role} -> '{joint}'")
        if not missing:
            return resolved
        if best is None or len(missing) < best[0]:
            best = (len(missing), key, missing)
    assert best is not None
    _, key, missing = best
    raise RetempoError(
        f"retarget: the skeleton has no joint {missing[0].split(' -> ')[1]} (role "
        f"'{missing[0].split(' -> ')[0]}' of the closest default name map '{key}'; also missing: "
        f"{', '.join(missing[1:]) or 'none'}); pass name_map={{role: joint name}} with the roles "
        f"{', '.join(ROLES)}"
    )


def _resolve_name_map(motion: Motion, name_map: Mapping[str, str] | None) -> dict[str, int]:
    if name_map is None:
        nmap = detect_name_map(motion)
    else:
        if not isinstance(name_map, Mapping):
            raise RetempoError("name_map: expected a mapping {role: joint name}")
        unknown = sorted(set(name_map) - set(ROLES))
        if unknown:
            raise RetempoError(f"name_map: unknown role '{unknown[0]}' (roles: {', '.join(ROLES)})")
        nmap = {}
        lower = {n.lower(): n for n in motion.joint_names}
        for role in ROLES:
            if role in name_map:
                nmap[role] = str(name_map[role])
                continue
            # Roles left out: the first default map's name found in the skeleton.
            tried = [m[role] for m in DEFAULT_NAME_MAPS.values()]
            found = [lower[t.lower()] for t in tried if t.lower() in lower]
            if not found:
                raise RetempoError(
                    f"retarget: the skeleton has no joint for role '{role}' (tried "
                    f"{', '.join(repr(t) for t in tried)}); add '{role}' to name_map="
                )
            nmap[role] = found[0]
    out: dict[str, int] = {}
    names = motion.joint_names
    for role in ROLES:
        joint = nmap[role]
        if joint not in names:
            raise RetempoError(
                f"retarget: the skeleton has no joint '{joint}' (role '{role}'); pass "
                f"name_map={{'{role}': '<joint name>', ...}} (roles: {', '.join(ROLES)})"
            )
        out[role] = names.index(joint)
    return out


# -- frames ---------------------------------------------------------------------------------


def _unit(v: FloatArray, what: str = "vector") -> FloatArray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if (n < 1e-9).any():
        raise RetempoError(f"retarget: degenerate {what} (zero length)")
    return v / n


def _torso_frame(
    pelvis: FloatArray, neck: FloatArray, left: FloatArray, right: FloatArray, what: str
) -> FloatArray:
    """(..., 3, 3) rotation with columns (forward, left, up)."""
    up = _unit(neck - pelvis, f"{what} spine (pelvis -> neck)")
    lat = left - right
    lat = _unit(lat - np.sum(lat * up, axis=-1, keepdims=True) * up, f"{what} shoulder line")
    fwd = np.cross(lat, up)
    return np.stack([fwd, lat, up], axis=-1)


def _angle(a: FloatArray, b: FloatArray) -> FloatArray:
    """Angle between vectors [rad], accurate at 0 and π."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def _rotvec(r: FloatArray) -> FloatArray:
    """(..., 3) rotation vectors of (..., 3, 3) matrices."""
    shape = r.shape[:-2]
    return Rotation.from_matrix(r.reshape(-1, 3, 3)).as_rotvec().reshape(*shape, 3)


# -- robot kinematics -------------------------------------------------------------------------


def _skew(axis: FloatArray) -> FloatArray:
    x, y, z = axis
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _axis_angle(k: FloatArray, k2: FloatArray, angle: FloatArray) -> FloatArray:
    """(N, 3, 3) rotations by ``angle`` (N,) [rad] about the unit axis whose skew
    matrix is ``k`` (``k2 = k @ k``): Rodrigues' formula."""
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * k2


class _Kinematics:
    """Batched forward kinematics of a MuJoCo body tree (hinge joints; free and
    ball joints stay at their reference pose), relative to any base body."""

    def __init__(self, robot: Robot) -> None:
        import mujoco

        m = robot.model()
        self.robot = robot
        self.parent = np.asarray(m.body_parentid, dtype=np.intp)
        self.body_pos = np.array(m.body_pos, dtype=np.float64)
        quat = np.array(m.body_quat, dtype=np.float64)  # scalar-first
        self.body_rot = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_matrix()
        self.body_names = [
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(m.nbody)
        ]
        hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
        index = {j: i for i, j in enumerate(robot.joint_names)}
        # Per body: list of (robot joint index or -1, axis, anchor, qpos0, skew, skew²).
        self.joints: list[list[tuple[int, FloatArray, FloatArray, float, FloatArray, FloatArray]]]
        self.joints = [[] for _ in range(m.nbody)]
        self._paths: dict[tuple[int, int], list[int]] = {}
        self.joint_body: dict[str, int] = {}
        for j in range(m.njnt):
            if int(m.jnt_type[j]) != hinge:
                continue
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
            b = int(m.jnt_bodyid[j])
            adr = int(m.jnt_qposadr[j])
            axis = np.array(m.jnt_axis[j], dtype=np.float64)
            k = _skew(axis)
            self.joints[b].append(
                (
                    index.get(name, -1),
                    axis,
                    np.array(m.jnt_pos[j], dtype=np.float64),
                    float(m.qpos0[adr]),
                    k,
                    k @ k,
                )
            )
            if name in index:
                self.joint_body[name] = b

    def body(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError:
            raise RetempoError(
                f"robot {self.robot.name!r}: body {name!r} is not in the model"
            ) from None

    def ancestors(self, b: int) -> list[int]:
        """``b`` and its ancestors up to (excluding) the world body, ``b`` first."""
        out = []
        while b > 0:
            out.append(b)
            b = int(self.parent[b])
        return out

    def path(self, base: int, b: int) -> list[int]:
        """Bodies below ``base`` down to ``b`` (inclusive), top first."""
        key = (base, b)
        if key not in self._paths:
            self._paths[key] = self._path(base, b)
        return self._paths[key]

    def _path(self, base: int, b: int) -> list[int]:
        chain = self.ancestors(b)
        if base not in chain and base != 0:
            raise RetempoError(
                f"robot {self.robot.name!r}: body {self.body_names[b]!r} is not below "
                f"{self.body_names[base]!r}"
            )
        out = chain[: chain.index(base)] if base in chain else chain
        return out[::-1]

    def path_joints(self, base: int, b: int) -> list[int]:
        """Robot joint indices on the path from ``base`` (exclusive) to ``b``."""
        return [jt[0] for body in self.path(base, b) for jt in self.joints[body] if jt[0] >= 0]

    def fk(
        self, base: int, bodies: Sequence[int], q: FloatArray
    ) -> tuple[dict[int, FloatArray], dict[int, FloatArray]]:
        """Rotations (N, 3, 3) and positions (N, 3) of ``bodies`` in ``base``'s frame
        for joint positions ``q`` (N, robot joints) [rad]."""
        n = q.shape[0]
        rot: dict[int, FloatArray] = {base: np.broadcast_to(np.eye(3), (n, 3, 3))}
        pos: dict[int, FloatArray] = {base: np.zeros((n, 3))}
        for target in bodies:
            for b in self.path(base, target):
                if b in rot:
                    continue
                p = int(self.parent[b])
                r = rot[p] @ self.body_rot[b]
                x = pos[p] + rot[p] @ self.body_pos[b]
                for j, _axis, anchor, q0, k, k2 in self.joints[b]:
                    if j < 0:
                        continue
                    # MuJoCo rotates the body about the joint anchor by (q - qpos0).
                    r_new = r @ _axis_angle(k, k2, q[:, j] - q0)
                    if anchor.any():
                        x = x + (r - r_new) @ anchor
                    r = r_new
                rot[b] = r
                pos[b] = x
        return rot, pos


def _lca(kin: _Kinematics, bodies: Sequence[int]) -> int:
    common = None
    for b in bodies:
        chain = kin.ancestors(b)
        common = chain if common is None else [c for c in common if c in chain]
    if not common:
        return 0
    return common[0]


def _clip_wrap(q: FloatArray, lo: float, hi: float) -> FloatArray:
    """Clips ``q`` [rad] into [lo, hi]. A range of 2π or more: unwraps ``q`` over
    time, shifted as a whole by the multiple of 2π that keeps most of it inside.
    A shorter range: each frame takes the representative modulo 2π nearest the
    range (a jump where the series crosses the unreachable gap is real)."""
    if hi - lo < 2.0 * math.pi:
        two_pi = 2.0 * math.pi
        up = q + two_pi * np.ceil((lo - q) / two_pi)
        down = q + two_pi * np.floor((hi - q) / two_pi)
        q = np.where(up <= hi, up, np.where(up - hi < lo - down, up, down))
        return np.clip(q, lo, hi)
    q = np.unwrap(q)
    if np.isfinite(lo) and np.isfinite(hi):
        # Shifting frames one by one would make jumps where the series leaves the range.
        base = np.round((np.median(q) - 0.5 * (lo + hi)) / (2.0 * math.pi))
        shifts = base + np.arange(-2, 3)
        cost = [
            np.sum(np.maximum(lo - (q - 2.0 * math.pi * k), 0.0))
            + np.sum(np.maximum(q - 2.0 * math.pi * k - hi, 0.0))
            for k in shifts
        ]
        q = q - 2.0 * math.pi * shifts[int(np.argmin(cost))]
    return np.clip(q, lo, hi)


# -- solvers ------------------------------------------------------------------------------


def _dls(
    residual_at: Any,
    q: FloatArray,
    cols: Sequence[int],
    lower: FloatArray,
    upper: FloatArray,
    iterations: int,
) -> FloatArray:
    """Batched damped least squares over the joint columns ``cols`` of ``q`` (N, joints).
    ``residual_at(frames)`` returns ``residual(q_frames) -> (len(frames), m)``.
    Clipped to the limits after every step; converged frames are left alone."""
    cols = list(cols)
    if not cols:
        return q
    q = q.copy()
    lo, hi = lower[cols], upper[cols]
    frames = np.arange(q.shape[0])
    for _ in range(iterations):
        residual = residual_at(frames)
        qf = q[frames]
        r0 = residual(qf)
        jac = np.empty(r0.shape + (len(cols),))
        for k, c in enumerate(cols):
            qp = qf.copy()
            qp[:, c] += _FD_STEP
            jac[..., k] = (residual(qp) - r0) / _FD_STEP
        jt = np.swapaxes(jac, 1, 2)
        a = jt @ jac + _DLS_DAMPING * np.eye(len(cols))
        step = np.linalg.solve(a, -(jt @ r0[..., None]))[..., 0]
        new = np.clip(qf[:, cols] + step, lo, hi)
        moved = np.abs(new - qf[:, cols]).max(axis=1) > _CONVERGED
        q[np.ix_(frames, np.asarray(cols))] = new
        frames = frames[moved]
        if frames.size == 0:
            break
    return q


def _triad(a: FloatArray, b: FloatArray, fallback: FloatArray) -> FloatArray:
    """(N, 3, 3) orthonormal frames with first axis ``a`` and ``b`` in the
    (first, second) plane; ``fallback`` replaces ``b`` where it is parallel to ``a``."""
    e1 = a / np.linalg.norm(a, axis=-1, keepdims=True)
    e2 = b - np.sum(b * e1, axis=-1, keepdims=True) * e1
    weak = np.linalg.norm(e2, axis=-1) < 1e-6
    if weak.any():
        fb = fallback - np.sum(fallback * e1, axis=-1, keepdims=True) * e1
        e2 = np.where(weak[:, None], fb, e2)
        weak = np.linalg.norm(e2, axis=-1) < 1e-6
        if weak.any():  # fallback parallel too: any perpendicular
            alt = np.cross(e1, np.array([1.0, 0.0, 0.0]))
            alt2 = np.cross(e1, np.array([0.0, 1.0, 0.0]))
            alt = np.where(np.linalg.norm(alt, axis=-1, keepdims=True) > 0.1, alt, alt2)
            e2 = np.where(weak[:, None], alt, e2)
    e2 = e2 / np.linalg.norm(e2, axis=-1, keepdims=True)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def _coordinate_axes(axes: Sequence[FloatArray]) -> tuple[str, FloatArray] | None:
    """Euler sequence (e.g. "YXZ", intrinsic) and signs when the joint axes are
    distinct ± coordinate axes, else None."""
    seq = ""
    signs = []
    for a in axes:
        k = int(np.argmax(np.abs(a)))
        if abs(abs(a[k]) - 1.0) > 1e-6:
            return None
        seq += "XYZ"[k]
        signs.append(math.copysign(1.0, a[k]))
    if len(set(seq)) != len(seq) or len(seq) != 3:
        return None
    return seq, np.array(signs)


@dataclass
class _Arm:
    side: str
    base: int  # the chest body the arm hangs from
    top: int  # first arm body (its origin is the shoulder point)
    upper: tuple[int, int]
    fore: tuple[int, int]
    shoulder: list[int]  # robot joint indices moving the upper arm
    elbow: list[int]  # joints moving the forearm but not the upper arm
    idle: list[int]  # arm-chain joints that move neither segment (held at rest)
    tracked: NDArray[np.bool_] | None = None  # frames solved by the jump tracker


# -- report -------------------------------------------------------------------------------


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


# -- main ---------------------------------------------------------------------------------


LIMIT_ROOM = 1e-4
"""Relative distance [of each joint's range] that retargeted joints keep from
their position limits: a pose the human reaches beyond the robot's range is
held just inside it, so that scaling starts from a motion within its limits."""


def keep_inside(q: FloatArray, lower: FloatArray, upper: FloatArray) -> FloatArray:
    """``q`` [rad] (frames, joints) clipped into each joint's range shrunk by
    :data:`LIMIT_ROOM` of its width at both ends (unbounded joints unchanged)."""
    span = upper - lower
    room = np.where(np.isfinite(span), LIMIT_ROOM * span, 0.0)
    return np.clip(q, lower + room, upper - room)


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
        motion's frames (``times = motion.frame_times`` [s]); with ``report``, a
        ``(trajectory, report)`` pair.

    Raises:
        RetempoError: a required joint is missing from the skeleton (names the
            joint and the ``name_map`` role), the robot lacks the arm segments,
            or the skeleton is degenerate.
    """
    from .motion import Motion
    from .robots import REQUIRED_SEGMENTS, Robot, load_robot
    from .trajectory import JointTrajectory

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
    roles = _resolve_name_map(motion, name_map)
    human = _human_geometry(motion, roles)
    kin = _Kinematics(robot)
    q, rep = _solve(kin, robot, human, iterations)
    # The upper body, which scaling drives; held joints keep the rest pose.
    cols = [robot.joint_names.index(n) for n in robot.upper_body]
    q[:, cols] = keep_inside(q[:, cols], robot.limits.lower[cols], robot.limits.upper[cols])
    if balance:
        q = _balance(kin, robot, q, iterations)
    if motion.start_time == 0.0:
        traj = JointTrajectory(q, robot.joint_names, rate=motion.fps)
    else:
        traj = JointTrajectory(q, robot.joint_names, times=motion.frame_times)
    if report:
        return traj, rep
    return traj


@dataclass
class _Human:
    pelvis_frame: FloatArray  # (N, 3, 3) P_h
    torso_frame: FloatArray  # (N, 3, 3) T_h
    head_frame: FloatArray  # (N, 3, 3) H_h
    upper: dict[str, FloatArray]  # side -> (N, 3) unit direction in T_h
    fore: dict[str, FloatArray]
    fps: float


def _human_geometry(motion: Motion, roles: Mapping[str, int]) -> _Human:
    from scipy.ndimage import gaussian_filter1d

    sigma = _SMOOTH_SIGMA * motion.fps  # [frames]

    def smooth(a: FloatArray) -> FloatArray:
        return gaussian_filter1d(a, sigma, axis=0, mode="nearest") if sigma > 0.25 else a

    pos = smooth(motion.positions())
    world = Rotation.from_quat(motion.world_rotations().reshape(-1, 4)).as_matrix()
    world = world.reshape(motion.n_frames, motion.n_joints, 3, 3)
    rest = _rest_positions(motion)

    def torso(p: FloatArray) -> FloatArray:
        return _torso_frame(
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
    heading = _unit(heading, "human pelvis heading (pelvis facing straight up or down)")
    p_h = np.stack([heading, np.cross(up, heading), up], axis=-1)
    # Smoothed entries, back onto the nearest rotations.
    head = Rotation.from_matrix(smooth(world[:, roles["head"]].reshape(-1, 9)).reshape(-1, 3, 3))
    h_h = head.as_matrix() @ f0
    upper, fore = {}, {}
    tt = np.swapaxes(t, 1, 2)
    for side in ("left", "right"):
        s, e, w = (pos[:, roles[f"{side}_{k}"]] for k in ("shoulder", "elbow", "wrist"))
        upper[side] = (tt @ _unit(e - s, f"human {side} upper arm")[..., None])[..., 0]
        fore[side] = (tt @ _unit(w - e, f"human {side} forearm")[..., None])[..., 0]
    return _Human(p_h, t, h_h, upper, fore, motion.fps)


def _rest_positions(motion: Motion) -> FloatArray:
    """(joints, 3) joint positions with every rotation the identity."""
    pos = np.zeros((motion.n_joints, 3))
    for j in range(1, motion.n_joints):
        pos[j] = pos[motion.parents[j]] + motion.offsets[j]
    return pos


def _solve(
    kin: _Kinematics, robot: Robot, human: _Human, iterations: int
) -> tuple[FloatArray, RetargetReport]:
    n = human.torso_frame.shape[0]
    lower = np.asarray(robot.limits.lower, dtype=np.float64)
    upper = np.asarray(robot.limits.upper, dtype=np.float64)
    driven = set(robot.indices(robot.upper_body).tolist())
    rest = np.asarray(robot.rest_pose, dtype=np.float64)
    segs = robot.segments
    # Zero pose (clipped into the limits): where the torso/head frames are defined.
    zero = np.clip(np.zeros_like(rest), lower, upper)

    arm_tops: dict[str, int] = {}
    arms: dict[str, _Arm] = {}
    b_upper: dict[str, tuple[int, int]] = {}
    b_fore: dict[str, tuple[int, int]] = {}
    for s in ("left", "right"):
        b_upper[s] = (kin.body(segs[f"{s}_upper_arm"][0]), kin.body(segs[f"{s}_upper_arm"][1]))
        b_fore[s] = (kin.body(segs[f"{s}_forearm"][0]), kin.body(segs[f"{s}_forearm"][1]))
    if "torso" in segs:
        pelvis_b, neck_b = (kin.body(b) for b in segs["torso"])
    else:
        pelvis_b, neck_b = -1, -1
    chest = _lca(kin, [b_upper["left"][0], b_upper["right"][0]] + ([neck_b] if neck_b > 0 else []))
    if chest <= 0:
        raise RetempoError(f"robot {robot.name!r}: the two arms share no chest body")
    if pelvis_b < 0:
        pelvis_b = kin.ancestors(chest)[-1]
        neck_b = chest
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

    q = np.tile(rest, (n, 1))
    for j in chest_joints + neck_joints:
        q[:, j] = zero[j]

    # Rest (zero-pose) frames of the robot.
    z1 = zero[None]
    rot0, pos0 = kin.fk(base_pelvis, [neck_b, arm_tops["left"], arm_tops["right"], chest], z1)

    def robot_torso(pos: Mapping[int, FloatArray]) -> FloatArray:
        return _torso_frame(
            pos[base_pelvis], pos[neck_b], pos[arm_tops["left"]], pos[arm_tops["right"]], "robot"
        )

    f0 = robot_torso(pos0)[0]  # in the pelvis body frame == P_r

    # 1. Chest: P_r^T T_r(q) = P_h^T T_h.
    target_chest = np.swapaxes(human.pelvis_frame, 1, 2) @ human.torso_frame

    def chest_residual(frames: Any) -> Any:
        def residual(qq: FloatArray) -> FloatArray:
            _, pos = kin.fk(base_pelvis, [neck_b, arm_tops["left"], arm_tops["right"]], qq)
            rel = f0.T @ robot_torso(pos)
            return _rotvec(np.swapaxes(rel, 1, 2) @ target_chest[frames])

        return residual

    q = _dls(chest_residual, q, chest_joints, lower, upper, max(iterations, 1) * 2)
    rot, pos = kin.fk(base_pelvis, [neck_b, arm_tops["left"], arm_tops["right"], chest], q)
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
                return _rotvec(np.swapaxes(rel, 1, 2) @ target_neck[frames])

            return residual

        q = _dls(neck_residual, q, neck_joints, lower, upper, max(iterations, 1) * 2)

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
        q[:, j] = _clip_wrap(q[:, j], lower[j], upper[j])

    rep = _report(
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


def _segment(pos: Mapping[int, FloatArray], pair: tuple[int, int]) -> FloatArray:
    return pos[pair[1]] - pos[pair[0]]


def _classify_arm(
    kin: _Kinematics,
    robot: Robot,
    side: str,
    chest: int,
    top: int,
    upper_pair: tuple[int, int],
    fore_pair: tuple[int, int],
    driven: set[int],
    zero: FloatArray,
) -> _Arm:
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
        u0, u1 = _segment(p0, upper_pair), _segment(p1, upper_pair)
        f0, f1 = _segment(p0, fore_pair), _segment(p1, fore_pair)
        moves = max(np.abs(u1 - u0).max(), np.abs(f1 - f0).max()) > 1e-7
        bends = np.abs(_angle(u1, f1) - _angle(u0, f0)).max() > 1e-7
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
    return _Arm(side, chest, top, upper_pair, fore_pair, shoulder, elbow, idle)


def _solve_arm(
    kin: _Kinematics,
    arm: _Arm,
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
    bend_t = _angle(u_t, f_t)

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
        bend = _angle(_segment(pg, arm.upper), _segment(pg, arm.fore))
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
    u0, f0 = _segment(pz, arm.upper), _segment(pz, arm.fore)
    axes = []
    for j in arm.shoulder:
        b = kin.joint_body[kin.robot.joint_names[j]]
        r0, _ = kin.fk(base, [b], zero[None])
        (axis,) = [jt[1] for jt in kin.joints[b] if jt[0] == j]
        axes.append(r0[b][0] @ axis)
    euler = _coordinate_axes(axes) if len(arm.shoulder) == 3 else None
    if euler is not None:
        seq, signs = euler
        lo, hi = lower[arm.shoulder], upper[arm.shoulder]
        rot = _triad(u_t, f_t, f0) @ np.swapaxes(_triad(u0, f0, f0), 1, 2)
        cand = _euler_candidates(rot, seq, signs)
        ang = _continuous_branch(cand, lo, hi, fps)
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
            sub = _euler_candidates(rot[ill] @ third, seq, signs)
            # Keep the candidate nearest the guess (its third angle is ~0 by construction).
            dist = np.abs(_wrap(sub[..., :2] - guess[None, :, :2])).sum(axis=-1)
            best = sub[np.argmin(dist, axis=0), np.arange(sub.shape[1])]
            ang[ill, :2] = guess[:, :2] + _wrap(best[:, :2] - guess[:, :2])
            ang[ill, 2] = guess[:, 2]
        for k, j in enumerate(arm.shoulder):
            q[:, j] = _clip_wrap(ang[:, k], lower[j], upper[j])

    w = np.clip(np.sin(bend_t) / math.sin(_YAW_BEND_MIN), 0.0, 1.0)[:, None]

    def residual_at(frames: Any) -> Any:
        def residual(qq: FloatArray) -> FloatArray:
            _, p = kin.fk(base, bodies, qq)
            u = _unit(_segment(p, arm.upper))
            f = _unit(_segment(p, arm.fore))
            return np.concatenate([u - u_t[frames], w[frames] * (f - f_t[frames])], axis=1)

        return residual

    cols = arm.shoulder + arm.elbow
    # Converged frames drop out, so extra iterations only cost where limits bind.
    iters = 3 * iterations if euler is not None else max(iterations, 1) * 5
    q = _dls(residual_at, q, cols, lower, upper, iters)
    vel = np.asarray(kin.robot.limits.velocity, dtype=np.float64)[cols]
    cap = np.maximum(vel[None, :], _SPEED_FACTOR * _human_speed(u_t, f_t, fps)[:, None])
    tracked = np.zeros(n, dtype=bool)
    if iterations > 0:
        # A tracking run cut short by the next one leaves a jump: track again from there.
        for _ in range(_TRACK_PASSES):
            q, done = _track_jumps(
                q, cols, residual_at, lower, upper, fps, cap, iterations, tracked
            )
            if done:
                break
    arm.tracked = tracked
    return q


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end) of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(
        zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True)
    )


def _human_speed(u: FloatArray, f: FloatArray, fps: float) -> FloatArray:
    """(N - 1,) per step: the faster of the two segment angular speeds of the
    directions ``u``, ``f`` (N, 3), as a running maximum over :data:`_SPEED_WINDOW` [rad/s]."""
    from scipy.ndimage import maximum_filter1d

    speed = np.maximum(_angle(u[1:], u[:-1]), _angle(f[1:], f[:-1])) * fps
    width = max(1, int(round(_SPEED_WINDOW * fps)) | 1)
    return maximum_filter1d(speed, width, mode="nearest")


def _track_jumps(
    q: FloatArray,
    cols: Sequence[int],
    residual_at: Any,
    lower: FloatArray,
    upper: FloatArray,
    fps: float,
    cap: FloatArray,
    iterations: int,
    tracked: NDArray[np.bool_],
) -> tuple[FloatArray, bool]:
    """Replaces the per-frame solution around steps faster than ``cap``
    ((frames - 1, len(cols)) [rad/s], per step into the next frame and joint:
    singular arm directions, branch changes forced by the limits) by damped
    least squares warm-started from the previous frame, with steps bounded by
    ``cap``, until it rejoins the per-frame solution. When its error gets
    worse than the per-frame solution's (or :data:`_TRACK_HORIZON` s after the
    jump), it heads for the per-frame solution in joint space instead (a
    transition at bounded speed instead of a jump).
    Runs are processed in parallel, frame by frame. Returns the new angles and
    whether there was no jump."""
    n = q.shape[0]
    if n < 2:
        return q, True
    cols = list(cols)
    limit = cap / fps  # [rad/frame] per step (into frame k + 1) and joint
    # A little slack: the tracker itself moves at exactly the bound.
    step = (np.abs(np.diff(q[:, cols], axis=0)) / limit).max(axis=1)
    jump = np.concatenate([[False], step > 1.01])
    if not jump.any():
        return q, True
    # Start a few frames early so the tracker is already moving when the jump comes.
    lead = max(1, int(round(0.02 * fps)))
    mask = jump.copy()
    for k in range(1, lead + 1):
        mask[:-k] |= jump[k:]
    mask[0] = False
    horizon = int(round(_TRACK_HORIZON * fps))
    runs = _runs(mask)
    merged = [runs[0]]
    for a, b in runs[1:]:
        if a - merged[-1][1] <= horizon:  # close jumps: one tracking run
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    starts = np.array([a for a, _ in merged])
    ends = np.array([b for _, b in merged])
    stop = np.append(starts[1:], n)
    out = q.copy()
    current = q[starts - 1][:, cols].copy()
    active = np.ones(len(merged), dtype=bool)
    returning = np.zeros(len(merged), dtype=bool)
    lo, hi = lower[cols], upper[cols]
    tol = math.radians(_REJOIN_TOL_DEG)
    for k in range(int((stop - starts).max())):
        frames = starts + k
        active &= frames < stop
        if not active.any():
            break
        idx = np.flatnonzero(active)
        f = frames[idx]
        qq = q[f].copy()
        qq[:, cols] = current[idx]
        # Once the tracked solution is worse than the per-frame one (e.g. held at a
        # limit the other branch avoids), head for the per-frame one in joint space.
        late = returning[idx] | (f >= ends[idx] + horizon)
        task = np.flatnonzero(~late)
        if task.size:
            res = residual_at(f[task])
            qt = qq[task]
            for _ in range(iterations):
                r0 = res(qt)
                jac = np.empty(r0.shape + (len(cols),))
                for c_i, c in enumerate(cols):
                    qp = qt.copy()
                    qp[:, c] += _FD_STEP
                    jac[..., c_i] = (res(qp) - r0) / _FD_STEP
                jt = np.swapaxes(jac, 1, 2)
                lhs = jt @ jac + _TRACK_DAMPING * np.eye(len(cols))
                dq = np.linalg.solve(lhs, -(jt @ r0[..., None]))[..., 0]
                qt[:, cols] = np.clip(qt[:, cols] + dq, lo, hi)
            qq[task] = qt
            worse = np.linalg.norm(res(qt), axis=1) > np.linalg.norm(res(q[f[task]]), axis=1) + 0.05
            returning[idx[task[worse]]] = True
        if late.any():
            qq[np.ix_(np.flatnonzero(late), np.asarray(cols))] = q[f[late]][:, cols]
        # Bounded steps: the tracker moves at most at the speed bound.
        move = qq[:, cols] - current[idx]
        big = (np.abs(move) / limit[f - 1]).max(axis=1, keepdims=True)
        scale = np.minimum(1.0, 1.0 / np.maximum(big, 1e-12))
        qq[:, cols] = current[idx] + move * scale
        rejoined = (f >= ends[idx]) & (np.abs(qq[:, cols] - q[f][:, cols]).max(axis=1) < tol)
        keep = ~rejoined
        out[np.ix_(f[keep], np.asarray(cols))] = qq[keep][:, cols]
        tracked[f[keep]] = True
        current[idx] = qq[:, cols]
        active[idx[rejoined]] = False
    return out, False


def _wrap(a: FloatArray) -> FloatArray:
    """Angles wrapped into [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _euler_candidates(rot: FloatArray, seq: str, signs: FloatArray) -> FloatArray:
    """(2, N, 3) joint angles [rad] of both Tait-Bryan solutions of the rotations ``rot``."""
    with warnings.catch_warnings():
        # At gimbal lock scipy picks one split; the callers re-solve those frames.
        warnings.simplefilter("ignore", UserWarning)
        ang = Rotation.from_matrix(rot).as_euler(seq) * signs
    return np.stack([ang, _alternative_euler(ang, signs)])


def _continuous_branch(cand: FloatArray, lo: FloatArray, hi: FloatArray, fps: float) -> FloatArray:
    """(N, 3) joint angles [rad] choosing, per frame, one of the candidate solutions
    (2, N, 3) and, per joint with a range under 2π, the representative modulo 2π
    just inside or beyond either limit, so that the path is continuous and inside
    the limits: a Viterbi pass minimising the summed joint steps [rad] plus the
    limit violation [rad] weighted by 30 / fps (a violation lasting ~1 s
    outweighs a jump). Joints with a range of 2π or more are unwrapped."""
    two_pi = 2.0 * math.pi
    n = cand.shape[1]
    bounded = (hi - lo) < two_pi
    # Per joint: smallest representative >= lo and largest <= hi (the same when in range).
    up = cand + two_pi * np.ceil((lo - cand) / two_pi)
    down = cand + two_pi * np.floor((hi - cand) / two_pi)
    up = np.where(bounded, up, cand)
    down = np.where(bounded, down, cand)
    combos = [(b, c) for b in range(2) for c in np.ndindex(2, 2, 2)]
    states = np.stack(
        [np.where(np.array(c, dtype=bool), down[b], up[b]) for b, c in combos], axis=1
    )  # (N, S, 3)
    viol = (np.maximum(lo - states, 0.0) + np.maximum(states - hi, 0.0)).sum(axis=-1)
    unary = viol * (30.0 / fps)
    cost = unary[0].copy()
    back = np.zeros((max(n - 1, 0), states.shape[1]), dtype=np.intp)
    idx = np.arange(states.shape[1])
    for f in range(1, n):
        d = states[f][None] - states[f - 1][:, None]
        d = np.where(bounded, np.abs(d), np.abs(_wrap(d))).sum(axis=-1)
        total = cost[:, None] + d
        arg = np.argmin(total, axis=0)
        back[f - 1] = arg
        cost = total[arg, idx] + unary[f]
    choice = np.empty(n, dtype=np.intp)
    choice[-1] = int(np.argmin(cost))
    for f in range(n - 1, 0, -1):
        choice[f - 1] = back[f - 1, choice[f]]
    path = states[np.arange(n), choice]
    if (~bounded).any():
        path[:, ~bounded] = np.unwrap(path[:, ~bounded], axis=0)
    return path


def _alternative_euler(ang: FloatArray, signs: FloatArray) -> FloatArray:
    """The other Tait-Bryan solution (a + π, π - b, c + π), in joint-angle signs."""
    e = ang * signs
    alt = np.stack([e[:, 0] + math.pi, math.pi - e[:, 1], e[:, 2] + math.pi], axis=1)
    alt = (alt + math.pi) % (2.0 * math.pi) - math.pi
    return alt * signs


def _report(
    kin: _Kinematics,
    robot: Robot,
    human: _Human,
    q: FloatArray,
    solved: Sequence[int],
    arms: Mapping[str, _Arm],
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
        neck,
        tops["left"],
        tops["right"],
        *b_upper["left"],
        *b_fore["left"],
        *b_upper["right"],
        *b_fore["right"],
    ]
    _, pos = kin.fk(pelvis, bodies, q)
    t_r = _torso_frame(pos[pelvis], pos[neck], pos[tops["left"]], pos[tops["right"]], "robot")
    trt = np.swapaxes(t_r, 1, 2)
    names = ["left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm", "torso"]
    err = np.empty((q.shape[0], len(names)))
    bend_h, bend_r, spine_h, spine_r = (np.empty((q.shape[0], 2)) for _ in range(4))
    up = np.array([0.0, 0.0, 1.0])
    for k, side in enumerate(("left", "right")):
        u_r = (trt @ _segment(pos, b_upper[side])[..., None])[..., 0]
        f_r = (trt @ _segment(pos, b_fore[side])[..., None])[..., 0]
        err[:, 2 * k] = _angle(u_r, human.upper[side])
        err[:, 2 * k + 1] = _angle(f_r, human.fore[side])
        bend_h[:, k] = _angle(human.upper[side], human.fore[side])
        bend_r[:, k] = _angle(u_r, f_r)
        spine_h[:, k] = _angle(human.upper[side], up)
        spine_r[:, k] = _angle(u_r, up)
    spine_robot = (f0.T @ t_r)[:, :, 2]
    spine_human = (np.swapaxes(human.pelvis_frame, 1, 2) @ human.torso_frame)[:, :, 2]
    err[:, 4] = _angle(spine_robot, spine_human)
    cols = list(solved)
    qs = q[:, cols]
    span = upper[cols] - lower[cols]
    # At the limit: within the room the final trajectory keeps from it.
    tol = _LIMIT_TOL + np.where(np.isfinite(span), LIMIT_ROOM * span, 0.0)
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


# -- balance: the legs keep the centre of mass over the feet --------------------------------

_BALANCE_ITERATIONS = 12


def _leg_chains(kin: _Kinematics, robot: Robot) -> tuple[int, list[int], list[int]] | None:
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


def _balance(kin: _Kinematics, robot: Robot, q: FloatArray, iterations: int) -> FloatArray:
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
            tilt = _rotvec(frot0t[None] @ frot).reshape(qq.shape[0], 6)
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

    return _dls(residual_at, q, legs, lower, upper, max(iterations, 1) * 3)


def balance_legs(
    trajectory: JointTrajectory, robot: Robot, *, iterations: int = 4
) -> JointTrajectory:
    """``trajectory`` over ``robot.joint_names`` with the legs re-solved as
    :func:`retarget` does with ``balance=True``: the whole-body centre of mass
    stays over the same point of the feet as in ``robot.rest_pose``, feet flat
    and in place. Joints the trajectory lacks start from ``rest_pose``; its
    other columns are kept. Use it after changing the upper body's timing (e.g.
    :func:`retempo.scale`), whose output holds the legs at rest [rad]."""
    from .robots import Robot
    from .trajectory import JointTrajectory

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
    q = _balance(_Kinematics(robot), robot, q, iterations)
    return JointTrajectory(q, robot.joint_names, times=np.asarray(trajectory.times))
