"""Robots: joint names, limits, the upper-body joints the scaler drives, and a
MuJoCo model.

Robots come from plugins (hook ``register_robots``); :func:`load_robot` also
takes a path: ``.urdf`` files go to the ``retempo-urdf`` plugin's loader and
MJCF ``.xml`` files to :func:`load_mjcf`.

Note: ``retempo.robots`` is the function :func:`robots`; import this module's
other names with ``from retempo.robots import ...``.
"""

from __future__ import annotations

import contextlib
import inspect
import math
import os
import re
import stat
import threading
import warnings
import xml.parsers.expat
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ._optional import import_mujoco
from ._validate import FloatArray, as_float_array, positive_scalar
from .errors import RetempoError
from .hookspecs import hookimpl
from .limits import JointLimits

if TYPE_CHECKING:
    import mujoco

__all__ = [
    "REQUIRED_SEGMENTS",
    "Robot",
    "RobotWarning",
    "default_rest_pose",
    "guess_segments",
    "guess_upper_body",
    "load_mjcf",
    "load_robot",
    "robots",
]

REQUIRED_SEGMENTS = ("left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm")
"""Segments every robot should name for retargeting."""

DEFAULT_VELOCITY_LIMIT = math.pi
"""[rad/s] used by :func:`load_mjcf` for joints whose velocity limit the file does not give."""


class RobotWarning(UserWarning):
    """A robot model was loaded with a substitution (default limit, primitive geometry, ...)."""


