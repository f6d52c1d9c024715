"""How much of a dance a scaled result keeps, measured on its samples: the
measures :func:`retempo.compare` prints for every method (issue "keep the
dance"). Each takes sampled positions ``(frames, joints)`` [rad]."""

from __future__ import annotations

import numpy as np

from .._validate import FloatArray

__all__ = ["keypose_errors", "plateau", "range_kept"]

MOVING = float(np.radians(10.0))
"""A joint "moves" in a dance when its 5-95 % range is at least this [rad]."""


def range_kept(q: FloatArray, reference: FloatArray, moving: float = MOVING) -> float:
    """Median over the joints that move in ``reference`` (5-95 % range at
    least ``moving`` [rad]) of the 5-95 % range of ``q`` over that of
    ``reference``; NaN when no joint moves. Percentiles, not extremes, so
    that one spike does not count as range."""

    def span(x: FloatArray) -> FloatArray:
        lo, hi = np.percentile(x, [5.0, 95.0], axis=0)
        return np.asarray(hi - lo, dtype=float)

    ref = span(reference)
    moves = ref >= moving
    if not np.any(moves):
        return float("nan")
    return float(np.median(span(q)[moves] / ref[moves]))


def plateau(q: FloatArray, rate: float, velocity: FloatArray, share: float = 0.01) -> float:
    """The longest time [s] one joint's speed (finite differences at
    ``rate`` [Hz]) stays within ``share`` of its limit ``velocity``
    [rad/s], above or below: the constant-velocity plateaus of a method
    that saturates at the limit."""
    if q.shape[0] < 2:
        return 0.0
    v = np.abs(np.diff(q, axis=0)) * rate
    vmax = np.asarray(velocity, dtype=float)
    near = np.abs(v - vmax) <= share * vmax
    longest = 0
    for col in near.T:
        # Run lengths of True: the gaps between the edges of each run.
        edges = np.flatnonzero(np.diff(np.concatenate([[0], col.astype(np.int8), [0]])))
        if edges.size:
            longest = max(longest, int(np.max(edges[1::2] - edges[::2])))
    return longest / rate


def keypose_errors(at: FloatArray, target: FloatArray) -> FloatArray:
    """Per keypose, the largest posture error over the joints [deg] between
    the output ``at`` and the original ``target``, both ``(keyposes, joints)``."""
    return np.degrees(np.abs(at - target).max(axis=1)) if at.size else np.empty(0)
