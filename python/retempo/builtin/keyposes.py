"""The built-in keypose detectors: ``manual``, ``speed-minima`` and ``variance-
minima``."""

from __future__ import annotations

from collections.abc import Callable

from ..hookspecs import hookimpl
from ..keyposes import manual, speed_minima, variance_minima


@hookimpl
def register_keypose_detectors(register: Callable[..., None]) -> None:
    register("manual", manual)
    register("speed-minima", speed_minima)
    register("variance-minima", variance_minima)