class Robot:
    """A robot as retempo sees it.

    Args:
        name: Robot name (e.g. ``"hrp2"``).
        joint_names: The actuated joints, in the order of every joint array
            (trajectories, limits, ``rest_pose``).
        limits: :class:`JointLimits` covering at least ``joint_names`` (reordered
            to ``joint_names``).
        upper_body: The joints the scaler drives (waist/chest, neck, arms, wrists),
            a subset of ``joint_names``.
        control_rate: Servo/command rate [Hz].
        segments: ``{segment: (proximal body, distal body)}`` in the MuJoCo model;
            should contain :data:`REQUIRED_SEGMENTS`. The segment direction is
            the vector from the proximal body's origin to the distal body's origin.
        rest_pose: Joint positions [rad] over ``joint_names`` held by joints the
            scaler does not drive; default: 0 clipped into the limits.
        model_factory: Callable returning a ``mujoco.MjModel``.
        mjcf_path: MJCF file to load instead of ``model_factory``.
        default_limit_policy: Limit policy :func:`retempo.limits_for` uses by default.
        metadata: Free-form information (sources, version, ...).
    """

    def __init__(
        self,
        name: str,
        joint_names: Sequence[str],
        limits: JointLimits,
        *,
        upper_body: Sequence[str],
        control_rate: float,
        segments: Mapping[str, tuple[str, str]],
        rest_pose: ArrayLike | None = None,
        model_factory: Callable[[], mujoco.MjModel] | None = None,
        mjcf_path: str | Path | None = None,
        default_limit_policy: str = "model",
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise RetempoError(f"name: robot name must be a non-empty string, got {name!r}")
        self.name = name
        where = f"robot {name!r}"
        if isinstance(joint_names, str):
            raise RetempoError(f"{where}: joint_names must be a sequence of names, not a string")
        joints = tuple(joint_names)
        if not joints:
            raise RetempoError(f"{where}: joint_names is empty")
        seen: set[str] = set()
        for j in joints:
            if not isinstance(j, str) or not j:
                raise RetempoError(f"{where}: joint names must be non-empty strings, got {j!r}")
            if j in seen:
                raise RetempoError(f"{where}: joint {j!r} is listed twice in joint_names")
            seen.add(j)
        self.joint_names: tuple[str, ...] = joints
        self._index = {j: i for i, j in enumerate(joints)}

        if not isinstance(limits, JointLimits):
            raise RetempoError(
                f"{where}: limits must be a JointLimits, got {type(limits).__name__}"
            )
        missing = [j for j in joints if j not in limits]
        if missing:
            raise RetempoError(f"{where}: joint {missing[0]!r} has no limits")
        self.limits: JointLimits = limits if limits.names == joints else limits.subset(joints)

        if isinstance(upper_body, str):
            raise RetempoError(f"{where}: upper_body must be a sequence of joint names")
        ub = tuple(upper_body)
        for j in ub:
            if j not in self._index:
                raise RetempoError(f"{where}: upper_body joint {j!r} is not in joint_names")
        if len(set(ub)) != len(ub):
            raise RetempoError(f"{where}: upper_body lists a joint twice")
        self.upper_body: tuple[str, ...] = ub

        try:
            self.control_rate = positive_scalar("control_rate", control_rate)
        except RetempoError as exc:
            raise RetempoError(f"{where}: {exc}") from None

        segs: dict[str, tuple[str, str]] = {}
        if not isinstance(segments, Mapping):
            raise RetempoError(f"{where}: segments must be a mapping of name -> (proximal, distal)")
        for seg, pair in segments.items():
            if (
                not isinstance(pair, (tuple, list))
                or len(pair) != 2
                or not all(isinstance(b, str) and b for b in pair)
            ):
                raise RetempoError(
                    f"{where}: segment {seg!r} must be a (proximal body, distal body) pair,"
                    f" got {pair!r}"
                )
            segs[str(seg)] = (pair[0], pair[1])
        self.segments: Mapping[str, tuple[str, str]] = MappingProxyType(segs)

        if rest_pose is None:
            rest = default_rest_pose(self.limits)
        else:
            rest = as_float_array("rest_pose", rest_pose, 1)
            if rest.shape != (len(joints),):
                raise RetempoError(
                    f"{where}: rest_pose has {rest.shape[0]} values for {len(joints)} joints"
                )
            for i, j in enumerate(joints):
                if not math.isfinite(rest[i]):
                    raise RetempoError(f"{where}: rest_pose of joint {j!r} is not finite")
                if not (self.limits.lower[i] <= rest[i] <= self.limits.upper[i]):
                    raise RetempoError(
                        f"{where}: rest_pose of joint {j!r} ({rest[i]} rad) is outside its limits"
                        f" [{self.limits.lower[i]}, {self.limits.upper[i]}]"
                    )
            rest = rest.copy()
        rest.flags.writeable = False
        self.rest_pose: FloatArray = rest

        if model_factory is not None and mjcf_path is not None:
            raise RetempoError(f"{where}: give model_factory or mjcf_path, not both")
        if model_factory is not None and not callable(model_factory):
            raise RetempoError(f"{where}: model_factory must be callable")
        self._model_factory = model_factory
        self.mjcf_path: Path | None = None if mjcf_path is None else Path(mjcf_path)
        if not isinstance(default_limit_policy, str) or not default_limit_policy:
            raise RetempoError(f"{where}: default_limit_policy must be a policy name")
        self.default_limit_policy = default_limit_policy
        self.metadata: dict[str, Any] = dict(metadata or {})
        self._model: Any = None
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, {len(self.joint_names)} joints,"
            f" {len(self.upper_body)} upper-body, {self.control_rate:g} Hz)"
        )

    def summary(self) -> dict[str, Any]:
        """Plain facts for listings (``retempo robots``): name, joint counts,
        control rate [Hz], segment names, limit policy and source."""
        return {
            "name": self.name,
            "joints": len(self.joint_names),
            "upper_body": len(self.upper_body),
            "control_rate": self.control_rate,
            "segments": sorted(self.segments),
            "default_limit_policy": self.default_limit_policy,
            "has_acceleration_limits": self.limits.acceleration is not None,
            "source": self.metadata.get("source"),
        }

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def joint_index(self, name: str) -> int:
        """Position of joint ``name`` in ``joint_names``."""
        try:
            return self._index[name]
        except KeyError:
            raise RetempoError(f"robot {self.name!r} has no joint {name!r}") from None

    def indices(self, names: Sequence[str]) -> np.ndarray:
        """Positions of ``names`` in ``joint_names``."""
        return np.array([self.joint_index(n) for n in names], dtype=np.intp)

    @property
    def upper_body_indices(self) -> np.ndarray:
        return self.indices(self.upper_body)

    @property
    def has_model(self) -> bool:
        return self._model_factory is not None or self.mjcf_path is not None

    def model(self) -> mujoco.MjModel:
        """The MuJoCo model (compiled once, then copied: callers may modify their copy).

        Raises:
            RetempoError: if the robot has no model, the model does not compile,
                or it lacks a joint of ``joint_names`` or a body of ``segments``.
        """
        mujoco = import_mujoco()
        with self._lock:
            if self._model is None:
                self._model = self._build(mujoco)
            return self._model.__copy__()

    def _build(self, mujoco: Any) -> Any:
        where = f"robot {self.name!r}"
        if self._model_factory is not None:
            try:
                model = self._model_factory()
            except RetempoError:
                raise
            except Exception as exc:
                raise RetempoError(f"{where}: building the MuJoCo model failed: {exc}") from exc
        elif self.mjcf_path is not None:
            model = _compile_mjcf(mujoco, self.mjcf_path)
        else:
            raise RetempoError(f"{where} has no MuJoCo model (no model_factory or mjcf_path)")
        if not isinstance(model, mujoco.MjModel):
            raise RetempoError(f"{where}: model factory returned {type(model).__name__}")
        for j in self.joint_names:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) < 0:
                raise RetempoError(f"{where}: MuJoCo model has no joint {j!r}")
        for seg, pair in self.segments.items():
            for b in pair:
                if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) < 0:
                    raise RetempoError(
                        f"{where}: segment {seg!r} names body {b!r}, not in the model"
                    )
        return model

    def qpos_indices(self, model: Any = None) -> np.ndarray:
        """``qpos`` addresses of ``joint_names`` in the MuJoCo model."""
        mujoco = import_mujoco()
        model = self.model() if model is None else model
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in self.joint_names]
        return np.array([model.jnt_qposadr[i] for i in ids], dtype=np.intp)


