"""Temporal scaling under joint limits (Sec. III): the limits hold in
continuous time, keyposes land on the target beats, the output is C2, and fine
detail goes first."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import retempo
from retempo.errors import InfeasibleError
from retempo.examples import synthetic_dance
from retempo.scaling import baselines
from retempo.scaling.temporal import scale

DENSE = 16


def dance_trajectory(**kwargs):
    d = synthetic_dance(**kwargs)
    return d, retempo.JointTrajectory(d.positions, d.joint_names, times=d.times)


def box_limits(names, pos=1.2, vel=3.0, acc=None):
    n = len(names)
    a = None if acc is None else np.full(n, acc)
    return retempo.JointLimits(names, -np.full(n, pos), np.full(n, pos), np.full(n, vel), a)


def assert_within_limits(result, limits):
    """Positions within 1e-9 rad and |v| <= v_max (1 + 1e-6) at every output
    sample and on a grid 16x denser, acceleration likewise when limited."""
    traj = result.trajectory
    cols = [traj.index(n) for n in limits.names]
    t = traj.times
    dense = np.linspace(t[0], t[-1], (t.size - 1) * DENSE + 1)
    for times in (t, dense):
        q = result.evaluate(times, 0)[:, cols]
        assert np.all(q <= limits.upper + 1e-9) and np.all(q >= limits.lower - 1e-9)
        v = result.evaluate(times, 1)[:, cols]
        assert np.all(np.abs(v) <= limits.velocity * (1 + 1e-6)), np.abs(v).max(axis=0)
        if limits.acceleration is not None:
            a = result.evaluate(times, 2)[:, cols]
            assert np.all(np.abs(a) <= limits.acceleration * (1 + 1e-6))
    np.testing.assert_allclose(traj.positions[:, cols], result.evaluate(t, 0)[:, cols], atol=1e-12)


@given(
    speed=st.floats(0.5, 2.0),
    vel=st.floats(1.0, 8.0),
    pos=st.floats(0.3, 1.5),
    acc=st.one_of(st.none(), st.floats(30.0, 400.0)),
    seed=st.integers(0, 5),
    joints=st.integers(1, 6),
)
def test_limits_hold_or_infeasible_for_a_stated_reason(speed, vel, pos, acc, seed, joints):
    d, traj = dance_trajectory(n_joints=joints, n_beats=8, seed=seed)
    lim = box_limits(d.joint_names, pos, vel, acc)
    kw = dict(speed=speed, limits=lim, rate=100, keyposes=d.keypose_beats)
    try:
        result = scale(traj, d.beats, policy="error", **kw)
    except InfeasibleError as exc:
        assert exc.problems
        for p in exc.problems:
            assert p["kind"] in ("position", "velocity", "acceleration")
            assert p["joint"] in d.joint_names
            j = lim.index(p["joint"])
            bound = {"position": pos, "velocity": vel, "acceleration": acc}[p["kind"]]
            # The reason is true: the output reaches that value, beyond the limit.
            assert abs(p["value"]) > bound
            nu = ("position", "velocity", "acceleration").index(p["kind"])
            at = exc.result.evaluate([p["time"]], nu)[0, exc.result.joint_names.index(p["joint"])]
            assert abs(at - p["value"]) <= 1e-9 * (1 + abs(at))
            assert abs(p["limit"]) == pytest.approx(bound if nu else abs(lim.upper[j]))
        # The default clamps into the range and degrades instead: a result
        # within the limits, with what was given up listed.
        result = scale(traj, d.beats, **kw)
        rep = result.report
        assert rep.degraded == any(a["kind"] == "attenuate" for a in rep.adjustments)
        assert not rep.degraded or rep.problems
        assert rep.adjustments or not rep.problems
    assert result.report.feasible
    assert_within_limits(result, lim)


def test_loose_limits_keep_everything_and_match_plain_time_scaling():
    d, traj = dance_trajectory(n_beats=8)
    lim = box_limits(d.joint_names, pos=10, vel=1e3)
    result = scale(traj, d.beats, speed=1.3, limits=lim, rate=240, keyposes=d.keypose_beats)
    assert np.all(result.weights == 1.0)
    plain = baselines.naive(traj, d.beats, speed=1.3, limits=lim, rate=240)
    inside = (plain.times > 0.2) & (plain.times < plain.times[-1] - 0.2)
    err = np.abs(result.trajectory.positions[inside] - plain.positions[inside])
    # Only the 5-layer fit residual remains (the demo shows ~0.35 deg RMS).
    assert np.degrees(np.sqrt(np.mean(err**2))) < 0.6 and np.degrees(err.max()) < 2.0


def test_keyposes_land_on_the_target_beats_with_zero_velocity():
    d, traj = dance_trajectory(n_beats=12)
    lim = box_limits(d.joint_names, vel=5.0)
    target = retempo.BeatGrid(np.cumsum(np.r_[0, np.linspace(0.55, 0.4, 11)]))
    result = scale(
        traj, d.beats, target_beats=target, limits=lim, rate=200, keyposes=d.keypose_beats
    )
    integer = d.keypose_beats[np.isclose(d.keypose_beats, np.round(d.keypose_beats))]
    expected = target.times[np.round(integer).astype(int)]
    got = result.keyposes[np.isin(result.keypose_beats, integer)]
    np.testing.assert_allclose(got, expected, atol=1e-9)
    v = result.evaluate(result.keyposes, 1)
    assert np.abs(v).max() < 1e-6
    assert_within_limits(result, lim)


def test_output_is_c2_across_segments_and_blends():
    d, traj = dance_trajectory(n_beats=10)
    lim = box_limits(d.joint_names, vel=4.0)
    result = scale(traj, d.beats, speed=1.5, limits=lim, rate=200, keyposes=d.keypose_beats)
    assert np.ptp(result.detail_levels) > 0  # weights really differ between segments
    with pytest.warns(DeprecationWarning, match="detail_levels"):
        assert np.array_equal(result.levels, result.detail_levels)
    edges = result.target_beats.to_time(result.segments.ravel())
    edges = edges[(edges > result.trajectory.times[1]) & (edges < result.trajectory.times[-2])]
    eps = 1e-7
    for nu in range(3):
        left = result.evaluate(edges - eps, nu)
        right = result.evaluate(edges + eps, nu)
        scale_nu = np.abs(result.evaluate(result.trajectory.times, nu)).max()
        assert np.abs(left - right).max() < 1e-4 * max(scale_nu, 1.0), nu
        # and across blend edges (a quarter beat either side of each boundary)
        for side in (-0.125, 0.125):
            tb = result.target_beats.to_time(result.segments[1:, 0] + side)
            tb = tb[(tb > edges.min()) & (tb < edges.max())]
            diff = np.abs(result.evaluate(tb - eps, nu) - result.evaluate(tb + eps, nu))
            assert diff.max() < 1e-4 * max(scale_nu, 1.0)


def test_insight_1_fine_layers_fall_first_as_speed_rises():
    d, traj = dance_trajectory(n_beats=16)
    lim = box_limits(d.joint_names, vel=4.5)
    kept = []
    for speed in (1.0, 1.2, 1.5):
        r = scale(traj, d.beats, speed=speed, limits=lim, rate=200, keyposes=d.keypose_beats)
        kept.append(r.weights.mean(axis=(0, 2)))
        # Coarse layers are touched last: weights never increase toward coarse.
        assert np.all(np.diff(r.weights, axis=1) <= 1e-12)
    kept = np.array(kept)
    assert np.all(kept[0] >= kept[1] - 1e-12) and np.all(kept[1] >= kept[2] - 1e-12)
    assert kept[2, -1] < kept[0, -1]


def test_insight_1_on_multi_tempo_takes():
    # Takes danced faster carry less fine detail, so the same limits cut less.
    lim = None
    fine = []
    for speed in (1.0, 1.2, 1.5):
        d, traj = dance_trajectory(n_beats=16, speed=speed)
        lim = lim or box_limits(d.joint_names, vel=4.0)
        r = scale(traj, d.beats, speed=1.0, limits=lim, rate=200, keyposes=d.keypose_beats)
        fine.append(r.weights[:, -1].mean())
    assert fine[0] >= fine[1] - 1e-9 >= fine[2] - 2e-9


def test_infeasible_keypose_outside_range_raises_then_clamp_fixes_it():
    d, traj = dance_trajectory(n_beats=8)
    lim = box_limits(d.joint_names, pos=0.2, vel=50.0)
    with pytest.raises(InfeasibleError, match="position") as info:
        scale(
            traj, d.beats, speed=1.0, limits=lim, rate=100, keyposes=d.keypose_beats, policy="error"
        )
    assert all(p["kind"] == "position" for p in info.value.problems)
    r = scale(
        traj, d.beats, speed=1.0, limits=lim, rate=100, keyposes=d.keypose_beats, policy="clamp"
    )
    assert r.report.feasible and any(a["kind"] == "clamp" for a in r.report.adjustments)
    assert_within_limits(r, lim)


def test_stretch_breaks_beat_sync_but_meets_the_limits():
    d, traj = dance_trajectory(n_beats=8)
    lim = box_limits(d.joint_names, vel=1.0)
    with pytest.raises(InfeasibleError, match="velocity"):
        scale(
            traj, d.beats, speed=2.0, limits=lim, rate=100, keyposes=d.keypose_beats, policy="error"
        )
    r = scale(
        traj, d.beats, speed=2.0, limits=lim, rate=100, keyposes=d.keypose_beats, policy="stretch"
    )
    assert r.report.feasible
    assert any(a["kind"] == "stretch" for a in r.report.adjustments)
    assert r.trajectory.duration > d.beats.scaled(2.0).duration - 1e-9
    assert_within_limits(r, lim)


def test_naive_violates_and_scale_does_not_and_beats_pollard_on_detail():
    d, traj = dance_trajectory(n_beats=16)
    vmax = 4.5
    lim = box_limits(d.joint_names, vel=vmax)
    fast = baselines.naive(traj, d.beats, speed=1.5, limits=lim, rate=200)
    assert np.abs(fast.velocities()).max() > vmax * 1.2  # the problem is real
    ours = scale(traj, d.beats, speed=1.5, limits=lim, rate=200, keyposes=d.keypose_beats)
    assert_within_limits(ours, lim)
    pd = baselines.pollard(traj, d.beats, speed=1.5, limits=lim, rate=200)
    assert np.abs(pd.velocities()).max() <= vmax * (1 + 1e-6)

    from retempo.scaling.compare import compare

    table = compare(traj, d.beats, speed=1.5, limits=lim, rate=200, keyposes=d.keypose_beats)
    # More of the original's fine detail survives than through the PD filter.
    assert table.rows["retempo"]["detail"] > table.rows["pollard"]["detail"]

    def plateau_fraction(traj):  # samples pinned at the velocity limit
        v = np.abs(np.diff(traj.positions, axis=0) * 200)
        return float(np.mean(v > vmax * 0.999))

    assert plateau_fraction(ours.trajectory) < 0.5 * plateau_fraction(pd)
    clipped = baselines.clip(traj, d.beats, speed=1.5, limits=lim, rate=200)
    assert np.abs(np.diff(clipped.positions, axis=0) * 200).max() <= vmax * (1 + 1e-9)


def test_robot_mode_scales_upper_body_and_holds_the_rest():
    robot = retempo.load_robot("hrp2")
    rng = np.random.default_rng(0)
    names = list(robot.upper_body[:4])
    d, _ = dance_trajectory(n_joints=4, n_beats=8)
    centre = (robot.limits.subset(names).lower + robot.limits.subset(names).upper) / 2
    traj = retempo.JointTrajectory(d.positions * 0.3 + centre, names, times=d.times)
    r = scale(traj, d.beats, speed=1.2, robot=robot, keyposes=d.keypose_beats)
    assert r.trajectory.joint_names == tuple(robot.joint_names)
    assert r.trajectory.rate == robot.control_rate
    others = [i for i, n in enumerate(robot.joint_names) if n not in names]
    np.testing.assert_array_equal(
        r.trajectory.positions[:, others],
        np.broadcast_to(robot.rest_pose[others], (len(r.trajectory.times), len(others))),
    )
    assert_within_limits(r, robot.limits.subset(names))
    assert rng is not None


def test_report_is_serialisable(tmp_path):
    d, traj = dance_trajectory(n_beats=8)
    r = scale(traj, d.beats, speed=1.2, limits=box_limits(d.joint_names), rate=100)
    path = tmp_path / "r.json"
    r.report.save(path)
    import json

    data = json.loads(path.read_text())
    assert data["feasible"] is True and len(data["retained_energy"]) == 5
    assert "feasible: True" in r.report.summary()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"speed": 1.2, "target_beats": [0, 1]}, "exactly one of speed"),
        ({}, "exactly one of speed"),
        ({"speed": -1}, "speed"),
        ({"speed": 1.2, "policy": "wild"}, "policy"),
        ({"speed": 1.2, "levels": 0}, "levels"),
        ({"speed": 1.2, "blend": 0}, "blend"),
    ],
)
def test_bad_arguments(kwargs, match):
    d, traj = dance_trajectory(n_beats=8)
    with pytest.raises(retempo.RetempoError, match=match):
        scale(traj, d.beats, limits=box_limits(d.joint_names), rate=100, **kwargs)


def test_bad_limits_and_trajectory():
    d, traj = dance_trajectory(n_beats=8)
    with pytest.raises(retempo.RetempoError, match="robot= and limits="):
        scale(traj, d.beats, speed=1.2, rate=100)
    other = box_limits(["nope"])
    with pytest.raises(retempo.RetempoError, match="nope"):
        scale(traj, d.beats, speed=1.2, limits=other, rate=100)
    with pytest.raises(retempo.RetempoError, match="trajectory"):
        scale(d.positions, d.beats, speed=1.2, limits=box_limits(d.joint_names), rate=100)
