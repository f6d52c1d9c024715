"""Robot spec files: overrides of a loaded robot, in TOML, without code.

A spec file may hold any of these (all optional)::

    name = "my-robot"
    control_rate = 500.0                  # [Hz]
    upper_body = ["waist", "l_sho_p", ...]  # the joints the scaler drives
    torso = ["pelvis", "neck_link"]       # the torso segment (bodies)

    [segments]                            # (proximal body, distal body)
    left_upper_arm = ["l_shoulder", "l_elbow"]

    [rest_pose]                           # [rad]; other joints keep theirs
    l_elbow = -0.3

    [limits.velocity]                     # [rad/s]; also lower, upper [rad]
    l_elbow = 2.0                         # and acceleration [rad/s^2]

``retempo.load_robot(robot, spec="my-robot.toml")`` and ``--robot-spec FILE``
on every command apply it. Every joint and body it names must exist: a
mistake is a :class:`retempo.RetempoError` naming the file, the line and the
name.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import RetempoError
from ..limits import JointLimits
from .model import Robot

KEYS = ("name", "control_rate", "upper_body", "torso", "segments", "rest_pose", "limits")
LIMIT_KINDS = ("lower", "upper", "velocity", "acceleration")


def _toml(text: str, path: Path) -> dict[str, Any]:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    try:
        return dict(tomllib.loads(text))
    except tomllib.TOMLDecodeError as exc:
        raise RetempoError(f"{path}: not a TOML robot spec ({exc})") from None


class _Spec:
    """The file's text, to name the line of a key or a name."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise RetempoError(f"{path}: cannot read the robot spec ({exc})") from None
        self.data = _toml(self.text, path)

    def error(self, name: str, message: str) -> RetempoError:
        for i, line in enumerate(self.text.splitlines(), 1):
            if name in line.split("#", 1)[0]:
                return RetempoError(f"{self.path}:{i}: {message}")
        return RetempoError(f"{self.path}: {message}")


def _number(spec: _Spec, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise spec.error(key, f"{key} = {value!r} is not a finite number")
    return float(value)


def _names(spec: _Spec, key: str, value: Any) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise spec.error(key, f"{key} must be a list of names, got {value!r}")
    return list(value)


def _joint(spec: _Spec, robot: Robot, key: str, joint: str) -> int:
    if joint not in robot.joint_names:
        raise spec.error(joint, f"{key}: robot {robot.name!r} has no joint {joint!r}")
    return robot.joint_index(joint)


def _bodies(robot: Robot) -> set[str]:
    from .._optional import import_mujoco

    mujoco = import_mujoco()
    model = robot.model()
    return {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(model.nbody)}


def _segments(spec: _Spec, robot: Robot, data: dict[str, Any]) -> dict[str, tuple[str, str]]:
    segments = dict(robot.segments)
    given: dict[str, Any] = {}
    table = data.get("segments", {})
    if not isinstance(table, dict):
        raise spec.error("segments", "[segments] must be a table of name = [proximal, distal]")
    given.update(table)
    if "torso" in data:
        given["torso"] = data["torso"]
    bodies = _bodies(robot) if given else set()
    for seg, pair in given.items():
        ends = _names(spec, seg, pair)
        if len(ends) != 2:
            raise spec.error(seg, f"segment {seg}: expected [proximal body, distal body]")
        for body in ends:
            if body not in bodies:
                raise spec.error(body, f"segment {seg}: robot {robot.name!r} has no body {body!r}")
        segments[str(seg)] = (ends[0], ends[1])
    return segments


def _limits(spec: _Spec, robot: Robot, table: Any) -> JointLimits:
    lim = robot.limits
    if not isinstance(table, dict):
        raise spec.error("limits", "[limits] must hold tables lower, upper, velocity, acceleration")
    arrays = {k: np.array(getattr(lim, k), dtype=float) for k in ("lower", "upper", "velocity")}
    acc = None if lim.acceleration is None else np.array(lim.acceleration, dtype=float)
    for kind, values in table.items():
        if kind not in LIMIT_KINDS:
            raise spec.error(kind, f"[limits.{kind}]: unknown (known: {', '.join(LIMIT_KINDS)})")
        if not isinstance(values, dict):
            raise spec.error(kind, f"[limits.{kind}] must be a table of joint = value")
        if kind == "acceleration" and acc is None:
            # The robot has none to keep for the joints the file leaves out.
            missing = [j for j in robot.joint_names if j not in values]
            if missing:
                raise spec.error(
                    kind,
                    f"[limits.acceleration]: robot {robot.name!r} has no acceleration limits,"
                    f" so give one for every joint (missing: {', '.join(missing[:4])}"
                    f"{', ...' if len(missing) > 4 else ''})",
                )
            acc = np.zeros(len(robot.joint_names))
        target = acc if kind == "acceleration" else arrays[kind]
        assert target is not None
        for joint, value in values.items():
            target[_joint(spec, robot, f"limits.{kind}", joint)] = _number(spec, joint, value)
    try:
        return JointLimits(
            robot.joint_names, arrays["lower"], arrays["upper"], arrays["velocity"], acc
        )
    except RetempoError as exc:
        raise RetempoError(f"{spec.path}: [limits]: {exc}") from None


def apply_spec(robot: Robot, path: str | os.PathLike[str]) -> Robot:
    """``robot`` with the overrides of the spec file ``path`` (see the module)."""
    spec = _Spec(Path(path))
    data = spec.data
    unknown = [k for k in data if k not in KEYS]
    if unknown:
        raise spec.error(unknown[0], f"unknown key {unknown[0]!r} (known: {', '.join(KEYS)})")
    name = data.get("name", robot.name)
    if not isinstance(name, str) or not name:
        raise spec.error("name", f"name must be a non-empty string, got {name!r}")
    rate = robot.control_rate
    if "control_rate" in data:
        rate = _number(spec, "control_rate", data["control_rate"])
    upper = list(robot.upper_body)
    if "upper_body" in data:
        upper = _names(spec, "upper_body", data["upper_body"])
        for joint in upper:
            _joint(spec, robot, "upper_body", joint)
    limits = _limits(spec, robot, data.get("limits", {}))
    rest = np.array(robot.rest_pose, dtype=float)
    table = data.get("rest_pose", {})
    if not isinstance(table, dict):
        raise spec.error("rest_pose", "[rest_pose] must be a table of joint = angle [rad]")
    for joint, value in table.items():
        rest[_joint(spec, robot, "rest_pose", joint)] = _number(spec, joint, value)
    rest = np.clip(rest, limits.lower, limits.upper)
    metadata = dict(robot.metadata)
    metadata["spec"] = str(spec.path)
    if "limits" in data:
        metadata["limits_from"] = f"{metadata.get('limits_from', 'the robot')}, with {spec.path}"
    if "control_rate" in data:
        metadata["control_rate_from"] = str(spec.path)
    if "segments" in data or "torso" in data or "upper_body" in data:
        metadata["roles"] = "given"
    try:
        return Robot(
            name,
            robot.joint_names,
            limits,
            upper_body=upper,
            control_rate=rate,
            segments=_segments(spec, robot, data),
            rest_pose=rest,
            model_factory=robot.model if robot.has_model else None,
            default_limit_policy=robot.default_limit_policy,
            metadata=metadata,
        )
    except RetempoError as exc:
        raise RetempoError(f"{spec.path}: {exc}") from None
