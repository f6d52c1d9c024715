"""Temporal scaling under joint limits (Sec. III of the paper).

:func:`scale` plays a dance on a new beat grid (``speed`` times faster, or any
target grid, tempo changes included) so that the robot's position, velocity
and acceleration limits hold in continuous time, the keyposes land on the
beat, and as much detail is kept as the limits allow:

1. The motion is put on the source beat grid and decomposed into a
   hierarchical B-spline with knots on the beats (Sec. II-A), sampled densely
   around keyposes and sparsely elsewhere (Fig. 5), with zero velocity at the
   keyposes in every layer (Eq. 10-12). The keypose postures are pinned in
   the coarsest layer and every finer layer vanishes there, so the keyposes
   survive any attenuation of detail (Insight 2) and blending between
   segments cannot set them moving. A keypose closer than two beats to
   another is pinned in the coarsest finer layer with room for it
   (:func:`pin_levels`); the layers are then corrected (each finer layer
   less the smoothest curve through its values and slopes at the pins, the
   coarsest plus their sum, so the motion is unchanged) so that it too
   survives any attenuation of detail.
2. A C2 time warp maps output time to beats through the target beat times,
   so velocities are limited in output time: dtheta/dt = dtheta/du du/dt.
3. Per beat segment and joint the Rust core attenuates the layer weights from
   the finest layer down, in closed form, until the limits hold (Eq. 13-15,
   Fig. 6). Attenuating the coarsest layer draws the motion toward a
   reference (the curve through the keyposes, or the rest pose), never toward
   zero. The reference moves from keypose to keypose only as far as the
   limits allow in the time between them, so a fully attenuated segment
   always meets them; a keypose it cannot reach is reported with the
   distance, the time and the limits. Neighbouring segments are joined by
   the quintic blend of Eq. 16-17 and re-checked until nothing is violated.
4. The final trajectory is verified exactly in continuous time (every
   polynomial piece of position, velocity and acceleration, blends included,
   through its extrema); a segment and joint is infeasible only where that
   verification finds the output beyond a limit.
5. Where a joint still breaks a limit (rare, after step 3: the tempo
   changing within a move, say), the default policy ``"degrade"`` draws that
   joint's whole motion toward a centre pose, ``c + beta (theta - c)``, with
   the largest ``beta`` that the exact extremes allow: the result always
   respects the limits, and the report lists what was given up.

Position limits: the motion and the keypose postures are kept at least
``ROOM`` (a relative 1e-5 of each joint's range) inside the range, so that a
retarget that rides on a limit is not infeasible.
"""

from __future__ import annotations

import json
import logging
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _core
from ._decomposition import (
    MOVE_LIMIT,
    REACH_SAFETY,
    Decomposition,
    clear_keyposes,
    decompose,
    keypose_beats,
    keypose_hierarchy,
    reach,
    rest_to_rest,
    sample_weights,
    segment_boundaries,
)
from ._interp import interp_rows
from ._io import plain
from ._plan import Plan, resolve
from ._validate import FloatArray, as_float_array, check_finite, int_in_range, positive_scalar
from .beats import BeatGrid
from .bspline import Hierarchy
from .errors import InfeasibleError, RetempoError
from .limits import JointLimits
from .trajectory import JointTrajectory, atomic_write_text

__all__ = ["ScaleReport", "ScaleResult", "keypose_hierarchy", "scale"]

POLICIES = ("degrade", "error", "clamp", "stretch")
DEFAULT_POLICY = "degrade"
ROOM = 1e-5
"""Relative distance of the motion from its position limits (see the module docs)."""
MAX_LEVELS = 12
MAX_OVERSAMPLE = 64
_KEPT_DEG = 0.5  # a keypose is kept within this posture error [deg] ...
_KEPT_SPEED = 0.01  # ... and this |v| / v_max

log = logging.getLogger("retempo.scale")


