"""The keypose-aware decomposition shared by :func:`retempo.scale` and
:class:`retempo.Performer` (Sec. III-A): the keyposes as beats, the layer
that pins each, the hierarchy and the reference curve that the coarsest
layer is attenuated toward, the sample weights of Fig. 5 and the segment
boundaries.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .._interp import interp_rows
from .._validate import FloatArray, as_float_array, check_finite
from ..bspline import Hierarchy, UniformBSpline, fit, fit_hierarchy
from ..errors import RetempoError
from ..limits import JointLimits

if TYPE_CHECKING:
    from .plan import Plan

__all__ = [
    "DEFAULT_DETECTOR",
    "MOVE_LIMIT",
    "REACH_SAFETY",
    "Decomposition",
    "decompose",
    "keypose_layers",
    "keypose_beats",
    "keypose_hierarchy",
    "pin_levels",
    "ramp",
    "reach",
    "reachable",
    "rest_to_rest",
    "sample_weights",
    "clear_keyposes",
    "segment_boundaries",
]


DEFAULT_DETECTOR = "speed-minima"
"""The keypose detector of ``keyposes="auto"``."""


def keypose_beats(
    keyposes: Any, plan: Plan, positions: FloatArray, detector: str | None = None
) -> FloatArray:
    """The keyposes as source beats: detected by the registered keypose
    detector ``detector`` (default :data:`DEFAULT_DETECTOR`) for ``"auto"``,
    else as given."""
    from ..keyposes import Keyposes, detect

    if detector is not None and not isinstance(detector, str):
        raise RetempoError(
            f"keypose_detector: expected a detector name, got {type(detector).__name__}"
        )
    if detector is not None and not (isinstance(keyposes, str) and keyposes == "auto"):
        raise RetempoError("keypose_detector: picks the detector of keyposes='auto' only")
    if keyposes is None:
        return np.zeros(0)
    if isinstance(keyposes, str):
        if keyposes != "auto":
            raise RetempoError(
                f"keyposes: expected 'auto', None, beats or Keyposes, got {keyposes!r}"
            )
        method = DEFAULT_DETECTOR if detector is None else detector
        found = detect((positions, plan.trajectory.times), method=method, beats=plan.source)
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


class Decomposition(NamedTuple):
    """What :func:`decompose` gives the kernel: the hierarchy, the layer
    carrying each keypose (-1: none), the kernel's layers (see
    :func:`keypose_layers`) on the grid ``(origin, layer_spacing)`` and the
    reference curve."""

    hierarchy: Hierarchy
    pin_levels: np.ndarray
    layers: list[FloatArray]
    layer_spacing: float
    reference: FloatArray
    reference_origin: float
    reference_spacing: float
    held: np.ndarray
    """``(keyposes, joints)``: where the reference passes through the pinned
    keypose at rest too, so that every weighting of the layers keeps it."""
    reached: FloatArray
    """``(keyposes, joints)``: the postures the reference passes at rest at
    the keyposes it carries (NaN elsewhere)."""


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
    """:func:`decompose` as ``(hierarchy, pin levels, reference coefficients,
    origin, spacing)``."""
    d = decompose(u, q, kp, levels, origin, weights, rest, lim, room, keep_beyond, keypose_times)
    return d.hierarchy, d.pin_levels, d.reference, d.reference_origin, d.reference_spacing


def decompose(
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
) -> Decomposition:
    """The keypose-aware decomposition (Sec. III-A) and the reference curve
    that the coarsest layer is attenuated toward, shared by :func:`scale` and
    :class:`retempo.Performer`.

    The keypose postures are pinned in layer 0 (finer layers vanish there).
    Keyposes closer than two beats are pinned in the coarsest layer that has
    room for them (:func:`pin_levels`). The kernel's layers are corrected so
    that the coarsest passes through every pinned keypose at rest and the
    finer ones vanish there (:func:`keypose_layers`), and the reference
    passes through every pinned keypose it can reach, at rest: attenuating
    detail, at any weights, never moves those keyposes (Insight 2). With ``room``
    [rad per joint] the pinned postures are kept twice that far inside the
    limits (with ``keep_beyond``, only those inside the range).

    With ``keypose_times`` [s], the output times of the keyposes, the
    reference moves only as far between two keyposes as the joint's velocity
    and acceleration limits allow in the time between them
    (:func:`reachable`), so that attenuating a segment fully always meets
    the limits and no joint has to be attenuated as a whole.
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
    # Reference knots as dense as the finest layer's (1/8 beat at least, at
    # most REFERENCE_SUB per beat) carry its pins and follow the ramps of
    # short moves; no denser, so that the kernel folds the reference into
    # the layers.
    sub = min(max(8, 2 ** (levels - 1)), REFERENCE_SUB)
    carried = pinned & (level <= math.log2(sub))
    kr, ref_values = kp[carried], values[carried]
    moved = ref_values
    if keypose_times is None or ref_values.shape[0] < 2:
        ref = _reference(hier, kr, ref_values, rest, lim, sub)
    else:
        times = np.asarray(keypose_times, dtype=float)[carried]
        # The fitted ease of a short move (a few reference knots) overshoots
        # the ease's own peaks: measure each move and shorten those still too
        # fast.
        dt = np.maximum(np.diff(times), 0.0)[:, None]
        cap = None
        moved = reachable(ref_values, times, lim)
        dist = np.abs(np.diff(moved, axis=0))
        ramps = ramp(dt, lim.velocity, lim.acceleration, dist)
        for attempt in range(8):
            ref = _reference(hier, kr, moved, rest, lim, sub, ramps)
            over = _move_excess(ref, kr, times, lim)
            bad = over > 1.0
            # The last attempt keeps its reference: the postures it reaches
            # are the ones reported as held.
            if not bad.any() or attempt == 7:
                break
            # A ramp sharper than the knots can follow overshoots: soften it
            # where the move still fits, else shorten the move.
            softer = np.minimum(ramps * 1.5, 0.5)
            soften = (
                bad & (ramps < 0.5) & (dist <= _covers(dt, lim.velocity, lim.acceleration, softer))
            )
            ramps = np.where(soften, softer, ramps)
            shorten = bad & ~soften
            if shorten.any():
                cap = np.where(
                    shorten, dist / np.maximum(over, 1.0), np.inf if cap is None else cap
                )
                moved = reachable(ref_values, times, lim, cap)
                dist = np.abs(np.diff(moved, axis=0))
    held = np.zeros((kp.size, q.shape[1]), dtype=bool)
    held[carried] = np.abs(moved - ref_values) <= 1e-12 * (1.0 + np.abs(ref_values))
    reached = np.full((kp.size, q.shape[1]), np.nan)
    reached[carried] = moved
    layers, spacing = keypose_layers(hier, kp[pinned], level[pinned])
    return Decomposition(hier, level, layers, spacing, *ref, held, reached)


