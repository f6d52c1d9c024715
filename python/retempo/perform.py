"""Online performance: follow beats as they are heard (the paper's sound
feedback system).

A :class:`Performer` fits the keypose-aware hierarchy of a dance once, then
takes beats one at a time (:meth:`Performer.push_beat`) and streams joint
commands (:meth:`Performer.command`). Each heard beat makes a *plan*: the
Rust weight search of :func:`retempo.scale` over a window of beats
``[b - 1, b + lookahead_beats + 1]`` around the motion beat ``b`` just heard,
on target beat times made of the heard beats and the predicted coming ones.

Design choices (documented behaviour):

- **Count-in.** The first ``count_in`` heard beats (default 1) only set the
  phase and tempo: motion beat 0 lands on heard beat ``count_in``. Before the
  motion starts the robot holds the dance's start posture, and the motion
  blends from rest into the motion over the first half beat (the same C2
  transition as a re-plan), so from then on it is what :func:`retempo.scale`
  plays.
- **Prediction.** Coming beat intervals are extrapolated linearly from the
  intervals since the last tempo change (up to 4); an interval more than 12 %
  off the prediction is a tempo change and restarts the estimate from it.
- **Re-planning.** The new plan replaces the active trajectory from *now*
  (the later of the beat time and the last commanded time, so nothing already
  commanded changes) over a transition ``theta = old + alpha(x) (new - old)``
  with the quintic ``alpha`` of Eq. 16-17, C2 at both ends. Plans keep a
  relative ``margin`` (5 %) of the velocity/acceleration limits free for
  transitions. The kernel has checked the new plan itself in continuous
  time; every transition is checked against the limits on a grid
  ``check_oversample`` times denser than the control rate with a bound on
  the overshoot between grid points; when that
  fails, the transition is lengthened and the new plan attenuated (larger
  margins), iterating; if nothing passes, the beat is logged and the robot
  keeps the current plan (and so stops safely if no re-plan succeeds).
- **Beats that stop.** With no beat for more than 2 predicted intervals the
  performer decelerates by slowing its clock smoothly to a halt
  (``theta(sigma(t))`` with ``sigma' `` falling from 1 to 0 by a quintic, so
  velocities only shrink), then moves rest-to-rest (quintic, within the
  limits) to the posture of the last keypose passed and holds it. Later beats
  are logged and ignored (make a new Performer to start again). At the end of
  the motion it decelerates the same way into the final posture.
"""

from __future__ import annotations

import bisect
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from ._plan import resolve
from ._validate import FloatArray, as_float_array, check_finite, int_at_least, positive_scalar
from .errors import RetempoError
from .limits import JointLimits
from .scale import _boundaries, _keypose_beats, _sample_weights, keypose_hierarchy
from .trajectory import JointTrajectory, atomic_write_text

__all__ = ["Performer", "demo_perform", "perform_cli"]

_STEP = 0.12  # relative interval change taken as a tempo change
_TREND = 4  # intervals used for the tempo trend
_MISS = 2.0  # predicted intervals without a beat before stopping
_MARGINS = (0.15, 0.3, 0.45)  # escalating attenuation of a new plan
_SPANS = (0.5, 1.0, 1.5, 2.0)  # transition lengths tried [predicted intervals]


def _alpha(x: float) -> tuple[float, float, float]:
    """Quintic blend (Eq. 17) and its first two derivatives at x in [0, 1]."""
    return (
        x * x * x * (10.0 - 15.0 * x + 6.0 * x * x),
        30.0 * x * x * (1.0 - x) * (1.0 - x),
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
    )


