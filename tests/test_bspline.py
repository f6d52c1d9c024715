"""Properties of the uniform and hierarchical cubic B-splines (Sec. II-A)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.interpolate import BSpline, make_lsq_spline

import retempo
from retempo.bspline import UniformBSpline, fit, fit_hierarchy, quintic_alpha

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
spacings = st.floats(0.05, 5.0)
origins = st.floats(-20, 20)


@st.composite
def splines(draw, max_intervals=12, max_channels=4):
    n = draw(st.integers(1, max_intervals))
    ch = draw(st.integers(1, max_channels))
    c = draw(hnp.arrays(np.float64, (n + 3, ch), elements=finite))
    return UniformBSpline(c, draw(spacings), draw(origins))


def scipy_spline(s: UniformBSpline) -> BSpline:
    return BSpline(s.knots, s.coefficients, 3, extrapolate=False)


@given(splines(), st.integers(0, 3))
def test_matches_scipy_bspline_evaluation(s, nu):
    lo, hi = s.domain
    u = np.linspace(lo, hi, 97)
    if nu == 3:
        # The third derivative jumps at knots, where either side is a valid answer.
        u = lo + (np.arange(97) + 0.37) / 97 * (hi - lo)
    expected = scipy_spline(s)(u, nu=nu)
    scale = max(1.0, np.abs(s.coefficients).max()) * s.spacing ** (-nu)
    np.testing.assert_allclose(s(u, nu=nu), expected, rtol=0, atol=1e-10 * scale)


@given(splines())
def test_c2_at_knots_and_piecewise_constant_third_derivative(s):
    lo = s.origin
    h = s.spacing
    knots = lo + h * np.arange(1, s.n_intervals)
    assume(knots.size > 0)
    eps = 1e-7 * h
    scale = max(1.0, np.abs(s.coefficients).max())
    for nu in range(3):
        left, right = s(knots - eps, nu=nu), s(knots + eps, nu=nu)
        np.testing.assert_allclose(left, right, atol=1e-5 * scale * h ** (-nu - 1) * h)
    # Third derivative: constant inside each interval.
    for k in range(s.n_intervals):
        inside = lo + h * (k + np.array([0.1, 0.5, 0.9]))
        d3 = s(inside, nu=3)
        np.testing.assert_allclose(d3, np.broadcast_to(d3[:1], d3.shape), atol=1e-8 * scale / h**3)


@given(st.integers(1, 10), spacings, origins)
def test_partition_of_unity(n, h, o):
    s = UniformBSpline(np.ones(n + 3), h, o)
    u = np.linspace(*s.domain, 50)
    np.testing.assert_allclose(s(u)[:, 0], 1.0, atol=1e-13)
    np.testing.assert_allclose(s(u, nu=1)[:, 0], 0.0, atol=1e-9 / h)


@given(splines(max_intervals=8), st.integers(0, 3))
def test_refine_is_exact(s, nu):
    fine = s.refine()
    assert fine.n_intervals == 2 * s.n_intervals and fine.spacing == s.spacing / 2
    u = np.linspace(*s.domain, 101)
    scale = max(1.0, np.abs(s.coefficients).max()) * s.spacing ** (-nu)
    np.testing.assert_allclose(fine(u, nu=nu), s(u, nu=nu), rtol=0, atol=1e-12 * scale)


def _samples(draw, n, h, o, per_interval=6):
    m = n * per_interval + draw(st.integers(0, 20))
    u = np.sort(draw(hnp.arrays(np.float64, m, elements=st.floats(0, 1))))
    u = o + u * n * h
    # Schoenberg-Whitney holds when every interval has samples; keep it simple.
    grid = o + h * (np.arange(n * per_interval) + 0.5) / per_interval
    return np.sort(np.concatenate([u, grid]))


@given(st.data())
def test_fit_reproduces_cubics_and_splines(data):
    n = data.draw(st.integers(1, 8))
    h, o = data.draw(spacings), data.draw(origins)
    u = _samples(data.draw, n, h, o)
    x = (u - o) / h
    coefs = data.draw(hnp.arrays(np.float64, 4, elements=st.floats(-3, 3)))
    cubic = np.polynomial.polynomial.polyval(x, coefs)
    s = fit(u, cubic, h, origin=o, n_intervals=n)
    scale = max(1.0, np.abs(cubic).max())
    np.testing.assert_allclose(s(u)[:, 0], cubic, atol=1e-9 * scale)
    truth = UniformBSpline(data.draw(hnp.arrays(np.float64, (n + 3, 2), elements=finite)), h, o)
    s = fit(u, truth(u), h, origin=o, n_intervals=n)
    np.testing.assert_allclose(
        s.coefficients, truth.coefficients, atol=1e-9 * max(1, np.abs(truth.coefficients).max())
    )


@given(st.data())
def test_fit_equals_scipy_make_lsq_spline(data):
    n = data.draw(st.integers(1, 10))
    h, o = data.draw(spacings), data.draw(origins)
    u = _samples(data.draw, n, h, o)
    ch = data.draw(st.integers(1, 3))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    y = rng.normal(size=(u.size, ch))
    w = rng.uniform(0.2, 2.0, size=u.size) if data.draw(st.booleans()) else None
    ours = fit(u, y, h, origin=o, n_intervals=n, weights=w)
    t = o + h * np.arange(-3, n + 4)
    ref = make_lsq_spline(u, y, t, k=3, w=None if w is None else np.sqrt(w))
    # scipy's w multiplies residuals, ours multiplies squared residuals.
    np.testing.assert_allclose(ours.coefficients, ref.c, rtol=1e-8, atol=1e-8 * np.abs(ref.c).max())


def test_default_origin_and_interval_count():
    u = np.array([1.3, 2.0, 4.0, 6.1])
    s = fit(u, np.zeros(4), 2.0)
    assert s.origin == 0.0 and s.n_intervals == 4 and s.domain == (0.0, 8.0)
    s = fit(np.array([0.0, 1.0, 2.0, 3.0]), np.zeros(4), 1.0)
    assert s.n_intervals == 3


def _velocity_rows_well_posed(at, n, h, o):
    """Whether the zero-velocity rows are independent or exactly dependent.
    Nearly dependent rows (relative singular values between 1e-12 and 1e-6)
    cannot be met to 1e-9 in floating point by any solver."""
    rows = np.stack(
        [UniformBSpline(np.eye(n + 3)[j], h, o)(at, nu=1)[:, 0] for j in range(n + 3)], axis=1
    )
    sv = np.linalg.svd(rows, compute_uv=False)
    sv = sv / sv[0]
    return not np.any((sv > 1e-12) & (sv < 1e-6))


@given(st.data())
def test_zero_velocity_constraints_hold(data):
    n = data.draw(st.integers(2, 10))
    h, o = data.draw(spacings), data.draw(origins)
    u = _samples(data.draw, n, h, o)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    y = np.cumsum(rng.normal(size=(u.size, 2)), axis=0) * 0.1
    at = o + h * n * np.asarray(data.draw(st.lists(st.floats(0, 1), min_size=1, max_size=2 * n)))
    assume(_velocity_rows_well_posed(at, n, h, o))
    s = fit(u, y, h, origin=o, n_intervals=n, zero_velocity_at=at)
    scale = max(1.0, np.abs(y).max()) / h
    np.testing.assert_allclose(s(at, nu=1), 0.0, atol=1e-9 * scale)
    h5 = fit_hierarchy(u, y, 4, h, origin=o, zero_velocity_at=at)
    for layer in h5.layers:
        np.testing.assert_allclose(layer(at, nu=1), 0.0, atol=1e-9 * scale * 16)


def test_constrained_fit_is_the_constrained_least_squares_optimum():
    rng = np.random.default_rng(3)
    u = np.linspace(0, 6, 300)
    y = np.sin(2 * u) + 0.1 * rng.normal(size=u.size)
    at = np.array([0.75, 2.3, 4.0])
    s = fit(u, y, 1.0, zero_velocity_at=at)
    # Dense reference: KKT system solved by numpy.
    basis = np.stack([UniformBSpline(np.eye(9)[j], 1.0)(u)[:, 0] for j in range(9)], axis=1)
    dbasis = np.stack([UniformBSpline(np.eye(9)[j], 1.0)(at, nu=1)[:, 0] for j in range(9)], 1)
    kkt = np.block([[basis.T @ basis, dbasis.T], [dbasis, np.zeros((3, 3))]])
    rhs = np.concatenate([basis.T @ y, np.zeros(3)])
    ref = np.linalg.solve(kkt, rhs)[:9]
    np.testing.assert_allclose(s.coefficients[:, 0], ref, atol=1e-9)


def test_rank_deficient_fit_is_finite_and_smooth():
    u = np.array([0.1, 0.2, 0.3, 7.6, 7.9])
    y = np.array([1.0, 1.1, 1.2, -1.0, -0.9])
    s = fit(u, y, 1.0, origin=0.0, n_intervals=8)
    assert np.all(np.isfinite(s.coefficients))
    dense = s(np.linspace(0, 8, 400))[:, 0]
    assert np.all(np.isfinite(dense))
    # The fill between the data is smooth: no wild excursions beyond the data range.
    assert np.abs(dense).max() < 10
    np.testing.assert_allclose(s(u)[:, 0], y, atol=0.05)
    single = fit(np.array([2.5]), np.array([[3.0, -1.0]]), 1.0, origin=0.0, n_intervals=5)
    np.testing.assert_allclose(single(np.linspace(0, 5, 11)), [[3.0, -1.0]] * 11, atol=1e-4)


@given(st.data())
def test_hierarchy_matches_sequential_definition_and_residual_decreases(data):
    n = data.draw(st.integers(1, 6))
    u = _samples(data.draw, n, 1.0, 0.0, per_interval=40)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    freqs = rng.uniform(0.2, 6, size=4)
    y = np.stack([np.sin(f * u * 2 * np.pi + k) for k, f in enumerate(freqs)], axis=1)
    levels = data.draw(st.integers(1, 5))
    hier = fit_hierarchy(u, y, levels=levels, spacing=1.0, origin=0.0)
    assert hier.levels == levels
    residual = y.copy()
    last = np.inf
    for k, layer in enumerate(hier.layers):
        seq = fit(u, residual, 2.0**-k, origin=0.0, n_intervals=n * 2**k)
        np.testing.assert_allclose(layer.coefficients, seq.coefficients, atol=1e-10)
        residual -= seq(u)
        energy = float(np.sum(residual**2))
        assert energy <= last * (1 + 1e-12) + 1e-20
        last = energy
    np.testing.assert_allclose(hier(u) + hier.residual, y, atol=1e-10)


@given(st.data(), st.sampled_from(["zero_velocity", "pins", "vanish", "all"]))
def test_constrained_hierarchy_matches_sequential_definition(data, which):
    """Each layer is the constrained fit of the residual of the layers before
    it: zero velocity in every layer, pinned postures in layer 0 and zeros
    there in finer layers, and finer layers vanishing at ``vanish_at``."""
    n = data.draw(st.integers(4, 8))
    u = _samples(data.draw, n, 1.0, 0.0, per_interval=30)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    y = np.cumsum(rng.normal(size=(u.size, 2)), axis=0) * 0.05
    # Constraint sites at least two coarse spacings apart keep every level's
    # constraints independent.
    start = data.draw(st.floats(0.1, 0.9))
    sites = start + 2.0 * np.arange(n // 2)
    sites = sites[sites < n]
    if which == "all":
        zv, pins, vanish = sites[0::3], sites[1::3], sites[2::3]
    else:
        names = ("zero_velocity", "pins", "vanish")
        zv, pins, vanish = (sites if name == which else sites[:0] for name in names)
    values = rng.normal(size=(pins.size, 2))
    levels = data.draw(st.integers(1, 4))
    hier = fit_hierarchy(
        u,
        y,
        levels,
        1.0,
        origin=0.0,
        zero_velocity_at=zv if zv.size else None,
        pin_at=pins if pins.size else None,
        pin_values=values if pins.size else None,
        vanish_at=vanish if vanish.size else None,
    )
    residual = y.copy()
    for k, layer in enumerate(hier.layers):
        at = pins if k == 0 else np.concatenate([pins, vanish])
        targets = values if k == 0 else np.zeros((at.size, 2))
        seq = fit(
            u,
            residual,
            2.0**-k,
            origin=0.0,
            n_intervals=n * 2**k,
            zero_velocity_at=zv if zv.size else None,
            pin_at=at if at.size else None,
            pin_values=targets if at.size else None,
        )
        np.testing.assert_allclose(layer.coefficients, seq.coefficients, atol=1e-9)
        residual -= seq(u)
    np.testing.assert_allclose(hier(u) + hier.residual, y, atol=1e-10)


def test_barely_determined_levels_follow_the_sequential_definition():
    """36 samples over 7 beats: level 2 (31 coefficients) is determined but
    ill-conditioned, so round-off in its normal matrix is amplified; it must
    be solved from the samples as the sequential definition does (a normal
    matrix restricted from the finer level once gave a layer 28 % off)."""
    rng = np.random.default_rng(13)
    n = int(rng.integers(2, 8))
    u = np.sort(rng.uniform(0, n, int(rng.integers(3, 6 * n))))
    y = np.stack([np.sin(3 * u + k) for k in range(3)], axis=1)
    hier = fit_hierarchy(u, y, int(rng.integers(2, 5)), 1.0, origin=0.0)
    assert (n, u.size, hier.levels) == (7, 36, 4)
    residual = y.copy()
    for k, layer in enumerate(hier.layers):
        seq = fit(u, residual, 2.0**-k, origin=0.0, n_intervals=layer.n_intervals)
        scale = max(1.0, float(np.abs(seq.coefficients).max()))
        np.testing.assert_allclose(layer.coefficients, seq.coefficients, atol=1e-6 * scale)
        residual -= seq(u)


def test_hierarchy_layer_weights():
    u = np.linspace(0, 4, 400)
    y = np.stack([np.sin(u), np.cos(3 * u)], axis=1)
    h = fit_hierarchy(u, y, levels=3)
    parts = [layer(u) for layer in h.layers]
    np.testing.assert_allclose(h(u, weights=[1, 0.5, 0]), parts[0] + 0.5 * parts[1], atol=1e-12)
    w = np.array([[1, 1], [0, 1], [1, 0]])
    expect = parts[0] + parts[1] * [0, 1] + parts[2] * [1, 0]
    np.testing.assert_allclose(h(u, weights=w), expect, atol=1e-12)
    out = np.empty((u.size, 2))
    assert h(u, nu=1, out=out) is out


def test_quintic_alpha():
    assert quintic_alpha(0.0) == 1.0 and quintic_alpha(1.0) == 0.0
    for nu in (1, 2):
        assert quintic_alpha(0.0, nu) == 0.0 and quintic_alpha(1.0, nu) == 0.0
        assert abs(quintic_alpha(1e-9, nu)) < 1e-7 and abs(quintic_alpha(1 - 1e-9, nu)) < 1e-7
    x = np.linspace(-0.5, 1.5, 41)
    np.testing.assert_allclose(
        quintic_alpha(x),
        np.where(x < 0, 1, np.where(x > 1, 0, -6 * x**5 + 15 * x**4 - 10 * x**3 + 1)),
    )
    # Derivatives agree with central differences.
    xi = np.linspace(0.05, 0.95, 19)
    for nu in range(3):
        fd = (quintic_alpha(xi + 1e-6, nu) - quintic_alpha(xi - 1e-6, nu)) / 2e-6
        np.testing.assert_allclose(fd, quintic_alpha(xi, nu + 1), atol=1e-5)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: fit([0, 1, np.nan], [0, 1, 2], 1.0), r"u\[2\] is not finite"),
        (lambda: fit([0, 1, 2], [0, np.inf, 2], 1.0), r"y\[1, 0\] is not finite"),
        (lambda: fit([0, 1, 2], [0, 1], 1.0), "y: has 2 rows"),
        (lambda: fit([], [], 1.0), "u: must contain at least one sample"),
        (lambda: fit([0, 1, 2], [0, 1, 2], 0.0), "spacing: must be > 0"),
        (lambda: fit([0, 1, 2], [0, 1, 2], -1.0), "spacing: must be > 0"),
        (lambda: fit([0, 1, 2], [0, 1, 2], 1.0, weights=[1, -2, 1]), r"weights\[1\] = -2"),
        (lambda: fit([0, 1, 2], [0, 1, 2], 1.0, weights=[0, 0, 0]), "all weights are zero"),
        (lambda: fit([0, 1, 2], [0, 1, 2], 1.0, weights=[1, 1]), "weights: has 2 values"),
        (lambda: fit([0, 1, 5], [0, 1, 2], 1.0, n_intervals=2), r"u\[2\] = 5 is outside"),
        (lambda: fit([0, 1, 2], [0, 1, 2], 1.0, zero_velocity_at=[9.0]), "zero_velocity_at"),
        (lambda: fit([[0, 1]], [0, 1], 1.0), "u: expected a 1-D array"),
        (lambda: fit_hierarchy([0, 1], [0, 1], levels=0), "levels: must be an integer >= 1"),
        (
            lambda: fit_hierarchy(
                np.linspace(0, 4, 200), np.r_[np.zeros(57), np.nan, np.zeros(142)]
            ),
            r"y\[57, 0\] is not finite",
        ),
        (
            lambda: fit_hierarchy(np.linspace(0, 4, 200), np.full(200, 1.7e308), levels=3),
            "y: values too large",
        ),
        (lambda: UniformBSpline(np.zeros(3), 1.0), "coefficients: need shape"),
        (lambda: UniformBSpline(np.zeros(5), 1.0)([2.5]), r"u\[0\] = 2.5 is outside"),
        (lambda: UniformBSpline(np.zeros(5), 1.0)([0.5], nu=4), "nu: must be an integer"),
        (lambda: UniformBSpline([0, 1, np.nan, 2, 3], 1.0), r"coefficients\[2, 0\]"),
        (lambda: UniformBSpline(np.zeros(5), 1.0)([0.5], out=np.zeros(2)), "out: must be"),
    ],
)
def test_bad_input_raises_clear_errors(call, match):
    with pytest.raises(retempo.RetempoError, match=match):
        call()


def test_error_is_a_value_error():
    assert issubclass(retempo.RetempoError, ValueError)


@given(st.data())
def test_pinned_keyposes_are_carried_by_the_coarsest_layer(data):
    n = data.draw(st.integers(3, 8))
    u = _samples(data.draw, n, 1.0, 0.0, per_interval=12)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    y = np.cumsum(rng.normal(size=(u.size, 3)), axis=0) * 0.05
    # Pins at least two knot spacings apart, as retempo.scale chooses them.
    gaps = data.draw(st.lists(st.floats(2.0, 3.5), min_size=1, max_size=n))
    at = data.draw(st.floats(0.0, 0.9)) + np.cumsum(np.r_[0.0, gaps])
    at = at[at <= n]
    values = rng.normal(size=(at.size, 3))
    h = fit_hierarchy(u, y, 4, 1.0, origin=0.0, zero_velocity_at=at, pin_at=at, pin_values=values)
    np.testing.assert_allclose(h.layers[0](at), values, atol=1e-9)
    for layer in h.layers[1:]:
        np.testing.assert_allclose(layer(at), 0.0, atol=1e-9)
    for layer in h.layers:
        np.testing.assert_allclose(layer(at, nu=1), 0.0, atol=1e-8)
    # Any weighting leaves the keyposes where they are.
    w = rng.uniform(0, 1, size=(4, 3))
    np.testing.assert_allclose(h(at, weights=w) - h.layers[0](at) * (w[0] - 1), values, atol=1e-8)
    single = fit(u, y, 1.0, origin=0.0, n_intervals=n, pin_at=at, pin_values=values)
    np.testing.assert_allclose(single(at), values, atol=1e-9)


def test_pins_need_both_arguments():
    with pytest.raises(retempo.RetempoError, match="pin_at and pin_values"):
        fit([0, 1, 2], [0, 1, 2], 1.0, pin_at=[0.5])
    with pytest.raises(retempo.RetempoError, match=r"pin_values: expected shape \(1, 1\)"):
        fit([0, 1, 2], [0, 1, 2], 1.0, pin_at=[0.5], pin_values=[[1.0, 2.0]])


def test_fresh_outputs_are_independent_and_outlive_their_call():
    """Outputs without ``out=`` come from a reused buffer pool: live arrays never
    share memory, a view keeps its memory from being handed out again, and the
    arrays are ordinary writeable numpy arrays."""
    import gc
    import pickle

    c = np.random.default_rng(0).normal(size=(40, 3))
    s = UniformBSpline(c, 0.5, 0.0)
    u = np.linspace(0.0, 18.5, 1000)
    a, b = s(u), s(u, nu=1)
    assert not np.shares_memory(a, b)
    want = a.copy()
    view = a[::2]
    del a
    gc.collect()
    others = [s(u, nu=k) for k in (0, 1, 2)]  # may reuse freed buffers, not view's
    np.testing.assert_array_equal(view, want[::2])
    assert all(not np.shares_memory(view, o) for o in others)
    view[0, 0] = 5.0
    assert view.flags.writeable and view[0, 0] == 5.0
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(b)), b)
    h = fit_hierarchy(u, np.sin(u), 3, 1.0)
    assert not np.shares_memory(h(u), h(u))


@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, 12),
    cuts=st.integers(1, 6),
)
def test_segment_energy_is_the_integral_of_the_square(seed, n, cuts):
    rng = np.random.default_rng(seed)
    origin, spacing = rng.uniform(-2, 2), rng.uniform(0.1, 2.0)
    c = rng.normal(size=(n + 3, 2))
    lo, hi = origin, origin + n * spacing
    b = np.sort(np.concatenate([[lo, hi], rng.uniform(lo, hi, cuts)]))
    assume(np.all(np.diff(b) > 1e-9))
    e = retempo._core.segment_energy(c, origin, spacing, b)
    s = UniformBSpline(c, spacing, origin=origin)
    for k in range(b.size - 1):
        u = np.linspace(b[k], b[k + 1], 4001)
        f2 = s(u) ** 2
        want = np.sum((f2[1:] + f2[:-1]) / 2 * np.diff(u)[:, None], axis=0)  # trapezoid
        np.testing.assert_allclose(e[k], want, rtol=1e-5, atol=1e-9)


def test_segment_energy_names_bad_boundaries():
    c = np.ones((7, 1))
    with pytest.raises(retempo.RetempoError, match="boundaries"):
        retempo._core.segment_energy(c, 0.0, 1.0, np.array([0.0, 5.0]))
    with pytest.raises(retempo.RetempoError, match="boundaries"):
        retempo._core.segment_energy(c, 0.0, 1.0, np.array([1.0, 1.0]))
    with pytest.raises(retempo.RetempoError, match="boundaries"):
        retempo._core.segment_energy(c, 0.0, 1.0, np.array([0.5, np.nan]))