def default_rest_pose(limits: JointLimits) -> FloatArray:
    """0 [rad] for every joint, clipped into its position range."""
    return np.clip(np.zeros(len(limits)), limits.lower, limits.upper)


# Name patterns shared by URDF/MJCF models of humanoids (HRP, JVRC, ROS conventions).
_LOWER = re.compile(r"leg|hip|knee|ankle|toe|foot|crotch|thigh|shin", re.I)
_NOT_DRIVEN = re.compile(
    r"hand|finger|thumb|index|little|middle|ring|grip|eye|lid|brow|mouth|lip|cheek|jaw|"
    r"[A-Z]*ARM_JOINT6|camera|lidar|laser",
    re.I,
)
_UPPER = re.compile(
    r"chest|waist|torso|trunk|spine|abdomen|neck|head|shoulder|elbow|wrist|arm", re.I
)
_ELBOW = re.compile(r"elbow|ARM_JOINT3$", re.I)
_WRIST = re.compile(r"wrist|ARM_JOINT[45]$", re.I)
_SIDES = {
    "left": re.compile(r"^(L_|LARM|LLEG|LHAND|l_|left)|_[lL]$|[._-]left", re.I),
    "right": re.compile(r"^(R_|RARM|RLEG|RHAND|r_|right)|_[rR]$|[._-]right", re.I),
}


def guess_upper_body(joint_names: Sequence[str]) -> list[str]:
    """The joints that look like waist/chest, neck/head, arm and wrist joints by name
    (legs, hands/fingers and face joints excluded)."""
    return [
        j
        for j in joint_names
        if _UPPER.search(j) and not _LOWER.search(j) and not _NOT_DRIVEN.search(j)
    ]


def _side_of(name: str) -> str | None:
    for side, pat in _SIDES.items():
        if pat.search(name):
            return side
    return None


