"""Modules that moved when the functions of the same name stopped shadowing
them: importing an old path fails with a message that names the new one."""

from __future__ import annotations

import importlib.abc
import sys
from typing import Any

MOVED = {
    "retempo.scale": "retempo.scaling",
    "retempo.retarget": "retempo.retargeting",
    "retempo.robots": "retempo.robot",
    "retempo.render": "retempo.physics.rendering",
    "retempo.sim": "retempo.physics.simulation",
    "retempo.compare": "retempo.scaling.compare",
    "retempo.baselines": "retempo.scaling.baselines",
}


class MovedModules(importlib.abc.MetaPathFinder):
    """Consulted only after every other finder failed (it is appended last)."""

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        function = fullname.rpartition(".")[2]
        hint = (
            f"; `{fullname}` is the function"
            if function in ("scale", "retarget", "robots", "render")
            else ""
        )
        raise ModuleNotFoundError(
            f"No module named {fullname!r}: it is now {new!r}{hint}", name=fullname
        )


def install() -> None:
    if not any(isinstance(f, MovedModules) for f in sys.meta_path):
        sys.meta_path.append(MovedModules())
