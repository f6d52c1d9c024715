"""The built-in robot loaders: MJCF files (``.xml`` and ``.mjcf``)."""

from __future__ import annotations

from typing import Any

from ..hookspecs import hookimpl
from ..robot import load_mjcf


@hookimpl
def register_robot_loaders(register: Any) -> None:
    """MJCF files, built in: ``.xml`` and ``.mjcf``."""
    register(".xml", load_mjcf)
    register(".mjcf", load_mjcf)
