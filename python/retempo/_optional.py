"""Optional dependencies, imported when first needed with an install hint."""

from __future__ import annotations

from typing import Any

from .errors import RetempoError

__all__ = ["import_mujoco"]


def import_mujoco() -> Any:
    """The ``mujoco`` module, or a :class:`RetempoError` saying how to install it."""
    try:
        import mujoco
    except ImportError:  # pragma: no cover - depends on the environment
        raise RetempoError(
            "MuJoCo is not installed: pip install 'retempo[sim]' (or 'mujoco>=3.1')"
        ) from None
    return mujoco
