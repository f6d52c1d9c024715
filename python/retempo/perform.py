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
  time; every transition is checked against the velocity/acceleration
  limits on a grid ``check_oversample`` times denser than the control rate
  with a bound on the overshoot between grid points (its positions are a
  convex combination of two plans within the range). When the new plan
  agrees with the current one over the transition (to 1e-9 of the limits:
  beats where they were predicted) it is switched to without a check, so on
  the planned grid :meth:`Performer.stream` is the offline result, also with
  acceleration limits. When a transition fails, it is lengthened and the new
  plan attenuated (margins 0.15, 0.3, 0.45), then the timing correction is
  eased: plans whose target beats move only 1/2, 1/4 or none of the way from
  the current plan's beats to the heard ones (later beats correct the rest).
  If nothing passes, the beat is logged and the robot keeps the current plan.
- **Degrading instead of freezing.** A plan the kernel finds infeasible (no
  weighting keeps the limits in a window) is searched again with the
  position margin relaxed to 1e-6 of the range (the margin is for
  transitions, which cannot leave the range); if that is infeasible too, the
  complete result is taken (the segments it could not fix at detail level
  0) and each joint that still exceeds a limit there is drawn toward a centre
  pose ``c`` (the middle of its range over the plan, kept 10 % of the range
  inside the limits): ``theta' = c + beta (theta - c)``, ``beta`` from the
  maxima measured on the check grid (with the overshoot bound), so velocity
  and acceleration scale by ``beta`` and positions stay within the range.
  Such plans are logged as ``degraded`` (joints, ``beta``, ``c``). If the
  current plan runs out with no re-plan (beats still coming), the robot
  slows to a halt as below and holds (a ``pause``); the next beat re-enters
  from rest, if need be faded in: the plan drawn toward the posture held by
  ``beta`` = 0.5 ... 0.05, growing at each beat until the full motion.
  Each cause is logged once as a ``logging`` warning (logger
  ``retempo.perform``) and a ``warning`` entry of :attr:`Performer.log`.
- **Near-duplicate beats.** A beat less than 10 % of the predicted interval
  after the previous one (before a tempo is known, of the source's median
  beat interval) is a double trigger: it is merged into the previous beat
  (logged, ``merged``) and changes nothing. Beats that do not go forward
  are an error.
- **Clock.** Commands before the first beat do not move the performance
  clock (nothing is planned yet). While dancing, a command more than
  ``max(1 s, 4 predicted intervals)`` ahead of the clock (the last command or
  beat) is a clock error: it returns the posture at the clock and does not
  advance it (logged, ``clamped command``), so the next beats go on.
- **Beats that stop.** With no beat for more than 2 predicted intervals the
  performer decelerates by slowing its clock smoothly to a halt
  (``theta(sigma(t))`` with ``sigma' `` falling from 1 to 0 by a quintic, so
  velocities only shrink), then moves rest-to-rest (quintic, within the
  limits) to the posture of the last keypose passed and holds it (stop
  reason ``"beats stopped"``). Later beats are logged and ignored (make a
  new Performer to start again). At the end of the motion it decelerates the
  same way into the final posture (``"motion ended"``).
- **Looping** (``loop=True``). The take repeats for as long as beats come:
  with ``P = floor(beats in the take) - 1``, each pass after the first plays
  beats ``[lo, lo + P)`` of the take, its first beat blending the take's
  continuation past ``lo + P`` into its start with the quintic ``alpha``
  (C2). The hierarchy is fitted once on a few passes; later passes re-use
  its second period. Only the beats stopping end a looped performance.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from . import _core
from ._decomposition import decompose, keypose_beats, sample_weights, segment_boundaries
from ._interp import interp_rows
from ._plan import resolve
from ._validate import FloatArray, as_float_array, check_finite, int_at_least, positive_scalar
from .errors import RetempoError
from .limits import JointLimits
from .trajectory import JointTrajectory

__all__ = ["Performer", "performance_report", "stream_trajectory"]