@dataclass
class ScaleReport:
    """What :func:`scale` achieved. The maxima are exact in continuous time
    (the kernel verifies every polynomial piece through its extrema)."""

    feasible: bool
    max_position_violation: float
    """Largest excursion beyond a position limit [rad] (0 when inside)."""
    max_velocity_ratio: float
    """max |v| / v_max over joints and time."""
    max_acceleration_ratio: float | None
    """max |a| / a_max, or None when acceleration is not limited."""
    iterations: int
    """Blend re-check sweeps of the weight search (plus stretch rounds)."""
    keypose_error: FloatArray
    """Per keypose, the largest joint-angle error against the original [rad]."""
    retained_energy: FloatArray
    """Per layer, the layer's weights averaged over segments and joints, each
    weighted by the layer's energy there (1 = all of the layer kept): how much
    of the detail that is really there survives."""
    adjustments: list[dict[str, Any]] = field(default_factory=list)
    """Clamps, stretches and attenuations made by the policy."""
    problems: list[dict[str, Any]] = field(default_factory=list)
    """(segment, joint) pairs no weighting could make feasible: where the
    weight search's result breaks a limit, verified exactly (value reached
    and limit). With ``"degrade"`` these were then attenuated (see
    ``adjustments``)."""
    speed: float | None = None
    """Mean tempo ratio target / source."""
    degraded: bool = False
    """Whether joints were attenuated beyond the weight search to meet the limits."""
    keyposes_missed: list[dict[str, Any]] = field(default_factory=list)
    """Keyposes not kept (posture error over 0.5 deg or |v| over 1 % of v_max at
    the target beat), with the achieved error and the reason."""
    exact: bool = True
    """Whether the maxima are exact (else some are sound upper bounds)."""

    def to_dict(self) -> dict[str, Any]:
        out = {k: plain(v) for k, v in self.__dict__.items()}
        # Keys carry their units.
        out["max_position_violation_rad"] = out.pop("max_position_violation")
        kp = out.pop("keypose_error")
        out["keypose_error_rad"] = kp
        out["keypose_error_deg"] = [math.degrees(x) for x in kp]
        return out

    def save(self, path: Any) -> None:
        """Write :meth:`to_dict` as JSON, atomically."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    def summary(self) -> str:
        acc = "-" if self.max_acceleration_ratio is None else f"{self.max_acceleration_ratio:.3f}"
        kp = self.keypose_error
        kp_text = (
            f"{np.degrees(np.median(kp)):.3f} deg median, {np.degrees(np.max(kp)):.3f} deg worst"
            if kp.size
            else "none"
        )
        kept = ", ".join(f"{e:.2f}" for e in self.retained_energy)
        lines = [
            f"feasible: {self.feasible}",
            f"max position violation: {self.max_position_violation:.3g} rad",
            f"max velocity / limit: {self.max_velocity_ratio:.3f}",
            f"max acceleration / limit: {acc}",
            f"keypose error: {kp_text} over {kp.size} keyposes",
            f"detail kept per layer (coarse to fine): {kept}",
            f"weight-search sweeps: {self.iterations}",
        ]
        for a in self.adjustments:
            lines.append(f"adjustment: {a['kind']} {a.get('detail', '')}".rstrip())
        label = "not kept" if self.feasible else "infeasible"
        for p in self.problems[:10]:
            lines.append(
                f"{label}: segment {p['segment']} (beats {p['beats'][0]:g}-{p['beats'][1]:g})"
                f" joint {p['joint']}: {p['kind']} {p['value']:.4g} beyond {p['limit']:.4g}"
            )
        if len(self.problems) > 10:
            lines.append(f"... and {len(self.problems) - 10} more")
        for k in self.keyposes_missed[:10]:
            lines.append(
                f"keypose at beat {k['beat']:g} missed: {k['error_deg']:.2f} deg, "
                f"|v|/v_max {k['speed_ratio']:.3f} ({k['reason']})"
            )
        if len(self.keyposes_missed) > 10:
            lines.append(f"... and {len(self.keyposes_missed) - 10} more keyposes missed")
        return "\n".join(lines)


class ScaleResult:
    """The scaled motion: a trajectory at the output rate, the continuous
    result behind it, and how it was obtained."""

    def __init__(
        self,
        plan: Plan,
        scaled: Any,
        keypose_beats: FloatArray,
        boundaries: FloatArray,
        report: ScaleReport,
        samples: FloatArray,
        affine: tuple[FloatArray, FloatArray] | None = None,
    ) -> None:
        self._plan = plan
        self._scaled = scaled
        self._cols = plan.scaled_columns
        # (centre, beta) per scaled joint: theta' = c + beta (theta - c).
        self._affine = affine
        ends = scaled.boundary_times()
        self._span = (float(plan.times[0]), max(float(plan.times[-1]), float(ends[-1])))
        # `samples`: the scaled joints at the output times (from the report's pass).
        self.trajectory: JointTrajectory = plan.assemble(samples)
        self.weights: FloatArray = scaled.weights()
        """Layer weights, (segments, levels, joints) over the scaled joints, in [0, 1]."""
        self.detail_levels: FloatArray = scaled.levels()
        """Detail level per segment and joint, (segments, joints), in [0, levels]:
        ``a`` keeps the layers below ``floor(a)`` whole and layer ``floor(a)``
        at weight ``a - floor(a)`` (Fig. 6)."""
        self.segments: FloatArray = np.stack([boundaries[:-1], boundaries[1:]], axis=1)
        """Beat range [start, end) of each segment, (segments, 2)."""
        self.keypose_beats: FloatArray = keypose_beats
        self.keyposes: FloatArray = scaled.beat_times(keypose_beats)
        """Output times [s] of the keyposes (they sit on the target beats)."""
        self.pin_levels: np.ndarray = np.full(keypose_beats.size, -1, dtype=np.int64)
        """Per keypose, the layer that carries its posture and zero velocity
        (-1: none). Layer 0 carries keyposes two beats apart, a closer one
        the coarsest layer with room for it. Every pinned keypose survives
        any weighting of the detail (the layers the kernel weighs are
        corrected to pass through it, see
        :func:`retempo._decomposition.keypose_layers`), and any attenuation
        of the coarsest layer where the reference reaches it too."""
        self.report = report
        self.joint_names: tuple[str, ...] = plan.output_names
        self.scaled_joints: tuple[str, ...] = plan.scaled
        self.target_beats: BeatGrid = plan.target

    @property
    def levels(self) -> FloatArray:
        """Deprecated name of :attr:`detail_levels` (it is not the number of
        layers, which ``scale(levels=)`` sets)."""
        warnings.warn(
            "ScaleResult.levels is deprecated; use ScaleResult.detail_levels",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.detail_levels

    @property
    def pinned(self) -> np.ndarray:
        """Which keyposes some layer carries exactly (``pin_levels >= 0``)."""
        return self.pin_levels >= 0

    def evaluate(self, times: Any, nu: int = 0) -> FloatArray:
        """The continuous result at output times [s] (from the first sample to
        the last beat played): positions [rad] (nu=0), velocities [rad/s] (1)
        or accelerations [rad/s^2] (2), shape ``(len(times),
        len(joint_names))``; joints that are not scaled are held."""
        if isinstance(nu, bool) or nu not in (0, 1, 2):
            raise RetempoError(f"nu: must be 0, 1 or 2, got {nu!r}")
        t = as_float_array("times", times, (0, 1)).reshape(-1)
        check_finite("times", t)
        # The continuous result spans the segments, up to the last beat
        # played, which may fall a fraction of a sample after the last sample.
        lo, hi = self._span
        bad = np.flatnonzero((t < lo - 1e-9) | (t > hi + 1e-9))
        if bad.size:
            raise RetempoError(
                f"times[{bad[0]}] = {t[bad[0]]:g} s is outside the result [{lo:g}, {hi:g}] s"
            )
        out = np.zeros((t.size, len(self.joint_names)))
        if nu == 0:
            out[:] = self._plan.held
        out[:, self._cols] = _apply(self._affine, self._scaled.evaluate(np.clip(t, lo, hi), nu), nu)
        return out

    def __repr__(self) -> str:
        return (
            f"ScaleResult({self.trajectory!r}, feasible={self.report.feasible}, "
            f"{len(self.segments)} segments, {len(self.keyposes)} keyposes)"
        )


def _apply(affine: tuple[FloatArray, FloatArray] | None, x: FloatArray, nu: int) -> FloatArray:
    """``c + beta (x - c)`` for positions, ``beta x`` for their derivatives."""
    if affine is None:
        return x
    c, beta = affine
    return c + beta * (x - c) if nu == 0 else beta * x


def _retained(hier: Hierarchy, weights: FloatArray, boundaries: FloatArray) -> FloatArray:
    """Per layer, sum_s,j w E / sum_s,j E with E the layer's energy in segment s
    (the integral of its square over the segment, exact)."""
    out = np.ones(hier.levels)
    b = np.ascontiguousarray(boundaries, dtype=float)
    for k, layer in enumerate(hier.layers):
        c = np.ascontiguousarray(layer.coefficients)
        e = _core.segment_energy(c, layer.origin, layer.spacing, b)
        den = float(np.sum(e))
        out[k] = float(np.sum(weights[:, k] * e)) / den if den > 0 else 1.0
    return out


def _room(lim: JointLimits, margin: float) -> FloatArray:
    """Distance [rad] the motion keeps from each position limit."""
    span = lim.upper - lim.lower
    return np.where(np.isfinite(span), ROOM * span, 0.0)


def _run_kernel(dec: Decomposition, lim, bounds, target, plan, opts):
    return _core.scale_layers(
        dec.layers,
        dec.hierarchy.origin,
        dec.layer_spacing,
        dec.reference,
        dec.reference_origin,
        dec.reference_spacing,
        np.ascontiguousarray(lim.lower),
        np.ascontiguousarray(lim.upper),
        np.ascontiguousarray(lim.velocity),
        None if lim.acceleration is None else np.ascontiguousarray(lim.acceleration),
        bounds,
        np.ascontiguousarray(target.times),
        plan.rate,
        opts["oversample"],
        opts["margin"],
        opts["blend"],
    )


def _exact(scaled: Any) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, bool]:
    """Per joint ``(max, min)`` position, max ``|v|``, max ``|a|``, and whether exact."""
    v = scaled.verification()
    if v is None:  # only fail-fast runs, which scale() never makes
        raise RetempoError("internal: the kernel returned an unverified result")
    return v


def _attenuation(
    exact: tuple[FloatArray, FloatArray, FloatArray, FloatArray, bool],
    lim: JointLimits,
    room: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Per joint, the centre pose ``c`` and the largest ``beta`` in [0, 1] for
    which ``c + beta (theta - c)`` keeps every limit, from the exact extremes
    of ``theta``: velocity and acceleration scale by ``beta`` exactly, and
    the positions stay between ``c`` and the old extremes."""
    pmax, pmin, vmax, amax, _ = exact
    lo, hi = lim.lower + room, lim.upper - room
    c = np.clip(0.5 * (pmax + pmin), np.minimum(lo, hi), np.maximum(lo, hi))
    # A hair below each limit, so that round-off keeps the result inside.
    safe = 1.0 - 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = np.ones_like(c)
        beta = np.minimum(
            beta, np.where(vmax > lim.velocity * safe, lim.velocity * safe / vmax, 1.0)
        )
        if lim.acceleration is not None:
            a = lim.acceleration
            beta = np.minimum(beta, np.where(amax > a * safe, a * safe / amax, 1.0))
        up = np.where(pmax > hi, (hi - c) / (pmax - c), 1.0)
        down = np.where(pmin < lo, (c - lo) / (c - pmin), 1.0)
    beta = np.minimum(beta, np.nan_to_num(np.minimum(up, down), nan=0.0, posinf=1.0))
    return c, np.clip(beta, 0.0, 1.0)


