"""A :class:`retempo.Robot` from a URDF (:func:`load_urdf`), and the ``.urdf``
loader this plugin registers."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from retempo.errors import RetempoError
from retempo.hookspecs import hookimpl
from retempo.limits import JointLimits
from retempo.robot import Robot, RobotWarning, default_roles, mujoco_warnings

from .build import build_mujoco_model
from .parse import parse_urdf

DEFAULT_CONTROL_RATE = 200.0
"""[Hz] when the caller gives none: the 5 ms servo period of the HRP robot family."""


def _limits(urdf: Any, joints: list[Any], default_velocity: float | None) -> JointLimits:
    """The joints' limits; a joint without a positive finite velocity limit
    takes ``default_velocity`` (with one warning), or is an error naming its line."""
    velocity = []
    defaulted = []
    for j in joints:
        v = j.velocity
        if v is None or not (v > 0) or math.isinf(v):
            if default_velocity is None:
                at = f"{urdf.path}:{j.line}" if j.line else str(urdf.path)
                raise RetempoError(
                    f"{at}: joint {j.name!r} has no positive finite velocity limit"
                    f" ({v!r}); pass default_velocity= [rad/s] to use a stated value"
                )
            v = float(default_velocity)
            defaulted.append(j.name)
        velocity.append(v)
    if defaulted:
        warnings.warn(
            f"{urdf.path}: {len(defaulted)} joint(s) without a velocity limit"
            f" ({', '.join(defaulted[:4])}); using {default_velocity} rad/s",
            RobotWarning,
            stacklevel=3,  # load_urdf's caller
        )
    names = [j.name for j in joints]
    try:
        limits = JointLimits(names, [j.lower for j in joints], [j.upper for j in joints], velocity)
    except RetempoError as exc:
        raise RetempoError(f"{urdf.path}: {exc}") from None
    return limits


def _rest(urdf: Any, names: list[str], limits: JointLimits, rest_pose: Any) -> Any:
    """The rest pose [rad]: a mapping by joint name (others 0, clipped into
    the limits) or one value per joint."""
    if rest_pose is None or isinstance(rest_pose, Mapping):
        given = dict(rest_pose or {})
        unknown = [j for j in given if j not in limits]
        if unknown:
            raise RetempoError(f"{urdf.path}: rest_pose names unknown joint {unknown[0]!r}")
        rest = np.array([float(given.get(j, 0.0)) for j in names])
        rest = np.clip(rest, limits.lower, limits.upper)
    else:
        rest = np.asarray(rest_pose, dtype=float)
        if rest.shape != (len(names),):
            raise RetempoError(
                f"{urdf.path}: rest_pose has shape {rest.shape}, expected ({len(names)},)"
            )
    return rest


def load_urdf(
    path: str | Path,
    *,
    name: str | None = None,
    upper_body: Sequence[str] | None = None,
    control_rate: float | None = None,
    segments: Mapping[str, tuple[str, str]] | None = None,
    rest_pose: Any = None,
    package_dirs: Mapping[str, str | Path] | None = None,
    package_path: Sequence[str | Path] | None = None,
    default_velocity: float | None = None,
    floating_base: bool = True,
    floor: bool = True,
    armature: float = 0.01,
    metadata: Mapping[str, Any] | None = None,
) -> Robot:
    """A :class:`retempo.Robot` from a URDF file.

    Args:
        path: The ``.urdf`` file.
        name: Robot name (default: the URDF's ``<robot name>``).
        upper_body: Joints the scaler drives (default: the waist, neck and arm
            joints found in the kinematic tree, see :func:`retempo.robot.find_roles`).
        control_rate: [Hz]; default 200.
        segments: ``{segment: (proximal body, distal body)}`` (link names);
            default: found in the kinematic tree (:func:`retempo.robot.find_roles`).
        rest_pose: [rad] over ``joint_names``, or ``{joint: value}`` (others 0);
            default 0. Clipped into the limits; also the model's ``"home"`` keyframe.
        package_dirs: ``{package: directory}`` for ``package://`` mesh paths.
        package_path: Directories holding packages (ROS style: ``<dir>/<package>``),
            searched for ``package://`` mesh paths after ``package_dirs``.
        default_velocity: [rad/s] for joints whose ``<limit>`` has no positive
            velocity; ``None`` (default) makes that an error.
        floating_base, floor, armature: see :func:`build_mujoco_model`.

    Joint order is file order, skipping fixed and mimic joints. Limits are the
    URDF's values unchanged (``lower``/``upper`` in rad, or m for prismatic
    joints; ``velocity`` in rad/s or m/s). Continuous joints get ``±inf``.

    Raises:
        RetempoError: for anything wrong in the file, starting with ``file:line:``
            (see :func:`parse_urdf`), including MuJoCo's own errors and refused
            mesh paths.
    """
    urdf = parse_urdf(path)
    joints = urdf.actuated
    if not joints:
        raise RetempoError(
            f"{urdf.at(urdf.tree.getroot())}: no revolute, continuous or prismatic joints"
        )
    names = [j.name for j in joints]
    limits = _limits(urdf, joints, default_velocity)
    rest = _rest(urdf, names, limits, rest_pose)
    stats: dict[str, Any] = {}
    with mujoco_warnings(urdf.path):
        model = build_mujoco_model(
            urdf,
            package_dirs=package_dirs,
            package_path=package_path,
            floating_base=floating_base,
            floor=floor,
            armature=armature,
            home=dict(zip(names, (float(v) for v in rest), strict=True)),
            stats=stats,
        )
    info: dict[str, Any] = {
        "source": str(urdf.path),
        "urdf_name": urdf.name,
        "root_link": urdf.root_link,
        "mimic": dict(urdf.mimic),
        "effort": {j.name: j.effort for j in joints},
        "floating_base": floating_base and urdf.root_link != "world",
        "home_keyframe": "home",
        "package_dirs": {str(k): str(v) for k, v in (package_dirs or {}).items()},
        "limits_from": f"the URDF's <limit> elements ({urdf.path.name})",
        "control_rate_from": (
            "retempo's default; a URDF states none" if control_rate is None else "given"
        ),
        **stats,
    }
    if upper_body is None or segments is None:
        found_upper, found_segments, info["roles"] = default_roles(model, names, urdf.name)
        upper_body = found_upper if upper_body is None else upper_body
        segments = found_segments if segments is None else segments
    info.update(metadata or {})
    try:
        return Robot(
            name or urdf.name,
            names,
            limits,
            upper_body=upper_body,
            control_rate=DEFAULT_CONTROL_RATE if control_rate is None else control_rate,
            segments=segments,
            rest_pose=rest,
            model_factory=lambda: model,
            metadata=info,
        )
    except RetempoError as exc:
        raise RetempoError(f"{urdf.path}: {exc}") from None


@hookimpl
def register_robot_loaders(register: Any) -> None:
    """``.urdf`` files, by path through :func:`retempo.load_robot`."""
    register(".urdf", load_urdf)