def keypose_layers(
    hier: Hierarchy, pins: FloatArray, levels: np.ndarray
) -> tuple[list[FloatArray], float]:
    """The kernel's layers, corrected so that at every pin (beats) the
    coarsest passes through the full motion with its slope (the keypose at
    rest) and each finer one vanishes, value and slope: then any weights
    with the coarsest layer at 1 keep the keypose (Insight 2), and so do
    lower weights where the reference passes through it too.

    Each layer ``f_k`` (``k >= 1``) loses the smoothest curve ``g_k`` that
    matches its value and slope at the pins (``g`` minimises
    ``int g''^2 + g^2 du``: a bump about a beat wide, shaped by the pins
    around it), and ``f_0`` gains their sum, so the full motion is unchanged.
    ``levels`` are the pins' layers (:func:`pin_levels`): the layers finer
    than the finest of them vanish at every pin already, and the others are
    returned on its grid (pins two of its spacings apart have room there),
    as the kernel allows; returns ``(layers, spacing of layer 0)``.
    """
    layers = list(hier.layers)
    top = int(levels.max()) if pins.size else 0
    if top == 0:
        return [np.ascontiguousarray(c.coefficients) for c in layers], hier.spacing
    fine = layers[top].spacing
    out = []
    for layer in layers[: top + 1]:
        while layer.spacing > fine * (1 + 1e-12):
            layer = layer.refine()
        out.append(np.array(layer.coefficients))
    solver = _Smoothest(out[0].shape[0], fine, hier.origin)
    rows = solver.rows(pins)  # values, then slopes, at every pin
    data = np.concatenate([rows @ c for c in out[1:]], axis=1)  # layer by layer
    # A layer already vanishes at the pins of coarser layers (up to
    # round-off): solve only for the columns that need a correction.
    need = np.flatnonzero(np.abs(data).max(axis=0) > 1e-12 * (1.0 + np.abs(data).max()))
    if need.size:
        (corr,) = solver.solve(rows, [data[:, need]])
        flat = np.zeros((out[0].shape[0], data.shape[1]))
        flat[:, need] = corr
        for k, c in enumerate(out[1:]):
            g = flat[:, k * c.shape[1] : (k + 1) * c.shape[1]]
            c -= g
            out[0] += g
    out += [layer.coefficients for layer in layers[top + 1 :]]
    return [np.ascontiguousarray(c) for c in out], fine