def _missed_keyposes(
    result: ScaleResult,
    original: FloatArray,
    lim: JointLimits,
    attenuated: dict[str, float],
    held: np.ndarray | None = None,
    reached: FloatArray | None = None,
) -> list[dict[str, Any]]:
    """The keyposes not kept at the target beat, with the achieved error and
    why; ``held`` ``(keyposes, joints)`` marks where every weighting of the
    layers keeps the keypose, ``reached`` the postures the reference passes
    (:class:`retempo._decomposition.Decomposition`)."""
    if not result.keyposes.size:
        return []
    # The keyposes may fall after the last output sample: evaluate the curve.
    pos = _apply(result._affine, result._scaled.evaluate(result.keyposes, 0), 0)
    vel = _apply(result._affine, result._scaled.evaluate(result.keyposes, 1), 1)
    err = np.degrees(np.abs(pos - original))
    ratio = np.abs(vel) / lim.velocity
    out = []
    names = result.scaled_joints
    out_of_reach: dict[int, float] = {}  # joint -> beat of the last keypose out of reach
    for i in range(result.keyposes.size):
        bad = np.flatnonzero((err[i] > _KEPT_DEG) | (ratio[i] > _KEPT_SPEED))
        if not bad.size:
            out_of_reach.clear()
            continue
        j = int(bad[np.argmax(err[i, bad])])
        name = names[j]
        covered = None
        if reached is not None and i > 0 and not held[i, j]:
            covered = float(abs(reached[i, j] - reached[i - 1, j]))
        pair = _pair_reason(result, original, lim, i, j, covered) if i > 0 else None
        if pair is None and j in out_of_reach:
            pair = (
                f"{name}: follows the keypose at beat {out_of_reach[j]:.4g}, which is out "
                "of reach: no stop there within reach leaves this one in reach in the time "
                "between them"
            )
        if pair is not None:
            out_of_reach[j] = float(result.keypose_beats[i])
        if name in attenuated:
            reason = f"{name} attenuated to {attenuated[name]:.3g} of its motion to meet its limits"
        elif pair is not None:
            reason = pair
        elif not result.pinned[i]:
            reason = "not pinned: too close to other keyposes for the finest layer"
        elif held is not None and not held[i, j]:
            reason = (
                f"{name}: not held: the reference's fitted move to it from the keypose "
                "before, shortened to keep within the limits, stops short of it"
                if i > 0
                else f"{name}: not held by the reference"
            )
        elif result.pin_levels[i] > 0:
            reason = (
                f"{name}: layer {result.pin_levels[i]}, which carries this keypose "
                "(closer than 2 beats to another), attenuated there to meet its limits"
            )
        else:
            reason = f"{name}: detail attenuated there to meet its limits"
        out.append(
            {
                "beat": float(result.keypose_beats[i]),
                "time": float(result.keyposes[i]),
                "joint": name,
                "error_deg": float(err[i, j]),
                "speed_ratio": float(ratio[i, j]),
                "reason": reason,
            }
        )
    return out