_STEP = 0.12  # relative interval change taken as a tempo change
_TREND = 4  # intervals used for the tempo trend
_MISS = 2.0  # predicted intervals without a beat before stopping
_MARGINS = (0.15, 0.3, 0.45)  # escalating attenuation of a new plan
_SPANS = (0.5, 1.0, 1.5, 2.0)  # transition lengths tried [predicted intervals]
_MERGE = 0.1  # a beat closer than this share of the interval is merged into the last
_AGREE = 1e-9  # plans this close (rad, share of the limits) need no transition check
_JUMP, _JUMP_S = 4.0, 1.0  # a command this far ahead of the clock [intervals, s] is clamped
_CENTRE_ROOM = 0.1  # centre poses of degraded plans stay this share of the range inside
_EASE = (0.5, 0.25, 0.0)  # shares of a timing correction tried when a full one fails
_POS_MARGIN = 1e-6  # position margin [share of the range] of plans that relax it

_logger = logging.getLogger(__name__)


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
    """A kernel result over [start, end]. ``shift`` [beats]: motion beat =
    hierarchy beat + shift (a looped take reuses the hierarchy's periods)."""

    def __init__(self, scaled: Any, start: float, end: float, shift: int = 0) -> None:
        self.s = scaled
        self.start = start
        self.end = end
        self.shift = shift
        self.times = np.zeros(0)  # target times [s] of motion beats 0, 1, ...
        self._buf = np.zeros(1)

    def at(self, t: float, nu: int) -> FloatArray:
        buf = self._buf
        buf[0] = t
        return self.s.evaluate(buf, nu)[0]

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        return list(self.s.evaluate_orders(np.ascontiguousarray(t, dtype=float), orders))


