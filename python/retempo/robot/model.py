"""The :class:`Robot`: joint names, limits, rest pose, the upper-body joints
the scaler drives, and a MuJoCo model."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._optional import import_mujoco
from .._validate import FloatArray, as_float_array, positive_scalar
from ..errors import RetempoError
from ..limits import JointLimits
from .compile import compile_mjcf

if TYPE_CHECKING:
    import mujoco


REQUIRED_SEGMENTS = ("left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm")
"""Segments every robot should name for retargeting."""


DEFAULT_VELOCITY_LIMIT = math.pi
"""[rad/s] used by :func:`load_mjcf` for joints whose velocity limit the file does not give."""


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
        control rate [Hz] and where it comes from, segment names, limit policy,
        where the limits come from, how the joint roles were found
        (``"given"``, ``"tree"`` or ``"names"``), source and licence."""
        return {
            "name": self.name,
            "joints": len(self.joint_names),
            "upper_body": len(self.upper_body),
            "control_rate": self.control_rate,
            "segments": sorted(self.segments),
            "default_limit_policy": self.default_limit_policy,
            "has_acceleration_limits": self.limits.acceleration is not None,
            "source": self.metadata.get("source"),
            "limits_from": self.metadata.get("limits_from", "not stated"),
            "control_rate_from": self.metadata.get("control_rate_from", "not stated"),
            "roles": self.metadata.get("roles", "given"),
            "licence": self.metadata.get("licence"),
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
            model = compile_mjcf(mujoco, self.mjcf_path)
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