def guess_segments(model: Any, joint_names: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Segments found from joint names and the kinematic tree.

    The side of a joint comes from its name (``L_``, ``LARM``, ``left``, ``_l``...)
    or else from its body's name. For each side, the elbow joint (``*elbow*`` or
    ``?ARM_JOINT3``) gives the elbow body; the upper arm runs from the topmost
    body of that arm's chain (the shoulder) to the elbow body, and the forearm
    from the elbow body to the first body below it whose origin is over 2 cm
    away and carries a wrist joint (``*wrist*`` or ``?ARM_JOINT4/5``), or else
    the first over 2 cm away. ``torso`` runs from the root body to the first
    neck/head joint's body when there is one.
    """
    mujoco = import_mujoco()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)

    def body_of(joint: str) -> int:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        return -1 if jid < 0 else int(model.jnt_bodyid[jid])

    def bname(b: int) -> str:
        return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)

    def body_joints(b: int) -> list[str]:
        start, n = model.body_jntadr[b], model.body_jntnum[b]
        return [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, k) for k in range(start, start + n)
        ]

    def side_of_body(b: int) -> str | None:
        for j in body_joints(b):
            if j and _side_of(j):
                return _side_of(j)
        return _side_of(bname(b) or "")

    def side_of_joint(j: str) -> str | None:
        b = body_of(j)
        return _side_of(j) or (side_of_body(b) if b >= 0 else None)

    segs: dict[str, tuple[str, str]] = {}
    for side in ("left", "right"):
        elbows = [j for j in joint_names if _ELBOW.search(j) and side_of_joint(j) == side]
        if not elbows:
            continue
        elbow = body_of(elbows[0])
        if elbow < 0:
            continue
        # Climb while the parent still carries a same-side arm joint: the top is the shoulder.
        shoulder = elbow
        while True:
            parent = int(model.body_parentid[shoulder])
            if parent <= 0:
                break
            # A jointless (fixed) link named for this side still belongs to the arm.
            if side_of_body(parent) != side:
                break
            shoulder = parent
        if shoulder == elbow:
            continue
        segs[f"{side}_upper_arm"] = (bname(shoulder), bname(elbow))
        # Forearm: down the chain to the first body clear of the elbow (a forearm-yaw
        # joint often sits at the elbow itself); prefer one carrying a wrist joint.
        far = -1
        b = elbow
        while True:
            children = [c for c in range(model.nbody) if model.body_parentid[c] == b and c != b]
            if not children:
                break
            b = children[0]
            if np.linalg.norm(data.xpos[b] - data.xpos[elbow]) > 0.02:
                wristy = any(_WRIST.search(j or "") for j in body_joints(b))
                if wristy or far < 0:
                    far = b
                if wristy:
                    break
        if far >= 0:
            segs[f"{side}_forearm"] = (bname(elbow), bname(far))
    necks = [j for j in joint_names if re.search(r"neck|head", j, re.I)]
    if necks:
        nb = body_of(necks[0])
        root = nb
        while model.body_parentid[root] > 0:
            root = int(model.body_parentid[root])
        if nb > 0 and root != nb:
            segs["torso"] = (bname(root), bname(nb))
    # A segment runs between named bodies (an unnamed one cannot be looked up).
    return {k: (a, b) for k, (a, b) in segs.items() if a and b}


# ---------------------------------------------------------------------------------------------
# Files named by robot files. A robot file is untrusted input: the files it names (meshes,
# textures, includes) are read only from inside its own folder (or package), never from
# /proc, /sys or /dev, and never when they are not regular files.

_SYSTEM_DIRS = ("/proc", "/sys", "/dev")
_URI = re.compile(r"[A-Za-z][A-Za-z0-9+.-]+:")


class UnsafePath(Exception):
    """A robot file names a file it may not read (the reason is the message)."""


def _within(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def confined_file(
    reference: str, base: str | Path, root: str | Path, *, directory: bool = False
) -> Path | None:
    """The regular file that ``reference`` (relative to ``base``) names, if it stays in ``root``.

    ``None`` if there is no such file. Raises :class:`UnsafePath` if the reference
    leaves ``root`` (absolute path, ``..``), resolves through a symbolic link to a file
    outside it, lies under /proc, /sys or /dev, or is not a regular file (FIFO, device,
    socket, directory). With ``directory`` it must be a directory instead (an MJCF
    ``meshdir``, say). Nothing is opened: only ``stat`` is called.
    """
    if "\x00" in reference:
        raise UnsafePath("the path contains a NUL byte")
    root = os.path.realpath(root)
    candidate = os.path.normpath(os.path.join(os.path.realpath(base), reference))
    if not _within(candidate, root):
        raise UnsafePath(f"it resolves to {candidate}, outside {root}")
    real = os.path.realpath(candidate)
    for system in _SYSTEM_DIRS:
        if _within(candidate, system) or _within(real, system):
            raise UnsafePath(f"it resolves to {real}, under {system}")
    if not _within(real, root):
        raise UnsafePath(f"{candidate} is a symbolic link to {real}, outside {root}")
    try:
        info = os.stat(real)
    except OSError:
        return None
    if directory:
        if not stat.S_ISDIR(info.st_mode):
            raise UnsafePath(f"{real} is not a directory")
    elif not stat.S_ISREG(info.st_mode):
        raise UnsafePath(f"{real} is not a regular file")
    return Path(real)


def read_confined(path: Path) -> bytes:
    """Bytes of a file :func:`confined_file` returned, refusing a symbolic link or
    special file swapped in since (no link is followed, no FIFO waited on)."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    fd = os.open(path, flags | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise UnsafePath(f"{path} is not a regular file")
        return f.read()