class _Squeezed:
    """``c + beta (theta - c)`` per joint of a plan: the motion drawn toward the
    centre pose ``c``; velocity and acceleration scale by ``beta`` exactly, and
    positions stay in any range that holds ``c`` and the bounds of the
    original scaled toward ``c``."""

    def __init__(self, plan: Any, c: FloatArray, beta: FloatArray, fade: bool = False) -> None:
        self.plan = plan
        self.s, self.start, self.end, self.shift = plan.s, plan.start, plan.end, plan.shift
        self.times = plan.times
        self.c, self.beta, self.fade = c, beta, fade
        self.offset = (1.0 - beta) * c

    def at(self, t: float, nu: int) -> FloatArray:
        g = self.plan.at(t, nu) * self.beta
        return g + self.offset if nu == 0 else g

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        g = self.plan.upto(t, orders)
        out = [x * self.beta for x in g]
        out[0] += self.offset
        return out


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
        loop: Repeat the take for as long as beats come (see the module
            documentation); the motion never ends, only the beats can stop.
        limit_policy, keypose_detector: As in :func:`retempo.scale`.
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
        loop: bool = False,
        limit_policy: str | None = None,
        keypose_detector: str | None = None,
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
        if not isinstance(loop, (bool, np.bool_)):
            raise RetempoError(f"loop: expected True or False, got {loop!r}")
        plan = resolve(
            trajectory,
            beats,
            speed=1.0,
            robot=robot,
            limits=limits,
            rate=rate,
            limit_policy=limit_policy,
        )
        self._plan = plan
        self.rate: float = plan.rate
        """Control rate [Hz]."""
        self.joint_names: tuple[str, ...] = plan.output_names
        self.scaled_joints: tuple[str, ...] = plan.scaled
        self.lookahead_beats = int(lookahead_beats)
        self.count_in = int(count_in)
        self.margin = margin
        self.loop = bool(loop)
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
        # Centre poses of degraded plans stay this far inside the position range.
        span = lim.upper - lim.lower
        self._inner = np.where(np.isfinite(span), _CENTRE_ROOM * span, 0.0)
        self._pos_room = np.where(np.isfinite(span), _POS_MARGIN * span, 0.0)
        # Transitions are convex combinations of two pieces' positions, each
        # within the range: only their velocity and acceleration are checked.
        self._free_lo = np.full(len(plan.scaled), -np.inf)
        self._free_hi = np.full(len(plan.scaled), np.inf)
        # The hierarchy and reference, fitted once, exactly as scale() does.
        q = plan.source_columns()
        u_all = np.asarray(plan.source.to_beats(plan.trajectory.times), dtype=float)
        lo, hi = plan.u_range
        origin = math.floor(lo + 1e-9)
        keep = (u_all >= origin - 1e-9) & (u_all <= math.ceil(hi - 1e-9) + 1e-9)
        u, q = u_all[keep], q[keep]
        kp = keypose_beats(keyposes, plan, plan.source_columns(), keypose_detector)
        self._period: int | None = None
        kp_h, hi_h = kp, hi
        if self.loop:
            period = math.floor(hi - lo + 1e-9) - 1
            if period < 1:
                raise RetempoError(
                    f"loop: the motion covers {hi - lo:.3g} beats; looping needs at least 2 "
                    "(one to play, one to blend back into the start)"
                )
            passes = 2 + math.ceil((self.lookahead_beats + 8) / period)
            u, q, kp_h = _looped(u, q, kp, lo, period, passes)
            self._period, hi_h = period, lo + passes * period
        w = sample_weights(u, kp_h, int(levels), positive_scalar("window", window), sparse)
        rest = plan.held[plan.scaled_columns] if robot is not None else np.mean(q, axis=0)
        # The live tempo is not known yet: the reference reaches each keypose
        # as the source tempo allows (faster beats degrade as they come).
        kp_t = np.asarray(plan.source.to_time(kp_h), dtype=float) if kp_h.size else None
        dec = decompose(u, q, kp_h, int(levels), origin, w, rest, lim, keypose_times=kp_t)
        hier = dec.hierarchy
        self._ref, self._ref_origin, self._ref_spacing = (
            dec.reference,
            dec.reference_origin,
            dec.reference_spacing,
        )
        self._layers = dec.layers
        self._origin, self._spacing = hier.origin, hier.spacing
        # Knot intervals of each kernel layer per interval of layer 0.
        self._per_interval = [
            round((c.shape[0] - 3) / hier.layers[0].n_intervals) for c in self._layers
        ]
        self._u_range = (float(lo), math.inf if self.loop else float(hi))
        """Motion beats the performance can play (a looped take has no end)."""
        self._h_range = (float(lo), float(hi_h))
        self.keypose_beats: FloatArray = kp
        """Keyposes as motion beat parameters (of one pass when looping)."""
        self._kp_h = kp_h
        self._source_interval = float(np.median(np.diff(plan.source.times)))
        self._held = plan.held.copy()
        self._cols = plan.scaled_columns
        start = np.asarray(hier(np.array([lo])), dtype=float).reshape(-1)
        self._start_posture = np.clip(start, lim.lower, lim.upper)
        self.log: list[dict[str, Any]] = []
        """Events in order: ``beat`` (heard vs predicted time; ``merged`` for a
        near-duplicate), ``replan`` (time, beat, old/new predicted beat times,
        transition, ``degraded`` joints), ``adjustment`` (attenuation, degraded
        plans, lengthened or refused transitions, clamped commands),
        ``warning`` (once per cause, also sent to the ``retempo.perform``
        logger), ``stop``."""
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget all beats: hold the start posture again."""
        self._heard: list[float] = []
        self._since = 0  # index into intervals where the current tempo started
        self._starts: list[float] = [-math.inf]
        self._pieces: list[Any] = [_Hold(self._start_posture)]
        self._now = -math.inf
        self._early = -math.inf  # the latest command time before the first beat
        self._clamped = False  # whether the last command was clamped
        self._stop_at: float | None = None
        self._stop_d = 0.0
        self._stop_reason = ""
        self._stopped = False
        self._paused = False  # held after a plan ran out; the next beat re-enters
        self._rest_time = math.inf
        self._predicted: list[float] = []
        self._plan_piece: Any = None
        self._warned: set[str] = set()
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

    def _warn(self, cause: str, message: str) -> None:
        """One ``logging`` warning (and one ``warning`` log entry) per cause."""
        if cause in self._warned:
            return
        self._warned.add(cause)
        _logger.warning("%s", message)
        self.log.append({"kind": "warning", "cause": cause, "detail": message})

    # -------------------------------------------------------------- prediction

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

    def _make_plan(
        self,
        b: int,
        margin: float,
        complete: bool = False,
        lam: float = 1.0,
        old_times: FloatArray | None = None,
        now: float | None = None,
    ) -> tuple[_PlanPiece, FloatArray, bool] | None:
        """The kernel's plan for motion beat ``b`` at ``margin``: ``(piece,
        predicted beat times, feasible)``, or None when the kernel fails or
        the window is too short. With ``complete`` the plan keeps ``margin``
        of the velocity and acceleration limits only (positions need none
        for transitions, see :meth:`_transition_ok`; they keep
        ``_POS_MARGIN`` of the range) and an infeasible plan is finished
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
        vel, acc, kernel_margin = self._vel, self._acc, margin
        if complete:
            # The kernel applies one margin to every limit: the velocity and
            # acceleration limits passed carry the plan's margin instead.
            kernel_margin = _POS_MARGIN
            keep = (1.0 - margin) / (1.0 - _POS_MARGIN)
            vel = self._vel * keep
            acc = None if self._acc is None else self._acc * keep
        try:
            scaled = _core.scale_layers(
                layers,
                origin,
                self._spacing / self._per_interval[0],
                ref,
                ref_origin,
                self._ref_spacing,
                self._lo_b,
                self._hi_b,
                vel,
                acc,
                bounds,
                np.ascontiguousarray(times),
                self.rate,
                self._oversample,
                kernel_margin,
                self._blend,
                # An infeasible plan is degraded from its complete search.
                fail_fast=not complete,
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
        piece = _PlanPiece(scaled, float(span[0]), float(span[1]), shift)
        piece.times = full
        return piece, pred, scaled.feasible

    def _degrade(self, plan: _PlanPiece, margin: float) -> tuple[Any, list[dict[str, Any]]]:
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
        q, eq = g[0], _slack(g[0])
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
            rates = [(np.max(np.abs(g[1]) + _slack(g[1]), axis=0), self._vel, "velocity")]
            if self._acc is not None:
                rates.append(
                    (np.max(np.abs(g[2]) + _slack(g[2]), axis=0), self._acc, "acceleration")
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
        return _Squeezed(plan, np.where(beta < 1.0, c, 0.0), beta), records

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
        q, eq = g[0], _slack(g[0])
        if positions and (
            np.any(q + eq > self._hi_b + 1e-12) or np.any(q - eq < self._lo_b - 1e-12)
        ):
            return False
        if np.any(np.abs(g[1]) + _slack(g[1]) > self._vel * (1.0 - 1e-9)):
            return False
        return self._acc is None or not np.any(
            np.abs(g[2]) + _slack(g[2]) > self._acc * (1.0 - 1e-9)
        )

    def _transition_ok(self, trial: _Blend, t: FloatArray, old: list[Any], new: list[Any]) -> bool:
        """:meth:`_ok` of the transition ``trial`` on the uniform grid ``t``
        (spacing at most ``1 / (rate * check_oversample)``, from its start to
        its end), given both pieces' derivatives there."""
        # The blend and its check in one pass in the core (as _within would).
        return _core.blend_within(
            t, trial.t0, trial.d, old, new, self._free_lo, self._free_hi, self._vel, self._acc
        )

    def _agree(self, old: list[FloatArray], new: list[FloatArray]) -> bool:
        """Whether two pieces sampled over a transition are the same motion
        (to ``_AGREE`` of the limits): the transition is then the new plan
        itself, which the kernel has checked."""
        if np.max(np.abs(old[0] - new[0])) > _AGREE:
            return False
        if np.any(np.max(np.abs(old[1] - new[1]), axis=0) > _AGREE * self._vel):
            return False
        return self._acc is None or not np.any(
            np.max(np.abs(old[2] - new[2]), axis=0) > _AGREE * self._acc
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
        from_rest = first or self._paused
        old = self._active(now)
        old_pred = list(self._predicted)
        old_times = None if first else self._plan_piece.times
        interval = float(self._intervals(1)[0])
        attempts = 0
        # The plan for the heard beats, attenuated further (larger margins),
        # then (when no transition to it keeps the limits, as when a beat
        # is far from its prediction) plans that correct the timing only
        # partly: their target times move a share ``lam`` of the way from
        # the current plan's to the heard ones, and later beats correct the
        # rest.
        schedule = [(1.0, m) for m in (self.margin, *(m for m in _MARGINS if m > self.margin))]
        if not from_rest:
            schedule += [(lam, self.margin) for lam in _EASE]
        # From rest the transition may be longer: the posture held has no end.
        span_list = _SPANS + (3.0,) if from_rest else _SPANS
        raw: _PlanPiece | None = None  # an infeasible kernel result, degraded per margin
        raw_lam = None
        base = None  # the first plan tried: the one a fade-in draws toward the pose held
        for lam, margin in schedule:
            attempts += 1
            degraded: list[dict[str, Any]] = []
            if raw is None or raw_lam != lam:
                raw = None
                made = self._make_plan(b, margin, lam=lam, old_times=old_times, now=now)
                if made is None:
                    continue
                new, pred, feasible = made
                if not feasible:
                    # Degrade instead of freezing: the complete search with the
                    # position margin relaxed, then (if that is infeasible too)
                    # the joints it could not fix drawn toward a centre pose.
                    made = self._make_plan(b, margin, True, lam=lam, old_times=old_times, now=now)
                    if made is None:
                        continue
                    new, pred, feasible = made
                    if not feasible:
                        raw, raw_lam = new, lam
            if raw is not None:
                new, degraded = self._degrade(raw, margin)
            if first:
                # Start from rest at the start posture, blending into the motion
                # from its first beat on (C2, like every re-plan).
                now = max(now, new.start)
            if base is None:
                base = (new, pred, degraded, margin)
            d = self._switch(old, new, now, interval, span_list, from_rest, raw is None)
            if d is not None:
                self._commit(b, now, _Blend(old, new, now, d), pred, old_pred, d, margin,
                             attempts, degraded, lam)  # fmt: skip
                return
        # Fading in: from rest (or a faded plan), the plan drawn toward the
        # posture held, c + beta (theta - c), beta growing beat by beat.
        inner = old.new if isinstance(old, _Blend) else old
        fading = isinstance(inner, _Squeezed) and inner.fade
        if base is not None and (from_rest or fading):
            new, pred, degraded, margin = base
            if fading:
                c, b0 = inner.c, float(inner.beta[0])
                betas = sorted({min(1.0, b0 + x) for x in (0.5, 0.25, 0.1)} | {b0}, reverse=True)
            else:
                c, betas = inner.at(now, 0), [0.5, 0.25, 0.1, 0.05]
            for beta in betas:
                attempts += 1
                faded = new if beta >= 1.0 else _Squeezed(new, c, np.full(c.size, beta), fade=True)
                d = self._switch(old, faded, now, interval, span_list, from_rest, False)
                if d is not None:
                    self._commit(b, now, _Blend(old, faded, now, d), pred, old_pred, d,
                                 margin, attempts, degraded, 1.0)  # fmt: skip
                    if beta < 1.0:
                        self.log.append(
                            {
                                "kind": "adjustment",
                                "action": "faded",
                                "time": now,
                                "beat": b,
                                "beta": beta,
                                "detail": f"the plan drawn toward the posture held: "
                                f"amplitude x{beta:g}, growing at the next beats",
                            }
                        )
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
        self._warn(
            "kept plan",
            f"performer: no transition to beat {b} at {now:.3f} s kept the limits; it keeps "
            "the current plan (and pauses at its end unless a later beat re-plans)",
        )
        if self._paused:
            # Held: only the beats stopping ends the performance.
            self._stop_at = self._heard[-1] + _MISS * float(self._intervals(1)[0])
            self._stop_d = float(self._intervals(1)[0])
            self._stop_reason = "beats stopped"
        elif self._plan_piece is not None and not self._stopped:
            self._schedule_stop(self._plan_piece)

    def _switch(
        self,
        old: Any,
        new: Any,
        now: float,
        interval: float,
        span_list: tuple[float, ...],
        from_rest: bool,
        agree: bool,
    ) -> float | None:
        """The shortest transition length [s] from ``old`` to ``new`` at
        ``now`` that keeps the limits, or None. With ``agree``, plans that are
        the same motion switch without a check."""
        if getattr(new, "start", -math.inf) > now + 1e-9:
            # The plan is verified from its start on only.
            return None
        t_end = min(old.end, new.end)
        spans = [d for d in (min(s * interval, t_end - now) for s in span_list) if d > 1e-3]
        if not spans:
            return None
        if t_end - now > spans[-1] + 1e-3 and not from_rest:
            spans.append(t_end - now)  # all that is left of the current plan
        # Transition lengths are multiples of the shortest: on one grid
        # through all their ends, each checks a prefix of the same samples
        # of both pieces. A length cut short by a plan's end gets its own.
        unit = _SPANS[0] * interval
        pair = _OnGrid(
            old, new, now, unit / math.ceil(unit * self.rate * self._check), self._orders
        )
        for i, d in enumerate(spans):
            trial = _Blend(old, new, now, d)
            k = d / pair.h
            # The kernel has checked the plan itself in continuous time (a
            # degraded plan has been measured): only the transition.
            if abs(k - round(k)) < 1e-6:
                samples = pair.first(max(3, round(k) + 1))
                # Beats where they were predicted: the plans agree, and the
                # transition is the new plan (exactly the offline result).
                if (i == 0 and agree and self._agree(*samples[1:])) or self._transition_ok(
                    trial, *samples
                ):
                    return d
            elif self._ok(trial, now, now + d, positions=False):
                return d
        return None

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
        degraded: list[dict[str, Any]],
        lam: float = 1.0,
    ) -> None:
        self._install(t0, piece)
        new = piece.new if isinstance(piece, _Blend) else piece
        self._plan_piece = new
        self._paused = False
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
                "degraded": [r["joint"] for r in degraded],
                "timing_share": lam,
            }
        )
        if lam < 1.0:
            self.log.append(
                {
                    "kind": "adjustment",
                    "action": "eased timing",
                    "time": t0,
                    "beat": b,
                    "detail": f"a full timing correction broke the limits: the plan moves its "
                    f"beats {lam:g} of the way to the heard ones",
                }
            )
        if degraded:
            self.log.append(
                {
                    "kind": "adjustment",
                    "action": "degraded",
                    "time": t0,
                    "beat": b,
                    "joints": degraded,
                    "detail": "no weighting meets the limits: "
                    + ", ".join(
                        f"{r['joint']} x{r['beta']:.3g} toward {r['centre']:.3g} rad "
                        f"({'/'.join(r['limits'])})"
                        for r in degraded
                    ),
                }
            )
            self._warn(
                "degraded",
                f"performer: beat {b}: no weighting of the layers meets the limits; "
                "the joints that still exceed them are drawn toward a centre pose "
                "(see the 'degraded' entries of Performer.log)",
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

    def _schedule_stop(self, plan: Any) -> None:
        """Where the performer decelerates if no further beat comes: after
        more than 2 predicted intervals, or in time to halt by the plan's end."""
        interval = float(self._intervals(1)[0])
        t_miss = self._heard[-1] + _MISS * interval
        ends = self._period is None and (
            plan.end
            >= plan.s.beat_times(np.array([self._u_range[1] - plan.shift - 1e-9]))[0] - 1e-9
        )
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
        if t_d >= t_miss:
            self._stop_reason = "beats stopped"
        else:
            self._stop_reason = "motion ended" if ends else "plan ran out"

    def _maybe_stop(self, t: float) -> None:
        if self._stopped or self._stop_at is None or t < self._stop_at:
            return
        t0, d = self._stop_at, self._stop_d
        src = self._active(t0)
        decel = _Decel(src, t0, d)
        self._install(t0, decel)
        halt = t0 + d
        if self._stop_reason == "plan ran out":
            # No re-plan kept the limits while beats still come: halt, hold
            # the posture and re-enter the dance from rest at the next beat.
            self._install(halt, _Hold(decel.at(halt, 0)))
            self._paused = True
            # Held until the next beat; if none comes, the beats stopped.
            interval = float(self._intervals(1)[0])
            self._stop_at = max(halt, self._heard[-1] + _MISS * interval)
            self._stop_d = interval
            self._stop_reason = "beats stopped"
            self.log.append(
                {
                    "kind": "pause",
                    "time": t0,
                    "reason": "no re-plan kept the limits",
                    "deceleration": d,
                    "halt": halt,
                }
            )
            self._warn(
                "paused",
                f"performer: at {t0:.3f} s the last plan ran out with no re-plan within the "
                "limits: it halts and re-enters the dance from rest at the next beat",
            )
            return
        self._stopped = True
        q0 = decel.at(halt, 0)
        target = q0
        kp_time = kp_beat = None
        if self._stop_reason != "motion ended" and self._kp_h.size:
            plan = self._plan_piece
            assert plan is not None
            kp_t = plan.s.beat_times(self._kp_h)
            passed = np.flatnonzero(kp_t <= decel.halt + 1e-9)
            if passed.size:
                kp_time = float(kp_t[passed[-1]])
                kp_beat = float(self._kp_h[passed[-1]]) + plan.shift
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
        re-plan from the current state.

        A beat closer to the previous one than 10 % of the predicted interval
        (before a tempo is known, of the source's median beat interval) is a
        double trigger: it is merged into the previous beat (logged as a
        ``beat`` entry with ``merged``) and changes nothing."""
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
        if self._heard:
            gap = t - self._heard[-1]
            tolerance = _MERGE * float(self._intervals(1)[0])
            if gap < tolerance:
                self.log.append(
                    {"kind": "beat", "time": t, "index": None, "predicted": None, "error": None,
                     "merged": self._heard[-1]}
                )  # fmt: skip
                self._warn(
                    "merged beat",
                    f"performer: a beat at {t:.6g} s came {gap:.3g} s after the previous one "
                    f"(under {tolerance:.3g} s, 10 % of the beat interval): merged into it",
                )
                return
        elif self._early > t + max(1.0, 2.0 * self._source_interval):
            self._warn(
                "commands before the music",
                f"performer: command() reached {self._early:.6g} s before the first beat, "
                f"heard at {t:.6g} s: the command clock is ahead of the beats; the "
                "performance follows the beats",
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

    def command(self, t: float) -> FloatArray:
        """Joint positions [rad] over :attr:`joint_names` at time ``t`` [s]."""
        t = self._clock(t)
        piece = self._pieces[bisect.bisect_right(self._starts, t) - 1]
        out = self._held.copy()
        out[self._cols] = piece.at(t, 0)
        return out

    def state(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Positions [rad] and velocities [rad/s] over :attr:`joint_names` at ``t`` [s]."""
        t = self._clock(t)
        piece = self._pieces[bisect.bisect_right(self._starts, t) - 1]
        q = self._held.copy()
        q[self._cols] = piece.at(t, 0)
        v = np.zeros_like(q)
        v[self._cols] = piece.at(t, 1)
        return q, v

    def acceleration(self, t: float) -> FloatArray:
        """Accelerations [rad/s^2] over :attr:`joint_names` at ``t`` [s]."""
        t = self._clock(t)
        piece = self._pieces[bisect.bisect_right(self._starts, t) - 1]
        a = np.zeros(len(self.joint_names))
        a[self._cols] = piece.at(t, 2)
        return a

    def sample(self, times: Any) -> tuple[FloatArray, FloatArray]:
        """Positions [rad] and velocities [rad/s] of :attr:`scaled_joints`,
        ``(len(times), joints)`` each, at the sorted ``times`` [s], from the
        plan as it stands: one evaluation per plan piece, and unlike
        :meth:`state` no effect on the performance clock (for measuring a
        finished performance)."""
        t = as_float_array("times", times, (1,))
        check_finite("times", t)
        idx = np.searchsorted(np.array(self._starts), t, side="right") - 1
        q = np.empty((t.size, self._cols.size))
        v = np.empty_like(q)
        for i in np.unique(idx):
            m = idx == i
            g = self._pieces[i].upto(t[m], 2)
            q[m], v[m] = g[0], g[1]
        return q, v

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


def _slack(g: FloatArray) -> FloatArray:
    """The possible overshoot between grid points of sampled ``g``: 2 * h^2/8
    * |g''| per point (g'' from second differences; the ends take their
    neighbour's), then the largest over each point and its two neighbours."""
    c = np.empty_like(g)
    np.abs(g[2:] - 2.0 * g[1:-1] + g[:-2], out=c[1:-1])
    c[1:-1] *= 0.25
    c[0], c[-1] = c[1], c[-2]
    out = c.copy()
    np.maximum(out[1:], c[:-1], out=out[1:])
    np.maximum(out[:-1], c[1:], out=out[:-1])
    return out


def _looped(
    u: FloatArray, q: FloatArray, kp: FloatArray, lo: float, period: int, passes: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Samples ``(u, q)`` [beats] of a take repeated ``passes`` times every
    ``period`` beats from beat ``lo``, and its keyposes. Each later pass
    starts with one beat that blends the take's continuation past
    ``lo + period`` into its start, ``(1 - alpha) q(r + period) + alpha q(r)``
    with the quintic ``alpha`` (C2: the joins have the take's own derivatives
    up to the second); keyposes inside those beats are dropped."""
    first = u < lo + period - 1e-9
    us, qs = [u[first]], [q[first]]
    body = (u >= lo - 1e-9) & (u < lo + period - 1e-9)
    r = u[body]
    x = np.clip(r - lo, 0.0, 1.0)
    a = _alpha_many(x)[0][:, None]
    join = np.where(
        (x < 1.0)[:, None], (1.0 - a) * interp_rows(r + period, u, q) + a * q[body], q[body]
    )
    kps = [kp[kp < lo + period - 1e-9]]
    later = kp[(kp >= lo + 1.0) & (kp < lo + period - 1e-9)]
    for k in range(1, passes):
        us.append(r + k * period)
        qs.append(join)
        kps.append(later + k * period)
    us.append(np.array([lo + passes * period]))
    qs.append(interp_rows(np.array([lo + period]), u, q))
    return np.concatenate(us), np.concatenate(qs), np.concatenate(kps)


# ------------------------------------------------------------------- CLI and demo


def stream_trajectory(performer: Performer, beat_times: Any) -> JointTrajectory:
    """The commands of :meth:`Performer.stream` over ``beat_times`` [s] as a
    :class:`JointTrajectory` over :attr:`Performer.joint_names`."""
    rows = list(performer.stream(beat_times))
    times = np.array([t for t, _ in rows])
    q = np.stack([p for _, p in rows])
    return JointTrajectory(q, performer.joint_names, times=times)


def performance_report(
    performer: Performer, beat_times: FloatArray, traj: JointTrajectory
) -> dict[str, Any]:
    """Summary of a performance: beat prediction errors, re-plans, and the
    limits measured on a grid 8x denser than the commands."""
    lim = performer.limits
    t = traj.times
    q_d, v_d = performer.sample(np.linspace(t[0], t[-1], (t.size - 1) * 8 + 1))
    errors = [e["error"] for e in performer.log if e["kind"] == "beat" and e["error"] is not None]
    replans = [e for e in performer.log if e["kind"] == "replan"]
    return {
        "beats": int(beat_times.size),
        "duration_s": float(t[-1] - t[0]),
        "rate_hz": performer.rate,
        "replans": len(replans),
        "adjustments": [e for e in performer.log if e["kind"] == "adjustment"],
        "stops": [e for e in performer.log if e["kind"] == "stop"],
        "pauses": [e for e in performer.log if e["kind"] == "pause"],
        "warnings": [e["detail"] for e in performer.log if e["kind"] == "warning"],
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