class _Smoothest:
    """The coefficients ``g`` on a uniform cubic grid minimising
    ``int g''^2 + g^2 du`` with given values and slopes at some points, for
    many right-hand sides at once (a sparse KKT solve)."""

    def __init__(self, n_rows: int, spacing: float, origin: float) -> None:
        from scipy import sparse

        self.n, self.h, self.origin = n_rows, spacing, origin
        n_int = n_rows - 3
        x, gw = np.polynomial.legendre.leggauss(4)
        t = 0.5 * (x + 1.0)
        b0, _, b2 = (_basis(t, nu) for nu in range(3))
        # Per interval the same 4x4 block: int B_a B_b and int B_a'' B_b''.
        w = 0.5 * gw * spacing
        mass = np.einsum("p,pa,pb->ab", w, b0, b0)
        bend = np.einsum("p,pa,pb->ab", w, b2, b2) / spacing**4
        block = bend + mass
        i = np.arange(n_int)[:, None, None] + np.arange(4)[None, :, None]
        j = np.arange(n_int)[:, None, None] + np.arange(4)[None, None, :]
        self.m = sparse.coo_matrix(
            (
                np.broadcast_to(block, (n_int, 4, 4)).reshape(-1),
                (
                    np.broadcast_to(i, (n_int, 4, 4)).reshape(-1),
                    np.broadcast_to(j, (n_int, 4, 4)).reshape(-1),
                ),
            ),
            shape=(n_rows, n_rows),
        ).tocsc()

    def rows(self, at: FloatArray) -> Any:
        from scipy import sparse

        x = np.clip((at - self.origin) / self.h, 0.0, self.n - 3)
        i = np.minimum(np.floor(x).astype(int), self.n - 4)
        t = x - i
        cols = i[:, None] + np.arange(4)[None, :]
        val, slope = _basis(t, 0), _basis(t, 1) / self.h
        m = at.size
        data = np.concatenate([val, slope]).reshape(-1)
        r = np.repeat(np.arange(2 * m), 4)
        c = np.concatenate([cols, cols]).reshape(-1)
        return sparse.csr_matrix((data, (r, c)), shape=(2 * m, self.n))

    def solve(self, a: Any, rhs: list[FloatArray]) -> list[FloatArray]:
        """The coefficients meeting ``a @ g = rhs[i]`` for each block of
        columns ``rhs[i]``; ``a`` from :meth:`rows`."""
        from scipy import sparse
        from scipy.linalg import solve_banded

        n, m = self.n, a.shape[0]
        kkt = sparse.bmat([[self.m, a.T], [a, None]], format="coo")
        # Each constraint next to the coefficients it touches: the KKT
        # matrix is then banded (a few coefficients wide), a cheap solve.
        first = np.asarray(a.tocsr().indices).reshape(m, 4).min(axis=1)
        key = np.concatenate([np.arange(n, dtype=float), first + 1.5])
        order = np.argsort(key, kind="stable")
        where = np.empty_like(order)
        where[order] = np.arange(order.size)
        r, c = where[kkt.row], where[kkt.col]
        bw = int(np.abs(r - c).max())
        ab = np.zeros((2 * bw + 1, order.size))
        np.add.at(ab, (bw + r - c, c), kkt.data)
        widths = [x.shape[1] for x in rhs]
        b = np.zeros((order.size, sum(widths)))
        b[where[n:]] = np.hstack(rhs)
        x = solve_banded((bw, bw), ab, b, overwrite_ab=True, overwrite_b=True)
        return np.split(x[where[:n]], np.cumsum(widths)[:-1], axis=1)


