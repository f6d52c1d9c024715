"""Uniform and hierarchical cubic B-splines (Sec. II-A, Eq. 1-7 and 10-12).

Knots sit at ``origin + k * spacing``; with the beat as parameter and
``spacing=1`` they sit on the musical beats. A spline with ``n`` intervals has
``n + 3`` coefficients ``Q_-1 .. Q_n+1`` and is defined on
``[origin, origin + n * spacing]``. Derivatives are taken with respect to the
parameter ``u`` (``nu=`` as in :class:`scipy.interpolate.BSpline`).

All arithmetic runs in the Rust core (``retempo._core``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from . import _core
from ._validate import (
    FloatArray,
    as_float_array,
    check_finite,
    derivative_order,
    finite_scalar,
    int_at_least,
    positive_scalar,
)
from .errors import RetempoError

__all__ = ["UniformBSpline", "Hierarchy", "fit", "fit_hierarchy", "quintic_alpha"]


def _parameters(u: Any) -> FloatArray:
    arr = as_float_array("u", u, (0, 1))
    return arr.reshape(-1)


def _out(out: FloatArray | None, rows: int, channels: int) -> FloatArray | None:
    if out is None:
        return None
    if (
        not isinstance(out, np.ndarray)
        or out.dtype != np.float64
        or out.shape != (rows, channels)
        or not out.flags.c_contiguous
        or not out.flags.writeable
    ):
        shape = getattr(out, "shape", None)
        raise RetempoError(
            f"out: must be a writeable C-contiguous float64 array of shape "
            f"({rows}, {channels}), got {shape}"
        )
    return out


class UniformBSpline:
    """A cubic B-spline with uniformly spaced knots, over one or more channels.

    Args:
        coefficients: Control points ``Q_-1 .. Q_n+1``, shape ``(n + 3,)`` or
            ``(n + 3, channels)``, ``n >= 1``.
        spacing: Knot spacing in parameter units (beats, or seconds), > 0.
        origin: Parameter of the first knot of the domain.
    """

    __slots__ = ("_c", "_spacing", "_origin")

    def __init__(self, coefficients: Any, spacing: float, origin: float = 0.0) -> None:
        c = as_float_array("coefficients", coefficients, (1, 2))
        if c.ndim == 1:
            c = c.reshape(-1, 1)
        if c.shape[0] < 4 or c.shape[1] < 1:
            raise RetempoError(
                f"coefficients: need shape (n_intervals + 3, channels) with n_intervals >= 1 "
                f"and channels >= 1, got {c.shape}"
            )
        check_finite("coefficients", c)
        c.setflags(write=False)
        self._c = c
        self._spacing = positive_scalar("spacing", spacing)
        self._origin = finite_scalar("origin", origin)

    @classmethod
    def _from_core(cls, c: FloatArray, spacing: float, origin: float) -> UniformBSpline:
        """Wraps coefficients the core computed from validated arguments: they
        are finite and shaped already, so the pass that checks them is skipped."""
        self = cls.__new__(cls)
        c.setflags(write=False)
        self._c = c
        self._spacing = float(spacing)
        self._origin = float(origin)
        return self

    @property
    def coefficients(self) -> FloatArray:
        """Control points, shape ``(n_intervals + 3, channels)`` (read-only)."""
        return self._c

    @property
    def spacing(self) -> float:
        return self._spacing

    @property
    def origin(self) -> float:
        return self._origin

    @property
    def n_intervals(self) -> int:
        return self._c.shape[0] - 3

    @property
    def channels(self) -> int:
        return self._c.shape[1]

    @property
    def domain(self) -> tuple[float, float]:
        """``(lo, hi)``: the parameter range the spline is defined on."""
        return (self._origin, self._origin + self.n_intervals * self._spacing)

    @property
    def knots(self) -> FloatArray:
        """Full knot vector as scipy counts it, ``origin + spacing * arange(-3, n + 4)``."""
        return self._origin + self._spacing * np.arange(-3, self.n_intervals + 4, dtype=float)

    def __call__(self, u: Any, nu: int = 0, out: FloatArray | None = None) -> FloatArray:
        """Values (``nu=0``) or ``nu``-th derivatives at parameters ``u``.

        Args:
            u: 1-D parameters inside :attr:`domain`.
            nu: Derivative order 0..3, with respect to ``u``.
            out: Optional ``(len(u), channels)`` float64 buffer to write into.

        Returns:
            Array of shape ``(len(u), channels)``.
        """
        uu = _parameters(u)
        nu = derivative_order(nu)
        buf = _out(out, uu.shape[0], self.channels)
        return _core.evaluate(self._c, self._origin, self._spacing, uu, nu, buf)

    def refine(self) -> UniformBSpline:
        """The same curve on knots of half the spacing (exact dyadic refinement)."""
        fine = _core.refine(self._c, self._origin, self._spacing)
        return UniformBSpline._from_core(fine, self._spacing / 2, self._origin)

    def __repr__(self) -> str:
        lo, hi = self.domain
        return (
            f"UniformBSpline(n_intervals={self.n_intervals}, channels={self.channels}, "
            f"spacing={self._spacing:g}, domain=[{lo:g}, {hi:g}])"
        )


class Hierarchy:
    """A hierarchical B-spline: layer ``k`` has spacing ``spacing / 2**k``.

    The sum of all layers approximates the fitted data; weighting the layers
    (Eq. 15) keeps coarse motion and attenuates fine detail.
    """

    __slots__ = ("_layers", "_residual")

    def __init__(self, layers: Sequence[UniformBSpline], residual: FloatArray | None = None):
        layers = list(layers)
        if not layers:
            raise RetempoError("layers: need at least one layer")
        first = layers[0]
        for k, layer in enumerate(layers):
            if not isinstance(layer, UniformBSpline):
                raise RetempoError(f"layers[{k}]: expected UniformBSpline, got {type(layer)}")
            same = (
                math.isclose(layer.spacing, first.spacing / 2**k, rel_tol=1e-12)
                and math.isclose(layer.origin, first.origin, rel_tol=0, abs_tol=1e-12)
                and layer.n_intervals == first.n_intervals * 2**k
                and layer.channels == first.channels
            )
            if not same:
                raise RetempoError(
                    f"layers[{k}]: must share origin and channels with layer 0 and halve its "
                    f"spacing at each level"
                )
        self._layers = layers
        self._residual = residual

    @property
    def layers(self) -> list[UniformBSpline]:
        return list(self._layers)

    @property
    def levels(self) -> int:
        return len(self._layers)

    @property
    def channels(self) -> int:
        return self._layers[0].channels

    @property
    def spacing(self) -> float:
        """Knot spacing of the coarsest layer."""
        return self._layers[0].spacing

    @property
    def origin(self) -> float:
        return self._layers[0].origin

    @property
    def domain(self) -> tuple[float, float]:
        return self._layers[0].domain

    @property
    def residual(self) -> FloatArray | None:
        """Data minus the sum of all layers at the fitted samples, if known."""
        return self._residual

    def layer_weights(self, weights: Any = None) -> FloatArray:
        """``weights`` broadcast to shape ``(levels, channels)``."""
        if weights is None:
            return np.ones((self.levels, self.channels))
        w = as_float_array("weights", weights, (1, 2))
        if w.ndim == 1:
            if w.shape[0] != self.levels:
                raise RetempoError(f"weights: expected {self.levels} values, got {w.shape[0]}")
            w = np.repeat(w[:, None], self.channels, axis=1)
        elif w.shape != (self.levels, self.channels):
            raise RetempoError(
                f"weights: expected shape ({self.levels},) or ({self.levels}, {self.channels}), "
                f"got {w.shape}"
            )
        check_finite("weights", w)
        return np.ascontiguousarray(w)

    def __call__(
        self, u: Any, nu: int = 0, weights: Any = None, out: FloatArray | None = None
    ) -> FloatArray:
        """``sum_k weights[k] * f_k^(nu)(u)``, shape ``(len(u), channels)``.

        Args:
            u: 1-D parameters inside :attr:`domain`.
            nu: Derivative order 0..3.
            weights: Layer weights, shape ``(levels,)`` or ``(levels, channels)``;
                all ones by default.
            out: Optional ``(len(u), channels)`` float64 buffer.
        """
        uu = _parameters(u)
        nu = derivative_order(nu)
        w = self.layer_weights(weights)
        buf = _out(out, uu.shape[0], self.channels)
        coefs = [layer.coefficients for layer in self._layers]
        return _core.evaluate_hierarchy(coefs, self.origin, self.spacing, uu, w, nu, buf)

    def __repr__(self) -> str:
        lo, hi = self.domain
        return (
            f"Hierarchy(levels={self.levels}, channels={self.channels}, "
            f"spacing={self.spacing:g}, domain=[{lo:g}, {hi:g}])"
        )


def _prepare(
    u: Any,
    y: Any,
    spacing: Any,
    origin: Any,
    n_intervals: Any,
    weights: Any,
    zero_velocity_at: Any,
    levels: int = 1,
) -> tuple[FloatArray, FloatArray, float, float, int, FloatArray | None, FloatArray | None]:
    uu = as_float_array("u", u, 1)
    if uu.shape[0] == 0:
        raise RetempoError("u: must contain at least one sample")
    check_finite("u", uu)
    yy = as_float_array("y", y, (1, 2))
    if yy.ndim == 1:
        yy = yy.reshape(-1, 1)
    if yy.shape[0] != uu.shape[0]:
        raise RetempoError(f"y: has {yy.shape[0]} rows but u has {uu.shape[0]} samples")
    if yy.shape[1] == 0:
        raise RetempoError("y: must have at least one channel")
    # y's finiteness is proven by the core from the fitted coefficients, which
    # saves a pass over the samples; it names the first bad element as here.
    h = positive_scalar("spacing", spacing)
    if origin is None:
        o = math.floor(float(uu.min()) / h) * h
    else:
        o = finite_scalar("origin", origin)
    if n_intervals is None:
        span = (float(uu.max()) - o) / h
        n = max(1, math.ceil(span - 1e-10))
    else:
        if isinstance(n_intervals, bool) or not isinstance(n_intervals, (int, np.integer)):
            raise RetempoError(f"n_intervals: must be an integer, got {n_intervals!r}")
        n = int(n_intervals)
        if n < 1:
            raise RetempoError(f"n_intervals: must be >= 1, got {n}")
    if n * 2 ** (levels - 1) > 50_000_000:
        raise RetempoError(
            f"n_intervals: {n} intervals at {levels} levels would need more than 5e7 "
            f"coefficients; use a larger spacing"
        )
    w = None
    if weights is not None:
        w = as_float_array("weights", weights, 1)
        if w.shape[0] != uu.shape[0]:
            raise RetempoError(f"weights: has {w.shape[0]} values but u has {uu.shape[0]}")
        check_finite("weights", w)
        neg = np.flatnonzero(w < 0)
        if neg.size:
            raise RetempoError(f"weights[{neg[0]}] = {w[neg[0]]} is negative")
    z = None
    if zero_velocity_at is not None:
        z = as_float_array("zero_velocity_at", zero_velocity_at, (0, 1)).reshape(-1)
        check_finite("zero_velocity_at", z)
    return uu, yy, h, o, n, w, z


def _pins(pin_at: Any, pin_values: Any, channels: int) -> tuple[Any, Any]:
    if pin_at is None and pin_values is None:
        return None, None
    if pin_at is None or pin_values is None:
        raise RetempoError("pin_at and pin_values: give both or neither")
    at = as_float_array("pin_at", pin_at, (0, 1)).reshape(-1)
    check_finite("pin_at", at)
    values = as_float_array("pin_values", pin_values, (1, 2))
    if values.ndim == 1:
        values = values.reshape(-1, 1) if channels == 1 else values.reshape(1, -1)
    if values.shape != (at.size, channels):
        raise RetempoError(
            f"pin_values: expected shape ({at.size}, {channels}), got {values.shape}"
        )
    check_finite("pin_values", values)
    return at, np.ascontiguousarray(values)


def fit(
    u: Any,
    y: Any,
    spacing: float,
    *,
    origin: float | None = None,
    n_intervals: int | None = None,
    weights: Any = None,
    zero_velocity_at: Any = None,
    pin_at: Any = None,
    pin_values: Any = None,
) -> UniformBSpline:
    """Weighted least-squares cubic B-spline fit (Eq. 6), optionally with the
    velocity exactly zero at given parameters (Eq. 10-12).

    Args:
        u: Sample parameters, shape ``(m,)``.
        y: Sample values, shape ``(m,)`` or ``(m, channels)``.
        spacing: Knot spacing, > 0.
        origin: First knot; default ``floor(min(u) / spacing) * spacing``.
        n_intervals: Knot intervals; default the fewest that cover ``max(u)``.
        weights: Per-sample weights ``(m,)``, >= 0.
        zero_velocity_at: Parameters where the fitted velocity must be zero.
        pin_at: Parameters where the fit must pass exactly through ``pin_values``
            (shape ``(len(pin_at), channels)``).

    Knot intervals without enough samples get a smooth, finite fill from a tiny
    second-difference prior instead of failing.
    """
    uu, yy, h, o, n, w, z = _prepare(u, y, spacing, origin, n_intervals, weights, zero_velocity_at)
    pa, pv = _pins(pin_at, pin_values, yy.shape[1])
    c = _core.fit(uu, yy, o, h, n, w, z, pa, pv)
    return UniformBSpline._from_core(c, h, o)


def fit_hierarchy(
    u: Any,
    y: Any,
    levels: int = 5,
    spacing: float = 1.0,
    *,
    origin: float | None = None,
    weights: Any = None,
    zero_velocity_at: Any = None,
    pin_at: Any = None,
    pin_values: Any = None,
    vanish_at: Any = None,
    residual: bool = True,
    pin_levels: Any = None,
) -> Hierarchy:
    """Hierarchical decomposition of Sec. II-A: layer 0 is fitted to ``y``, and
    layer ``k`` (spacing ``spacing / 2**k``) to the residual of layers ``0..k-1``.

    Zero-velocity constraints, when given, hold in every layer, so the coarse
    layers alone already carry the keyposes (Insight 2). Arguments are those of
    :func:`fit`; ``levels`` is the number of layers (>= 1).

    ``pin_at`` / ``pin_values`` make layer 0 pass exactly through the given
    postures and every finer layer through zero there: the coarsest layer
    alone carries the keyposes, so attenuating finer layers leaves them
    untouched (Sec. III-A). ``pin_levels`` (one integer per pin, default 0)
    names the layer that carries each pin instead: layers ``0..=level``
    together pass through its posture with zero velocity, and the finer
    ones vanish there. Layer ``k`` can carry pins two of its knot spacings
    (``2 spacing / 2**k``) apart from every pin it carries or inherits, so
    keyposes too close for layer 0 go to the first layer that has room
    for them. ``vanish_at`` makes every layer but layer 0
    vanish at more parameters, leaving layer 0 free there.

    With ``residual=False`` the final residual ``y - hierarchy(u)`` is not
    computed (:attr:`Hierarchy.residual` is then None), which saves a pass
    over the samples.
    """
    levels = int_at_least("levels", levels, 1)
    uu, yy, h, o, n, w, z = _prepare(
        u, y, spacing, origin, None, weights, zero_velocity_at, int(levels)
    )
    pa, pv = _pins(pin_at, pin_values, yy.shape[1])
    va = None
    if vanish_at is not None:
        va = as_float_array("vanish_at", vanish_at, (0, 1)).reshape(-1)
        check_finite("vanish_at", va)
    pl = None
    if pin_levels is not None:
        pl = [int(x) for x in np.asarray(pin_levels).reshape(-1)]
        if pa is None or len(pl) != pa.size:
            n_pins = 0 if pa is None else pa.size
            raise RetempoError(f"pin_levels: need one layer per pin ({n_pins}), got {len(pl)}")
        if any(x < 0 for x in pl):
            raise RetempoError(f"pin_levels: layers are >= 0, got {min(pl)}")
    coefs, res = _core.fit_hierarchy(
        uu, yy, o, h, n, int(levels), w, z, pa, pv, va, residual=bool(residual), pin_levels=pl
    )
    layers = [UniformBSpline._from_core(c, h / 2**k, o) for k, c in enumerate(coefs)]
    return Hierarchy(layers, res)


def quintic_alpha(x: Any, nu: int = 0) -> Any:
    """The C2 blending function of Eq. 17, ``-6x^5 + 15x^4 - 10x^3 + 1``, or its
    ``nu``-th derivative (0..5). It is 1 for ``x <= 0`` and 0 for ``x >= 1``.

    Returns a float for a scalar ``x``, else an array of ``x``'s shape.
    """
    nu = derivative_order(nu, highest=5)
    arr = as_float_array("x", x, tuple(range(8)))
    check_finite("x", arr)
    flat = _core.quintic_alpha(arr.reshape(-1), nu)
    if arr.ndim == 0:
        return float(flat[0])
    return flat.reshape(arr.shape)
