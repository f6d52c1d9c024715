"""The online :class:`Performer` (see the package documentation)."""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from .. import _core
from .._validate import FloatArray, as_float_array, check_finite, int_at_least, positive_scalar
from ..errors import RetempoError
from ..limits import JointLimits
from ..scaling.decomposition import decompose, keypose_beats, sample_weights
from ..scaling.plan import resolve
from ..trajectory import JointTrajectory
from .pieces import Blend, Decel, Hold, Move, OnGrid, PlanPiece, Squeezed, looped
from .planning import POS_MARGIN, Planning
from .tempo import Tempo

_MISS = 2.0  # predicted intervals without a beat before stopping
_MARGINS = (0.15, 0.3, 0.45)  # escalating attenuation of a new plan
_SPANS = (0.5, 1.0, 1.5, 2.0)  # transition lengths tried [predicted intervals]
_MERGE = 0.1  # a beat closer than this share of the interval is merged into the last


_CENTRE_ROOM = 0.1  # centre poses of degraded plans stay this share of the range inside
_EASE = (0.5, 0.25, 0.0)  # shares of a timing correction tried when a full one fails


_logger = logging.getLogger(__name__)


class Performer(Tempo, Planning):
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
        self._set_limits(lim)
        kp, lo, hi, hier = self._fit(
            plan, robot, keyposes, keypose_detector, levels, window, sparse
        )
        self.keypose_beats: FloatArray = kp
        """Keyposes as motion beat parameters (of one pass when looping)."""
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

    def _set_limits(self, lim: JointLimits) -> None:
        """The limits as the plans and their checks use them."""
        self.limits: JointLimits = lim
        self._lo_b = np.ascontiguousarray(lim.lower)
        self._hi_b = np.ascontiguousarray(lim.upper)
        self._vel = np.ascontiguousarray(lim.velocity)
        self._acc = None if lim.acceleration is None else np.ascontiguousarray(lim.acceleration)
        self._orders = 2 if self._acc is None else 3  # derivatives the checks need
        # Centre poses of degraded plans stay this far inside the position range.
        span = lim.upper - lim.lower
        self._inner = np.where(np.isfinite(span), _CENTRE_ROOM * span, 0.0)
        self._pos_room = np.where(np.isfinite(span), POS_MARGIN * span, 0.0)
        # Transitions are convex combinations of two pieces' positions, each
        # within the range: only their velocity and acceleration are checked.
        free = np.full(lim.lower.size, np.inf)
        # Built once: the kernel's limits, those of plans that keep a share of
        # the rates (per margin, see _make_plan) and the transitions' (their
        # positions need none, see _transition_ok).
        self._core_limits = lim.kernel()
        self._kept_rates: dict[float, Any] = {}
        self._transition_limits = _core.Limits(-free, free, self._vel, self._acc)

    def _fit(
        self,
        plan: Any,
        robot: Any,
        keyposes: Any,
        keypose_detector: Any,
        levels: int,
        window: float,
        sparse: float,
    ) -> tuple[FloatArray, float, float, Any]:
        """The hierarchy and reference, fitted once, exactly as scale() does
        (twice over and more when looping). Returns ``(keyposes, lo, hi,
        hierarchy)``."""
        lim = plan.limits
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
            u, q, kp_h = looped(u, q, kp, lo, period, passes)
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
        self._kp_h = kp_h
        return kp, lo, hi, hier

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget all beats: hold the start posture again."""
        self._heard: list[float] = []
        self._since = 0  # index into intervals where the current tempo started
        self._starts: list[float] = [-math.inf]
        self._pieces: list[Any] = [Hold(self._start_posture)]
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
        raw: PlanPiece | None = None  # an infeasible kernel result, degraded per margin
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
                self._commit(b, now, Blend(old, new, now, d), pred, old_pred, d, margin,
                             attempts, degraded, lam)  # fmt: skip
                return
        # Fading in: from rest (or a faded plan), the plan drawn toward the
        # posture held, c + beta (theta - c), beta growing beat by beat.
        inner = old.new if isinstance(old, Blend) else old
        fading = isinstance(inner, Squeezed) and inner.fade
        if base is not None and (from_rest or fading):
            new, pred, degraded, margin = base
            if fading:
                c, b0 = inner.c, float(inner.beta[0])
                betas = sorted({min(1.0, b0 + x) for x in (0.5, 0.25, 0.1)} | {b0}, reverse=True)
            else:
                c, betas = inner.at(now, 0), [0.5, 0.25, 0.1, 0.05]
            for beta in betas:
                attempts += 1
                faded = new if beta >= 1.0 else Squeezed(new, c, np.full(c.size, beta), fade=True)
                d = self._switch(old, faded, now, interval, span_list, from_rest, False)
                if d is not None:
                    self._commit(b, now, Blend(old, faded, now, d), pred, old_pred, d,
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
        pair = OnGrid(old, new, now, unit / math.ceil(unit * self.rate * self._check), self._orders)
        for i, d in enumerate(spans):
            trial = Blend(old, new, now, d)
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
        new = piece.new if isinstance(piece, Blend) else piece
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
            if self._acc is None or self._ok(Decel(plan, t_d, d), t_d, t_d + d):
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
        decel = Decel(src, t0, d)
        self._install(t0, decel)
        halt = t0 + d
        if self._stop_reason == "plan ran out":
            # No re-plan kept the limits while beats still come: halt, hold
            # the posture and re-enter the dance from rest at the next beat.
            self._install(halt, Hold(decel.at(halt, 0)))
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
            self._install(halt, Move(q0, target, halt, dur))
            self._rest_time = halt + dur
        else:
            self._install(halt, Hold(q0))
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
