"""Batched forward kinematics of a robot's body tree, frames and the damped
least-squares (DLS) step."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .._validate import FloatArray
from ..errors import RetempoError

if TYPE_CHECKING:
    from ..robot import Robot


LIMIT_TOL = 1e-6  # [rad] a joint this close to a bound has reached its limit


_DLS_DAMPING = 1e-3


FD_STEP = 1e-6  # [rad] finite-difference step for Jacobians


_CONVERGED = 1e-7  # [rad] a DLS step this small ends the iterations of a frame


def unit(v: FloatArray, what: str = "vector") -> FloatArray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if (n < 1e-9).any():
        raise RetempoError(f"retarget: degenerate {what} (zero length)")
    return v / n


def torso_frame(
    pelvis: FloatArray, neck: FloatArray, left: FloatArray, right: FloatArray, what: str
) -> FloatArray:
    """(..., 3, 3) rotation with columns (forward, left, up)."""
    up = unit(neck - pelvis, f"{what} spine (pelvis -> neck)")
    lat = left - right
    lat = unit(lat - np.sum(lat * up, axis=-1, keepdims=True) * up, f"{what} shoulder line")
    fwd = np.cross(lat, up)
    return np.stack([fwd, lat, up], axis=-1)


def robot_torso_frame(
    pos: Mapping[int, FloatArray], pelvis: int, neck: int, left: int, right: int
) -> FloatArray:
    """:func:`torso_frame` of a robot from its body positions ``pos``; without
    a neck body (``neck < 0``) the spine ends between the shoulders (a chest
    body's origin may sit on the waist joint, which the chest turns about)."""
    top = pos[neck] if neck >= 0 else 0.5 * (pos[left] + pos[right])
    return torso_frame(pos[pelvis], top, pos[left], pos[right], "robot")


def angle(a: FloatArray, b: FloatArray) -> FloatArray:
    """Angle between vectors [rad], accurate at 0 and π."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def rotvec(r: FloatArray) -> FloatArray:
    """(..., 3) rotation vectors of (..., 3, 3) matrices."""
    shape = r.shape[:-2]
    return Rotation.from_matrix(r.reshape(-1, 3, 3)).as_rotvec().reshape(*shape, 3)


def _skew(axis: FloatArray) -> FloatArray:
    x, y, z = axis
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _axis_angle(k: FloatArray, k2: FloatArray, angle: FloatArray) -> FloatArray:
    """(N, 3, 3) rotations by ``angle`` (N,) [rad] about the unit axis whose skew
    matrix is ``k`` (``k2 = k @ k``): Rodrigues' formula."""
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * k2


class Kinematics:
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


def lca(kin: Kinematics, bodies: Sequence[int]) -> int:
    common = None
    for b in bodies:
        chain = kin.ancestors(b)
        common = chain if common is None else [c for c in common if c in chain]
    if not common:
        return 0
    return common[0]


def clip_wrap(q: FloatArray, lo: float, hi: float) -> FloatArray:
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


def dls(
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
            qp[:, c] += FD_STEP
            jac[..., k] = (residual(qp) - r0) / FD_STEP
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


def triad(a: FloatArray, b: FloatArray, fallback: FloatArray) -> FloatArray:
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


def coordinate_axes(axes: Sequence[FloatArray]) -> tuple[str, FloatArray] | None:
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
class Arm:
    side: str
    base: int  # the chest body the arm hangs from
    top: int  # first arm body (its origin is the shoulder point)
    upper: tuple[int, int]
    fore: tuple[int, int]
    shoulder: list[int]  # robot joint indices moving the upper arm
    elbow: list[int]  # joints moving the forearm but not the upper arm
    idle: list[int]  # arm-chain joints that move neither segment (held at rest)
    tracked: NDArray[np.bool_] | None = None  # frames solved by the jump tracker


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


def segment(pos: Mapping[int, FloatArray], pair: tuple[int, int]) -> FloatArray:
    return pos[pair[1]] - pos[pair[0]]