def _basis(t: FloatArray, nu: int) -> FloatArray:
    """Uniform cubic B-spline basis on unit spacing: ``(len(t), 4)``."""
    t = np.asarray(t, dtype=float)
    if nu == 0:
        b = [(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3]
    elif nu == 1:
        b = [-3 * (1 - t) ** 2, 9 * t**2 - 12 * t, -9 * t**2 + 6 * t + 3, 3 * t**2]
    else:
        b = [6 * (1 - t), 18 * t - 12, -18 * t + 6, 6 * t]
    return np.stack(b, axis=-1) / 6.0


def _move_excess(
    ref: tuple[FloatArray, float, float], kp: FloatArray, times: FloatArray, lim: JointLimits
) -> FloatArray:
    """Per move between consecutive keyposes and joint, the reference's peak
    speed (and acceleration) over :data:`MOVE_LIMIT` of the limit, at the
    mean tempo of the move: above 1 where the move is too fast."""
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


# The reference's move between keyposes (:func:`_ease`) speeds up and slows
# down with smoothsteps over a share ``rho`` of its time at each end and
# cruises between: over a distance D in a time T its peak speed is
# D / (T (1 - rho)) and its peak acceleration 1.5 D / (rho (1 - rho) T^2).
RAMP_MIN, RAMP_DEFAULT, RAMP_ACCEL = 0.1, 0.25, 1.5
REACH_SAFETY = 0.9
"""Share of the limits the move is planned for; the rest is headroom for the
tempo changing within the move and the spline's fit of it."""
MOVE_LIMIT = 0.95
"""Share of the limits a fitted reference move may use (the tempo changes
within a move, which the mean tempo of the check does not see)."""
REFERENCE_SUB = 32
"""At most this many reference knots per beat."""


def ramp(dt: Any, velocity: Any, acceleration: Any = None, distance: Any = None) -> Any:
    """The ramp share ``rho`` of a move of ``dt`` [s]: :data:`RAMP_DEFAULT`
    where that covers ``distance`` [rad] (the gentlest), else the one that
    covers the most: where the speed and the acceleration limit bind
    together (``rho = 1.5 v / (a T)``), at least :data:`RAMP_MIN` (the
    spline must follow the ramps), at most 1/2."""
    dt = np.maximum(dt, 1e-12)
    if acceleration is None:
        best = np.broadcast_to(RAMP_MIN, np.broadcast(dt, velocity).shape).copy()
    else:
        best = np.clip(RAMP_ACCEL * velocity / (acceleration * dt), RAMP_MIN, 0.5)
    if distance is None:
        return best
    gentle = distance <= _covers(dt, velocity, acceleration, RAMP_DEFAULT) * (1 + 1e-9)
    return np.where(gentle, RAMP_DEFAULT, best)


def _covers(dt: Any, velocity: Any, acceleration: Any, rho: Any) -> Any:
    out = REACH_SAFETY * velocity * dt * (1.0 - rho)
    if acceleration is not None:
        far = REACH_SAFETY * acceleration * dt * dt * rho * (1.0 - rho) / RAMP_ACCEL
        out = np.minimum(out, far)
    return out


def reach(dt: Any, velocity: Any, acceleration: Any = None) -> Any:
    """The largest distance [rad] the reference's C2 rest-to-rest move covers
    in ``dt`` [s] within :data:`REACH_SAFETY` of the limits."""
    return _covers(dt, velocity, acceleration, ramp(dt, velocity, acceleration))


def reachable(
    values: FloatArray, times: FloatArray, lim: JointLimits, cap: FloatArray | None = None
) -> FloatArray:
    """Keypose postures ``(n, joints)`` that the reference can join within
    the limits at the output ``times`` [s]: in order, each posture out of
    reach of the one before is moved toward it until the move fits (and is
    at most ``cap`` ``(n - 1, joints)`` [rad] long, where given), to the
    nearest place from which the next keypose is in reach when there is one."""
    dt = np.maximum(np.diff(times), 0.0)[:, None]
    far = reach(dt, lim.velocity, lim.acceleration)
    if cap is not None:
        far = np.minimum(far, cap)
    out = values.copy()
    n = out.shape[0]
    for i in range(1, n):
        lo, hi = out[i - 1] - far[i - 1], out[i - 1] + far[i - 1]
        if i + 1 < n:
            # Out of reach: stop where the next keypose is still in reach,
            # if any such place is.
            a = np.maximum(lo, values[i + 1] - far[i])
            b = np.minimum(hi, values[i + 1] + far[i])
            both = a <= b
            lo, hi = np.where(both, a, lo), np.where(both, b, hi)
        out[i] = np.where(
            (values[i] >= out[i - 1] - far[i - 1]) & (values[i] <= out[i - 1] + far[i - 1]),
            values[i],
            np.clip(values[i], lo, hi),
        )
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
    kp = np.sort(kp)
    for i in range(1, out.size - 1):
        j = np.searchsorted(kp, out[i])
        if not any(0 <= k < kp.size and abs(kp[k] - out[i]) < clear for k in (j - 1, j)):
            continue
        lo, hi = out[i - 1] + blend, out[i + 1] - blend
        # Only keyposes within reach of [lo, hi] can offer or block a place.
        local = kp[np.searchsorted(kp, lo - clear) : np.searchsorted(kp, hi + clear, "right")]
        options = [x for k in local for x in (k - clear, k + clear) if lo <= x <= hi]
        options = [x for x in options if np.all(np.abs(local - x) >= clear - 1e-12)]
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


def _ease(x: FloatArray, ramp: Any = RAMP_DEFAULT) -> FloatArray:
    """A C2 move from 0 to 1 over [0, 1] whose speed rises and falls with
    smoothsteps over ``ramp`` (broadcast against ``x``) at each end and is
    constant between: the peak speed is only ``1 / (1 - ramp)`` times the
    mean (the quintic ease of Eq. 17 needs 1.875)."""
    x = np.clip(x, 0.0, 1.0)
    ramp = np.asarray(ramp, dtype=float)

    def rise(t: FloatArray) -> FloatArray:  # integral of the smoothstep 3t^2 - 2t^3
        t = t / ramp
        return ramp * (t**3 - t**4 / 2)

    head = rise(np.minimum(x, ramp))
    middle = np.clip(x - ramp, 0.0, 1.0 - 2 * ramp)
    tail = ramp / 2 - rise(ramp - np.clip(x - (1 - ramp), 0.0, ramp))
    tail = np.where(x > 1 - ramp, tail, 0.0)
    return (head + middle + tail) / (1 - ramp)


def _reference(
    hier: Hierarchy,
    kp: FloatArray,
    values: FloatArray,
    rest: FloatArray,
    lim: JointLimits,
    sub: int = 8,
    ramps: FloatArray | None = None,
) -> tuple[FloatArray, float, float]:
    """The curve the coarsest layer is attenuated toward: the keypose postures
    joined by C2 moves that stop at each keypose (held before the first and
    after the last), or the clipped rest pose when there are no keyposes.
    ``ramps`` ``(moves, joints)``: each move's ramp share (:func:`ramp`)."""
    coarse = hier.layers[0]
    if kp.size == 0:
        c = np.repeat(np.clip(rest, lim.lower, lim.upper)[None, :], coarse.n_intervals + 3, axis=0)
        return c, coarse.origin, coarse.spacing
    lo, hi = coarse.domain
    u = np.linspace(lo, hi, coarse.n_intervals * sub * 4 + 1)
    i = np.clip(np.searchsorted(kp, u, side="right") - 1, 0, kp.size - 1)
    j = np.minimum(i + 1, kp.size - 1)
    span = np.where(j > i, kp[j] - kp[i], 1.0)
    x = (u - kp[i]) / span
    ease = np.repeat(_ease(x)[:, None], values.shape[1], axis=1)
    if ramps is not None and ramps.size:
        # Per move and joint (``ramps`` is (moves, joints)) where it is not the default.
        move = np.minimum(i, kp.size - 2)
        odd = ramps != RAMP_DEFAULT
        for c in np.flatnonzero(odd.any(axis=0)):
            at = odd[move, c]
            ease[at, c] = _ease(x[at], ramps[move[at], c])
    curve = values[i] + ease * (values[j] - values[i])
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
