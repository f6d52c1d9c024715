"""Baselines to compare :func:`retempo.scale` against.

Each takes the same trajectory / beats / speed / limits arguments as
:func:`retempo.scale` and returns a :class:`retempo.JointTrajectory` at the
output rate:

- :func:`naive` plays the original faster: plain time scaling, limits ignored.
- :func:`clip` is ``naive`` behind a runtime joint guard that clamps positions
  and rate-limits velocity (and acceleration, when limited).
- :func:`pollard` is the PD-servo limit filter of Pollard et al. (2002) that
  the paper compares against in Fig. 8: a critically damped second-order
  tracker whose velocity and position saturate at the limits.
- :func:`toppra` re-times the same path time-optimally (TOPP-RA): it keeps
  the path but not the beat. Needs ``pip install 'retempo[compare]'``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.interpolate import make_interp_spline

from .._validate import FloatArray, int_at_least, positive_scalar
from ..errors import RetempoError
from ..limits import JointLimits
from ..trajectory import JointTrajectory
from .plan import Plan, resolve

__all__ = ["clip", "naive", "pollard", "toppra"]


def _source_at_output(plan: Plan, nu: int = 0) -> FloatArray:
    """The original motion (or its ``nu``-th time derivative) time-scaled onto
    the output samples, as a C2 interpolating spline through the frames."""
    t = plan.trajectory.times
    spline = make_interp_spline(t, plan.source_columns(), k=3 if t.size > 3 else 1)
    src = np.clip(plan.source_time(plan.times), t[0], t[-1])
    values = spline(src, nu=nu)
    if nu == 1:
        # Chain rule: d/dtau = d/dt * dt/dtau, with dt/dtau from both grids.
        h = 1e-6
        dt = (plan.source_time(plan.times + h) - plan.source_time(plan.times - h)) / (2 * h)
        values = values * dt[:, None]
    return values


def naive(
    trajectory: JointTrajectory,
    beats: Any,
    *,
    speed: float | None = None,
    target_beats: Any = None,
    robot: Any = None,
    limits: JointLimits | None = None,
    rate: float | None = None,
) -> JointTrajectory:
    """Plain time scaling of the original: beat ``u`` of the source plays at
    beat ``u`` of the target. Joint limits are not enforced."""
    plan = resolve(
        trajectory,
        beats,
        speed=speed,
        target_beats=target_beats,
        robot=robot,
        limits=limits,
        rate=rate,
    )
    return plan.assemble(_source_at_output(plan))


def _guard(desired: FloatArray, lim: JointLimits, dt: float) -> FloatArray:
    out = np.empty_like(desired)
    q = np.clip(desired[0], lim.lower, lim.upper)
    v = np.zeros_like(q)
    vmax = lim.velocity * dt
    amax = None if lim.acceleration is None else lim.acceleration * dt * dt
    for k in range(desired.shape[0]):
        step = np.clip(desired[k] - q, -vmax, vmax)
        if amax is not None:
            step = np.clip(step, v - amax, v + amax)
        nxt = np.clip(q + step, lim.lower, lim.upper)
        v = nxt - q
        q = nxt
        out[k] = q
    return out


def clip(
    trajectory: JointTrajectory,
    beats: Any,
    *,
    speed: float | None = None,
    target_beats: Any = None,
    robot: Any = None,
    limits: JointLimits | None = None,
    rate: float | None = None,
) -> JointTrajectory:
    """:func:`naive`, then clamp positions into range and limit each step to
    ``v_max / rate`` (and the change of step to ``a_max / rate**2``), as a
    runtime joint guard would."""
    plan = resolve(
        trajectory,
        beats,
        speed=speed,
        target_beats=target_beats,
        robot=robot,
        limits=limits,
        rate=rate,
    )
    return plan.assemble(_guard(_source_at_output(plan), plan.limits, 1.0 / plan.rate))


def pollard(
    trajectory: JointTrajectory,
    beats: Any,
    *,
    speed: float | None = None,
    target_beats: Any = None,
    robot: Any = None,
    limits: JointLimits | None = None,
    rate: float | None = None,
    bandwidth: float = 4.0,
    damping: float = 1.0,
) -> JointTrajectory:
    """The limit filter of Pollard et al. 2002: each joint follows the
    time-scaled original through a PD servo,
    ``a = kp (q_d - q) + kd (v_d - v)`` with ``kp = (2 pi bandwidth)^2`` and
    ``kd = 2 damping sqrt(kp)``, integrated at the output rate, with velocity
    (and acceleration) saturated at the limits and position clamped into range.

    Args:
        bandwidth: Natural frequency of the servo [Hz].
        damping: Damping ratio (1 is critical).
    """
    plan = resolve(
        trajectory,
        beats,
        speed=speed,
        target_beats=target_beats,
        robot=robot,
        limits=limits,
        rate=rate,
    )
    wn = 2 * np.pi * positive_scalar("bandwidth", bandwidth)
    kp, kd = wn * wn, 2 * positive_scalar("damping", damping) * wn
    desired = _source_at_output(plan)
    desired_v = _source_at_output(plan, nu=1)
    lim = plan.limits
    dt = 1.0 / plan.rate
    q = np.clip(desired[0], lim.lower, lim.upper)
    v = np.zeros_like(q)
    out = np.empty_like(desired)
    for k in range(desired.shape[0]):
        out[k] = q
        a = kp * (desired[k] - q) + kd * (desired_v[k] - v)
        if lim.acceleration is not None:
            a = np.clip(a, -lim.acceleration, lim.acceleration)
        v = np.clip(v + a * dt, -lim.velocity, lim.velocity)
        nxt = np.clip(q + v * dt, lim.lower, lim.upper)
        v = np.where(nxt != q + v * dt, (nxt - q) / dt, v)
        q = nxt
    return plan.assemble(out)


_TOPPRA_TOLERANCE = 1e-4  # relative limit excess the gridpoint refinement leaves
_DEFAULT_ACCELERATION = 50.0  # x v_max [1/s] when the limits give no acceleration


def _toppra_excess(
    path: Any, grid: FloatArray, sd: FloatArray, vmax: FloatArray, amax: FloatArray | None
) -> FloatArray:
    """Per gridpoint interval, the largest relative limit excess (<= 0 when
    inside) at a few points inside it. Under constant path acceleration the
    squared path speed is linear in the path parameter between gridpoints."""
    probe = np.array([0.2, 0.4, 0.6, 0.8])
    ds = np.diff(grid)
    x = sd * sd
    s = grid[:-1, None] + ds[:, None] * probe[None, :]
    xs = np.maximum(x[:-1, None] + (x[1:] - x[:-1])[:, None] * probe[None, :], 0.0)
    shape = (*s.shape, vmax.size)
    d1 = np.asarray(path(s.ravel(), 1)).reshape(shape)
    excess = np.max(np.abs(d1) * np.sqrt(xs)[..., None] / vmax, axis=(1, 2)) - 1.0
    if amax is not None:
        u = (x[1:] - x[:-1]) / (2.0 * ds)
        d2 = np.asarray(path(s.ravel(), 2)).reshape(shape)
        acc = d2 * xs[..., None] + d1 * u[:, None, None]
        excess = np.maximum(excess, np.max(np.abs(acc) / amax, axis=(1, 2)) - 1.0)
    return excess


def toppra(
    trajectory: JointTrajectory,
    beats: Any,
    *,
    speed: float | None = None,
    target_beats: Any = None,
    robot: Any = None,
    limits: JointLimits | None = None,
    rate: float | None = None,
    gridpoints: Any = None,
    refine: int = 8,
) -> JointTrajectory:
    """Time-optimal re-timing (TOPP-RA, Pham & Pham 2018, via the ``toppra``
    package) of the :func:`naive` path: the same postures in the same order,
    as fast as the velocity and acceleration limits allow, starting and
    ending at rest. It keeps the path but not the beat: the duration differs
    from the target grid's, and nothing lands on a beat.

    The geometric path is the time-scaled original (a cubic spline through the
    :func:`naive` samples), parametrized by the naive output time [s]. When
    the limits give no acceleration, a generous ``50 * v_max`` [rad/s^2] is
    used (TOPP-RA needs one). Position limits are ignored: the path is taken
    as given. Joints that are not scaled are held as in :func:`naive`.

    The constraints hold at the gridpoints only; between them the constant
    path acceleration of the output can exceed a limit where the path curves.
    Up to ``refine`` rounds therefore split the gridpoint intervals inside
    which the velocity (or the acceleration, when limited) exceeds its limit
    by more than 1e-4 (relative) and solve again.

    Args:
        gridpoints: TOPP-RA grid on the path: ``None`` for the naive output
            sample times (the output's resolution), or a number of evenly
            spaced gridpoints (>= 2).
        refine: Rounds of gridpoint refinement (0: solve once on the grid).

    Returns:
        A :class:`JointTrajectory` at the output rate, starting at 0 s; the
        last sample holds the end of the path.

    Raises:
        RetempoError: when ``toppra`` is not installed, or TOPP-RA fails.
    """
    try:
        import toppra as ta
        import toppra.algorithm as ta_algorithm
        import toppra.constraint as ta_constraint
    except ImportError as exc:
        raise RetempoError(
            "toppra: the baseline needs the toppra package; pip install 'retempo[compare]'"
        ) from exc
    plan = resolve(
        trajectory,
        beats,
        speed=speed,
        target_beats=target_beats,
        robot=robot,
        limits=limits,
        rate=rate,
    )
    refine = int_at_least("refine", refine, 0)
    ss = plan.times
    if ss.size < 2:
        raise RetempoError("trajectory: the re-timed path needs at least two output samples")
    path = ta.SplineInterpolator(ss, _source_at_output(plan))
    if gridpoints is None:
        grid = ss.copy()
    else:
        if isinstance(gridpoints, bool) or not isinstance(gridpoints, (int, np.integer)):
            raise RetempoError(f"gridpoints: expected None or an integer, got {gridpoints!r}")
        if gridpoints < 2:
            raise RetempoError(f"gridpoints: must be >= 2, got {gridpoints}")
        grid = np.linspace(ss[0], ss[-1], int(gridpoints))
    lim = plan.limits
    vmax = np.asarray(lim.velocity, dtype=float)
    amax = (
        _DEFAULT_ACCELERATION * vmax
        if lim.acceleration is None
        else np.asarray(lim.acceleration, dtype=float)
    )
    constraints = [
        ta_constraint.JointVelocityConstraint(np.stack([-vmax, vmax], axis=1)),
        ta_constraint.JointAccelerationConstraint(np.stack([-amax, amax], axis=1)),
    ]
    for round_ in range(int(refine) + 1):
        solver = ta_algorithm.TOPPRA(
            constraints, path, gridpoints=grid, parametrizer="ParametrizeConstAccel"
        )
        timed = solver.compute_trajectory()
        if timed is None:
            raise RetempoError(
                f"toppra: TOPP-RA found no re-timing ({solver.problem_data.return_code})"
            )
        if round_ == refine:
            break
        sd = np.asarray(solver.problem_data.sd_vec, dtype=float).reshape(-1)
        excess = _toppra_excess(path, grid, sd, vmax, lim.acceleration)
        bad = np.flatnonzero(excess > _TOPPRA_TOLERANCE)
        if not bad.size:
            break
        # The excess shrinks with the square of the interval length.
        pieces = np.clip(np.ceil(np.sqrt(excess[bad] / _TOPPRA_TOLERANCE)), 2, 16).astype(int)
        ds = np.diff(grid)
        extra = [grid[i] + ds[i] * np.arange(1, k) / k for i, k in zip(bad, pieces, strict=True)]
        grid = np.unique(np.concatenate([grid, *extra]))
    duration = float(timed.duration)
    n = int(math.ceil(duration * plan.rate - 1e-9)) + 1
    t = np.minimum(np.arange(n) / plan.rate, duration)
    positions = np.repeat(plan.held[None, :], n, axis=0)
    positions[:, plan.scaled_columns] = timed(t)
    return JointTrajectory(positions, plan.output_names, rate=plan.rate)