def _xml_elements(path: Path, data: bytes) -> list[tuple[str, dict[str, str], int]]:
    """(tag, attributes, line) of every element of an XML file, in document order."""
    parser = xml.parsers.expat.ParserCreate()
    found: list[tuple[str, dict[str, str], int]] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        found.append((tag, attrs, parser.CurrentLineNumber))

    def entity(*_: Any) -> None:
        raise RetempoError(
            f"{path}:{parser.CurrentLineNumber}: XML entity declarations are not allowed"
        )

    parser.StartElementHandler = start
    parser.EntityDeclHandler = entity
    try:
        parser.Parse(data, True)
    except xml.parsers.expat.ExpatError as exc:
        raise RetempoError(
            f"{path}:{exc.lineno}:{exc.offset + 1}: malformed XML"
            f" ({xml.parsers.expat.ErrorString(exc.code)})"
        ) from None
    return found


def _check_mjcf_files(path: Path, model_dir: Path, root: Path, depth: int = 0) -> None:
    """Refuse MJCF files (``path`` and its includes) that name files outside ``root``."""
    try:
        elements = _xml_elements(path, read_confined(Path(os.path.realpath(path))))
    except (OSError, UnsafePath) as exc:
        raise RetempoError(
            f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})"
        ) from None
    dirs = {"meshdir": "", "texturedir": "", "assetdir": ""}
    for tag, attrs, line in elements:
        if tag != "compiler":
            continue
        for key in dirs:
            if key in attrs:
                try:
                    if _URI.match(attrs[key]):
                        raise UnsafePath("resource URIs are not allowed")
                    confined_file(attrs[key], model_dir, root, directory=True)
                except UnsafePath as exc:
                    raise RetempoError(
                        f"{path}:{line}: <compiler> {key}={attrs[key]!r} refused: {exc}"
                    ) from None
                dirs[key] = attrs[key]
    for tag, attrs, line in elements:
        for key, value in attrs.items():
            if not key.startswith("file") or tag == "compiler":
                continue
            sub = dirs["meshdir"] if tag in ("mesh", "skin") else ""
            if tag in ("texture", "hfield"):
                sub = dirs["texturedir"]
            base = model_dir / (sub or dirs["assetdir"]) if tag != "include" else model_dir
            try:
                if _URI.match(value):
                    raise UnsafePath("resource URIs are not allowed")
                found = confined_file(value, base, root)
            except UnsafePath as exc:
                raise RetempoError(
                    f"{path}:{line}: <{tag}> {key}={value!r} refused: {exc}"
                ) from None
            if tag == "include" and found is not None:
                if depth >= 16:
                    raise RetempoError(f"{path}:{line}: <include> nested too deeply")
                _check_mjcf_files(found, model_dir, root, depth + 1)


