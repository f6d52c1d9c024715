"""Hook specifications of retempo's plugin system (pluggy project ``"retempo"``).

A plugin is a module (or object) with functions marked ``@retempo.hookimpl``
and is found through the ``retempo`` entry-point group::

    [project.entry-points.retempo]
    hrp2 = "retempo_hrp2"

Every hook receives a ``register`` callback, as in simonw/llm's
``register_models(register)``; call it once per thing you provide.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import pluggy

if TYPE_CHECKING:
    from .beats import BeatGrid
    from .keyposes import Keyposes
    from .limits import JointLimits
    from .robot import Robot

hookspec = pluggy.HookspecMarker("retempo")
hookimpl = pluggy.HookimplMarker("retempo")

Register = Callable[..., None]


# What each kind registers, as typed call signatures (checked by a type
# checker; the registry checks the returned type at run time).
class RobotFactory(Protocol):
    def __call__(self, **options: Any) -> Robot: ...


class RobotLoader(Protocol):
    def __call__(self, path: str | os.PathLike[str], **options: Any) -> Robot: ...


class LimitPolicy(Protocol):
    def __call__(self, robot: Robot, **options: Any) -> JointLimits: ...


class KeyposeDetector(Protocol):
    def __call__(self, data: Any, *, beats: BeatGrid | None = None, **options: Any) -> Keyposes: ...


class BeatSource(Protocol):
    def __call__(self, *args: Any, **options: Any) -> BeatGrid: ...


@hookspec
def register_robots(register: Register) -> None:
    """Provide robots: ``register(name, factory)``, where ``factory(**options)``
    returns a :class:`retempo.Robot` (:class:`RobotFactory`)."""


@hookspec
def register_robot_loaders(register: Register) -> None:
    """Provide robot file loaders: ``register(suffix, loader)``, where
    ``suffix`` is a file name ending such as ``".urdf"`` (lower case, with
    the dot) and ``loader(path, **options)`` returns a :class:`retempo.Robot`
    (:class:`RobotLoader`). :func:`retempo.load_robot` picks the loader by
    the file's suffix."""


@hookspec
def register_limit_policies(register: Register) -> None:
    """Provide limit policies: ``register(name, policy)``, where
    ``policy(robot, **options)`` returns a :class:`retempo.JointLimits`
    (:class:`LimitPolicy`); ``scale(limit_policy=name)`` and ``retempo scale
    --limit-policy name`` use it."""


@hookspec
def register_keypose_detectors(register: Register) -> None:
    """Provide keypose detectors: ``register(name, detector)``, where
    ``detector(data, beats=grid, **options)`` returns a
    :class:`retempo.Keyposes` (:class:`KeyposeDetector`); ``data`` is
    ``(values, frame_times)`` for one motion. ``scale(keypose_detector=name)``
    and ``retempo scale --keyposes name`` use it."""


@hookspec
def register_beat_sources(register: Register) -> None:
    """Provide beat sources: ``register(name, source)``, where
    ``source(*args, **options)`` returns a :class:`retempo.BeatGrid`
    (:class:`BeatSource`); ``retempo scale --beats-from name`` calls it with
    the motion."""


KINDS: dict[str, Any] = {
    "robots": register_robots,
    "robot_loaders": register_robot_loaders,
    "limit_policies": register_limit_policies,
    "keypose_detectors": register_keypose_detectors,
    "beat_sources": register_beat_sources,
}
