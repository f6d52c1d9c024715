"""Linear interpolation of sampled rows, shared across the package."""

from __future__ import annotations

from typing import Any

import numpy as np

from ._validate import FloatArray

__all__ = ["interp_row", "interp_rows"]


def interp_rows(x: Any, xp: FloatArray, fp: FloatArray) -> FloatArray:
    """``np.interp`` (held at the ends) of every column of ``fp``, whose
    rows (of any shape) are samples at the increasing ``xp``, at ``x``."""
    x = np.clip(np.asarray(x, dtype=float), xp[0], xp[-1])
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, max(xp.size - 2, 0))
    if xp.size == 1:
        return np.repeat(fp[:1], x.size, axis=0)
    t = ((x - xp[i]) / (xp[i + 1] - xp[i])).reshape((-1,) + (1,) * (fp.ndim - 1))
    return fp[i] + t * (fp[i + 1] - fp[i])


def interp_row(times: FloatArray, values: FloatArray, t: float) -> FloatArray:
    """Linear interpolation of (frames, joints) ``values`` at ``t``, held at the ends."""
    if times.shape[0] == 1 or t <= times[0]:
        return values[0].copy()
    if t >= times[-1]:
        return values[-1].copy()
    i = int(np.searchsorted(times, t, side="right")) - 1
    u = (t - times[i]) / (times[i + 1] - times[i])
    return (1.0 - u) * values[i] + u * values[i + 1]
