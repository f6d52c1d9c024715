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

import logging
import math
from typing import Any

import numpy as np

from .. import _core
from .._interp import interp_rows
from .._validate import FloatArray, int_in_range, positive_scalar
from ..beats import BeatGrid
from ..bspline import Hierarchy
from ..errors import InfeasibleError, Problem, RetempoError
from ..limits import JointLimits
from ..trajectory import JointTrajectory
from .decomposition import (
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
from .plan import resolve
from .result import ScaleReport, ScaleResult, apply_affine

__all__ = ["ScaleReport", "ScaleResult", "keypose_hierarchy", "scale"]

POLICIES = ("degrade", "error", "clamp", "stretch")
DEFAULT_POLICY = "degrade"
ROOM = 1e-5
"""Relative distance of the motion from its position limits (see the module docs)."""
MAX_LEVELS = 12
MAX_OVERSAMPLE = 64
_KEPT_DEG = 0.5  # a keypose is kept within this posture error [deg] ...
_KEPT_SPEED = 0.01  # ... and this |v| / v_max

log = logging.getLogger("retempo.scaling.temporal")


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


def infeasible_policy(policy: str, on_infeasible: str | None) -> str:
    """The policy for what cannot be kept, from ``policy=`` or its newer
    name ``on_infeasible=`` (the two must agree when both are given)."""
    if on_infeasible is not None:
        if policy != DEFAULT_POLICY and policy != on_infeasible:
            raise RetempoError(
                f"on_infeasible: {on_infeasible!r} disagrees with policy={policy!r}; give one"
            )
        policy = on_infeasible
    if policy not in POLICIES:
        raise RetempoError(f"policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
    return policy


def _run_kernel(dec: Decomposition, lim: Any, bounds, target, plan, opts):
    """The kernel's run; ``lim`` is the ``_core.Limits`` built once per :func:`scale`."""
    return _core.scale_layers(
        dec.layers,
        dec.hierarchy.origin,
        dec.layer_spacing,
        dec.reference,
        dec.reference_origin,
        dec.reference_spacing,
        lim,
        bounds,
        np.ascontiguousarray(target.times),
        rate=plan.rate,
        oversample=opts["oversample"],
        margin=opts["margin"],
        blend=opts["blend"],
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
    (:class:`retempo.scaling.decomposition.Decomposition`)."""
    if not result.keyposes.size:
        return []
    # The keyposes may fall after the last output sample: evaluate the curve.
    pos = apply_affine(result._affine, result._scaled.evaluate(result.keyposes, 0), 0)
    vel = apply_affine(result._affine, result._scaled.evaluate(result.keyposes, 1), 1)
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


def _inside(
    src: FloatArray, lim: JointLimits, room: FloatArray, policy: str, names: list[str]
) -> tuple[FloatArray, list[dict[str, Any]]]:
    """The motion the fit works on: ``src`` kept ``room`` inside the range
    (the strict policy leaves what is beyond a limit beyond it, to report),
    and one ``"clamp"`` adjustment per joint whose frames were clamped."""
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
                    "joint": names[j],
                    "detail": f"{names[j]}: {int(np.sum(beyond[:, j]))} frames "
                    f"clamped into [{lim.lower[j]:.4g}, {lim.upper[j]:.4g}] rad",
                }
            )
    return q, adjustments


def _stretch(
    trajectory, beats, robot, limits, rate, limit_policy, dec, kernel_limits, bounds,
    target, plan, scaled, opts, adjustments,
):  # fmt: skip
    """Policy ``"stretch"``: lengthens by a quarter every target beat interval
    that overlaps an infeasible segment and searches again, up to 12 rounds.
    Returns the last ``(target, plan, scaled)`` and the sweeps run."""
    sweeps = 0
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
            trial_scaled = _run_kernel(dec, kernel_limits, bounds, trial, trial_plan, opts)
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
    return target, plan, scaled, sweeps


def _problems(scaled: Any, bounds: FloatArray, names: list[str]) -> list[Problem]:
    """The kernel's infeasible segments and joints as typed records."""
    return [
        Problem(
            segment=int(s),
            beats=(float(bounds[s]), float(bounds[s + 1])),
            joint=names[j],
            kind=str(info["kind"]),
            time=float(info["time"]),
            beat=float(info["beat"]),
            value=float(info["value"]),
            estimate=float(info["estimate"]),
            limit=float(info["limit"]),
            in_blend=bool(info["in_blend"]),
        )
        for s, j, info in scaled.problems()
    ]


def _degrade(
    exact: Any,
    lim: JointLimits,
    room: FloatArray,
    details: list[Problem],
    names: list[str],
    adjustments: list[dict[str, Any]],
) -> tuple[tuple[FloatArray, FloatArray], dict[str, float]]:
    """The default policy's last step: each joint that still breaks a limit
    drawn toward a centre pose (see :func:`_attenuation`), one adjustment per
    joint, and one log record. Returns ``((c, beta), {joint: beta})``."""
    attenuated: dict[str, float] = {}
    c, beta = _attenuation(exact, lim, room)
    for j in np.flatnonzero(beta < 1.0):
        name = names[j]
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
    return (c, beta), attenuated


def _infeasible(details: list[Problem], result: ScaleResult) -> InfeasibleError:
    """The strict policy's error: the first problems and what to do."""
    listed = "; ".join(
        f"segment {d['segment']} (beats {d['beats'][0]:g}-{d['beats'][1]:g}) joint "
        f"{d['joint']}: {d['kind']} {d['value']:.4g} beyond {d['limit']:.4g}"
        for d in details[:8]
    )
    more = f" and {len(details) - 8} more" if len(details) > 8 else ""
    return InfeasibleError(
        f"no weighting of the layers meets the limits: {listed}{more}; use "
        "policy='degrade' (attenuate those joints), policy='clamp' or policy='stretch', "
        "or looser limits",
        problems=details,
        result=result,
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
    on_infeasible: str | None = None,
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
        on_infeasible: The same as ``policy``, under the name that says what
            it is for (``policy`` also names the robot's limit policies);
            give one or the other.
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
    # Long with its docstring (22 parameters); the body is one pipeline of 117
    # lines, each step a helper above.
    policy = infeasible_policy(policy, on_infeasible)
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
    # Validated once for every kernel run (the stretch rounds keep the limits).
    kernel_limits = lim.kernel()
    # The source motion of the scaled joints (re-resolving for a stretch
    # keeps both): the fit works on a copy kept inside the range, keyposes
    # are measured against this one.
    src = plan.source_columns()
    room = _room(lim, float(margin))
    q, adjustments = _inside(src, lim, room, policy, plan.scaled)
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
    scaled = _run_kernel(dec, kernel_limits, bounds, target, plan, opts)
    sweeps += scaled.iterations
    if policy == "stretch":
        target, plan, scaled, more = _stretch(
            trajectory, beats, robot, limits, rate, limit_policy, dec, kernel_limits, bounds,
            target, plan, scaled, opts, adjustments,
        )  # fmt: skip
        sweeps += more
    details = _problems(scaled, bounds, plan.scaled)
    exact = _exact(scaled)
    affine, attenuated = None, {}
    if not scaled.feasible and policy != "error":
        affine, attenuated = _degrade(exact, lim, room, details, plan.scaled, adjustments)
    samples = apply_affine(affine, scaled.evaluate(plan.times, 0), 0)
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
        kp_err = np.abs(apply_affine(affine, scaled.evaluate(kp_out, 0), 0) - original).max(axis=1)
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
        raise _infeasible(details, result)
    return result
