"""The keypose-aware decomposition shared by :func:`retempo.scale` and
:class:`retempo.Performer` (Sec. III-A): the keyposes as beats, the layer
that pins each, the hierarchy and the reference curve that the coarsest
layer is attenuated toward, the sample weights of Fig. 5 and the segment
boundaries.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ._interp import interp_rows
from ._validate import FloatArray, as_float_array, check_finite
from .bspline import Hierarchy, fit, fit_hierarchy
from .errors import RetempoError
from .limits import JointLimits

if TYPE_CHECKING:
    from ._plan import Plan

__all__ = [
    "EASE_ACCEL",
    "EASE_SPEED",
    "MOVE_LIMIT",
    "REACH_SAFETY",
    "keypose_beats",
    "keypose_hierarchy",
    "pin_levels",
    "reach",
    "reachable",
    "rest_to_rest",
    "sample_weights",
    "clear_keyposes",
    "segment_boundaries",
]


def keypose_beats(keyposes: Any, plan: Plan, positions: FloatArray) -> FloatArray:
    from .keyposes import Keyposes, detect

    if keyposes is None:
        return np.zeros(0)
    if isinstance(keyposes, str):
        if keyposes != "auto":
            raise RetempoError(
                f"keyposes: expected 'auto', None, beats or Keyposes, got {keyposes!r}"
            )
        found = detect((positions, plan.trajectory.times), method="speed-minima", beats=plan.source)
        beats = found.beats
    elif isinstance(keyposes, Keyposes):
        beats = (
            keyposes.beats if keyposes.beats is not None else plan.source.to_beats(keyposes.times)
        )
    else:
        beats = as_float_array("keyposes", keyposes, (0, 1)).reshape(-1)
        check_finite("keyposes", beats)
    beats = np.unique(np.asarray(beats, dtype=float))
    lo, hi = plan.u_range
    outside = np.flatnonzero((beats < lo - 1e-9) | (beats > hi + 1e-9))
    if outside.size and not isinstance(keyposes, str):
        raise RetempoError(
            f"keyposes: beat {beats[outside[0]]:g} is outside the beats played "
            f"({lo:g}..{hi:g}); {outside.size} keypose(s) outside"
        )
    return beats[(beats >= lo) & (beats <= hi)]


def pin_levels(kp: FloatArray, levels: int, spacing: float = 1.0) -> np.ndarray:
    """The layer that carries each keypose (-1: none can). Each pin takes two
    constraints (posture and zero velocity) and, on a knot, touches only
    three coefficients, while each knot spacing adds one coefficient: pins
    at least two knot spacings apart always fit. So layer 0 takes the
    keyposes two beats apart (greedily, in order), and each finer layer, with
    half the spacing, the ones two of its spacings from every pin so far."""
    level = np.full(kp.size, -1, dtype=np.int64)
    for k in range(levels):
        gap = 2.0 * spacing / 2**k - 1e-9
        taken = np.sort(kp[level >= 0])
        for i in np.flatnonzero(level < 0):
            j = np.searchsorted(taken, kp[i])
            near = min(
                kp[i] - taken[j - 1] if j > 0 else np.inf,
                taken[j] - kp[i] if j < taken.size else np.inf,
            )
            if near >= gap:
                level[i] = k
                taken = np.insert(taken, j, kp[i])
    return level


def keypose_hierarchy(
    u: FloatArray,
    q: FloatArray,
    kp: FloatArray,
    levels: int,
    origin: float,
    weights: FloatArray,
    rest: FloatArray,
    lim: JointLimits,
    room: FloatArray | None = None,
    keep_beyond: bool = False,
    keypose_times: FloatArray | None = None,
) -> tuple[Hierarchy, np.ndarray, FloatArray, float, float]:
    """The keypose-aware decomposition (Sec. III-A) and the reference curve
    that the coarsest layer is attenuated toward, shared by :func:`scale` and
    :class:`retempo.Performer`.

    The keypose postures are pinned in layer 0 (finer layers vanish there),
    so attenuating detail never moves a keypose (Insight 2). Keyposes closer
    than two beats are pinned in the coarsest layer that has room for them
    (:func:`pin_levels`); attenuating that layer or a coarser one there
    moves them. With ``room``
    [rad per joint] the pinned postures are kept twice that far inside the
    limits (with ``keep_beyond``, only those inside the range).

    With ``keypose_times`` [s], the output times of the keyposes, the
    reference moves only as far between two keyposes as the joint's velocity
    and acceleration limits allow in the time between them
    (:func:`reachable`), so that attenuating a segment fully always meets
    the limits and no joint has to be attenuated as a whole.

    Returns ``(hierarchy, pin levels, reference coefficients, origin,
    spacing)``; a pin level is the layer carrying the keypose, -1 for none.
    """
    values = interp_rows(kp, u, q)
    if room is not None:
        inside = np.clip(values, lim.lower + 2 * room, lim.upper - 2 * room)
        if keep_beyond:
            # The strict policy moves postures at a limit, not beyond it.
            inside = np.where((values >= lim.lower) & (values <= lim.upper), inside, values)
        values = inside
    level = pin_levels(kp, levels)
    pinned = level >= 0
    hier = fit_hierarchy(
        u,
        q,
        levels,
        1.0,
        origin=origin,
        weights=weights,
        zero_velocity_at=kp,
        pin_at=kp[pinned] if pinned.any() else None,
        pin_values=values[pinned] if pinned.any() else None,
        pin_levels=level[pinned] if pinned.any() else None,
        residual=False,
    )
    # The reference has knots every 1/8 beat: it carries pins 1/4 beat apart.
    ref_kp = (level >= 0) & (level <= 3)
    kr, ref_values = kp[ref_kp], values[ref_kp]
    if keypose_times is None or ref_values.shape[0] < 2:
        return (hier, level, *_reference(hier, kr, ref_values, rest, lim))
    times = np.asarray(keypose_times, dtype=float)[ref_kp]
    # The fitted ease of a short move (a few reference knots) overshoots the
    # ease's own peaks: measure each move and shorten those still too fast.
    cap = None
    for _ in range(6):
        moved = reachable(ref_values, times, lim, cap)
        ref = _reference(hier, kr, moved, rest, lim)
        over = _move_excess(ref, kr, times, lim)
        if not np.any(over > 1.0):
            break
        dist = np.abs(np.diff(moved, axis=0))
        cap = np.where(over > 1.0, dist / np.maximum(over, 1.0), np.inf if cap is None else cap)
    return (hier, level, *ref)


def _move_excess(
    ref: tuple[FloatArray, float, float], kp: FloatArray, times: FloatArray, lim: JointLimits
) -> FloatArray:
    """Per move between consecutive keyposes and joint, the reference's peak
    speed (and acceleration) over :data:`MOVE_LIMIT` of the limit, at the
    mean tempo of the move: above 1 where the move is too fast."""
    from .bspline import UniformBSpline

    coefs, origin, spacing = ref
    curve = UniformBSpline(coefs, spacing, origin=origin)
    x = np.linspace(0.0, 1.0, 65)
    u = kp[:-1, None] + x[None, :] * np.diff(kp)[:, None]  # (moves, points)
    rate = (np.diff(kp) / np.maximum(np.diff(times), 1e-12))[:, None]
    v = np.abs(curve(u.reshape(-1), 1)).reshape(u.shape + (-1,)).max(axis=1) * rate
    out = v / (MOVE_LIMIT * lim.velocity)
    if lim.acceleration is not None:
        a = np.abs(curve(u.reshape(-1), 2)).reshape(u.shape + (-1,)).max(axis=1) * rate**2
        out = np.maximum(out, a / (MOVE_LIMIT * lim.acceleration))
    return np.asarray(out, dtype=float)


# What the reference's move between keyposes (:func:`_ease`, ramp 1/4) needs
# to cover a distance D in a time T: a peak speed of 4/3 D/T and a peak
# acceleration of 8 D/T^2. The rest is headroom for the tempo changing
# within the move and the spline's fit of it.
EASE_SPEED, EASE_ACCEL, REACH_SAFETY = 4.0 / 3.0, 8.0, 0.85
MOVE_LIMIT = 0.95
"""Share of the limits a fitted reference move may use (the tempo changes
within a move, which the mean tempo of the check does not see)."""


def reach(dt: Any, velocity: Any, acceleration: Any = None) -> Any:
    """The largest distance [rad] the reference's C2 rest-to-rest move covers
    in ``dt`` [s] within :data:`REACH_SAFETY` of the limits."""
    out = REACH_SAFETY * velocity * dt / EASE_SPEED
    if acceleration is not None:
        out = np.minimum(out, REACH_SAFETY * acceleration * dt * dt / EASE_ACCEL)
    return out


def reachable(
    values: FloatArray, times: FloatArray, lim: JointLimits, cap: FloatArray | None = None
) -> FloatArray:
    """Keypose postures ``(n, joints)`` that the reference can join within
    the limits at the output ``times`` [s]: in order, each posture is moved
    toward the one before it until the move fits (and is at most ``cap``
    ``(n - 1, joints)`` [rad] long, where given)."""
    dt = np.maximum(np.diff(times), 0.0)[:, None]
    far = reach(dt, lim.velocity, lim.acceleration)
    if cap is not None:
        far = np.minimum(far, cap)
    out = values.copy()
    for i in range(1, out.shape[0]):
        out[i] = np.clip(out[i], out[i - 1] - far[i - 1], out[i - 1] + far[i - 1])
    return out


def segment_boundaries(lo: float, hi: float, blend: float, per_beat: int) -> FloatArray:
    """Segment boundaries [beats]: the beats in (lo, hi), each beat split into
    ``per_beat`` rhythm frames. A sliver of a beat at either end joins its
    neighbour, and no segment is shorter than ``blend``."""
    # Plain floats: a live re-plan asks for a dozen, where array calls cost
    # more than the arithmetic (the values are those np.linspace gives).
    b = [float(lo)]
    b += [float(x) for x in range(math.floor(lo) + 1, math.ceil(hi)) if lo < x < hi]
    b.append(float(hi))
    while len(b) > 2 and b[1] - b[0] < max(0.5, blend):
        del b[1]
    while len(b) > 2 and b[-1] - b[-2] < max(0.5, blend):
        del b[-2]
    out = [b[0]]
    for a, c in zip(b[:-1], b[1:], strict=True):
        n = max(1, min(math.floor((c - a) * per_beat + 1e-9), math.floor((c - a) / blend + 1e-9)))
        step = (c - a) / n
        out += [a + k * step for k in range(1, n)]
        out.append(c)
    return np.array(out)


def clear_keyposes(bounds: FloatArray, kp: FloatArray, blend: float) -> FloatArray:
    """Segment boundaries moved so that no keypose lies in a blend: a blend
    spans ``blend / 2`` either side of its boundary and mixes two segments'
    weights, so a keypose inside it moves when either neighbour is
    attenuated. Each interior boundary near a keypose goes to the nearest
    place clear of every keypose (by ``blend / 2`` and 1/32 beat) that keeps
    its segments at least ``blend`` long; where there is none it stays."""
    out = np.array(bounds, dtype=float)
    if kp.size == 0 or out.size < 3:
        return out
    clear = 0.5 * blend + 1.0 / 32.0
    for i in range(1, out.size - 1):
        near = np.abs(kp - out[i]) < clear
        if not near.any():
            continue
        lo, hi = out[i - 1] + blend, out[i + 1] - blend
        options = [x for k in kp for x in (k - clear, k + clear) if lo <= x <= hi]
        options = [x for x in options if np.all(np.abs(kp - x) >= clear - 1e-12)]
        if options:
            out[i] = min(options, key=lambda x: abs(x - out[i]))
    return out


def sample_weights(u: FloatArray, kp: FloatArray, levels: int, window: float, sparse: float):
    """Fig. 5: every frame near a keypose, every ``step``-th elsewhere, where
    ``step`` leaves about ``sparse`` samples per finest knot interval."""
    per_beat = 1.0 / float(np.median(np.diff(u))) if u.size > 1 else 1.0
    step = max(1, int(per_beat / 2 ** (levels - 1) / sparse))
    w = np.zeros(u.size)
    w[::step] = 1.0
    w[0] = w[-1] = 1.0
    if kp.size:
        # Distance to the nearest keypose (kp is sorted): the one either side.
        i = np.searchsorted(kp, u)
        left = np.abs(u - kp[np.maximum(i - 1, 0)])
        right = np.abs(kp[np.minimum(i, kp.size - 1)] - u)
        w[np.minimum(left, right) <= window] = 1.0
    return w


def _ease(x: FloatArray, ramp: float = 0.25) -> FloatArray:
    """A C2 move from 0 to 1 over [0, 1] whose speed rises and falls with
    smoothsteps over ``ramp`` at each end and is constant between: the peak
    speed is only ``1 / (1 - ramp)`` times the mean (the quintic ease of
    Eq. 17 needs 1.875), so the reference is as slow as it can be."""
    x = np.clip(x, 0.0, 1.0)

    def rise(t: FloatArray) -> FloatArray:  # integral of the smoothstep 3t^2 - 2t^3
        t = t / ramp
        return ramp * (t**3 - t**4 / 2)

    head = rise(np.minimum(x, ramp))
    middle = np.clip(x - ramp, 0.0, 1.0 - 2 * ramp)
    tail = ramp / 2 - rise(ramp - np.clip(x - (1 - ramp), 0.0, ramp))
    tail = np.where(x > 1 - ramp, tail, 0.0)
    return (head + middle + tail) / (1 - ramp)


def _reference(
    hier: Hierarchy, kp: FloatArray, values: FloatArray, rest: FloatArray, lim: JointLimits
) -> tuple[FloatArray, float, float]:
    """The curve the coarsest layer is attenuated toward: the keypose postures
    joined by C2 moves that stop at each keypose (held before the first and
    after the last), or the clipped rest pose when there are no keyposes."""
    coarse = hier.layers[0]
    if kp.size == 0:
        c = np.repeat(np.clip(rest, lim.lower, lim.upper)[None, :], coarse.n_intervals + 3, axis=0)
        return c, coarse.origin, coarse.spacing
    sub = 8
    lo, hi = coarse.domain
    u = np.linspace(lo, hi, coarse.n_intervals * sub * 4 + 1)
    i = np.clip(np.searchsorted(kp, u, side="right") - 1, 0, kp.size - 1)
    j = np.minimum(i + 1, kp.size - 1)
    span = np.where(j > i, kp[j] - kp[i], 1.0)
    ease = _ease((u - kp[i]) / span)
    curve = values[i] + ease[:, None] * (values[j] - values[i])
    ref = fit(
        u,
        curve,
        coarse.spacing / sub,
        origin=lo,
        n_intervals=coarse.n_intervals * sub,
        zero_velocity_at=kp,
        pin_at=kp,
        pin_values=values,
    )
    return np.ascontiguousarray(ref.coefficients), lo, coarse.spacing / sub


def rest_to_rest(distance: float, v: float, a: float | None) -> float:
    """The shortest time [s] of a move over ``distance`` [rad] that starts
    and ends at rest, with speed ``v`` and acceleration ``a`` limits."""
    if a is None:
        return distance / v
    if distance <= v * v / a:
        return 2.0 * math.sqrt(distance / a)
    return distance / v + v / a