def _pair_reason(
    result: ScaleResult,
    original: FloatArray,
    lim: JointLimits,
    i: int,
    j: int,
    covered: float | None = None,
) -> str | None:
    """Why keypose ``i`` cannot be reached on joint ``j`` from keypose ``i-1``
    in the time between them, or None when the move fits the reference.
    ``covered`` [rad]: how far the reference's fitted move goes, where it
    stops short."""
    name = result.scaled_joints[j]
    d = float(abs(original[i, j] - original[i - 1, j]))
    dt = float(result.keyposes[i] - result.keyposes[i - 1])
    v = float(lim.velocity[j])
    a = None if lim.acceleration is None else float(lim.acceleration[j])
    far = float(reach(dt, v, a))
    fitted = covered is not None and covered < min(d, far)
    if fitted:
        far = float(covered)
    if d <= far * (1 + 1e-9):
        return None
    where = (
        f"{name}: {d:.3g} rad from the keypose at beat {result.keypose_beats[i - 1]:.4g} "
        f"in {dt:.3g} s"
    )
    limits = f"{v:.3g} rad/s" + ("" if a is None else f", {a:.3g} rad/s^2")
    need = rest_to_rest(d, v, a)
    if need > dt:
        return f"unreachable: {where}; any rest-to-rest move needs {need:.3g} s at {limits}"
    how = (
        f"fitted within {MOVE_LIMIT:.0%} of {limits}"
        if fitted
        else f"planned for {REACH_SAFETY:.0%} of {limits}"
    )
    return (
        f"too far for a smooth move: {where}; the reference's C2 rest-to-rest move, "
        f"{how}, covers {far:.3g} rad (a time-optimal one at the limits, with jumps "
        f"in acceleration, needs {need:.3g} s)"
    )


