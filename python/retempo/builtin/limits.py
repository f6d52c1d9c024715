"""The built-in limit policies: ``model``, ``margin`` and ``override``."""

from __future__ import annotations

from typing import Any

from ..hookspecs import hookimpl
from ..limits import margin_policy, model_policy, override_policy


@hookimpl
def register_limit_policies(register: Any) -> None:
    register("model", model_policy)
    register("margin", margin_policy)
    register("override", override_policy)
