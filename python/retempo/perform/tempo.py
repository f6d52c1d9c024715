"""How the :class:`Performer` follows the heard beats: the tempo trend of the
last intervals, the predicted beat times, and the clock that maps heard time
to the plan's time. :class:`Tempo` is a mixin of :class:`Performer`."""

from __future__ import annotations

import math

import numpy as np

from .._validate import FloatArray
from ..errors import RetempoError

_STEP = 0.12  # relative interval change taken as a tempo change
_TREND = 4  # intervals used for the tempo trend
_JUMP, _JUMP_S = 4.0, 1.0  # a command this far ahead of the clock [intervals, s] is clamped


class Tempo:
    """Beat tracking (mixed into :class:`Performer`, whose state it uses)."""

    def _intervals(self, n: int) -> FloatArray:
        """The next ``n`` beat intervals [s] predicted from the heard ones."""
        # The intervals since the last tempo change, at most _TREND of them.
        first = max(self._since, len(self._heard) - 1 - _TREND)
        h = self._heard[first:]
        # A handful of values: plain floats beat array calls here.
        d = [b - a for a, b in zip(h[:-1], h[1:], strict=True)]
        if not d:
            return np.full(n, self._source_interval)
        if len(d) == 1:
            return np.full(n, d[0])
        # Least-squares line through (k, d[k]), in closed form.
        m = len(d)
        c = (m - 1) / 2.0
        mean = sum(d) / m
        slope = sum((k - c) * (x - mean) for k, x in enumerate(d)) / sum(
            (k - c) ** 2 for k in range(m)
        )
        lo, hi = 0.5 * d[-1], 2.0 * d[-1]
        return np.array([min(max(mean + slope * (m - c + i), lo), hi) for i in range(n)])

    def _observe(self, t: float) -> float | None:
        """Record a heard beat; return the time it was predicted at, if any."""
        predicted = None
        if len(self._heard) >= 2:
            expect = self._heard[-1] + float(self._intervals(1)[0])
            predicted = expect
            last = self._heard[-1]
            if abs((t - last) - (expect - last)) > _STEP * (expect - last):
                self._since = len(self._heard) - 1  # the new interval starts the estimate
        self._heard.append(t)
        return predicted

    # ------------------------------------------------------------------- plans

    def _target_times(self, last_beat: int) -> tuple[FloatArray, FloatArray]:
        """Target times [s] of motion beats 0..last_beat: heard, then predicted."""
        # motion beat k is heard beat k + count_in
        heard = np.array(self._heard[self.count_in :])
        n_more = last_beat + 1 - heard.size
        if n_more <= 0:
            return heard[: last_beat + 1], np.zeros(0)
        pred = heard[-1] + np.cumsum(self._intervals(n_more))
        return np.concatenate([heard, pred]), pred

    def _clock(self, t: float) -> float:
        """The time a command at ``t`` is evaluated at, advancing the clock
        re-plans start from. Before the first beat nothing is planned: the
        clock stays. A command more than ``max(1 s, 4 predicted intervals)``
        ahead of the clock while dancing is a clock error: it is clamped to
        the clock (the robot is told to stay where it is), with a warning."""
        t = float(t)
        if not math.isfinite(t):
            raise RetempoError(f"t: command time must be finite, got {t!r}")
        if t <= self._now:
            return t
        if not self._heard:
            self._early = max(self._early, t)
            return t
        ref = max(self._now, self._heard[-1])
        # (the interval is only predicted for a step of more than _JUMP_S)
        if (
            not self._stopped
            and t > ref + _JUMP_S
            and t > ref + (jump := max(_JUMP_S, _JUMP * float(self._intervals(1)[0])))
        ):
            if not self._clamped:
                self.log.append(
                    {
                        "kind": "adjustment",
                        "action": "clamped command",
                        "time": t,
                        "clock": ref,
                        "detail": f"command({t:.6g}) is {t - ref:.3g} s ahead of the clock "
                        f"({ref:.6g} s); evaluated at the clock",
                    }
                )
            self._clamped = True
            self._warn(
                "clock jump",
                f"performer: command({t:.6g}) is {t - ref:.3g} s ahead of the performance "
                f"clock ({ref:.6g} s, more than {jump:.3g} s): clamped to the clock; the "
                "performance goes on with the next beats",
            )
            return ref
        self._clamped = False
        self._now = t
        if self._stop_at is not None and t >= self._stop_at and not self._stopped:
            self._maybe_stop(t)
        return t