def mujoco_message(exc: Exception) -> tuple[str, int | None]:
    """MuJoCo's error without its ``Error:`` prefix, and the line it names."""
    text = str(exc).strip()
    found = re.search(r"\bline (\d+)", text)
    lines = [t.strip() for t in text.splitlines() if t.strip()]
    first = lines[0] if lines else type(exc).__name__
    first = re.sub(r"^(XML )?Error:\s*", "", first)
    where = " ".join(lines[1:])
    return (f"{first} ({where})" if where else first), (int(found.group(1)) if found else None)


_MJ_WARNINGS = threading.Lock()


@contextlib.contextmanager
def mujoco_warnings(source: str | Path) -> Iterator[None]:
    """MuJoCo's warnings while compiling a model from ``source`` become one
    :class:`RobotWarning` each (naming ``source``), instead of lines in a
    ``MUJOCO_LOG.TXT`` that MuJoCo would write into the current folder."""
    mujoco = import_mujoco()
    caught: list[str] = []
    with _MJ_WARNINGS:
        old = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(lambda message: caught.append(str(message).strip()))
        try:
            yield
        finally:
            mujoco.set_mju_user_warning(old)
    for message in dict.fromkeys(caught):
        warnings.warn(f"{source}: MuJoCo: {message}", RobotWarning, stacklevel=3)


def _compile_mjcf(mujoco: Any, path: Path) -> Any:
    if not path.is_file():
        raise RetempoError(f"{path}: MJCF file not found")
    model_dir = path.resolve().parent
    _check_mjcf_files(path, model_dir, model_dir)
    try:
        with mujoco_warnings(path):
            return mujoco.MjModel.from_xml_path(os.fspath(path))
    except Exception as exc:
        message, line = mujoco_message(exc)
        if line is None:
            line = _line_naming(path, message)
        at = f"{path}:{line}" if line else f"{path}"
        raise RetempoError(f"{at}: MuJoCo cannot load this MJCF: {message}") from None


def _element_line(path: Path, *wanted: tuple[str, str | None, str | None]) -> int:
    """The line of the first element of ``path`` matching one of ``wanted``
    ``(tag, attribute, value)`` in turn (``None`` matches any), else that of
    the root element: where a value read from the model came from."""
    try:
        elements = _xml_elements(path, path.read_bytes())
    except (OSError, RetempoError):
        return 1
    for tag, key, value in wanted:
        for t, attrs, line in elements:
            if t == tag and (key is None or (key in attrs and value in (None, attrs[key]))):
                return line
    return elements[0][2] if elements else 1


def _line_naming(path: Path, message: str) -> int | None:
    """The line of the first element of ``path`` with an attribute value that
    ``message`` quotes (MuJoCo names no line when, say, a mesh file is
    missing), else None."""
    quoted = re.findall(r"'([^']+)'", message)
    if not quoted:
        return None
    try:
        elements = _xml_elements(path, path.read_bytes())
    except (OSError, RetempoError):
        return None
    for token in quoted:
        name = os.path.basename(token.strip())
        for _tag, attrs, line in elements:
            for key, v in attrs.items():
                # MuJoCo prefixes the asset folder and writes backslashes as slashes.
                tail = "/" + v.replace("\\", "/")
                named = v == token or (key.startswith("file") and token.endswith(tail))
                if named or (name and os.path.basename(v.strip()) == name):
                    return line
    return None


def _numeric(mujoco: Any, model: Any, name: str) -> float | None:
    nid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if nid < 0:
        return None
    adr, size = model.numeric_adr[nid], model.numeric_size[nid]
    if size < 1:
        return None
    return float(model.numeric_data[adr])