def _alpha_many(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    return (
        x**3 * (10.0 - 15.0 * x + 6.0 * x * x),
        30.0 * x * x * (1.0 - x) ** 2,
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
    )


# ----------------------------------------------------------------- trajectory pieces
# Each piece gives derivative ``nu`` (0, 1, 2) of the scaled joints at one time
# (``at``), or derivatives ``0..orders-1`` at many times (``upto``)
# [rad, rad/s, rad/s^2].


class _Hold:
    def __init__(self, q: FloatArray) -> None:
        self.q = np.asarray(q, dtype=float).copy()
        self.zero = np.zeros_like(self.q)
        self.end = math.inf

    def at(self, t: float, nu: int) -> FloatArray:
        return self.q if nu == 0 else self.zero

    def many(self, t: FloatArray, nu: int) -> FloatArray:
        return np.repeat((self.q if nu == 0 else self.zero)[None, :], t.size, axis=0)

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        return [self.many(t, k) for k in range(orders)]


class _PlanPiece:
    def __init__(self, scaled: Any, start: float, end: float) -> None:
        self.s = scaled
        self.start = start
        self.end = end
        self._buf = np.zeros(1)

    def at(self, t: float, nu: int) -> FloatArray:
        buf = self._buf
        buf[0] = t
        return self.s.evaluate(buf, nu)[0]

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        return list(self.s.evaluate_orders(np.ascontiguousarray(t, dtype=float), orders))


class _Blend:
    """``old + alpha((t - t0) / d) (new - old)``: C2 into and out of the transition."""

    def __init__(self, old: Any, new: Any, t0: float, d: float) -> None:
        while isinstance(old, _Blend) and old.t1 <= t0:
            old = old.new  # a finished transition is its new piece: keeps the nesting shallow
        self.old, self.new, self.t0, self.d = old, new, t0, d
        self.t1 = t0 + d
        self.end = new.end

    def _combine(self, x: Any, old: list[Any], new: list[Any], nu: int) -> Any:
        a0, a1, a2 = _alpha_many(x) if isinstance(x, np.ndarray) else _alpha(x)
        if isinstance(x, np.ndarray):
            a0, a1, a2 = a0[:, None], a1[:, None], a2[:, None]
        d = self.d
        q = new[0] - old[0]
        if nu == 0:
            return old[0] + a0 * q
        v = new[1] - old[1]
        if nu == 1:
            return old[1] + a0 * v + (a1 / d) * q
        return old[2] + a0 * (new[2] - old[2]) + (2.0 * a1 / d) * v + (a2 / (d * d)) * q

    def at(self, t: float, nu: int) -> FloatArray:
        if t >= self.t1:
            return self.new.at(t, nu)
        x = max(0.0, (t - self.t0) / self.d)
        old = [self.old.at(t, k) for k in range(nu + 1)]
        new = [self.new.at(t, k) for k in range(nu + 1)]
        return self._combine(x, old, new, nu)

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        inside = t < self.t1
        if not inside.any():
            return self.new.upto(t, orders)
        ti = t[inside]
        x = np.clip((ti - self.t0) / self.d, 0.0, 1.0)
        old = self.old.upto(ti, orders)
        new = self.new.upto(ti, orders)
        if inside.all():
            return [self._combine(x, old, new, k) for k in range(orders)]
        after = self.new.upto(t[~inside], orders)
        out = []
        for k in range(orders):
            o = np.empty((t.size, old[0].shape[1]))
            o[inside] = self._combine(x, old, new, k)
            o[~inside] = after[k]
            out.append(o)
        return out


class _OnGrid:
    """The derivatives of two pieces on the grid ``t0 + h k``, evaluated only
    as far as asked for."""

    def __init__(self, a: Any, b: Any, t0: float, h: float, orders: int) -> None:
        self.a, self.b, self.t0, self.h, self.orders = a, b, t0, h, orders
        self.t = np.zeros(0)
        self.ga: list[FloatArray] = []
        self.gb: list[FloatArray] = []

    def first(self, k: int) -> tuple[FloatArray, list[FloatArray], list[FloatArray]]:
        """The first ``k`` grid times and both pieces' derivatives there."""
        n = self.t.size
        if k > n:
            more = self.t0 + self.h * np.arange(n, k)
            ga, gb = self.a.upto(more, self.orders), self.b.upto(more, self.orders)
            if n:
                ga = [np.concatenate([x, y]) for x, y in zip(self.ga, ga, strict=True)]
                gb = [np.concatenate([x, y]) for x, y in zip(self.gb, gb, strict=True)]
            self.t = np.concatenate([self.t, more])
            self.ga, self.gb = ga, gb
        return self.t[:k], [g[:k] for g in self.ga], [g[:k] for g in self.gb]


class _Decel:
    """``src(sigma(t))`` with the clock rate ``sigma'`` falling from 1 to 0 by a
    quintic over ``d``: velocities only shrink; the motion halts at
    ``src(t0 + d / 2)``."""

    def __init__(self, src: Any, t0: float, d: float) -> None:
        self.src, self.t0, self.d = src, t0, d
        self.end = math.inf
        self.halt = t0 + 0.5 * d

    def _clock(self, x: Any) -> tuple[Any, Any, Any]:
        a0, a1, _ = _alpha_many(np.asarray(x, dtype=float))
        area = x**4 * 2.5 - 3.0 * x**5 + x**6  # integral of alpha from 0 to x
        return self.t0 + self.d * (x - area), 1.0 - a0, -a1 / self.d

    def at(self, t: float, nu: int) -> FloatArray:
        return self.upto(np.array([t]), nu + 1)[nu][0]

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        x = np.clip((t - self.t0) / self.d, 0.0, 1.0)
        sig, s1, s2 = self._clock(x)
        sig = np.where(t < self.t0, t, sig)
        src = self.src.upto(sig, orders)
        out = [src[0]]
        if orders > 1:
            out.append(src[1] * s1[:, None])
        if orders > 2:
            out.append(src[2] * (s1 * s1)[:, None] + src[1] * s2[:, None])
        return out


class _Move:
    """Rest-to-rest quintic from ``q0`` to ``q1`` over ``d``, then held."""

    def __init__(self, q0: FloatArray, q1: FloatArray, t0: float, d: float) -> None:
        self.q0, self.dq, self.t0, self.d = q0, q1 - q0, t0, d
        self.end = math.inf

    def at(self, t: float, nu: int) -> FloatArray:
        return self.many(np.array([t]), nu)[0]

    def many(self, t: FloatArray, nu: int) -> FloatArray:
        x = np.clip((t - self.t0) / self.d, 0.0, 1.0)
        a0, a1, a2 = _alpha_many(x)
        inside = ((x > 0.0) & (x < 1.0))[:, None]
        if nu == 0:
            return self.q0 + a0[:, None] * self.dq
        if nu == 1:
            return np.where(inside, (a1 / self.d)[:, None] * self.dq, 0.0)
        return np.where(inside, (a2 / self.d**2)[:, None] * self.dq, 0.0)

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        return [self.many(t, k) for k in range(orders)]


# ----------------------------------------------------------------------- performer


class Performer:
    """Dance ``trajectory`` to beats heard one at a time, within the joint limits.

    Args:
        trajectory: The source motion as joint angles [rad].
        beats: The source motion's beat grid (:class:`BeatGrid` or times [s]).
        robot: A :class:`retempo.Robot` (its default limits; only its
            ``upper_body`` joints move, the others hold the rest pose).
        limits: Or explicit :class:`JointLimits` (their joints move).
        keyposes: As in :func:`retempo.scale`.
        levels: Hierarchy layers.
        rate: Control rate [Hz]; default the robot's, else the input's. Plans
            are checked at this rate (x ``oversample``) and :meth:`stream`
            commands at it.
        lookahead_beats: Predicted beats each plan covers beyond the one heard.
        count_in: Heard beats before motion beat 0 (at least 1: a tempo needs
            two beats).
        margin: Relative share of the velocity/acceleration limits kept free
            by plans for re-planning transitions.
        blend, window, sparse, segments_per_beat: As in :func:`retempo.scale`.
        oversample: Kernel check points per control period, as in
            :func:`retempo.scale` (with the same value both find the same
            weights, so :meth:`stream` reproduces the offline result).
        check_oversample: Density of the performer's own limit checks, in
            points per control period.
    """

    def __init__(
        self,
        trajectory: JointTrajectory,
        beats: Any,
        *,
        robot: Any = None,
        limits: JointLimits | None = None,
        keyposes: Any = "auto",
        levels: int = 5,
        rate: float | None = None,
        lookahead_beats: int = 2,
        count_in: int = 1,
        margin: float = 0.05,
        blend: float = 0.25,
        window: float = 0.25,
        sparse: float = 2.0,
        oversample: int = 2,
        segments_per_beat: int = 4,
        check_oversample: int = 2,
    ) -> None:
        for name, value in (
            ("levels", levels),
            ("lookahead_beats", lookahead_beats),
            ("count_in", count_in),
            ("oversample", oversample),
            ("segments_per_beat", segments_per_beat),
            ("check_oversample", check_oversample),
        ):
            int_at_least(name, value, 1)
        margin = float(margin)
        if not 0.0 < margin < 1.0:
            raise RetempoError(f"margin: must be in (0, 1), got {margin!r}")
        plan = resolve(trajectory, beats, speed=1.0, robot=robot, limits=limits, rate=rate)
        self._plan = plan
        self.rate: float = plan.rate
        """Control rate [Hz]."""
        self.joint_names: tuple[str, ...] = plan.output_names
        self.scaled_joints: tuple[str, ...] = plan.scaled
        self.lookahead_beats = int(lookahead_beats)
        self.count_in = int(count_in)
        self.margin = margin
        self._blend = positive_scalar("blend", blend)
        self._oversample = int(oversample)
        self._per_beat = int(segments_per_beat)
        self._check = int(check_oversample)
        lim = plan.limits
        self.limits: JointLimits = lim
        self._lo_b = np.ascontiguousarray(lim.lower)
        self._hi_b = np.ascontiguousarray(lim.upper)
        self._vel = np.ascontiguousarray(lim.velocity)
        self._acc = None if lim.acceleration is None else np.ascontiguousarray(lim.acceleration)
        self._orders = 2 if self._acc is None else 3  # derivatives the checks need
        # The hierarchy and reference, fitted once, exactly as scale() does.
        q = plan.source_columns()
        u_all = np.asarray(plan.source.to_beats(plan.trajectory.times), dtype=float)
        lo, hi = plan.u_range
        origin = math.floor(lo + 1e-9)
        keep = (u_all >= origin - 1e-9) & (u_all <= math.ceil(hi - 1e-9) + 1e-9)
        u, q = u_all[keep], q[keep]
        kp = _keypose_beats(keyposes, plan, plan.source_columns())
        w = _sample_weights(u, kp, int(levels), positive_scalar("window", window), sparse)
        rest = plan.held[plan.scaled_columns] if robot is not None else np.mean(q, axis=0)
        hier, _, self._ref, self._ref_origin, self._ref_spacing = keypose_hierarchy(
            u, q, kp, int(levels), origin, w, rest, lim
        )
        self._layers = [np.ascontiguousarray(layer.coefficients) for layer in hier.layers]
        self._origin, self._spacing = hier.origin, hier.spacing
        self._u_range = (float(lo), float(hi))
        self.keypose_beats: FloatArray = kp
        """Keyposes as motion beat parameters."""
        self._held = plan.held.copy()
        self._cols = plan.scaled_columns
        start = np.asarray(hier(np.array([lo])), dtype=float).reshape(-1)
        self._start_posture = np.clip(start, lim.lower, lim.upper)
        self.log: list[dict[str, Any]] = []
        """Events in order: ``beat`` (heard vs predicted time), ``replan`` (time,
        beat, old/new predicted beat times, transition), ``adjustment``
        (attenuation, lengthened or refused transitions), ``stop``."""
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget all beats: hold the start posture again."""
        self._heard: list[float] = []
        self._since = 0  # index into intervals where the current tempo started
        self._starts: list[float] = [-math.inf]
        self._pieces: list[Any] = [_Hold(self._start_posture)]
        self._now = -math.inf
        self._stop_at: float | None = None
        self._stop_d = 0.0
        self._stop_reason = ""
        self._stopped = False
        self._rest_time = math.inf
        self._predicted: list[float] = []
        self._plan_piece: _PlanPiece | None = None
        self.log = []

    @property
    def heard_beats(self) -> FloatArray:
        """Beat times heard so far [s]."""
        return np.array(self._heard)

    @property
    def predicted_beats(self) -> FloatArray:
        """The coming beat times [s] the active plan assumes."""
        return np.array(self._predicted)

    @property
    def stopped(self) -> bool:
        """Whether the performer has stopped (beats stopped or the motion ended)."""
        return self._stopped

    # -------------------------------------------------------------- prediction

    def _intervals(self, n: int) -> FloatArray:
        """The next ``n`` beat intervals [s] predicted from the heard ones."""
        # The intervals since the last tempo change, at most _TREND of them.
        first = max(self._since, len(self._heard) - 1 - _TREND)
        h = self._heard[first:]
        # A handful of values: plain floats beat array calls here.
        d = [b - a for a, b in zip(h[:-1], h[1:], strict=True)]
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

    def _make_plan(self, b: int, margin: float) -> tuple[_PlanPiece, FloatArray] | None:
        lo, hi = self._u_range
        u0 = max(lo, float(b) - 0.5)
        u1 = min(hi, float(b + self.lookahead_beats + 1))
        if u1 - u0 < 0.5:
            return None
        times, pred = self._target_times(int(math.ceil(u1 - 1e-9)) + 2)
        bounds = _boundaries(u0, u1, self._blend, self._per_beat)
        layers, origin, ref, ref_origin = self._window(u0, u1)
        try:
            scaled = _core.scale_layers(
                layers,
                origin,
                self._spacing,
                ref,
                ref_origin,
                self._ref_spacing,
                self._lo_b,
                self._hi_b,
                self._vel,
                self._acc,
                bounds,
                np.ascontiguousarray(times),
                self.rate,
                self._oversample,
                margin,
                self._blend,
                # An infeasible plan is dropped: no need to finish it.
                fail_fast=True,
            )
        except RetempoError as exc:
            self.log.append(
                {"kind": "adjustment", "action": "plan failed", "beat": b, "detail": str(exc)}
            )
            return None
        if not scaled.feasible:
            self.log.append(
                {
                    "kind": "adjustment",
                    "action": "plan infeasible",
                    "beat": b,
                    "detail": f"no weighting meets the limits over beats {u0:g}-{u1:g} "
                    f"with margin {margin:g}",
                }
            )
            return None
        span = scaled.beat_times(np.array([u0, u1]))
        return _PlanPiece(scaled, float(span[0]), float(span[1])), pred

    def _window(self, u0: float, u1: float) -> tuple[list[FloatArray], float, FloatArray, float]:
        """The coefficient rows of the layers and the reference that cover
        beats [u0, u1] with a few beats to spare (transitions evaluate a plan
        a little past its end), so that a re-plan costs the same however long
        the dance is. Returns ``(layers, origin, reference, reference origin)``."""
        h = self._spacing
        n0 = self._layers[0].shape[0] - 3
        # In knot intervals of layer 0; layer k has 2**k per interval.
        first = max(0, math.floor((u0 - self._origin) / h) - 2)
        last = min(n0, math.ceil((u1 - self._origin) / h) + 3)
        origin = self._origin + first * h
        layers = [c[first * 2**k : last * 2**k + 3] for k, c in enumerate(self._layers)]
        r0 = round((origin - self._ref_origin) / self._ref_spacing)
        rows = round((last - first) * h / self._ref_spacing) + 3
        ref = self._ref[max(0, r0) : max(0, r0) + rows]
        return layers, origin, ref, self._ref_origin + max(0, r0) * self._ref_spacing

    def _ok(self, piece: Any, t0: float, t1: float) -> bool:
        """Whether ``piece`` keeps every limit on [t0, t1] in continuous time
        (see :meth:`_within`)."""
        if t1 <= t0:
            return True
        h = 1.0 / (self.rate * self._check)
        n = max(3, int(math.ceil((t1 - t0) / h)) + 1)
        return self._within(piece.upto(np.linspace(t0, t1, n), self._orders))

    def _within(self, g: list[FloatArray]) -> bool:
        """Whether derivatives ``g`` (position, velocity and, when limited,
        acceleration) sampled on a grid keep every limit in continuous time:
        the possible overshoot between grid points (max|g''| h^2 / 8, g''
        from second differences, doubled) is added."""

        def slack(g: FloatArray) -> FloatArray:
            # 2 * h^2/8 * |g''| per point (ends take their neighbour's), then
            # the largest over each point and its two neighbours.
            c = np.empty_like(g)
            np.abs(g[2:] - 2.0 * g[1:-1] + g[:-2], out=c[1:-1])
            c[1:-1] *= 0.25
            c[0], c[-1] = c[1], c[-2]
            out = c.copy()
            np.maximum(out[1:], c[:-1], out=out[1:])
            np.maximum(out[:-1], c[1:], out=out[:-1])
            return out

        q, eq = g[0], slack(g[0])
        if np.any(q + eq > self._hi_b + 1e-12) or np.any(q - eq < self._lo_b - 1e-12):
            return False
        if np.any(np.abs(g[1]) + slack(g[1]) > self._vel * (1.0 - 1e-9)):
            return False
        return self._acc is None or not np.any(
            np.abs(g[2]) + slack(g[2]) > self._acc * (1.0 - 1e-9)
        )

    def _transition_ok(self, trial: _Blend, t: FloatArray, old: list[Any], new: list[Any]) -> bool:
        """:meth:`_ok` of the transition ``trial`` on the uniform grid ``t``
        (spacing at most ``1 / (rate * check_oversample)``, from its start to
        its end), given both pieces' derivatives there."""
        # The blend and its check in one pass in the core (as _within would).
        return _core.blend_within(
            t, trial.t0, trial.d, old, new, self._lo_b, self._hi_b, self._vel, self._acc
        )

    def _active(self, t: float) -> Any:
        return self._pieces[bisect.bisect_right(self._starts, t) - 1]

    def _install(self, t0: float, piece: Any) -> None:
        i = bisect.bisect_right(self._starts, t0)
        del self._starts[i:], self._pieces[i:]
        self._starts.append(t0)
        self._pieces.append(piece)

    def _replan(self, b: int, now: float) -> None:
        first = self._plan_piece is None
        old = self._active(now)
        old_pred = list(self._predicted)
        interval = float(self._intervals(1)[0])
        attempts = 0
        for margin in (self.margin, *(m for m in _MARGINS if m > self.margin)):
            made = self._make_plan(b, margin)
            attempts += 1
            if made is None:
                break  # more attenuation cannot make an infeasible plan feasible
            new, pred = made
            if first:
                # Start from rest at the start posture, blending into the motion
                # from its first beat on (C2, like every re-plan).
                now = max(now, new.start)
            t_end = min(old.end, new.end)
            spans = [d for d in (min(s * interval, t_end - now) for s in _SPANS) if d > 1e-3]
            if not spans:
                continue
            # Transition lengths are multiples of the shortest: on one grid
            # through all their ends, each checks a prefix of the same samples
            # of both pieces. A length cut short by a plan's end gets its own.
            unit = _SPANS[0] * interval
            pair = _OnGrid(
                old, new, now, unit / math.ceil(unit * self.rate * self._check), self._orders
            )
            for d in spans:
                trial = _Blend(old, new, now, d)
                k = d / pair.h
                # The kernel has checked the plan itself in continuous time
                # (it is feasible, or it would be None): only the transition.
                if abs(k - round(k)) < 1e-6:
                    ok = self._transition_ok(trial, *pair.first(max(3, round(k) + 1)))
                else:
                    ok = self._ok(trial, now, now + d)
                if ok:
                    self._commit(b, now, trial, pred, old_pred, d, margin, attempts)
                    return
        self.log.append(
            {
                "kind": "adjustment",
                "action": "kept plan",
                "time": now,
                "beat": b,
                "detail": f"no transition to beat {b} within the limits after {attempts} plans; "
                "keeping the current plan",
            }
        )

    def _commit(
        self,
        b: int,
        t0: float,
        piece: Any,
        pred: FloatArray,
        old_pred: list[float],
        d: float | None,
        margin: float,
        attempts: int,
    ) -> None:
        self._install(t0, piece)
        new = piece.new if isinstance(piece, _Blend) else piece
        self._plan_piece = new
        self._predicted = [float(x) for x in pred]
        self.log.append(
            {
                "kind": "replan",
                "time": t0,
                "beat": b,
                "old_predicted": old_pred,
                "new_predicted": list(self._predicted),
                "transition": d,
                "margin": margin,
                "attempts": attempts,
            }
        )
        if margin > self.margin:
            self.log.append(
                {
                    "kind": "adjustment",
                    "action": "attenuated",
                    "time": t0,
                    "beat": b,
                    "detail": f"plan margin raised to {margin:g} for a safe transition",
                }
            )
        self._schedule_stop(new)

    def _schedule_stop(self, plan: _PlanPiece) -> None:
        """Where the performer decelerates if no further beat comes: after
        more than 2 predicted intervals, or in time to halt by the plan's end."""
        interval = float(self._intervals(1)[0])
        t_miss = self._heard[-1] + _MISS * interval
        ends = plan.end >= plan.s.beat_times(np.array([self._u_range[1] - 1e-9]))[0] - 1e-9
        d = interval
        t_d = min(t_miss, plan.end - 0.5 * d)
        for _ in range(6):
            # Slowing the clock keeps the path (positions) and only shrinks
            # velocities, so only an acceleration limit can refuse the stop.
            if self._acc is None or self._ok(_Decel(plan, t_d, d), t_d, t_d + d):
                break
            d *= 1.5
            t_d = min(t_miss, plan.end - 0.5 * d)
        self._stop_at = max(t_d, self._now if math.isfinite(self._now) else t_d)
        self._stop_d = d
        self._stop_reason = "end of motion" if ends and t_d < t_miss else "beats stopped"

    def _maybe_stop(self, t: float) -> None:
        if self._stopped or self._stop_at is None or t < self._stop_at:
            return
        t0, d = self._stop_at, self._stop_d
        src = self._active(t0)
        decel = _Decel(src, t0, d)
        self._install(t0, decel)
        self._stopped = True
        halt = t0 + d
        q0 = decel.at(halt, 0)
        target = q0
        kp_time = kp_beat = None
        if self._stop_reason == "beats stopped" and self.keypose_beats.size:
            plan = self._plan_piece
            assert plan is not None
            kp_t = plan.s.beat_times(self.keypose_beats)
            passed = np.flatnonzero(kp_t <= decel.halt + 1e-9)
            if passed.size:
                kp_time = float(kp_t[passed[-1]])
                kp_beat = float(self.keypose_beats[passed[-1]])
                target = np.clip(self._active(kp_time).at(kp_time, 0), self._lo_b, self._hi_b)
        dq = np.abs(target - q0)
        dur = float(np.max(1.875 * dq / (0.9 * self._vel)))
        if self._acc is not None:
            dur = max(dur, float(np.max(np.sqrt(5.7735 * dq / (0.9 * self._acc)))))
        self._rest_time = halt
        if dur > 1e-6:
            self._install(halt, _Move(q0, target, halt, dur))
            self._rest_time = halt + dur
        else:
            self._install(halt, _Hold(q0))
        self.log.append(
            {
                "kind": "stop",
                "time": t0,
                "reason": self._stop_reason,
                "deceleration": d,
                "halt": halt,
                "clock_halt": decel.halt,
                "keypose_beat": kp_beat,
                "keypose_time": kp_time,
                "hold_from": self._rest_time,
            }
        )

    # -------------------------------------------------------------- public API

    def push_beat(self, t: float) -> None:
        """A beat heard at music time ``t`` [s]: predict the coming beats and
        re-plan from the current state."""
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
            raise RetempoError(f"t: expected a beat time in [s], got {t!r}")
        t = float(t)
        if not math.isfinite(t):
            raise RetempoError(f"t: beat time must be finite, got {t!r}")
        if self._heard and t <= self._heard[-1]:
            raise RetempoError(
                f"t: beats must go forward: {t:g} s is not after the last beat at "
                f"{self._heard[-1]:g} s"
            )
        now = max(t, self._now)
        self._maybe_stop(now)
        index = len(self._heard)
        predicted = self._observe(t)
        self.log.append(
            {
                "kind": "beat",
                "time": t,
                "index": index,
                "predicted": predicted,
                "error": None if predicted is None else t - predicted,
            }
        )
        if self._stopped:
            self.log[-1]["ignored"] = "performer stopped"
            return
        b = index - self.count_in
        if b < 0 or b >= self._u_range[1] - 1e-9:
            return
        self._now = now
        self._replan(b, now)

    def command(self, t: float) -> FloatArray:
        """Joint positions [rad] over :attr:`joint_names` at time ``t`` [s]."""
        t = float(t)
        if t > self._now:
            self._now = t
            if self._stop_at is not None and t >= self._stop_at and not self._stopped:
                self._maybe_stop(t)
        piece = self._pieces[bisect.bisect_right(self._starts, t) - 1]
        out = self._held.copy()
        out[self._cols] = piece.at(t, 0)
        return out

    def state(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Positions [rad] and velocities [rad/s] over :attr:`joint_names` at ``t`` [s]."""
        q = self.command(t)
        piece = self._pieces[bisect.bisect_right(self._starts, t) - 1]
        v = np.zeros_like(q)
        v[self._cols] = piece.at(t, 1)
        return q, v

    def acceleration(self, t: float) -> FloatArray:
        """Accelerations [rad/s^2] over :attr:`joint_names` at ``t`` [s]."""
        self.command(t)
        piece = self._pieces[bisect.bisect_right(self._starts, t) - 1]
        a = np.zeros(len(self.joint_names))
        a[self._cols] = piece.at(t, 2)
        return a

    @property
    def rest_time(self) -> float:
        """Time [s] from which the output is constant (inf while dancing)."""
        return self._rest_time

    def stream(
        self, beat_times: Any, rate: float | None = None
    ) -> Iterator[tuple[float, FloatArray]]:
        """Replay ``beat_times`` [s] through the online path: each beat is
        pushed when its time is reached, commands are issued at ``rate`` [Hz]
        (default :attr:`rate`) from the first beat until the robot rests.
        Yields ``(t, positions)``. Starts from :meth:`reset`."""
        bt = as_float_array("beat_times", beat_times, (1,))
        check_finite("beat_times", bt)
        if bt.size < self.count_in + 1:
            raise RetempoError(
                f"beat_times: need at least {self.count_in + 1} beats, got {bt.size}"
            )
        bad = np.flatnonzero(np.diff(bt) <= 0)
        if bad.size:
            raise RetempoError(
                f"beat_times: must be increasing: beat {bad[0] + 1} at {bt[bad[0] + 1]:g} s is "
                f"not after {bt[bad[0]]:g} s"
            )
        step = 1.0 / positive_scalar("rate", rate if rate is not None else self.rate)
        self.reset()
        t0 = float(bt[0])
        limit = float(bt[-1]) + 10.0 * float(np.max(np.diff(bt))) + 60.0
        k, i = 0, 0
        while True:
            t = t0 + k * step
            while i < bt.size and bt[i] <= t + 1e-12:
                self.push_beat(float(bt[i]))
                i += 1
            yield t, self.command(t)
            if (i == bt.size and t >= self._rest_time) or t > limit:
                return
            k += 1

    def __repr__(self) -> str:
        return (
            f"Performer({len(self.scaled_joints)} joints at {self.rate:g} Hz, "
            f"{len(self._heard)} beats heard, stopped={self._stopped})"
        )


# ------------------------------------------------------------------- CLI and demo


def _stream_to_trajectory(performer: Performer, beat_times: FloatArray) -> JointTrajectory:
    rows = list(performer.stream(beat_times))
    times = np.array([t for t, _ in rows])
    q = np.stack([p for _, p in rows])
    return JointTrajectory(q, performer.joint_names, times=times)


def _report(performer: Performer, beat_times: FloatArray, traj: JointTrajectory) -> dict[str, Any]:
    """Summary of a performance: beat prediction errors, re-plans, and the
    limits measured on a grid 8x denser than the commands."""
    lim = performer.limits
    t = traj.times
    dense = np.linspace(t[0], t[-1], (t.size - 1) * 8 + 1)
    pos, vel = [], []
    for x in dense:
        q, v = performer.state(x)
        pos.append(q[performer._cols])
        vel.append(v[performer._cols])
    q_d, v_d = np.array(pos), np.array(vel)
    errors = [e["error"] for e in performer.log if e["kind"] == "beat" and e["error"] is not None]
    replans = [e for e in performer.log if e["kind"] == "replan"]
    return {
        "beats": int(beat_times.size),
        "duration_s": float(t[-1] - t[0]),
        "rate_hz": performer.rate,
        "replans": len(replans),
        "adjustments": [e for e in performer.log if e["kind"] == "adjustment"],
        "stops": [e for e in performer.log if e["kind"] == "stop"],
        "beat_prediction_error_s": {
            "median_abs": float(np.median(np.abs(errors))) if errors else None,
            "max_abs": float(np.max(np.abs(errors))) if errors else None,
        },
        "max_position_violation_rad": float(
            max(0.0, np.max(q_d - lim.upper), np.max(lim.lower - q_d))
        ),
        "max_velocity_ratio": float(np.max(np.abs(v_d) / lim.velocity)),
        "tempo_bpm": {
            "start": float(60.0 / np.diff(beat_times[:3]).mean()),
            "end": float(60.0 / np.diff(beat_times[-3:]).mean()),
        },
    }


def _write_json(path: Any, data: dict[str, Any]) -> None:
    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v

    atomic_write_text(path, json.dumps(plain(data), indent=2) + "\n")


def perform_cli(
    motion_path: str,
    skeleton: str | None,
    fps: float | None,
    robot_name: str,
    audio: str | None,
    beats_file: str | None,
    source_bpm: float | None,
    source_beats: str | None,
    output: str,
    report: str | None,
    render: str | None,
) -> dict[str, Any]:
    """``retempo perform``: perform MOTION on ROBOT to the beats of ``audio``
    (tracked) or ``beats_file``; write the commanded trajectory (and a JSON
    report, and a video). Returns the report."""
    from . import beats as beats_mod
    from .cli import _source_beats, _source_trajectory
    from .robots import load_robot

    if (audio is None) == (beats_file is None):
        raise RetempoError("give exactly one of --audio and --beats")
    # The beats first: a bad audio file fails before any other work.
    if audio is not None:
        heard = beats_mod.from_audio(audio)
    else:
        heard = beats_mod.from_file(beats_file)  # type: ignore[arg-type]
    robot = load_robot(robot_name)
    traj, mocap = _source_trajectory(motion_path, skeleton, fps, robot)
    source = _source_beats(traj, mocap, source_bpm, source_beats)
    performer = Performer(traj, source, robot=robot)
    out = _stream_to_trajectory(performer, heard.times)
    out.save(output)
    data = _report(performer, heard.times, out)
    data["log"] = performer.log
    if report:
        _write_json(report, data)
    if render:
        from .render import AUDIO_SUFFIXES
        from .render import render as render_video

        # The song plays in the video (trajectory time is song time); .gif/.png are silent.
        song = audio if Path(render).suffix.lower() in AUDIO_SUFFIXES else None
        render_video(out, robot, render, audio=song)
    return data


def _click_track(path: Path, beat_times: FloatArray, sr: int = 22050) -> None:
    """A drum-like signal: kick on every beat, hi-hat between, a little noise."""
    import soundfile

    n = int((beat_times[-1] + 1.0) * sr)
    y = np.random.default_rng(0).normal(0.0, 0.01, n)
    k = np.arange(int(0.15 * sr)) / sr
    kick = np.sin(2 * np.pi * (60 + 90 * np.exp(-k * 30)) * k) * np.exp(-k * 25)
    hat = np.random.default_rng(1).normal(0.0, 1.0, int(0.04 * sr)) * np.exp(
        -np.arange(int(0.04 * sr)) / sr * 120
    )
    for i, t in enumerate(beat_times):
        s = int(t * sr)
        y[s : s + kick.size] += 0.8 * kick[: max(0, min(kick.size, n - s))]
        if i + 1 < beat_times.size:
            m = int(0.5 * (t + beat_times[i + 1]) * sr)
            y[m : m + hat.size] += 0.2 * hat[: max(0, min(hat.size, n - m))]
    y /= max(1.0, float(np.max(np.abs(y))))
    tmp = path.with_name(path.name + ".tmp.wav")
    soundfile.write(str(tmp), y.astype(np.float32), sr)
    os.replace(tmp, path)


def demo_perform(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """``retempo demo --perform``: synthesise a drum track accelerating from
    100 to 130 BPM, track its beats, perform the synthetic dance on ``hrp2``,
    write ``perform.wav``, ``perform.npz`` and ``perform.json`` into
    ``out_dir`` and print a summary. Returns the report."""
    from .beats import from_audio
    from .examples import robot_dance
    from .robots import load_robot

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot("hrp2")
    traj, dance = robot_dance(robot)
    # Tempo rises linearly 100 -> 130 BPM over the beats the dance needs (+ count-in).
    n = dance.beats.n_beats + 2
    bpm = np.linspace(100.0, 130.0, n - 1)
    truth = np.concatenate([[0.5], 0.5 + np.cumsum(60.0 / bpm)])
    wav = out / "perform.wav"
    _click_track(wav, truth)
    tracked = from_audio(wav)
    performer = Performer(traj, dance.beats, robot=robot)
    result = _stream_to_trajectory(performer, tracked.times)
    result.save(out / "perform.npz")
    data = _report(performer, tracked.times, result)
    hits = np.min(np.abs(tracked.times[:, None] - truth[None, :]), axis=0) <= 0.03
    data["tracked_beats_within_30ms"] = float(np.mean(hits))
    data["log"] = performer.log
    _write_json(out / "perform.json", data)
    hit = 100 * data["tracked_beats_within_30ms"]
    bpm0, bpm1 = data["tempo_bpm"]["start"], data["tempo_bpm"]["end"]
    print(
        f"perform demo: {tracked.n_beats} beats tracked ({hit:.0f} % within 30 ms), "
        f"tempo {bpm0:.0f} -> {bpm1:.0f} BPM, {data['replans']} re-plans, "
        f"max velocity / limit {data['max_velocity_ratio']:.3f}, "
        f"position violation {data['max_position_violation_rad']:.2g} rad; "
        f"wrote {wav}, {out / 'perform.npz'}, {out / 'perform.json'}"
    )
    return data
