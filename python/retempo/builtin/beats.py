"""The built-in beat sources: ``bpm``, ``file``, ``motion`` and ``audio``."""

from __future__ import annotations

from collections.abc import Callable

from ..beats import from_audio, from_bpm, from_file, from_motion
from ..hookspecs import hookimpl


@hookimpl
def register_beat_sources(register: Callable[..., None]) -> None:
    register("bpm", from_bpm)
    register("file", from_file)
    register("motion", from_motion)
    register("audio", from_audio)