def load_mjcf(
    path: str | Path,
    *,
    name: str | None = None,
    upper_body: Sequence[str] | None = None,
    control_rate: float | None = None,
    segments: Mapping[str, tuple[str, str]] | None = None,
    rest_pose: ArrayLike | None = None,
    default_velocity: float = DEFAULT_VELOCITY_LIMIT,
) -> Robot:
    """A :class:`Robot` from any MJCF file.

    Joints are the model's hinge and slide joints. Position limits are the
    joint ``range`` (``±inf`` for unlimited joints). Velocity limits [rad/s]
    come from ``<custom><numeric name="velocity_limit:JOINT" data="..."/>``, and
    acceleration limits [rad/s²] from ``acceleration_limit:JOINT`` (used only
    when every joint has one). Joints without a velocity limit get
    ``default_velocity`` (π rad/s) with a :class:`RobotWarning`.

    ``control_rate`` [Hz] defaults to ``<numeric name="control_rate">`` or else
    ``1 / timestep``; ``rest_pose`` to the keyframe named ``home`` or else 0
    clipped into the limits; ``upper_body`` and ``segments`` are guessed from
    names (:func:`guess_upper_body`, :func:`guess_segments`) unless given.

    The file is untrusted input: the files it names (``<mesh file>``, ``<texture file>``,
    ``<hfield file>``, ``<include file>``, ``<compiler meshdir>``, ...) must be regular
    files inside its folder, not under /proc, /sys or /dev, and not reached through a
    symbolic link to outside; otherwise a :class:`RetempoError` naming the file, line and
    attribute is raised before MuJoCo opens anything. MuJoCo's own errors are raised as
    :class:`RetempoError` starting with ``file:line:``.
    """
    mujoco = import_mujoco()
    path = Path(path)
    model = _compile_mjcf(mujoco, path)
    hinge_slide = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    joints: list[str] = []
    lower: list[float] = []
    upper: list[float] = []
    vel: list[float] = []
    acc: list[float | None] = []
    defaulted: list[str] = []
    qadr: list[int] = []
    for j in range(model.njnt):
        if int(model.jnt_type[j]) not in hinge_slide:
            continue
        jname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        if not jname:
            line = _element_line(path, ("joint", "name", ""), ("joint", None, None))
            raise RetempoError(f"{path}:{line}: joint #{j} has no name; retempo needs named joints")
        joints.append(jname)
        qadr.append(int(model.jnt_qposadr[j]))
        if model.jnt_limited[j]:
            lower.append(float(model.jnt_range[j, 0]))
            upper.append(float(model.jnt_range[j, 1]))
        else:
            lower.append(-math.inf)
            upper.append(math.inf)
        v = _numeric(mujoco, model, f"velocity_limit:{jname}")
        if v is None:
            defaulted.append(jname)
            v = positive_scalar("default_velocity", default_velocity)
        vel.append(v)
        acc.append(_numeric(mujoco, model, f"acceleration_limit:{jname}"))
    if not joints:
        raise RetempoError(f"{path}: the model has no hinge or slide joints")
    if defaulted:
        warnings.warn(
            f"{path}: no velocity_limit for {len(defaulted)} joint(s) ({', '.join(defaulted[:5])}"
            f"{', ...' if len(defaulted) > 5 else ''}); using {default_velocity:g} rad/s",
            RobotWarning,
            stacklevel=2,
        )
    accel = [a for a in acc if a is not None]
    try:
        limits = JointLimits(
            joints, lower, upper, vel, accel if len(accel) == len(joints) else None
        )
    except RetempoError as exc:
        # The limits come from the joints' ranges and the custom numerics.
        named = re.findall(r"'([^']+)'", str(exc))
        hints = [
            ("numeric", "name", f"{k}_limit:{n}")
            for n in named
            for k in ("velocity", "acceleration")
        ]
        line = _element_line(path, *hints, *[("joint", "name", n) for n in named])
        raise RetempoError(f"{path}:{line}: {exc}") from None
    from_file = control_rate is None
    if control_rate is None:
        control_rate = _numeric(mujoco, model, "control_rate") or 1.0 / float(model.opt.timestep)
    if from_file and not (math.isfinite(control_rate) and control_rate > 0):
        line = _element_line(
            path, ("numeric", "name", "control_rate"), ("option", "timestep", None)
        )
        raise RetempoError(
            f"{path}:{line}: control rate {control_rate!r} Hz (from <numeric name='control_rate'>"
            " or 1 / <option timestep>) must be > 0 and finite"
        )
    if rest_pose is None:
        kid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
        if kid >= 0:
            rest_pose = np.clip(model.key_qpos[kid][qadr], limits.lower, limits.upper)
            if not np.all(np.isfinite(rest_pose)):
                line = _element_line(path, ("key", "name", "home"))
                raise RetempoError(f"{path}:{line}: keyframe 'home' has a non-finite qpos")
    return Robot(
        name or path.stem,
        joints,
        limits,
        upper_body=guess_upper_body(joints) if upper_body is None else upper_body,
        control_rate=control_rate,
        segments=guess_segments(model, joints) if segments is None else segments,
        rest_pose=rest_pose,
        mjcf_path=path,
        metadata={"source": str(path)},
    )


