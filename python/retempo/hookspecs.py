"""Hook specifications of retempo's plugin system (pluggy project ``"retempo"``).

A plugin is a module (or object) with functions marked ``@retempo.hookimpl``
and is found through the ``retempo`` entry-point group::

    [project.entry-points.retempo]
    hrp2 = "retempo_hrp2"

Every hook receives a ``register`` callback, as in simonw/llm's
``register_models(register)``; call it once per thing you provide.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

hookspec = pluggy.HookspecMarker("retempo")
hookimpl = pluggy.HookimplMarker("retempo")

Register = Callable[..., None]


@hookspec
def register_robots(register: Register) -> None:
    """Provide robots: ``register(name, factory)``, where ``factory(**options)``
    returns a :class:`retempo.Robot`."""


@hookspec
def register_robot_loaders(register: Register) -> None:
    """Provide robot file loaders: ``register(suffix, loader)``, where
    ``suffix`` is a file name ending such as ``".urdf"`` (lower case, with
    the dot) and ``loader(path, **options)`` returns a :class:`retempo.Robot`.
    :func:`retempo.load_robot` picks the loader by the file's suffix."""


@hookspec
def register_limit_policies(register: Register) -> None:
    """Provide limit policies: ``register(name, policy)``, where
    ``policy(robot, **options)`` returns a :class:`retempo.JointLimits`."""


@hookspec
def register_keypose_detectors(register: Register) -> None:
    """Provide keypose detectors: ``register(name, detector)``, where
    ``detector(data, **options)`` returns a :class:`retempo.Keyposes`."""


@hookspec
def register_beat_sources(register: Register) -> None:
    """Provide beat sources: ``register(name, source)``, where
    ``source(*args, **options)`` returns a :class:`retempo.BeatGrid`."""


KINDS: dict[str, Any] = {
    "robots": register_robots,
    "robot_loaders": register_robot_loaders,
    "limit_policies": register_limit_policies,
    "keypose_detectors": register_keypose_detectors,
    "beat_sources": register_beat_sources,
}
