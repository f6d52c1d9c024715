"""Observation analysis of Sec. II-B: alignment, Eq. 8-9, layer energy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import retempo
from retempo import BeatGrid, RetempoError, analysis


def eq8_eq9_by_hand(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 8 and Eq. 9 written out with loops, v of shape (N, samples, joints, dim)."""
    n, samples, joints, dim = v.shape
    mean = np.zeros((samples, joints, dim))
    var = np.zeros((samples, joints))

    def h(a: list[float]) -> list[float]:
        x = list(a) + [1.0]
        norm = math.sqrt(sum(c * c for c in x))
        return [c / norm for c in x]

    for s in range(samples):
        for j in range(joints):
            for d in range(dim):
                total = 0.0
                for i in range(n):
                    total += v[i, s, j, d]
                mean[s, j, d] = total / n
            hm = h([mean[s, j, d] for d in range(dim)])
            acc = 0.0
            for i in range(n):
                hv = h([v[i, s, j, d] for d in range(dim)])
                acc += 1.0 - sum(a * b for a, b in zip(hv, hm, strict=True))
            var[s, j] = acc / (n - 1)
    return mean, var


@given(
    st.integers(2, 6),
    st.integers(1, 5),
    st.integers(1, 4),
    st.integers(1, 3),
    st.integers(0, 2**32 - 1),
    st.floats(0.01, 3.0),
)
def test_mean_variance_matches_the_equations(
    n: int, samples: int, joints: int, dim: int, seed: int, scale: float
) -> None:
    v = np.random.default_rng(seed).normal(scale=scale, size=(n, samples, joints, dim))
    mean, var = analysis.mean_variance(v)
    want_mean, want_var = eq8_eq9_by_hand(v)
    assert mean.shape == (samples, joints, dim) and var.shape == (samples, joints)
    np.testing.assert_allclose(mean, want_mean, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(var, want_var, rtol=1e-9, atol=1e-14)


def test_mean_variance_of_one_dimensional_angles() -> None:
    v = np.random.default_rng(1).normal(size=(5, 7, 3))
    mean, var = analysis.mean_variance(v)
    want_mean, want_var = eq8_eq9_by_hand(v[..., None])
    assert mean.shape == (7, 3)
    np.testing.assert_allclose(mean, want_mean[..., 0], rtol=1e-12)
    np.testing.assert_allclose(var, want_var, rtol=1e-9, atol=1e-15)


def test_identical_takes_have_zero_variance() -> None:
    one = np.random.default_rng(2).normal(size=(1, 10, 4, 3))
    _, var = analysis.mean_variance(np.repeat(one, 4, axis=0))
    assert np.all(var >= 0) and var.max() < 1e-14


def test_mean_variance_errors() -> None:
    with pytest.raises(RetempoError, match="at least 2 takes"):
        analysis.mean_variance(np.zeros((1, 4, 2, 3)))
    with pytest.raises(RetempoError, match="aligned"):
        analysis.mean_variance(np.zeros((4, 2)))
    bad = np.zeros((3, 4, 2, 3))
    bad[1, 2, 0, 1] = np.nan
    with pytest.raises(RetempoError, match=r"aligned\[1, 2, 0, 1\]"):
        analysis.mean_variance(bad)


def _take(grid: BeatGrid, fps: float, f, joints: int = 2, dim: int = 3):  # type: ignore[no-untyped-def]
    t = np.arange(grid.times[0], grid.times[-1] + 1e-9, 1.0 / fps)
    u = grid.to_beats(t)
    return f(u)[:, :joints, :dim], t, grid


def _motion(u: np.ndarray) -> np.ndarray:
    # Smooth in the beat parameter: dense frames make linear interpolation accurate.
    k = np.arange(1, 7).reshape(1, 2, 3)
    return np.sin(0.3 * k * u[:, None, None]) + 0.1 * k


def test_align_takes_resamples_on_the_beat_axis() -> None:
    slow = BeatGrid.from_bpm(90.0, count=9)
    rubato = BeatGrid(np.cumsum([0.3, 0.5, 0.7, 0.6, 0.5, 0.4, 0.55, 0.65, 0.5]))
    takes = [_take(slow, 480.0, _motion), _take(rubato, 480.0, _motion)]
    aligned, u = analysis.align_takes(takes, samples_per_beat=16, return_beats=True)
    assert aligned.shape == (2, u.shape[0], 2, 3)
    np.testing.assert_allclose(np.diff(u), 1 / 16)
    assert u[0] == 0 and u[-1] == 8
    # Both takes show the same function of the beat, whatever their tempo.
    np.testing.assert_allclose(aligned[0], _motion(u), atol=1e-4)
    np.testing.assert_allclose(aligned[1], _motion(u), atol=1e-4)
    assert isinstance(analysis.align_takes(takes), np.ndarray)


def test_align_takes_keeps_the_shared_beats_only() -> None:
    grid = BeatGrid.from_bpm(120.0, count=10)
    a = _take(grid, 200.0, _motion)
    short = (a[0][: len(a[1]) // 2], a[1][: len(a[1]) // 2], grid)
    late = (a[0][100:], a[1][100:], grid)
    u = analysis.common_beats([a, short, late], samples_per_beat=8)
    assert u[0] >= grid.to_beats(late[1][0]) - 1e-12
    assert u[-1] <= grid.to_beats(short[1][-1]) + 1e-12
    np.testing.assert_allclose(u * 8, np.round(u * 8))


def test_align_takes_two_dimensional_angles_and_objects() -> None:
    from retempo.examples import synthetic_takes

    takes = synthetic_takes(speeds=(1.0, 1.5), takes_per_speed=1, n_beats=10)
    aligned = analysis.align_takes(takes, samples_per_beat=4)
    assert aligned.shape == (2, 9 * 4 + 1, 8, 1)
    tuples = [(d.positions, d.times, d.beats) for d in takes]
    np.testing.assert_array_equal(analysis.align_takes(tuples, samples_per_beat=4), aligned)


def test_align_takes_errors() -> None:
    grid = BeatGrid.from_bpm(120.0, count=4)
    good = _take(grid, 100.0, _motion)
    with pytest.raises(RetempoError, match="non-empty list"):
        analysis.align_takes([])
    with pytest.raises(RetempoError, match=r"takes\[1\] angles: joints x dim"):
        analysis.align_takes([good, (good[0][:, :1], good[1], grid)])
    with pytest.raises(RetempoError, match=r"takes\[0\] frame_times: has"):
        analysis.align_takes([(good[0], good[1][:-1], grid)])
    backwards = good[1].copy()
    backwards[5] = backwards[4]
    with pytest.raises(RetempoError, match=r"takes\[0\] frame_times\[5\]"):
        analysis.align_takes([(good[0], backwards, grid)])
    with pytest.raises(RetempoError, match=r"takes\[0\]: third item must be a BeatGrid"):
        analysis.align_takes([(good[0], good[1], [0, 1])])
    far = BeatGrid([100.0, 101.0])
    with pytest.raises(RetempoError, match="share no common beat range"):
        analysis.align_takes([good, (good[0], good[1], far)])
    with pytest.raises(RetempoError, match="samples_per_beat"):
        analysis.align_takes([good], samples_per_beat=0)


def test_reconstruct_takes_follows_the_data() -> None:
    grid = BeatGrid.from_bpm(100.0, count=9)
    takes = [_take(grid, 120.0, _motion), _take(grid.scaled(1.3), 120.0, _motion)]
    rec, u = analysis.reconstruct_takes(takes, levels=5, samples_per_beat=8, return_beats=True)
    assert rec.shape == (2, u.shape[0], 2, 3)
    np.testing.assert_allclose(rec[0], _motion(u), atol=1e-3)
    np.testing.assert_allclose(rec[1], _motion(u), atol=1e-3)


def test_layer_energy_shares() -> None:
    rng = np.random.default_rng(4)
    u = np.linspace(0, 8, 600)
    y = np.stack([np.sin(u), 0.1 * np.sin(9 * u) + rng.normal(0, 0.01, u.size)], axis=1)
    h = retempo.fit_hierarchy(u, y, levels=4)
    share = analysis.layer_energy(h)
    assert share.shape == (4,)
    assert share.sum() == pytest.approx(1.0)
    assert np.all(share >= 0)
    per = analysis.layer_energy(h, per_channel=True)
    assert per.shape == (4, 2)
    np.testing.assert_allclose(per.sum(axis=0), 1.0)
    # The slow channel lives in layer 0, the fast one mostly above it.
    assert per[0, 0] > 0.99
    assert per[1:, 1].sum() > 0.5
    # Energy is the mean square of each layer over the given parameters.
    grid = np.linspace(0, 8, 50)
    e = np.array([np.mean(layer(grid) ** 2) for layer in h.layers])
    np.testing.assert_allclose(analysis.layer_energy(h, grid), e / e.sum(), rtol=1e-12)


def test_layer_energy_of_a_pure_coarse_spline() -> None:
    u = np.linspace(0, 6, 400)
    y = 0.5 + 0.2 * u - 0.03 * u**2
    share = analysis.layer_energy(retempo.fit_hierarchy(u, y, levels=3), center=True)
    assert share[0] > 1 - 1e-12


def test_layer_energy_errors() -> None:
    h = retempo.fit_hierarchy(np.linspace(0, 4, 50), np.zeros(50), levels=2)
    np.testing.assert_array_equal(analysis.layer_energy(h), [0.0, 0.0])
    with pytest.raises(RetempoError, match=r"u\[1\] = 9.0 is outside"):
        analysis.layer_energy(h, [1.0, 9.0])
    with pytest.raises(RetempoError, match="hierarchy"):
        analysis.layer_energy(object())


def test_speed_minima() -> None:
    t = np.linspace(0, 4, 401)
    speed = np.abs(np.sin(np.pi * t)) + 0.002 * np.cos(40 * t)
    idx, values = analysis.speed_minima(speed, t, threshold=0.1, min_separation=0.3, smooth=0)
    np.testing.assert_allclose(t[idx], [1.0, 2.0, 3.0], atol=0.02)
    assert np.all(values < 0.1)
    with pytest.raises(RetempoError, match="threshold"):
        analysis.speed_minima(speed, t, threshold=-1)
    with pytest.raises(RetempoError, match="speed: has"):
        analysis.speed_minima(speed[:-1], t)
    with pytest.raises(RetempoError, match="smooth"):
        analysis.speed_minima(speed, t, smooth=-1.0)


def test_smoothing_removes_jitter_minima() -> None:
    t = np.arange(0, 4, 1 / 120)
    jitter = np.random.default_rng(0).uniform(0, 0.05, t.size)
    speed = np.abs(np.sin(np.pi * t)) + jitter
    raw, _ = analysis.speed_minima(speed, t, threshold=0.35, min_separation=0, smooth=0)
    assert raw.size > 10  # jitter makes spurious dips near every stop
    idx, _ = analysis.speed_minima(speed, t, threshold=0.35, min_separation=0, smooth=0.03)
    np.testing.assert_allclose(t[idx], [1.0, 2.0, 3.0], atol=0.03)


def test_motion_samples_forms() -> None:
    t = np.arange(5) / 10.0
    arr = np.arange(30.0).reshape(5, 2, 3)

    class Motion:
        frame_times = t

        def log_angles(self) -> np.ndarray:
            return arr

    class Trajectory:
        times = t
        positions = arr[:, :, 0]

    for data, channels in (((arr, t), 6), (Motion(), 6), (Trajectory(), 2)):
        values, times = analysis.motion_samples(data)
        assert values.shape == (5, channels)
        np.testing.assert_array_equal(times, t)
    with pytest.raises(RetempoError, match="data: expected"):
        analysis.motion_samples(42)


def test_joint_speeds_per_joint() -> None:
    t = np.linspace(0.0, 1.0, 101)
    # Joint 0 turns at 2 rad/s about one axis, joint 1 stands, 1-D joints move at 3 rad/s.
    angles = np.zeros((101, 2, 3))
    angles[:, 0, 2] = 2.0 * t
    speeds, times = analysis.joint_speeds((angles, t))
    assert speeds.shape == (101, 2)
    np.testing.assert_array_equal(times, t)
    np.testing.assert_allclose(speeds[:, 0], 2.0)
    np.testing.assert_allclose(speeds[:, 1], 0.0)
    flat, _ = analysis.joint_speeds((np.stack([3.0 * t, -t], axis=1), t))
    np.testing.assert_allclose(flat, np.tile([3.0, 1.0], (101, 1)))

    class Motion:  # world positions win over joint angles
        frame_times = t

        def positions(self) -> np.ndarray:
            return np.stack([np.stack([t, 0 * t, 0 * t], 1), np.zeros((101, 3))], axis=1)

        def log_angles(self) -> np.ndarray:
            return angles

    world, _ = analysis.joint_speeds(Motion())
    np.testing.assert_allclose(world, np.tile([1.0, 0.0], (101, 1)), atol=1e-12)
    with pytest.raises(RetempoError, match="at least 3 frames"):
        analysis.joint_speeds((np.zeros((2, 1)), [0.0, 1.0]))


def test_shift_beats_relabels_the_grids() -> None:
    t = np.arange(0, 10, 0.01)
    grid = BeatGrid.from_bpm(60.0, duration=10.0)
    takes = [(np.zeros((t.size, 1)), t, grid)] * 3
    out = analysis.shift_beats(takes, np.array([0, 2, -3]))
    assert out[0][2] is grid
    for (_, _, g), k in zip(out, (0, 2, -3), strict=True):
        np.testing.assert_allclose(g.to_beats(t), grid.to_beats(t) + k, atol=1e-9)
    with pytest.raises(RetempoError, match="offsets"):
        analysis.shift_beats(takes, [0.5, 0, 0])
    with pytest.raises(RetempoError, match="offsets"):
        analysis.shift_beats(takes, np.array([0, 1]))
    with pytest.raises(RetempoError, match=r"offsets\[1\]"):
        analysis.shift_beats(takes, np.array([0, -10, 0]))
    with pytest.raises(RetempoError, match="min_overlap"):
        analysis.beat_offsets(takes, min_overlap=0.0)
    # Identical takes are in step.
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.standard_normal((t.size, 2)), axis=0) * 0.01
    assert not analysis.beat_offsets([(x, t, grid), (x, t, grid)]).any()