def robots() -> list[str]:
    """Names of the installed robots, sorted."""
    from . import plugins

    return sorted(plugins.get("robots"))


def looks_like_path(value: str | os.PathLike[str]) -> bool:
    if isinstance(value, os.PathLike):
        return True
    return value.lower().endswith((".urdf", ".xml", ".mjcf")) or os.sep in value


def _call_loader(loader: Callable[..., Robot], path: Path, options: dict[str, Any]) -> Robot:
    try:
        inspect.signature(loader).bind(path, **options)
    except TypeError as exc:
        raise RetempoError(f"{path}: bad options {sorted(options)} ({exc})") from None
    return loader(path, **options)


def load_robot(name_or_path: str | os.PathLike[str] | Robot, **options: Any) -> Robot:
    """A robot by registered name (see :func:`robots`) or from a file.

    Args:
        name_or_path: A robot name (``"hrp2"``, ``"jvrc1"``, ...), a ``.urdf``
            path (needs the ``retempo-urdf`` plugin), an MJCF ``.xml`` path, or
            a :class:`Robot` (returned as is).
        **options: Passed to the robot factory or file loader.
    """
    if isinstance(name_or_path, Robot):
        if options:
            raise RetempoError("load_robot: options cannot be applied to an existing Robot")
        return name_or_path
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise RetempoError(
            f"load_robot: expected a robot name or a path, got {type(name_or_path).__name__}"
        )
    if looks_like_path(name_or_path):
        path = Path(name_or_path)
        suffix = path.suffix.lower()
        if not path.exists():
            raise RetempoError(f"{path}: robot file not found")
        from . import plugins

        loaders = plugins.get("robot_loaders")
        if suffix in loaders:
            return _call_loader(loaders[suffix], path, options)
        if suffix == ".urdf":
            raise RetempoError(
                f"{path}: loading URDF needs the retempo-urdf plugin"
                " (pip install plugins/retempo-urdf)"
            )
        known = ", ".join(sorted(loaders)) or "none"
        raise RetempoError(f"{path}: unknown robot file type {suffix!r} (loaders for: {known})")

    from . import plugins

    name = str(name_or_path)
    factory = plugins.lookup("robots", name)
    try:
        robot = factory(**options)
    except RetempoError:
        raise
    except TypeError as exc:
        raise RetempoError(f"robot {name!r}: bad options {sorted(options)} ({exc})") from None
    if not isinstance(robot, Robot):
        raise RetempoError(
            f"robot {name!r}: its factory returned {type(robot).__name__}, not Robot"
        )
    return robot


@hookimpl
def register_robot_loaders(register: Any) -> None:
    """MJCF files, built in: ``.xml`` and ``.mjcf``."""
    register(".xml", load_mjcf)
    register(".mjcf", load_mjcf)
