"""The :class:`Performer`'s plans: kernel runs over a window of beats, their
degradation when no weighting meets the limits, and the continuous-time checks
of the transitions between plans. :class:`Planning` is a mixin of
:class:`Performer`: it reads the performer's limits, beats and log."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import _core
from .._validate import FloatArray
from ..errors import RetempoError
from ..scaling.decomposition import segment_boundaries
from .pieces import Blend, PlanPiece, Squeezed, slack

AGREE = 1e-9  # plans this close (rad, share of the limits) need no transition check
POS_MARGIN = 1e-6  # position margin [share of the range] of plans that relax it


class Planning:
    """Plans and their checks (mixed into :class:`Performer`, whose state they use)."""

    def _make_plan(
        self,
        b: int,
        margin: float,
        complete: bool = False,
        lam: float = 1.0,
        old_times: FloatArray | None = None,
        now: float | None = None,
    ) -> tuple[PlanPiece, FloatArray, bool] | None:
        """The kernel's plan for motion beat ``b`` at ``margin``: ``(piece,
        predicted beat times, feasible)``, or None when the kernel fails or
        the window is too short. With ``complete`` the plan keeps ``margin``
        of the velocity and acceleration limits only (positions need none
        for transitions, see :meth:`_transition_ok`; they keep
        ``POS_MARGIN`` of the range) and an infeasible plan is finished
        (every segment searched). With ``lam < 1`` the target times are
        ``old_times + lam (heard and predicted - old_times)`` (and later
        ones follow the heard tempo from there). With ``now`` [s] the plan
        starts early enough to cover it: a transition at ``now`` evaluates
        the plan only where the kernel has verified it."""
        lo, hi = self._u_range
        u0 = max(lo, float(b) - 0.5)
        u1 = min(hi, float(b + self.lookahead_beats + 1))
        if u1 - u0 < 0.5:
            return None
        times, pred = self._target_times(int(math.ceil(u1 - 1e-9)) + 2)
        if lam < 1.0 and old_times is not None:
            k = min(times.size, old_times.size)
            eased = times.copy()
            eased[:k] = old_times[:k] + lam * (times[:k] - old_times[:k])
            eased[k:] += eased[k - 1] - times[k - 1]
            pred = eased[times.size - pred.size :]
            times = eased
        if now is not None and times.size > 1:
            # Eased beats may put b - 1/2 after now (a quarter beat spare
            # for the warp's curvature between beats).
            u_now = float(np.interp(now, times, np.arange(times.size, dtype=float)))
            u0 = max(lo, min(u0, u_now - 0.25))
        full = times
        shift = 0
        if self._period is not None:
            # A later pass of a looped take plays the hierarchy's second period.
            p = self._period
            shift = max(0, math.floor((u0 - lo - p) / p)) * p
            times = times[shift:]
        h0, h1 = u0 - shift, u1 - shift
        bounds = segment_boundaries(h0, h1, self._blend, self._per_beat)
        layers, origin, ref, ref_origin = self._window(h0, h1)
        limits, kernel_margin = self._core_limits, margin
        if complete:
            # The kernel applies one margin to every limit: the velocity and
            # acceleration limits passed carry the plan's margin instead.
            kernel_margin = POS_MARGIN
            limits = self._kept_rates.get(margin)
            if limits is None:
                keep = (1.0 - margin) / (1.0 - POS_MARGIN)
                limits = self._kept_rates[margin] = self._core_limits.scaled_rates(keep)
        try:
            scaled = _core.scale_layers(
                layers,
                origin,
                self._spacing / self._per_interval[0],
                ref,
                ref_origin,
                self._ref_spacing,
                limits,
                bounds,
                np.ascontiguousarray(times),
                rate=self.rate,
                oversample=self._oversample,
                margin=kernel_margin,
                blend=self._blend,
                # An infeasible plan is degraded from its complete search.
                fail_fast=not complete,
                # Plans need the exact verdict, not exact maxima.
                exact_maxima=False,
            )
        except RetempoError as exc:
            self.log.append(
                {"kind": "adjustment", "action": "plan failed", "beat": b, "detail": str(exc)}
            )
            return None
        if not scaled.feasible and not complete:
            self.log.append(
                {
                    "kind": "adjustment",
                    "action": "plan infeasible",
                    "beat": b,
                    "detail": f"no weighting meets the limits over beats {u0:g}-{u1:g} "
                    f"with margin {margin:g}",
                }
            )
        span = scaled.beat_times(np.array([h0, h1]))
        piece = PlanPiece(scaled, float(span[0]), float(span[1]), shift)
        piece.times = full
        return piece, pred, scaled.feasible

    def _degrade(self, plan: PlanPiece, margin: float) -> tuple[Any, list[dict[str, Any]]]:
        """An infeasible kernel result (the segments it could not fix are at
        detail level 0) made to keep the limits: each joint that still
        exceeds them is drawn toward a centre pose ``c`` (the middle of its
        range over the plan, kept inside the limits) by ``c + beta (theta -
        c)``, with ``beta`` from the measured extremes (with the overshoot
        bound between samples) so that velocity and acceleration stay within
        ``(1 - margin)`` of the limits and positions within the range.
        Returns the piece and one record per drawn joint."""
        h = 1.0 / (self.rate * self._check)
        n = max(3, int(math.ceil((plan.end - plan.start) / h)) + 1)
        g = plan.upto(np.linspace(plan.start, plan.end, n), self._orders)
        q, eq = g[0], slack(g[0])
        q_min, q_max = np.min(q - eq, axis=0), np.max(q + eq, axis=0)
        beta = np.ones(q.shape[1])
        kinds: list[list[str]] = [[] for _ in range(q.shape[1])]
        lo, hi = self._lo_b + self._pos_room, self._hi_b - self._pos_room
        c = np.clip(0.5 * (q_min + q_max), self._lo_b + self._inner, self._hi_b - self._inner)
        with np.errstate(divide="ignore", invalid="ignore"):
            for bad, room, reach in (
                (q_min < lo, c - lo, c - q_min),
                (q_max > hi, hi - c, q_max - c),
            ):
                b = np.where(bad, room / reach, 1.0)
                for j in np.flatnonzero(b < beta):
                    kinds[j].append("position")
                beta = np.minimum(beta, b)
            rates = [(np.max(np.abs(g[1]) + slack(g[1]), axis=0), self._vel, "velocity")]
            if self._acc is not None:
                rates.append(
                    (np.max(np.abs(g[2]) + slack(g[2]), axis=0), self._acc, "acceleration")
                )
            for peak, limit, kind in rates:
                b = np.where(peak > (1.0 - margin) * limit, (1.0 - margin) * limit / peak, 1.0)
                for j in np.flatnonzero(b < 1.0):
                    kinds[j].append(kind)
                beta = np.minimum(beta, b)
        beta = np.clip(np.nan_to_num(beta, nan=0.0), 0.0, 1.0)
        drawn = np.flatnonzero(beta < 1.0)
        records = [
            {"joint": self.scaled_joints[j], "beta": float(beta[j]), "centre": float(c[j]),
             "limits": kinds[j]}
            for j in drawn
        ]  # fmt: skip
        if not drawn.size:
            return plan, records
        return Squeezed(plan, np.where(beta < 1.0, c, 0.0), beta), records

    def _window(self, u0: float, u1: float) -> tuple[list[FloatArray], float, FloatArray, float]:
        """The coefficient rows of the layers and the reference that cover
        beats [u0, u1] with a few beats to spare (transitions evaluate a plan
        a little past its end), so that a re-plan costs the same however long
        the dance is. Returns ``(layers, origin, reference, reference origin)``."""
        h = self._spacing
        n0 = (self._layers[0].shape[0] - 3) // self._per_interval[0]
        # In knot intervals of layer 0.
        first = max(0, math.floor((u0 - self._origin) / h) - 2)
        last = min(n0, math.ceil((u1 - self._origin) / h) + 3)
        origin = self._origin + first * h
        per = zip(self._per_interval, self._layers, strict=True)
        layers = [c[first * p : last * p + 3] for p, c in per]
        r0 = round((origin - self._ref_origin) / self._ref_spacing)
        rows = round((last - first) * h / self._ref_spacing) + 3
        ref = self._ref[max(0, r0) : max(0, r0) + rows]
        return layers, origin, ref, self._ref_origin + max(0, r0) * self._ref_spacing

    def _ok(self, piece: Any, t0: float, t1: float, positions: bool = True) -> bool:
        """Whether ``piece`` keeps every limit on [t0, t1] in continuous time
        (see :meth:`_within`)."""
        if t1 <= t0:
            return True
        h = 1.0 / (self.rate * self._check)
        n = max(3, int(math.ceil((t1 - t0) / h)) + 1)
        return self._within(piece.upto(np.linspace(t0, t1, n), self._orders), positions)

    def _within(self, g: list[FloatArray], positions: bool = True) -> bool:
        """Whether derivatives ``g`` (position, velocity and, when limited,
        acceleration) sampled on a grid keep every limit in continuous time:
        the possible overshoot between grid points (max|g''| h^2 / 8, g''
        from second differences, doubled) is added."""
        q, eq = g[0], slack(g[0])
        if positions and (
            np.any(q + eq > self._hi_b + 1e-12) or np.any(q - eq < self._lo_b - 1e-12)
        ):
            return False
        if np.any(np.abs(g[1]) + slack(g[1]) > self._vel * (1.0 - 1e-9)):
            return False
        return self._acc is None or not np.any(
            np.abs(g[2]) + slack(g[2]) > self._acc * (1.0 - 1e-9)
        )

    def _transition_ok(self, trial: Blend, t: FloatArray, old: list[Any], new: list[Any]) -> bool:
        """:meth:`_ok` of the transition ``trial`` on the uniform grid ``t``
        (spacing at most ``1 / (rate * check_oversample)``, from its start to
        its end), given both pieces' derivatives there."""
        # The blend and its check in one pass in the core (as _within would).
        return _core.blend_within(t, trial.t0, trial.d, old, new, self._transition_limits)

    def _agree(self, old: list[FloatArray], new: list[FloatArray]) -> bool:
        """Whether two pieces sampled over a transition are the same motion
        (to ``AGREE`` of the limits): the transition is then the new plan
        itself, which the kernel has checked."""
        if np.max(np.abs(old[0] - new[0])) > AGREE:
            return False
        if np.any(np.max(np.abs(old[1] - new[1]), axis=0) > AGREE * self._vel):
            return False
        return self._acc is None or not np.any(
            np.max(np.abs(old[2] - new[2]), axis=0) > AGREE * self._acc
        )
