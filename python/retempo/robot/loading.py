"""Finding a robot: by name from the plugins' registrations, or by path through
the loader registered for its suffix."""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import RetempoError

if TYPE_CHECKING:
    pass

from .model import Robot


def robots() -> list[str]:
    """Names of the installed robots, sorted."""
    from .. import plugins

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


def load_robot(
    name_or_path: str | os.PathLike[str] | Robot,
    *,
    spec: str | os.PathLike[str] | None = None,
    **options: Any,
) -> Robot:
    """A robot by registered name (see :func:`robots`) or from a file.

    Args:
        name_or_path: A robot name (``"hrp2"``, ``"jvrc1"``, ...), a ``.urdf``
            path (needs the ``retempo-urdf`` plugin), an MJCF ``.xml`` path, or
            a :class:`Robot` (returned as is, or with ``spec`` applied).
        spec: A TOML robot spec file whose overrides (segments, torso, upper
            body, rest pose, limits, control rate) are applied to the robot;
            see :mod:`retempo.robot.spec`.
        **options: Passed to the robot factory or file loader.
    """
    robot = _load_robot(name_or_path, options)
    if spec is None:
        return robot
    from .spec import apply_spec

    return apply_spec(robot, spec)


def _load_robot(name_or_path: str | os.PathLike[str] | Robot, options: dict[str, Any]) -> Robot:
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
        from .. import plugins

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

    from .. import plugins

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