def scale(
    trajectory: JointTrajectory,
    beats: Any,
    *,
    speed: float | None = None,
    target_beats: Any = None,
    robot: Any = None,
    limits: JointLimits | None = None,
    keyposes: Any = "auto",
    levels: int = 5,
    rate: float | None = None,
    blend: float = 0.25,
    policy: str = DEFAULT_POLICY,
    window: float = 0.25,
    sparse: float = 2.0,
    oversample: int = 2,
    margin: float = 1e-6,
    segments_per_beat: int = 4,
    limit_policy: str | None = None,
    keypose_detector: str | None = None,
) -> ScaleResult:
    """Play ``trajectory`` on a new beat grid within the joint limits.

    Args:
        trajectory: The source motion as joint angles [rad].
        beats: Its beat grid (:class:`BeatGrid` or beat times [s]).
        speed: Play ``speed`` times faster (the target grid is ``beats.scaled(speed)``).
        target_beats: Or any target grid [s], e.g. with tempo changes.
        robot: A :class:`retempo.Robot`: its default limits; only its
            ``upper_body`` joints are scaled, the others stay at rest.
        limits: Or explicit :class:`JointLimits`; their joints are scaled.
        keyposes: ``"auto"`` (speed-minima detector), ``None``, beat parameters,
            or :class:`retempo.Keyposes`. Explicit keyposes outside the beats
            played are an error.
        levels: Hierarchy layers (the paper uses 5), 1 to 12.
        rate: Output rate [Hz]; default the robot's control rate, else the input's.
        blend: Blend length L of Eq. 16 [beats].
        policy: What to do where no weighting of the layers meets the limits.
            ``"degrade"`` (default) first moves each keypose that the
            limits cannot reach from the one before in the time between
            them only as far as they allow (in the reference that fully
            attenuated segments follow), then attenuates the joints that
            still break a limit toward a centre pose until they meet it, so a
            limit-respecting result is always returned; the report lists what
            was given up (``problems``, ``adjustments``, ``keyposes_missed``)
            and one warning is logged. ``"error"`` raises
            :class:`InfeasibleError` instead, keyposes out of reach included.
            ``"clamp"`` first clamps the motion (and so its keyposes) into
            the position range, then
            degrades. ``"stretch"`` first lengthens the target beats that
            cannot be met (this breaks beat sync; the report records it),
            then degrades.
        window: Half-width [beats] of the dense sampling around keyposes (Fig. 5).
        sparse: Samples per finest knot interval kept away from keyposes.
        oversample: Check points of the weight search per output sample
            interval, 1 to 64. The result is verified exactly in continuous
            time whatever the value (a plan the check points pass but the
            exact verification rejects is searched again more densely); more
            points keep a little more detail and take longer.
        margin: Relative safety margin on the limits, in [0, 0.5).
        segments_per_beat: Rhythm frames per beat, each with its own layer
            weights (the paper segments by beat; quarter beats keep more
            detail where only part of a beat is too fast).
        limit_policy: With ``robot``, the registered limit policy that gives
            its limits (see :func:`retempo.limits_for`; ``"model"``,
            ``"margin"``, ``"override"`` or a plugin's); default the robot's own.
        keypose_detector: The registered keypose detector of
            ``keyposes="auto"`` (see :func:`retempo.keyposes.methods`);
            default ``"speed-minima"``.
    """
    if policy not in POLICIES:
        raise RetempoError(f"policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
    levels = int_in_range("levels", levels, 1, MAX_LEVELS)
    segments_per_beat = int_in_range("segments_per_beat", segments_per_beat, 1, 64)
    oversample = int_in_range("oversample", oversample, 1, MAX_OVERSAMPLE)
    blend = positive_scalar("blend", blend)
    window = positive_scalar("window", window)
    sparse = positive_scalar("sparse", sparse)
    if isinstance(margin, bool) or not (isinstance(margin, (int, float)) and 0 <= margin < 0.5):
        raise RetempoError(f"margin: must be in [0, 0.5), got {margin!r}")
    plan = resolve(
        trajectory,
        beats,
        speed=speed,
        target_beats=target_beats,
        robot=robot,
        limits=limits,
        rate=rate,
        limit_policy=limit_policy,
    )
    lim = plan.limits
    # The source motion of the scaled joints (re-resolving for a stretch
    # keeps both): the fit works on a copy kept inside the range, keyposes
    # are measured against this one.
    src = plan.source_columns()
    room = _room(lim, float(margin))
    lo_in, hi_in = lim.lower + room, lim.upper - room
    adjustments: list[dict[str, Any]] = []
    if policy == "error":
        # At the limit (within the room) is inside; beyond it stays beyond.
        q = np.where((src >= lim.lower) & (src <= lim.upper), np.clip(src, lo_in, hi_in), src)
    else:
        q = np.clip(src, lo_in, hi_in)
        beyond = (src < lim.lower - 1e-12) | (src > lim.upper + 1e-12)
        for j in np.flatnonzero(np.any(beyond, axis=0)):
            adjustments.append(
                {
                    "kind": "clamp",
                    "joint": plan.scaled[j],
                    "detail": f"{plan.scaled[j]}: {int(np.sum(beyond[:, j]))} frames "
                    f"clamped into [{lim.lower[j]:.4g}, {lim.upper[j]:.4g}] rad",
                }
            )
    u_all = np.asarray(plan.source.to_beats(plan.trajectory.times), dtype=float)
    lo, hi = plan.u_range
    origin = math.floor(lo + 1e-9)
    keep = (u_all >= origin - 1e-9) & (u_all <= math.ceil(hi - 1e-9) + 1e-9)
    u, q = u_all[keep], q[keep]
    kp = keypose_beats(keyposes, plan, src, keypose_detector)
    w = sample_weights(u, kp, int(levels), window, sparse)
    rest = plan.held[plan.scaled_columns] if robot is not None else np.mean(q, axis=0)
    dec = decompose(
        u,
        q,
        kp,
        int(levels),
        origin,
        w,
        rest,
        lim,
        room,
        keep_beyond=policy == "error",
        # The strict policy reports unreachable keyposes as infeasible, and
        # stretching needs them to know which beats to lengthen.
        keypose_times=(
            np.asarray(plan.target.to_time(kp), dtype=float)
            if kp.size and policy in ("degrade", "clamp")
            else None
        ),
    )
    hier, pin_levels = dec.hierarchy, dec.pin_levels
    bounds = clear_keyposes(segment_boundaries(lo, hi, blend, int(segments_per_beat)), kp, blend)
    opts = {"oversample": oversample, "margin": float(margin), "blend": blend}
    sweeps = 0
    target = plan.target
    scaled = _run_kernel(dec, lim, bounds, target, plan, opts)
    sweeps += scaled.iterations
    if policy == "stretch":
        for _round in range(12):
            if scaled.feasible:
                break
            # Lengthen every target beat interval that overlaps an infeasible segment.
            times = target.times.copy()
            intervals = np.diff(times)
            stretched = set()
            for s, _j, _info in scaled.problems():
                a, b = bounds[s], bounds[s + 1]
                for i in range(int(math.floor(a)), int(math.ceil(b))):
                    if 0 <= i < intervals.size:
                        stretched.add(i)
            for i in sorted(stretched):
                intervals[i] *= 1.25
            trial = BeatGrid(np.concatenate([[times[0]], times[0] + np.cumsum(intervals)]))
            try:
                trial_plan = resolve(
                    trajectory,
                    beats,
                    target_beats=trial,
                    robot=robot,
                    limits=limits,
                    rate=rate,
                    limit_policy=limit_policy,
                )
                trial_scaled = _run_kernel(dec, lim, bounds, trial, trial_plan, opts)
            except RetempoError as err:
                # A stretch too abrupt for a monotone warp: stop stretching
                # here and let the degrade step finish the job.
                adjustments.append({"kind": "stretch-stopped", "detail": str(err)})
                break
            target, plan, scaled = trial, trial_plan, trial_scaled
            sweeps += scaled.iterations
            adjustments.append(
                {
                    "kind": "stretch",
                    "beats": sorted(int(i) for i in stretched),
                    "factor": 1.25,
                    "detail": f"beat intervals {sorted(int(i) for i in stretched)} x1.25",
                }
            )
    problems = scaled.problems()
    details = [
        {
            "segment": int(s),
            "beats": (float(bounds[s]), float(bounds[s + 1])),
            "joint": plan.scaled[j],
            **info,
        }
        for s, j, info in problems
    ]
    exact = _exact(scaled)
    affine = None
    attenuated: dict[str, float] = {}
    if not scaled.feasible and policy != "error":
        c, beta = _attenuation(exact, lim, room)
        affine = (c, beta)
        for j in np.flatnonzero(beta < 1.0):
            name = plan.scaled[j]
            attenuated[name] = float(beta[j])
            kinds = sorted({d["kind"] for d in details if d["joint"] == name})
            adjustments.append(
                {
                    "kind": "attenuate",
                    "joint": name,
                    "factor": float(beta[j]),
                    "centre": float(c[j]),
                    "detail": f"{name}: motion scaled by {beta[j]:.3g} about {c[j]:.4g} rad "
                    f"to meet its {' and '.join(kinds) or 'position'} limit",
                }
            )
        if attenuated:
            # Round-off-sized attenuations are no news.
            level = logging.WARNING if min(attenuated.values()) < 0.999 else logging.INFO
            log.log(
                level,
                "scale: %d joint(s) attenuated to meet their limits (%s); see report.problems",
                len(attenuated),
                ", ".join(f"{n} x{b:.4g}" for n, b in attenuated.items()),
            )
    samples = _apply(affine, scaled.evaluate(plan.times, 0), 0)
    pmax, pmin, vmax, amax, is_exact = exact
    if affine is not None:
        c, beta = affine
        pmax, pmin = c + beta * (pmax - c), c + beta * (pmin - c)
        vmax, amax = beta * vmax, beta * amax
    pos = float(max(0.0, np.max(pmax - lim.upper), np.max(lim.lower - pmin)))
    vel = float(np.max(vmax / lim.velocity))
    acc = None if lim.acceleration is None else float(np.max(amax / lim.acceleration))
    feasible = bool(scaled.feasible) or affine is not None
    kp_out = scaled.beat_times(kp) if kp.size else np.zeros(0)
    original = interp_rows(plan.source.to_time(kp), plan.trajectory.times, src) if kp.size else None
    if kp.size:
        kp_err = np.abs(_apply(affine, scaled.evaluate(kp_out, 0), 0) - original).max(axis=1)
    else:
        kp_err = np.zeros(0)
    report = ScaleReport(
        feasible=feasible,
        max_position_violation=pos,
        max_velocity_ratio=vel,
        max_acceleration_ratio=acc,
        iterations=int(sweeps),
        keypose_error=kp_err,
        retained_energy=_retained(hier, scaled.weights(), bounds),
        adjustments=adjustments,
        problems=details,
        speed=float(plan.source.duration / plan.target.duration) if plan.target.duration else None,
        degraded=affine is not None,
        exact=bool(is_exact),
    )
    result = ScaleResult(plan, scaled, kp, bounds, report, samples, affine)
    result.pin_levels = pin_levels
    if kp.size:
        report.keyposes_missed = _missed_keyposes(
            result, original, lim, attenuated, dec.held, dec.reached
        )
    if not feasible:
        listed = "; ".join(
            f"segment {d['segment']} (beats {d['beats'][0]:g}-{d['beats'][1]:g}) joint "
            f"{d['joint']}: {d['kind']} {d['value']:.4g} beyond {d['limit']:.4g}"
            for d in details[:8]
        )
        more = f" and {len(details) - 8} more" if len(details) > 8 else ""
        raise InfeasibleError(
            f"no weighting of the layers meets the limits: {listed}{more}; use "
            "policy='degrade' (attenuate those joints), policy='clamp' or policy='stretch', "
            "or looser limits",
            problems=details,
            result=result,
        )
    return result
