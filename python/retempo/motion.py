"""Motion capture data: :class:`Motion` and :func:`load_motion` (ASF/AMC, BVH).

The Rust core (:mod:`retempo._core`) parses the text into raw channel tables
and local quaternions; this module adds units, the skeleton layout and forward
kinematics.

Conventions (the same for every format)
---------------------------------------
* A skeleton is a tree of joints in file order, parents before children:
  ``parents[0] == -1`` (the root) and ``0 <= parents[j] < j`` otherwise.
* ``rotations[f, j]`` is the *local* rotation of joint ``j`` as a unit
  quaternion, scalar-last ``(x, y, z, w)`` as in :class:`scipy.spatial.transform.Rotation`.
  World rotations and positions follow by forward kinematics::

      world_rot[j] = world_rot[parents[j]] * rotations[j]
      world_pos[j] = world_pos[parents[j]] + world_rot[parents[j]].apply(offsets[j])
      world_rot[0] = rotations[0],  world_pos[0] = root_positions

* With every rotation the identity the skeleton stands in its rest pose, and
  every local frame is then aligned with the world axes; ``offsets[j]`` is the
  rest vector from joint ``parents[j]`` to joint ``j`` [m], in the parent's frame.
  Axes are those of the file (CMU ASF/AMC and the bundled BVH files are Y-up).
* A joint is where a rotation happens. Ends of the last segments (fingertips,
  toes, head top) are *end sites*: ``end_site_names``, ``end_site_parents`` and
  ``end_site_offsets`` (with the same meaning as ``offsets``); their positions
  come from :meth:`Motion.end_site_positions` or ``positions(end_sites=True)``.
* Frame ``i`` is at ``times[i] = start_time + i / fps`` [s]; each frame
  covers ``1 / fps``, so ``duration = n_frames / fps``.

ASF/AMC (Acclaim, CMU)
----------------------
Joint 0 is ``root``; joint ``k`` is the ``k``-th bone (file order when it is
parents-first). The joint of a bone sits at the bone's start (its parent's end)
and carries the bone's rotation; a bone's end is the next joint or an end site
``"<bone>_end"``. So ``|positions[:, j] - positions[:, parents[j]]|`` is the
length of bone ``parents[j]`` (0 for bones hanging from the root). Following the
Acclaim rule, the local rotation of a bone is ``C M C^-1``, where ``C`` is the
bone's ``axis`` (extrinsic Euler angles in the given order) and ``M`` the AMC
rotation composed extrinsically in the bone's ``dof`` order. Lengths become
metres as ``value / length_scale * 0.0254`` (``:units length``); the AMC root
translation is absolute. AMC files do not store a frame rate:
``:SAMPLES-PER-SECOND`` is used when present, else ``fps=``; without either,
120 fps (the CMU rate; the CMU salsa takes are 60 fps) is assumed with a
:class:`retempo.RetempoWarning` naming the file.

BVH
---
``ROOT``/``JOINT`` entries are the joints and ``End Site`` entries the end sites
(``"<joint>_end"``). Rotation channels compose intrinsically in channel order
(``Zrotation Yrotation Xrotation`` is ``Rz @ Ry @ Rx``); root position channels
are added to the root ``OFFSET``, and translate before the rotation. Units are
unknown to the format: pass ``scale=`` [m per file unit]; by default files whose
rest skeleton spans more than 3 units are taken as centimetres, else metres.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import _core
from ._validate import FloatArray, as_float_array, check_finite, finite_scalar, positive_scalar
from .errors import RetempoError, RetempoWarning

__all__ = ["Motion", "load_motion"]

INCH = 0.0254  # [m]
CMU_FPS = 120.0
# Rest skeletons larger than this many file units are taken as centimetres.
_CM_GUESS_EXTENT = 3.0
_UNIT_TOL = 1e-6


def _qmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product of scalar-last quaternions (broadcasting)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def _qrotate(q: FloatArray, v: FloatArray) -> FloatArray:
    """Rotates vectors ``v`` by unit quaternions ``q`` (broadcasting)."""
    u = q[..., :3]
    t = 2.0 * np.cross(u, v)
    return v + q[..., 3:] * t + np.cross(u, t)


def _slerp(q0: FloatArray, q1: FloatArray, a: FloatArray) -> FloatArray:
    """Shortest-arc spherical interpolation; ``a`` broadcasts against ``q0[..., :1]``."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    # Angle between the 4-vectors, accurate also when they nearly coincide.
    theta = 2.0 * np.arctan2(
        np.linalg.norm(q0 - q1, axis=-1, keepdims=True),
        np.linalg.norm(q0 + q1, axis=-1, keepdims=True),
    )
    s = np.sin(theta)
    small = s < 1e-9
    s_safe = np.where(small, 1.0, s)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / s_safe)
    w1 = np.where(small, a, np.sin(a * theta) / s_safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


class Motion:
    """A skeleton and its motion, sampled at a constant frame rate.

    Args:
        joint_names: Joint names, unique, parents before children.
        parents: Parent index of every joint; -1 for the root (joint 0 only).
        offsets: (joints, 3) rest vector from the parent joint [m], in the
            parent's frame (``offsets[0]`` is the root's rest position).
        rotations: (frames, joints, 4) local unit quaternions, scalar-last.
        root_positions: (frames, 3) world position of the root joint [m].
        fps: Frame rate [1/s].
        start_time: Time of the first frame [s].
        end_site_names, end_site_parents, end_site_offsets: End sites (segment
            tips without a rotation of their own): names, parent joint indices
            and (n, 3) offsets [m] in the parent's frame.

    See the module docstring for the conventions.
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        parents: Sequence[int] | NDArray[np.integer[Any]],
        offsets: Any,
        rotations: Any,
        root_positions: Any,
        fps: float,
        *,
        start_time: float = 0.0,
        end_site_names: Sequence[str] = (),
        end_site_parents: Sequence[int] | NDArray[np.integer[Any]] = (),
        end_site_offsets: Any = None,
    ) -> None:
        self._setup(
            joint_names,
            parents,
            offsets,
            rotations,
            root_positions,
            fps,
            start_time,
            end_site_names,
            end_site_parents,
            end_site_offsets,
            check_rotations=True,
        )

    @classmethod
    def _unchecked(cls, *args: Any, **kwargs: Any) -> Motion:
        """Like the constructor, but trusts ``rotations`` to be finite unit quaternions
        (readers, slices and slerp produce them), skipping the per-frame checks."""
        self = cls.__new__(cls)
        self._setup(*args, **kwargs, check_rotations=False)
        return self

    def _setup(
        self,
        joint_names: Sequence[str],
        parents: Any,
        offsets: Any,
        rotations: Any,
        root_positions: Any,
        fps: float,
        start_time: float = 0.0,
        end_site_names: Sequence[str] = (),
        end_site_parents: Any = (),
        end_site_offsets: Any = None,
        *,
        check_rotations: bool,
    ) -> None:
        names = [str(n) for n in joint_names]
        n_joints = len(names)
        if n_joints == 0:
            raise RetempoError("joint_names: must not be empty")
        if len(set(names)) != n_joints:
            dup = next(n for n in names if names.count(n) > 1)
            raise RetempoError(f"joint_names: '{dup}' appears twice")
        par = self._indices("parents", parents, n_joints)
        if par[0] != -1:
            raise RetempoError(f"parents[0]: the root must have parent -1, got {par[0]}")
        for j in range(1, n_joints):
            if not 0 <= par[j] < j:
                raise RetempoError(
                    f"parents[{j}] = {par[j]} (joint '{names[j]}'): must be in 0..{j - 1} "
                    "(parents before children)"
                )
        off = as_float_array("offsets", offsets, 2)
        if off.shape != (n_joints, 3):
            raise RetempoError(f"offsets: shape {off.shape}, expected ({n_joints}, 3)")
        check_finite("offsets", off)
        rot = as_float_array("rotations", rotations, 3)
        if rot.shape[1:] != (n_joints, 4) or rot.shape[0] == 0:
            raise RetempoError(
                f"rotations: shape {rot.shape}, expected (frames >= 1, {n_joints}, 4)"
            )
        if check_rotations:
            check_finite("rotations", rot)
            norm = np.linalg.norm(rot, axis=-1)
            bad = np.abs(norm - 1.0) > _UNIT_TOL
            if bad.any():
                f, j = (int(i) for i in np.argwhere(bad)[0])
                raise RetempoError(
                    f"rotations[{f}, {j}] (joint '{names[j]}'): not a unit quaternion "
                    f"(norm {norm[f, j]})"
                )
            # Renormalise only what needs it, so slices and copies stay bit-identical.
            rot = np.where(np.abs(norm - 1.0)[..., None] > 1e-14, rot / norm[..., None], rot)
        root = as_float_array("root_positions", root_positions, 2)
        if root.shape != (rot.shape[0], 3):
            raise RetempoError(f"root_positions: shape {root.shape}, expected ({rot.shape[0]}, 3)")
        check_finite("root_positions", root)
        enames = [str(n) for n in end_site_names]
        epar = self._indices("end_site_parents", end_site_parents, len(enames))
        if ((epar < 0) | (epar >= n_joints)).any():
            k = int(np.argmax((epar < 0) | (epar >= n_joints)))
            raise RetempoError(f"end_site_parents[{k}] = {epar[k]}: not a joint index")
        if end_site_offsets is None:
            eoff = np.zeros((len(enames), 3))
        else:
            eoff = as_float_array("end_site_offsets", end_site_offsets, 2)
            if len(enames) == 0 and eoff.size == 0:
                eoff = np.zeros((0, 3))
        if eoff.shape != (len(enames), 3):
            raise RetempoError(f"end_site_offsets: shape {eoff.shape}, expected ({len(enames)}, 3)")
        check_finite("end_site_offsets", eoff)
        # Arrays stay writeable (scipy's Rotation refuses read-only buffers); treat
        # them as read-only.
        self._names = tuple(names)
        self._parents = par
        self._offsets = off.copy()
        self._rotations = rot
        self._root = root.copy()
        self._fps = positive_scalar("fps", fps)
        self._start = finite_scalar("start_time", start_time)
        self._end_names = tuple(enames)
        self._end_parents = epar
        self._end_offsets = eoff.copy()

    @staticmethod
    def _indices(name: str, value: Any, n: int) -> NDArray[np.intp]:
        arr = np.asarray(value)
        if arr.size == 0:
            arr = arr.reshape(0)
        if arr.ndim != 1 or arr.shape[0] != n:
            raise RetempoError(f"{name}: shape {arr.shape}, expected ({n},)")
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise RetempoError(f"{name}: must be integers, got dtype {arr.dtype}")
        return arr.astype(np.intp)

    # -- metadata ---------------------------------------------------------------------------

    @property
    def fps(self) -> float:
        """Frame rate [1/s]."""
        return self._fps

    @property
    def n_frames(self) -> int:
        return int(self._rotations.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self._names)

    @property
    def duration(self) -> float:
        """``n_frames / fps`` [s]."""
        return self.n_frames / self._fps

    @property
    def start_time(self) -> float:
        """Time of the first frame [s] (non-zero after :meth:`slice`)."""
        return self._start

    @property
    def times(self) -> FloatArray:
        """(frames,) time of every frame [s], as :attr:`JointTrajectory.times`."""
        return self._start + np.arange(self.n_frames) / self._fps

    @property
    def frame_times(self) -> FloatArray:
        """Deprecated: :attr:`times`, the spelling :class:`JointTrajectory` uses."""
        warnings.warn(
            "Motion.frame_times is now Motion.times (as JointTrajectory.times)",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.times

    @property
    def joint_names(self) -> list[str]:
        return list(self._names)

    @property
    def parents(self) -> NDArray[np.intp]:
        """(joints,) parent index, -1 for the root."""
        return self._parents

    @property
    def offsets(self) -> FloatArray:
        """(joints, 3) rest vectors from the parent joint [m], in the parent's frame."""
        return self._offsets

    @property
    def rotations(self) -> FloatArray:
        """(frames, joints, 4) local unit quaternions, scalar-last (x, y, z, w)."""
        return self._rotations

    @property
    def root_positions(self) -> FloatArray:
        """(frames, 3) world position of the root joint [m]."""
        return self._root

    @property
    def end_site_names(self) -> list[str]:
        return list(self._end_names)

    @property
    def end_site_parents(self) -> NDArray[np.intp]:
        return self._end_parents

    @property
    def end_site_offsets(self) -> FloatArray:
        """(end sites, 3) rest vectors from the parent joint [m], in its frame."""
        return self._end_offsets

    def index(self, name: str) -> int:
        """Index of the joint called ``name``, as :meth:`JointTrajectory.index`."""
        try:
            return self._names.index(name)
        except ValueError:
            raise RetempoError(f"joint '{name}' is not in the skeleton") from None

    def joint_index(self, name: str) -> int:
        """Deprecated: :meth:`index`, the spelling :class:`JointTrajectory` uses."""
        warnings.warn(
            "Motion.joint_index is now Motion.index (as JointTrajectory.index)",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.index(name)

    def __repr__(self) -> str:
        return (
            f"Motion({self.n_joints} joints, {self.n_frames} frames at {self._fps:g} fps, "
            f"{self.duration:.3f} s)"
        )

    # -- kinematics -------------------------------------------------------------------------

    def world_rotations(self) -> FloatArray:
        """(frames, joints, 4) world rotations, scalar-last unit quaternions."""
        out = np.empty_like(self._rotations)
        out[:, 0] = self._rotations[:, 0]
        for j in range(1, self.n_joints):
            out[:, j] = _qmul(out[:, self._parents[j]], self._rotations[:, j])
        return out

    def _fk(self) -> tuple[FloatArray, FloatArray]:
        world = self.world_rotations()
        pos = np.empty(self._rotations.shape[:2] + (3,))
        pos[:, 0] = self._root
        for j in range(1, self.n_joints):
            p = self._parents[j]
            pos[:, j] = pos[:, p] + _qrotate(world[:, p], self._offsets[j])
        return world, pos

    def positions(self, end_sites: bool = False) -> FloatArray:
        """World joint positions [m] by forward kinematics.

        Returns (frames, joints, 3), or (frames, joints + end sites, 3) with the
        end sites appended in ``end_site_names`` order when ``end_sites`` is true.
        """
        world, pos = self._fk()
        if not end_sites:
            return pos
        return np.concatenate([pos, self._end_positions(world, pos)], axis=1)

    def end_site_positions(self) -> FloatArray:
        """(frames, end sites, 3) world positions of the end sites [m]."""
        world, pos = self._fk()
        return self._end_positions(world, pos)

    def _end_positions(self, world: FloatArray, pos: FloatArray) -> FloatArray:
        p = self._end_parents
        return pos[:, p] + _qrotate(world[:, p], self._end_offsets[None])

    def log_angles(self) -> FloatArray:
        """(frames, joints, 3) quaternion logarithm of the local rotations.

        Unit rotation axis times half the rotation angle [rad] (Sec. II's
        log-space angle), on the ``w >= 0`` hemisphere, so its norm is in [0, pi/2].
        """
        q = np.where(self._rotations[..., 3:] < 0.0, -self._rotations, self._rotations)
        v = q[..., :3]
        s = np.linalg.norm(v, axis=-1, keepdims=True)
        half = np.arctan2(s, q[..., 3:])
        # half / s -> 1 / w as s -> 0 (and w -> 1).
        factor = np.divide(half, s, out=1.0 / np.maximum(q[..., 3:], 1e-300), where=s > 1e-12)
        return v * factor

    # -- time -------------------------------------------------------------------------------

    def _with(self, rotations: FloatArray, root: FloatArray, fps: float, start: float) -> Motion:
        return Motion._unchecked(
            self._names,
            self._parents,
            self._offsets,
            rotations,
            root,
            fps,
            start_time=start,
            end_site_names=self._end_names,
            end_site_parents=self._end_parents,
            end_site_offsets=self._end_offsets,
        )

    def slice(self, start_s: float | None = None, end_s: float | None = None) -> Motion:
        """The frames with ``start_s <= times < end_s`` [s] (``None``: no bound).

        The result keeps the original times: its ``start_time`` is the time of
        its first frame.
        """
        n = self.n_frames
        tol = 1e-6  # [frames], so that times written as k / fps land on frame k
        i0 = 0
        i1 = n
        if start_s is not None:
            a = finite_scalar("start_s", start_s)
            i0 = int(np.clip(np.ceil((a - self._start) * self._fps - tol), 0, n))
        if end_s is not None:
            b = finite_scalar("end_s", end_s)
            i1 = int(np.clip(np.ceil((b - self._start) * self._fps - tol), 0, n))
        if i1 <= i0:
            raise RetempoError(
                f"slice: no frames in [{start_s}, {end_s}) s; the motion covers "
                f"[{self._start:g}, {self._start + self.duration:g}) s"
            )
        return self._with(
            self._rotations[i0:i1], self._root[i0:i1], self._fps, self._start + i0 / self._fps
        )

    def resample(self, fps: float) -> Motion:
        """The motion at a new frame rate [1/s], over the same time span.

        Rotations are interpolated by slerp, root positions linearly; the new
        frames are at ``start_time + k / fps`` up to the last original frame.
        """
        new = positive_scalar("fps", fps)
        n = self.n_frames
        if n == 1:
            return self._with(self._rotations, self._root, new, self._start)
        span = (n - 1) / self._fps
        m = int(np.floor(span * new + 1e-9)) + 1
        x = np.arange(m) * (self._fps / new)  # positions in old frames
        i = np.minimum(np.floor(x + 1e-9).astype(np.intp), n - 2)
        a = np.clip(x - i, 0.0, 1.0)
        rot = _slerp(self._rotations[i], self._rotations[i + 1], a[:, None, None])
        root = self._root[i] + a[:, None] * (self._root[i + 1] - self._root[i])
        return self._with(rot, root, new, self._start)


# -- readers --------------------------------------------------------------------------------


def _nice_fps(frame_time: float) -> float:
    """1 / frame_time, snapped to an integer rate when the file rounded it (0.016667 -> 60)."""
    fps = 1.0 / frame_time
    r = round(fps)
    return float(r) if r > 0 and abs(r * frame_time - 1.0) < 1e-4 else fps


def _checked(path: Path, *args: Any, **kwargs: Any) -> Motion:
    # Values that overflow once scaled (e.g. absurd units) still name the file.
    try:
        return Motion._unchecked(*args, **kwargs)
    except RetempoError as exc:
        raise RetempoError(f"{path}: {exc}", file=str(path), line=exc.line) from None


def _read(path: Path) -> bytes:
    return path.read_bytes()


def _load_acclaim(path: Path, skeleton: Path, fps: float | None, scale: float | None) -> Motion:
    try:
        d: dict[str, Any] = _core.read_amc(_read(path), _read(skeleton))
    except RetempoError as exc:
        bad = skeleton if exc.arg == "skeleton" else path
        raise RetempoError(f"{bad}: {exc}", file=str(bad), line=exc.line) from None
    sk = d["skeleton"]
    values: FloatArray = d["values"]
    n = values.shape[0]
    metres = positive_scalar("scale", scale) if scale is not None else INCH / sk["length_scale"]
    if fps is not None:
        rate = positive_scalar("fps", fps)
    elif d["samples_per_second"] is not None:
        rate = float(d["samples_per_second"])
    else:
        rate = CMU_FPS
        warnings.warn(
            f"{path}: no frame rate in the file (no :SAMPLES-PER-SECOND) or in its "
            f"skeleton {skeleton}; assuming {CMU_FPS:g} fps, the CMU rate. Pass fps= "
            "to set it (the CMU salsa takes are 60 fps)",
            RetempoWarning,
            stacklevel=3,
        )
    bones = sk["bones"]
    names = ["root"] + [b["name"] for b in bones]
    parents = [-1] + [int(b["parent"]) for b in bones]

    # Local rotations (C M C^-1 per joint) come from the core, built while parsing.
    rotations: FloatArray = d["rotations"]
    # Root: translation dofs are absolute (else the rest position stays put).
    root_pos = np.tile(np.asarray(sk["root_position"], dtype=float), (n, 1))
    translated = [(k, dof) for k, dof in enumerate(sk["root_order"]) if dof[0] == "t"]
    if translated:
        root_pos[:] = 0.0
        for k, dof in translated:
            root_pos[:, "xyz".index(dof[1])] = values[:, k]
    for b in bones:
        for dof in b["dofs"]:
            if dof[0] != "r":
                raise RetempoError(
                    f"{skeleton}: line {b['line']}: bone '{b['name']}': dof '{dof}' is not "
                    "supported (only rotations rx, ry, rz)"
                )

    vec = [np.asarray(b["direction"], dtype=float) * b["length"] * metres for b in bones]
    offsets = np.zeros((len(names), 3))
    offsets[0] = np.asarray(sk["root_position"], dtype=float) * metres
    for j, p in enumerate(parents[1:], start=1):
        if p > 0:
            offsets[j] = vec[p - 1]
    has_child = {p for p in parents[1:]}
    leaves = [j for j in range(1, len(names)) if j not in has_child]
    return _checked(
        path,
        names,
        parents,
        offsets,
        rotations,
        root_pos * metres,
        rate,
        end_site_names=[f"{names[j]}_end" for j in leaves],
        end_site_parents=leaves,
        end_site_offsets=np.array([vec[j - 1] for j in leaves]).reshape(-1, 3),
    )


def _rest_extent(
    parents: Sequence[int], offsets: FloatArray, eparents: Sequence[int], eoffsets: FloatArray
) -> float:
    pos = np.zeros_like(offsets)
    for j, p in enumerate(parents):
        pos[j] = offsets[j] if p < 0 else pos[p] + offsets[j]
    pts = np.concatenate([pos, pos[list(eparents)] + eoffsets]) if len(eparents) else pos
    return float(np.ptp(pts, axis=0).max())


def _load_bvh(path: Path, fps: float | None, scale: float | None) -> Motion:
    try:
        d: dict[str, Any] = _core.read_bvh(_read(path))
    except RetempoError as exc:
        raise RetempoError(f"{path}: {exc}", file=str(path), line=exc.line) from None
    names: list[str] = d["names"]
    parents: list[int] = d["parents"]
    offsets: FloatArray = d["offsets"].copy()
    values: FloatArray = d["values"]
    eparents: list[int] = d["end_parents"]
    eoffsets: FloatArray = d["end_offsets"]
    n = values.shape[0]
    if scale is not None:
        metres = positive_scalar("scale", scale)
    else:
        extent = _rest_extent(parents, offsets, eparents, eoffsets)
        metres = 0.01 if extent > _CM_GUESS_EXTENT else 1.0
    rate = positive_scalar("fps", fps) if fps is not None else _nice_fps(d["frame_time"])

    root_t = np.zeros((n, 3))
    col = 0
    for j, chans in enumerate(d["channels"]):
        for c in chans:
            if c.endswith("position"):
                axis = "XYZ".index(c[0])
                if j == 0:
                    root_t[:, axis] = values[:, col]
                else:
                    v = values[:, col]
                    if np.ptp(v) > 1e-9:
                        raise RetempoError(
                            f"{path}: joint '{names[j]}': animated {c} channels are only "
                            "supported on the root"
                        )
                    # Constant translations fold into the rest offset.
                    offsets[j, axis] += v[0]
            col += 1
    # Local rotations (channels composed in order) come from the core.
    rotations: FloatArray = d["rotations"]
    ename_count: dict[str, int] = {}
    enames = []
    for p in eparents:
        k = ename_count.get(names[p], 0)
        ename_count[names[p]] = k + 1
        enames.append(f"{names[p]}_end" if k == 0 else f"{names[p]}_end{k}")
    return _checked(
        path,
        names,
        parents,
        offsets * metres,
        rotations,
        (offsets[0] + root_t) * metres,
        rate,
        end_site_names=enames,
        end_site_parents=eparents,
        end_site_offsets=eoffsets * metres,
    )


def load_motion(
    path: str | os.PathLike[str],
    skeleton: str | os.PathLike[str] | None = None,
    *,
    fps: float | None = None,
    scale: float | None = None,
) -> Motion:
    """Reads a motion capture file into a :class:`Motion`.

    Args:
        path: An ``.amc`` (needs ``skeleton``) or ``.bvh`` file.
        skeleton: The ``.asf`` file of an ``.amc`` motion.
        fps: Frame rate [1/s]; overrides the file (AMC: ``:SAMPLES-PER-SECOND``,
            else 120 with a :class:`retempo.RetempoWarning`; BVH:
            ``1 / Frame Time``).
        scale: Metres per file length unit; default from the ASF ``:units``
            (``0.0254 / length``) or, for BVH, a guess (centimetres if the rest
            skeleton spans more than 3 units, else metres).

    Raises:
        RetempoError: malformed files, naming the file and line.
        FileNotFoundError: a file does not exist.
    """
    p = Path(os.fspath(path))
    kind = p.suffix.lower()
    if kind == ".amc":
        if skeleton is None:
            raise RetempoError(f"{p}: an .amc motion needs skeleton= (its .asf file)")
        return _load_acclaim(p, Path(os.fspath(skeleton)), fps, scale)
    if kind == ".bvh":
        if skeleton is not None:
            raise RetempoError(f"{p}: skeleton= is only for .amc files (a .bvh has its own)")
        return _load_bvh(p, fps, scale)
    if kind == ".asf":
        raise RetempoError(f"{p}: an .asf file is a skeleton; load the .amc with skeleton={p}")
    raise RetempoError(f"{p}: unknown motion format '{kind}' (expected .amc or .bvh)")
