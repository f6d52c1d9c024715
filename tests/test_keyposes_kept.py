"""Every keypose is kept, or the report says why (issue 13, item 2).

Keyposes closer than two beats are pinned in the coarsest layer with room
for them; the beat map of a grid is the warp the result is played with, so
a keypose lands on its target beat to round-off; a keypose that the limits
cannot reach in the time available is reported with the distance, the time
and the limit.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import retempo
from retempo import batch
from retempo.bspline import UniformBSpline, fit_hierarchy
from retempo.examples import robot_dance
from retempo.scaling.decomposition import decompose, pin_levels, reach, reachable, rest_to_rest


@given(
    st.lists(st.floats(0.0, 40.0, allow_nan=False), min_size=0, max_size=40, unique=True),
    st.integers(1, 6),
)
def test_pin_levels_keep_two_knot_spacings_per_layer(beats, levels):
    kp = np.sort(np.array(beats, dtype=float))
    level = pin_levels(kp, levels)
    assert level.shape == kp.shape
    assert np.all((level >= -1) & (level < levels))
    for k in range(levels):
        taken = np.sort(kp[(level >= 0) & (level <= k)])
        # Every pin a layer carries or inherits is two of its spacings apart.
        assert np.all(np.diff(taken) >= 2.0 / 2**k - 1e-9)
    # Layer 0 takes the greedy two-beat subset; a keypose is left out only
    # when even the finest layer has no room for it.
    for i in np.flatnonzero(level < 0):
        others = kp[level >= 0]
        assert np.min(np.abs(others - kp[i])) < 2.0 / 2 ** (levels - 1)


@given(st.integers(0, 2**32 - 1))
def test_each_layer_carries_its_pins(seed):
    rng = np.random.default_rng(seed)
    u = np.linspace(0.0, 12.0, 1201)
    y = np.stack([np.sin(rng.uniform(1, 4) * u + rng.uniform(0, 6)) for _ in range(3)], axis=1)
    y += 0.3 * np.sin(rng.uniform(6, 12) * u)[:, None]
    kp = np.sort(
        rng.choice(np.arange(1.0, 11.0, 0.2), size=int(rng.integers(1, 12)), replace=False)
    )
    values = np.stack([np.interp(kp, u, y[:, j]) for j in range(3)], axis=1)
    level = pin_levels(kp, 5)
    keep = level >= 0
    hier = fit_hierarchy(
        u,
        y,
        5,
        1.0,
        origin=0.0,
        zero_velocity_at=kp,
        pin_at=kp[keep],
        pin_values=values[keep],
        pin_levels=level[keep],
    )
    for k in range(5):
        upto = kp[keep & (level <= k)]
        if not upto.size:
            continue
        pos = sum(hier.layers[j](upto) for j in range(k + 1))
        vel = sum(hier.layers[j](upto, 1) for j in range(k + 1))
        want = values[keep & (level <= k)]
        assert np.abs(pos - want).max() < 1e-8, k
        assert np.abs(vel).max() < 1e-8, k


def test_pin_levels_are_checked():
    u = np.linspace(0.0, 4.0, 101)
    y = np.sin(u)[:, None]
    with pytest.raises(retempo.RetempoError, match="pin_levels"):
        fit_hierarchy(u, y, 3, 1.0, pin_at=[1.0, 2.0], pin_values=[[0.1], [0.2]], pin_levels=[0])
    with pytest.raises(retempo.RetempoError, match="pin_levels: layer 3"):
        fit_hierarchy(u, y, 3, 1.0, pin_at=[1.0], pin_values=[[0.1]], pin_levels=[3])


def test_beat_map_is_the_warp_the_result_plays():
    rng = np.random.default_rng(3)
    times = np.cumsum(np.r_[0.0, 0.5 * (1 + 0.08 * rng.standard_normal(30))])
    grid = retempo.BeatGrid(times)
    assert grid.smooth
    u = np.linspace(-2.0, 33.0, 701)
    t = grid.to_time(u)
    assert np.all(np.diff(t) > 0)
    assert np.allclose(grid.to_beats(t), u, atol=1e-9)
    assert np.allclose(grid.to_time(np.arange(31.0)), times, atol=1e-12)
    # A constant tempo is the line through the beats.
    steady = retempo.BeatGrid.from_bpm(120, count=9)
    assert np.allclose(steady.to_time([0.25, 3.5, 7.75]), [0.125, 1.75, 3.875], atol=1e-12)


def test_a_tempo_too_abrupt_for_a_smooth_warp_maps_linearly():
    grid = retempo.BeatGrid([0.0, 1.0, 1.05, 2.05])
    assert not grid.smooth
    assert grid.to_time(1.5) == pytest.approx(1.025)
    assert grid.to_beats(grid.to_time(2.25)) == pytest.approx(2.25)


@pytest.mark.parametrize("speed", [1.0, 1.3])
def test_close_keyposes_land_on_a_jittery_grid(speed):
    robot = retempo.load_robot("hrp2")
    traj, dance = robot_dance(robot, n_beats=12)
    rng = np.random.default_rng(5)
    t = dance.beats.times
    jitter = np.r_[0.0, np.cumsum(np.diff(t) * 0.06 * rng.standard_normal(t.size - 1))]
    grid = retempo.BeatGrid(t + jitter)
    beats_kp = np.array([2.0, 2.6, 3.4, 5.0, 5.5, 7.0, 8.25, 8.75])
    result = retempo.scale(traj, grid, speed=speed, robot=robot, keyposes=beats_kp)
    assert np.any(result.pin_levels > 0)
    lim = retempo.limits_for(robot).subset(result.scaled_joints)
    stats = batch.keypose_stats(result, traj, grid, grid.scaled(speed), lim)
    assert stats["keypose_timing_error_max_ms"] < 1e-3
    missed = {round(m["beat"], 6) for m in result.report.keyposes_missed}
    assert stats["n_kept"] + len(missed) == beats_kp.size
    if speed == 1.0:
        # Nothing needs attenuating at the dance's own tempo: every keypose is kept.
        assert stats["n_kept"] == beats_kp.size, result.report.keyposes_missed
    for m in result.report.keyposes_missed:
        # Attenuating detail never moves a keypose: only a move the limits
        # cannot make in the time between keyposes does.
        assert m["reason"].startswith(("unreachable", "too far for a smooth move")) or (
            "follows the keypose" in m["reason"] or "not held" in m["reason"]
        ), m


@given(st.integers(0, 2**32 - 1), st.integers(1, 6))
def test_any_weights_keep_the_held_keyposes(seed, levels):
    # At every pinned keypose the kernel's coarsest layer passes through the
    # posture at rest and the finer ones vanish, value and slope; where the
    # reference reaches the keypose too, any weights keep it. The layers
    # still add up to the full motion.
    rng = np.random.default_rng(seed)
    joints = 3
    u = np.linspace(0.0, 12.0, 1441)
    y = np.stack([np.sin(rng.uniform(1, 4) * u + rng.uniform(0, 6)) for _ in range(joints)], 1)
    y += 0.3 * np.sin(rng.uniform(6, 12) * u)[:, None]
    kp = np.sort(
        rng.choice(np.arange(0.5, 11.5, 0.125), size=int(rng.integers(1, 16)), replace=False)
    )
    lim = retempo.JointLimits(
        [f"j{j}" for j in range(joints)],
        [-3.0] * joints,
        [3.0] * joints,
        [rng.uniform(0.5, 4)] * joints,
    )
    times = kp * rng.uniform(0.2, 0.6)
    dec = decompose(
        u, y, kp, levels, 0.0, np.ones(u.size), np.zeros(joints), lim, keypose_times=times
    )
    pinned = dec.pin_levels >= 0
    n0 = dec.hierarchy.layers[0].n_intervals
    assert dec.layer_spacing == pytest.approx(1.0 / ((dec.layers[0].shape[0] - 3) / n0))
    # Each kernel layer on a grid that refines the one before.
    intervals = [c.shape[0] - 3 for c in dec.layers]
    assert all(b % a == 0 for a, b in zip(intervals[:-1], intervals[1:], strict=True))
    layers = [UniformBSpline(c, n0 / (c.shape[0] - 3)) for c in dec.layers]
    ref = UniformBSpline(dec.reference, dec.reference_spacing, origin=dec.reference_origin)
    posture = np.stack([np.interp(kp, u, y[:, j]) for j in range(joints)], axis=1)
    if dec.held.any():
        assert np.abs(ref(kp) - posture)[dec.held].max() < 1e-8
    # The full motion is unchanged.
    grid = np.linspace(0.0, 12.0, 997)
    full = sum(layer(grid) for layer in layers)
    assert np.abs(full - dec.hierarchy(grid)).max() < 1e-8

    def theta(w: np.ndarray, nu: int) -> np.ndarray:
        # theta = (1 - w_0) r + w_0 f_0 + sum_k w_k f_k, as the kernel plays it
        out = (1.0 - w[0]) * ref(kp, nu)
        return out + sum(wk * layer(kp, nu) for wk, layer in zip(w, layers, strict=True))

    w = rng.uniform(0.0, 1.0, len(layers))
    w1 = np.r_[1.0, w[1:]]
    for nu, want in ((0, posture), (1, np.zeros_like(posture))):
        assert np.abs(theta(w1, nu) - want)[pinned].max() < 1e-8, nu
        if dec.held.any():
            assert np.abs(theta(w, nu) - want)[dec.held].max() < 1e-8, nu


def test_an_unreachable_keypose_stops_where_the_next_is_in_reach():
    lim = retempo.JointLimits(["a", "b"], [-20.0] * 2, [20.0] * 2, [1.0, 1.0])
    times = np.array([0.0, 1.0, 2.0])
    far = float(reach(1.0, 1.0))
    # Joint a: the middle keypose is out of reach; stopping as near it as
    # the limits allow would leave the last one out of reach, so it stops
    # short. Joint b: all in reach.
    values = np.array([[0.0, 0.0], [10.0, 0.5 * far], [-0.5 * far, 0.0]])
    out = reachable(values, times, lim)
    assert out[1, 0] == pytest.approx(0.5 * far)
    assert out[2, 0] == pytest.approx(-0.5 * far)
    assert np.array_equal(out[:, 1], values[:, 1])
    # Where no stop in reach helps, the stop is as near as the limits allow.
    values[2, 0] = -3.0 * far
    out = reachable(values, times, lim)
    assert out[1, 0] == pytest.approx(far) and out[2, 0] == pytest.approx(0.0)


def test_rest_to_rest_time():
    assert rest_to_rest(1.0, 2.0, None) == pytest.approx(0.5)
    # Triangular: D = a T^2 / 4.
    assert rest_to_rest(0.25, 10.0, 1.0) == pytest.approx(1.0)
    # Trapezoidal: D / v + v / a.
    assert rest_to_rest(10.0, 1.0, 2.0) == pytest.approx(10.5)


def test_unreachable_keypose_is_reported_with_distance_time_and_limit():
    robot = retempo.load_robot("hrp2")
    traj, dance = robot_dance(robot, n_beats=10)
    name = "RARM_JOINT0"
    lim = retempo.limits_for(robot).subset([name])
    j = traj.index(name)
    pos = traj.positions.copy()
    # Two stop poses half a beat apart, most of the joint's range apart.
    t_a, t_b = dance.beats.to_time(4.0), dance.beats.to_time(4.5)
    span = lim.upper[0] - lim.lower[0]
    lo, hi = lim.lower[0] + 0.05 * span, lim.upper[0] - 0.05 * span
    ramp = np.clip((traj.times - t_a) / (t_b - t_a), 0.0, 1.0)
    pos[:, j] = lo + (hi - lo) * ramp * ramp * (3 - 2 * ramp)
    jumpy = retempo.JointTrajectory(pos, traj.joint_names, times=traj.times)
    result = retempo.scale(jumpy, dance.beats, speed=1.0, robot=robot, keyposes=[4.0, 4.5])
    assert result.report.feasible
    assert not result.report.degraded
    (miss,) = result.report.keyposes_missed
    assert miss["joint"] == name
    assert miss["reason"].startswith(f"unreachable: {name}:")
    acc = None if lim.acceleration is None else float(lim.acceleration[0])
    need = rest_to_rest(hi - lo, float(lim.velocity[0]), acc)
    assert f"{need:.3g} s" in miss["reason"]
    assert need > result.keyposes[1] - result.keyposes[0]
    # Only this move gives way: the output holds the limits everywhere.
    all_lim = retempo.limits_for(robot).subset(result.scaled_joints)
    tt = np.linspace(result.trajectory.times[0], result.trajectory.times[-1], 8001)
    cols = [result.joint_names.index(n) for n in all_lim.names]
    v = np.abs(result.evaluate(tt, 1)[:, cols])
    assert np.all(v <= all_lim.velocity * (1 + 1e-9))
