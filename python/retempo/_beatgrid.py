"""The beat grid: seconds to beats and back (see :class:`BeatGrid`).

Kept apart from :mod:`retempo.beats` (the beat sources) so that the modules
the sources use (audio tracking, motion analysis) can depend on the grid
without depending on the sources.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import _core
from ._validate import (
    FloatArray,
    as_float_array,
    check_finite,
    check_increasing,
    finite_scalar,
    positive_scalar,
)
from .errors import RetempoError

__all__ = ["BeatGrid"]


def _validated_times(times: Any, name: str = "times") -> FloatArray:
    t = as_float_array(name, times, 1)
    if t.shape[0] < 2:
        raise RetempoError(f"{name}: a beat grid needs at least 2 beats, got {t.shape[0]}")
    check_finite(name, t)
    check_increasing(name, t, "beat times must be strictly increasing")
    return t


def _scalar_or_array(arr: FloatArray, was_scalar: bool) -> Any:
    return float(arr.reshape(-1)[0]) if was_scalar else arr


def _values(name: str, x: Any) -> tuple[FloatArray, bool]:
    scalar = np.ndim(x) == 0
    arr = as_float_array(name, x, tuple(range(8)))
    check_finite(name, arr)
    return arr, scalar


class BeatGrid:
    """Beat times in [s] and the map between seconds and beats.

    Args:
        times: Beat times in [s], strictly increasing, finite, at least 2.

    The map is the C2 time warp that :func:`retempo.scale` plays a target
    grid with: beat ``i`` is at ``times[i]`` exactly, and between beats the
    tempo changes smoothly (a quintic per beat interval, linear where the
    tempo is constant). So a keypose at a fractional beat of the target
    grid is where ``to_time`` puts it, to round-off. Where the tempo changes
    so abruptly that no such warp increases, the map is piecewise linear
    between the beats instead. Beyond the first and last beat the map
    continues linearly with the end tempo, so every time has a beat
    parameter and ``to_time(to_beats(t)) == t`` everywhere (up to rounding).
    """

    __slots__ = ("_t", "_warp")

    def __init__(self, times: Any) -> None:
        t = _validated_times(times).copy()
        t.setflags(write=False)
        self._t = t
        try:
            self._warp: _core.TimeWarp | None = _core.TimeWarp(t)
        except RetempoError:
            self._warp = None

    def __reduce__(self) -> tuple[Any, ...]:
        return (BeatGrid, (np.array(self._t),))

    @property
    def smooth(self) -> bool:
        """Whether the map is the C2 warp (False: piecewise linear, the tempo
        changing too abruptly somewhere for an increasing C2 warp)."""
        return self._warp is not None

    @classmethod
    def from_bpm(
        cls,
        bpm: float,
        *,
        start: float = 0.0,
        count: int | None = None,
        duration: float | None = None,
    ) -> BeatGrid:
        """A constant tempo of ``bpm`` beats per minute, first beat at ``start`` [s].

        Give exactly one of ``count`` (number of beats, >= 2) or ``duration``
        [s] (all beats in ``[start, start + duration]``, at least 2).
        """
        rate = positive_scalar("bpm", bpm)
        t0 = finite_scalar("start", start)
        if (count is None) == (duration is None):
            raise RetempoError("from_bpm: give exactly one of count= (beats) or duration= [s]")
        period = 60.0 / rate
        if count is not None:
            if isinstance(count, bool) or not isinstance(count, (int, np.integer)):
                raise RetempoError(f"count: must be an integer, got {count!r}")
            n = int(count)
            if n < 2:
                raise RetempoError(f"count: a beat grid needs at least 2 beats, got {n}")
        else:
            d = positive_scalar("duration", duration)
            n = int(math.floor(d / period + 1e-9)) + 1
            if n < 2:
                raise RetempoError(
                    f"duration: {d:g} s holds only one beat at {rate:g} BPM; need at least 2"
                )
        if n > 10_000_000:
            raise RetempoError(f"count: {n} beats is too many")
        return cls(t0 + period * np.arange(n, dtype=float))

    @property
    def times(self) -> FloatArray:
        """Beat times in [s] (read-only)."""
        return self._t

    @property
    def n_beats(self) -> int:
        return int(self._t.shape[0])

    @property
    def intervals(self) -> FloatArray:
        """Durations between consecutive beats in [s], shape ``(n_beats - 1,)``."""
        return np.diff(self._t)

    @property
    def start(self) -> float:
        """Time of the first beat [s]."""
        return float(self._t[0])

    @property
    def duration(self) -> float:
        """Time from the first to the last beat [s]."""
        return float(self._t[-1] - self._t[0])

    def __len__(self) -> int:
        return self.n_beats

    def _segment(self, x: FloatArray, ref: FloatArray) -> Any:
        # Clipping the segment index makes the first/last interval extend linearly.
        return np.clip(np.searchsorted(ref, x, side="right") - 1, 0, self.n_beats - 2)

    def to_beats(self, t: Any) -> Any:
        """Beat parameter of time(s) ``t`` [s]: a float for a scalar, else an array
        of ``t``'s shape."""
        arr, scalar = _values("t", t)
        if self._warp is not None:
            flat = self._warp.evaluate(np.ascontiguousarray(arr.reshape(-1), dtype=float), 0)
            return _scalar_or_array(flat.reshape(arr.shape), scalar)
        i = self._segment(arr, self._t)
        t0 = self._t[i]
        u = i + (arr - t0) / (self._t[i + 1] - t0)
        return _scalar_or_array(np.asarray(u, dtype=float), scalar)

    def to_time(self, u: Any) -> Any:
        """Time [s] of beat parameter(s) ``u``; a float for a scalar, else an array."""
        arr, scalar = _values("u", u)
        if self._warp is not None:
            flat = self._warp.inverse(np.ascontiguousarray(arr.reshape(-1), dtype=float))
            return _scalar_or_array(flat.reshape(arr.shape), scalar)
        i = np.clip(np.floor(arr).astype(np.int64), 0, self.n_beats - 2)
        t0 = self._t[i]
        t = t0 + (arr - i) * (self._t[i + 1] - t0)
        return _scalar_or_array(np.asarray(t, dtype=float), scalar)

    def bpm(self, u: Any = None) -> Any:
        """Tempo in beats per minute of the beat interval containing ``u``.

        Without ``u``, the mean tempo over the grid.
        """
        if u is None:
            return 60.0 * (self.n_beats - 1) / self.duration
        arr, scalar = _values("u", u)
        i = np.clip(np.floor(arr).astype(np.int64), 0, self.n_beats - 2)
        rate = 60.0 / (self._t[i + 1] - self._t[i])
        return _scalar_or_array(np.asarray(rate, dtype=float), scalar)

    def scaled(self, speed: float) -> BeatGrid:
        """The grid played ``speed`` times faster: every interval divided by
        ``speed``, first beat time kept."""
        s = positive_scalar("speed", speed)
        return BeatGrid(self._t[0] + (self._t - self._t[0]) / s)

    def shifted(self, offset: float) -> BeatGrid:
        """The grid moved by ``offset`` [s]."""
        return BeatGrid(self._t + finite_scalar("offset", offset))

    def allclose(self, other: BeatGrid, *, atol: float = 1e-9) -> bool:
        """Same number of beats, times equal within ``atol`` [s]."""
        return (
            isinstance(other, BeatGrid)
            and other.n_beats == self.n_beats
            and bool(np.allclose(self._t, other._t, rtol=0.0, atol=atol))
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BeatGrid):
            return NotImplemented
        return self._t.shape == other._t.shape and bool(np.array_equal(self._t, other._t))

    def __hash__(self) -> int:
        return hash(self._t.tobytes())

    def __repr__(self) -> str:
        return (
            f"BeatGrid(n_beats={self.n_beats}, start={self.start:g} s, "
            f"duration={self.duration:g} s, bpm={self.bpm():.4g})"
        )


# --------------------------------------------------------------------------- sources


# Documented, pickled and shown as retempo.beats.BeatGrid, where users import it.
BeatGrid.__module__ = "retempo.beats"
