"""Argument checks shared by the public API: clear messages naming the argument
and the first offending index, raised before anything reaches the core."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import RetempoError

FloatArray = NDArray[np.float64]


def as_float_array(name: str, value: Any, ndim: int | tuple[int, ...]) -> FloatArray:
    """`value` as a C-contiguous float64 array with one of the allowed ``ndim``."""
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RetempoError(f"{name}: cannot be read as an array of numbers ({exc})") from None
    allowed = (ndim,) if isinstance(ndim, int) else ndim
    if arr.ndim not in allowed:
        want = " or ".join(f"{d}-D" for d in allowed)
        raise RetempoError(f"{name}: expected a {want} array, got shape {arr.shape}")
    return arr


def check_finite(name: str, arr: FloatArray) -> None:
    # A finite sum proves every element finite without a mask as large as
    # the array; an overflowing sum of finite values takes the exact path.
    if np.isfinite(np.sum(arr)):
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.argwhere(bad)[0]
        where = ", ".join(str(int(i)) for i in idx)
        raise RetempoError(f"{name}[{where}] is not finite ({arr[tuple(idx)]})")


def check_increasing(name: str, t: FloatArray, what: str = "") -> None:
    """A :class:`RetempoError` naming the first element of the finite 1-D
    ``t`` not after the one before (``what`` is added to the message)."""
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise RetempoError(
            f"{name}[{i}] = {float(t[i])!r} is not after {name}[{i - 1}] = {float(t[i - 1])!r}"
            + (f"; {what}" if what else "")
        )


def int_at_least(name: str, value: Any, low: int) -> int:
    """``value`` as an int, which must be an integer (not a bool) >= ``low``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise RetempoError(f"{name}: must be an integer >= {low}, got {value!r}")
    return int(value)


def int_in_range(name: str, value: Any, low: int, high: int) -> int:
    """``value`` as an int, which must be an integer (not a bool) in [low, high]."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise RetempoError(f"{name}: must be an integer in [{low}, {high}], got {value!r}")
    if not low <= int(value) <= high:
        raise RetempoError(f"{name}: must be in [{low}, {high}], got {value}")
    return int(value)


def positive_scalar(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise RetempoError(f"{name}: must be a number, got {value!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise RetempoError(f"{name}: must be > 0 and finite, got {value!r}")
    return v


def finite_scalar(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise RetempoError(f"{name}: must be a number, got {value!r}") from None
    if not np.isfinite(v):
        raise RetempoError(f"{name}: must be finite, got {value!r}")
    return v


def derivative_order(nu: Any, highest: int = 3) -> int:
    if isinstance(nu, bool) or not isinstance(nu, (int, np.integer)) or not 0 <= nu <= highest:
        raise RetempoError(f"nu: must be an integer in 0..{highest}, got {nu!r}")
    return int(nu)
