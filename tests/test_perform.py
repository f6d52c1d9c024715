"""The online performer: limits at every command, C2 re-planning, keyposes on
the heard beats, agreement with the offline scale, and the bad-input cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import retempo
from retempo import _core
from retempo.bspline import UniformBSpline
from retempo.errors import RetempoError
from retempo.examples import robot_dance
from retempo.limits import JointLimits
from retempo.perform import Performer


def _perform(*args: str) -> dict:
    """``retempo perform ARGS --report``: the report it writes; raises the
    command's error as the API would."""
    import json
    import pathlib
    import tempfile

    from click.testing import CliRunner

    from retempo.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        report = pathlib.Path(tmp) / "report.json"
        res = CliRunner().invoke(main, ["perform", *args, "--report", str(report)])
        if res.exception is not None and not isinstance(res.exception, SystemExit):
            raise res.exception
        assert res.exit_code == 0, res.output
        return json.loads(report.read_text())


@pytest.fixture(scope="module")
def hrp2():
    return retempo.load_robot("hrp2")


@pytest.fixture(scope="module")
def dance(hrp2):
    return robot_dance(hrp2)


@pytest.fixture(scope="module")
def performer(hrp2, dance):
    traj, d = dance
    return Performer(traj, d.beats, robot=hrp2)


def _n_beats(dance) -> int:
    return dance[1].beats.n_beats + 1  # count-in beat + one per motion beat


def ramp_beats(n: int, bpm0: float, bpm1: float, start: float = 0.5) -> np.ndarray:
    bpm = np.linspace(bpm0, bpm1, n - 1)
    return np.concatenate([[start], start + np.cumsum(60.0 / bpm)])


def step_beats(n: int, bpm: float, factor: float, at: int, start: float = 0.5) -> np.ndarray:
    d = np.full(n - 1, 60.0 / bpm)
    d[at:] /= factor
    return np.concatenate([[start], start + np.cumsum(d)])


def run_dense(p: Performer, beats: np.ndarray, density: int = 16, tail: float = 3.0):
    """Step the performer on a grid ``density`` times denser than its rate,
    pushing each beat when its time is reached; returns t, q, v (scaled joints)."""
    p.reset()
    h = 1.0 / (p.rate * density)
    t = np.arange(beats[0], beats[-1] + tail, h)
    cols = p._cols
    q = np.empty((t.size, cols.size))
    v = np.empty_like(q)
    i = 0
    for k, x in enumerate(t):
        while i < beats.size and beats[i] <= x:
            p.push_beat(float(beats[i]))
            i += 1
        qq, vv = p.state(float(x))
        q[k], v[k] = qq[cols], vv[cols]
    return t, q, v


def assert_within_limits(p: Performer, t, q, v) -> None:
    lim = p.limits
    assert np.all(q <= lim.upper + 1e-9) and np.all(q >= lim.lower - 1e-9)
    ratio = np.abs(v) / lim.velocity
    assert ratio.max() <= 1 + 1e-6, (
        f"velocity {ratio.max():.6f} x limit at t={t[ratio.max(1).argmax()]}"
    )
    if lim.acceleration is not None:
        acc = np.diff(v, axis=0) / np.diff(t)[:, None]  # mean acceleration over each step
        assert (np.abs(acc) / lim.acceleration).max() <= 1 + 1e-6


def assert_c2_at_replans(p: Performer) -> None:
    replans = [e for e in p.log if e["kind"] == "replan" and e["transition"] is not None]
    assert replans
    eps = 1e-7
    for e in replans:
        t = e["time"]
        q0, v0 = p.state(t - eps)
        q1, v1 = p.state(t + eps)
        a0, a1 = p.acceleration(t - eps), p.acceleration(t + eps)
        scale_a = max(1.0, float(np.abs(a0).max()))
        assert np.abs(q1 - q0).max() < 1e-5
        assert np.abs(v1 - v0).max() < 1e-4
        assert np.abs(a1 - a0).max() < 1e-3 * scale_a
        # and at the end of the transition
        t = e["time"] + e["transition"]
        a0, a1 = p.acceleration(t - eps), p.acceleration(t + eps)
        assert np.abs(a1 - a0).max() < 1e-3 * max(1.0, float(np.abs(a0).max()))


def keypose_timing_errors(p: Performer, beats: np.ndarray, after: float) -> list[float]:
    """For each keypose expected after ``after`` [s], how far [s] the
    performer's zero-velocity instant lies from where the heard beats put it:
    the C2 warp through the heard beats, as the offline scale uses. Only
    keyposes the offline scale itself holds still (speed ~0) are counted."""
    motion_beats = beats[p.count_in :]
    try:
        offline = retempo.scale(
            p._plan.trajectory, p._plan.source, target_beats=motion_beats,
            limits=p.limits, rate=p.rate, margin=p.margin,
        )  # fmt: skip
    except retempo.InfeasibleError as exc:
        offline = exc.result
    tau = np.linspace(motion_beats[0], motion_beats[-1], 200001)
    u = _core.warp_evaluate(np.ascontiguousarray(motion_beats), tau, 0)
    errors = []
    for kb in p.keypose_beats:
        t_kp = float(np.interp(kb, u, tau))
        if t_kp < after or t_kp > motion_beats[-1] - 1.0:
            continue
        if np.abs(offline.evaluate([t_kp], 1)).max() > 1e-6:
            continue
        grid = np.linspace(t_kp - 0.08, t_kp + 0.08, 641)
        speed = [np.linalg.norm(p.state(float(x))[1]) for x in grid]
        errors.append(float(grid[int(np.argmin(speed))] - t_kp))
    return errors


def test_ramp_limits_continuity_and_keyposes(performer, dance):
    beats = ramp_beats(_n_beats(dance), 100.0, 130.0)
    t, q, v = run_dense(performer, beats)
    assert_within_limits(performer, t, q, v)
    assert_c2_at_replans(performer)
    errors = keypose_timing_errors(performer, beats, after=beats[3])
    assert len(errors) >= 5
    assert max(abs(e) for e in errors) <= 0.010, errors


@pytest.mark.parametrize("factor", [1.15, 0.85])
def test_tempo_step(performer, dance, factor):
    at = 12
    beats = step_beats(_n_beats(dance), 110.0, factor, at)
    t, q, v = run_dense(performer, beats)
    assert_within_limits(performer, t, q, v)
    assert_c2_at_replans(performer)
    # the step is heard at beat at+1; one steady beat later keyposes land again
    steady = beats[at + 2]
    late = keypose_timing_errors(performer, beats, after=steady)
    assert late and max(abs(e) for e in late) <= 0.010, late
    errs = [e for e in performer.log if e["kind"] == "beat" and e["error"] is not None]
    assert max(abs(e["error"]) for e in errs) > 0.05  # the step was a real surprise


def test_jitter_limits_and_continuity(performer, dance):
    rng = np.random.default_rng(3)
    n = _n_beats(dance)
    beats = ramp_beats(n, 115.0, 115.0) + rng.uniform(-0.02, 0.02, n)
    t, q, v = run_dense(performer, beats)
    assert_within_limits(performer, t, q, v)
    assert_c2_at_replans(performer)


def test_acceleration_limits_hold(hrp2, dance):
    traj, d = dance
    lim = hrp2.limits.subset(traj.joint_names)
    acc = JointLimits(lim.names, lim.lower, lim.upper, lim.velocity, np.full(len(lim.names), 60.0))
    p = Performer(traj, d.beats, limits=acc, rate=200.0)
    beats = step_beats(_n_beats(dance), 100.0, 1.15, 10)
    t, q, v = run_dense(p, beats, density=16)
    assert_within_limits(p, t, q, v)
    assert_c2_at_replans(p)


def test_stream_agrees_with_offline_scale(hrp2, dance):
    traj, d = dance
    lim = hrp2.limits.subset(traj.joint_names)
    # Limits the dance keeps at 1.2x, so that both keep every layer.
    loose = JointLimits(lim.names, lim.lower, lim.upper, lim.velocity * 4)
    target = d.beats.scaled(1.2)
    p = Performer(traj, d.beats, limits=loose, rate=200.0)
    period = float(target.intervals[0])
    heard = np.concatenate([[target.times[0] - period], target.times])
    rows = list(p.stream(heard))
    t = np.array([r[0] for r in rows])
    q = np.stack([r[1] for r in rows])
    assert t[0] == pytest.approx(heard[0]) and np.allclose(np.diff(t), 1 / 200)
    assert all(e["kind"] != "adjustment" for e in p.log)
    offline = retempo.scale(traj, d.beats, target_beats=target, limits=loose, rate=200.0)
    # from the end of the start-from-rest transition to the last beat
    lo, hi = offline.trajectory.times[0] + period, offline.trajectory.times[-1] - period
    m = (t >= lo) & (t <= hi)
    assert m.sum() > 1000
    assert np.abs(q[m] - offline.evaluate(t[m])).max() <= 1e-6
    # after the motion the robot comes to rest within the limits
    assert p.stopped and rows[-1][0] >= p.rest_time
    assert np.abs(p.state(rows[-1][0])[1]).max() == 0.0
    assert np.array_equal(p.command(rows[-1][0] + 5.0), q[-1])


def test_stream_agrees_with_offline_scale_when_limits_bind(performer, dance):
    """Each plan searches the weights over its own window of beats, on the
    same check points as the offline run, so where the limits bind both find
    the same weights and the stream is the offline result."""
    traj, d = dance
    target = d.beats.scaled(1.2)
    period = float(target.intervals[0])
    heard = np.concatenate([[target.times[0] - period], target.times])
    rows = list(performer.stream(heard))
    t = np.array([r[0] for r in rows])
    q = np.stack([r[1] for r in rows])
    offline = retempo.scale(
        traj, d.beats, target_beats=target, robot=retempo.load_robot("hrp2"), margin=0.05
    )
    assert offline.weights.min() < 0.5  # the limits really bind
    m = (t >= offline.trajectory.times[0] + period) & (t <= offline.trajectory.times[-1] - period)
    assert m.sum() > 1000
    err = np.abs(q[m] - offline.evaluate(t[m])).max()
    assert err <= 1e-6, err


def test_beats_backwards_or_invalid(performer):
    performer.reset()
    performer.push_beat(1.0)
    with pytest.raises(RetempoError, match="forward"):
        performer.push_beat(0.9)
    with pytest.raises(RetempoError, match="forward"):
        performer.push_beat(1.0)
    with pytest.raises(RetempoError, match="finite"):
        performer.push_beat(math.nan)
    with pytest.raises(RetempoError, match="increasing"):
        list(performer.stream([0.0, 0.5, 0.4, 1.0]))


def test_beats_stop_hold_keypose_within_limits(performer, dance):
    beats = ramp_beats(_n_beats(dance), 120.0, 120.0)[:12]  # music stops after 11 beats
    t, q, v = run_dense(performer, beats, tail=6.0)
    assert_within_limits(performer, t, q, v)
    stops = [e for e in performer.log if e["kind"] == "stop"]
    assert len(stops) == 1 and stops[0]["reason"] == "beats stopped"
    assert stops[0]["time"] >= beats[-1] + 2 * 0.5 - 1e-9  # > 2 predicted intervals
    assert performer.stopped and performer.rest_time < t[-1]
    held = t > performer.rest_time
    assert np.abs(v[held]).max() == 0.0 and np.ptp(q[held], axis=0).max() == 0.0
    # the held posture is that of the last keypose the dance passed
    stop = stops[0]
    kp_beats = performer.keypose_beats
    clock_beat = (stop["clock_halt"] - beats[1]) / 0.5  # steady 120 BPM, predicted on
    assert stop["keypose_beat"] == kp_beats[kp_beats <= clock_beat + 1e-9].max()
    at_kp = q[np.argmin(np.abs(t - stop["keypose_time"]))]
    assert np.abs(q[-1] - at_kp).max() < 1e-3
    # later beats are ignored safely
    performer.push_beat(float(t[-1]) + 0.1)
    assert performer.log[-1].get("ignored")


def test_count_in_and_hold_before_start(performer):
    performer.reset()
    q0 = performer.command(0.0)
    performer.push_beat(1.0)  # count-in only
    assert np.array_equal(performer.command(1.2), q0)
    assert not [e for e in performer.log if e["kind"] == "replan"]


def test_unreadable_audio_is_a_clear_error(tmp_path, dance):
    pytest.importorskip("librosa")
    from click.testing import CliRunner

    from retempo.cli import main

    traj, _ = dance
    motion = tmp_path / "dance.npz"
    traj.save(motion)
    bad = tmp_path / "song.wav"
    bad.write_text("not audio")
    out = tmp_path / "o.npz"
    args = ["perform", str(motion), "--robot", "hrp2", "--audio", str(bad), "-o", str(out)]
    res = CliRunner().invoke(main, args)
    assert res.exit_code != 0 and "song.wav" in res.output
    assert not out.exists()


def test_perform_cli_with_beats_file(tmp_path, dance):
    traj, d = dance
    motion = tmp_path / "dance.npz"
    traj.save(motion)
    heard = ramp_beats(_n_beats(dance), 100.0, 120.0)
    beats_file = tmp_path / "beats.txt"
    beats_file.write_text("\n".join(f"{x:.6f}" for x in heard) + "\n")
    out = tmp_path / "out.npz"
    data = _perform(
        str(motion), "--robot", "hrp2", "--beats", str(beats_file), "--source-bpm", "100",
        "-o", str(out),
    )  # fmt: skip
    result = retempo.JointTrajectory.load(out)
    assert result.joint_names == tuple(retempo.load_robot("hrp2").joint_names)
    assert data["max_position_violation_rad"] == 0.0
    assert data["max_velocity_ratio"] <= 1 + 1e-6
    assert data["replans"] >= heard.size - 3
    assert data["beats"] == heard.size


@given(
    seed=st.integers(0, 10_000),
    n=st.integers(3, 60),
    d=st.floats(0.05, 2.0),
    scale=st.floats(0.1, 3.0),
    acc=st.booleans(),
)
def test_core_transition_check_matches_the_definition(seed, n, d, scale, acc):
    # The core's blend-and-check (used for every re-plan) against the numpy
    # definition of Performer._within on the blended samples.
    rng = np.random.default_rng(seed)
    joints = 3
    t = np.linspace(0.0, d, n)
    orders = 3 if acc else 2
    a = [np.ascontiguousarray(scale * rng.normal(size=(n, joints))) for _ in range(orders)]
    b = [np.ascontiguousarray(scale * rng.normal(size=(n, joints))) for _ in range(orders)]
    lo, hi = -np.full(joints, 2.0), np.full(joints, 2.0)
    vel = np.full(joints, 3.0)
    am = np.full(joints, 4.0) if acc else None
    piece = type("Piece", (), {"end": math.inf})()
    blend = retempo.perform.pieces.Blend(piece, piece, 0.0, d)
    x = np.clip(t / d, 0.0, 1.0)
    g = [blend._combine(x, a, b, k) for k in range(orders)]

    class Limits:
        _lo_b, _hi_b, _vel, _acc = lo, hi, vel, am

    want = Performer._within(Limits(), g)  # type: ignore[arg-type]
    limits = _core.Limits(lo, hi, vel, am)
    got = _core.blend_within(t, 0.0, d, a, b, limits)
    if want != got:
        # Only a sample within round-off of a bound may decide differently.
        q, v = g[0], g[1]
        near = min(np.min(np.abs(np.abs(q) - 2.0)), np.min(np.abs(np.abs(v) - 3.0)))
        assert near < 1e-6
    bad = [x.copy() for x in a]
    bad[1][n // 2, 0] = np.nan
    assert not _core.blend_within(t, 0.0, d, bad, b, limits)
    with pytest.raises(RetempoError):
        _core.blend_within(t, 0.0, d, [x[:-1] for x in a], b, limits)


# ------------------------------------------------------------- robustness (issues 13, 19)


def dense_state(p: Performer, t: np.ndarray) -> list[np.ndarray]:
    """Positions, velocities and accelerations of the scaled joints of a
    finished performance at the sorted times ``t``, from its pieces."""
    idx = np.searchsorted(np.array(p._starts), t, side="right") - 1
    out = [np.empty((t.size, p._cols.size)) for _ in range(3)]
    for i in np.unique(idx):
        m = idx == i
        g = p._pieces[i].upto(t[m], 3)
        for k in range(3):
            out[k][m] = g[k]
    return out


def assert_dense_limits(p: Performer, t0: float, t1: float, density: int = 16) -> list:
    t = np.arange(t0, t1, 1.0 / (p.rate * density))
    q, v, a = dense_state(p, t)
    lim = p.limits
    assert np.all(q <= lim.upper + 1e-9) and np.all(q >= lim.lower - 1e-9)
    ratio = np.abs(v) / lim.velocity
    assert ratio.max() <= 1 + 1e-6, (
        f"velocity {ratio.max():.6f} x limit at {t[ratio.max(1).argmax()]}"
    )
    if lim.acceleration is not None:
        assert (np.abs(a) / lim.acceleration).max() <= 1 + 1e-6
    return [t, q, v, a]


def perform_at_beats(p: Performer, beats, clock_first=None) -> dict:
    p.reset()
    if clock_first is not None:
        p.command(clock_first)
    for b in beats:
        p.push_beat(float(b))
        p.command(float(b))
    rp = [e for e in p.log if e["kind"] == "replan"]
    return {
        "replans": len(rp),
        "last": rp[-1]["beat"] if rp else None,
        "stops": [e["reason"] for e in p.log if e["kind"] == "stop"],
    }


def nominal_beats(dance) -> np.ndarray:
    return 1.0 + 0.6 * np.arange(dance[1].beats.n_beats + 2)


def test_a_near_duplicate_beat_is_merged(performer, dance, caplog):
    nominal = nominal_beats(dance)
    want = perform_at_beats(performer, nominal)
    assert want["stops"] == ["motion ended"] and want["last"] == dance[1].beats.n_beats - 2
    beats = list(nominal[:12]) + [nominal[11] + 1e-9] + list(nominal[12:])
    with caplog.at_level("WARNING", logger="retempo.perform"):
        got = perform_at_beats(performer, beats)
    assert got == want
    merged = [e for e in performer.log if e.get("merged") is not None]
    assert len(merged) == 1 and merged[0]["merged"] == nominal[11]
    assert sum("merged" in r.message for r in caplog.records) == 1
    # a second double trigger: still one warning, two merged entries
    caplog.clear()
    beats2 = beats[:20] + [beats[19] + 0.01] + beats[20:]
    with caplog.at_level("WARNING", logger="retempo.perform"):
        perform_at_beats(performer, beats2)
    assert sum("merged" in r.message for r in caplog.records) == 1
    assert sum(1 for e in performer.log if e.get("merged") is not None) == 2


def test_far_future_command_does_not_stop_the_dance(performer, dance, caplog):
    nominal = nominal_beats(dance)
    want = perform_at_beats(performer, nominal)
    with caplog.at_level("WARNING", logger="retempo.perform"):
        assert perform_at_beats(performer, nominal, clock_first=1e6) == want
    assert any("ahead" in r.message for r in caplog.records)
    # mid-dance: the wrong time is clamped to the clock (no jump in the command)
    performer.reset()
    for b in nominal[:10]:
        performer.push_beat(float(b))
        q_then = performer.command(float(b))
    q_far = performer.command(1e9)
    assert np.array_equal(q_far, q_then)
    assert any(e.get("action") == "clamped command" for e in performer.log)
    assert not performer.stopped
    for b in nominal[10:]:
        performer.push_beat(float(b))
        performer.command(float(b))
    rp = [e for e in performer.log if e["kind"] == "replan"]
    assert rp[-1]["beat"] == want["last"]
    assert [e["reason"] for e in performer.log if e["kind"] == "stop"] == ["motion ended"]
    with pytest.raises(RetempoError, match="finite"):
        performer.command(math.inf)


def test_acceleration_limits_on_the_grid_match_offline(hrp2, dance):
    traj, d = dance
    lim = hrp2.limits.subset(traj.joint_names)
    acc = JointLimits(lim.names, lim.lower, lim.upper, lim.velocity, np.full(len(lim.names), 60.0))
    offline = retempo.scale(traj, d.beats, speed=1.0, limits=acc, rate=200.0, margin=0.05)
    assert offline.report.feasible
    p = Performer(traj, d.beats, limits=acc, rate=200.0)
    period = float(d.beats.intervals[0])
    heard = np.concatenate([[d.beats.times[0] - period], d.beats.times])
    rows = list(p.stream(heard))
    t = np.array([r[0] for r in rows])
    q = np.stack([r[1] for r in rows])
    assert [e["reason"] for e in p.log if e["kind"] == "stop"] == ["motion ended"]
    assert not [e for e in p.log if e["kind"] in ("adjustment", "pause")]
    m = (t >= offline.trajectory.times[0] + period) & (t <= offline.trajectory.times[-1] - period)
    assert m.sum() > 1000
    assert np.abs(q[m] - offline.evaluate(t[m])).max() <= 1e-6
    assert_dense_limits(p, t[0], t[-1])


def test_infeasible_plans_degrade_within_the_limits(hrp2, dance, caplog):
    """Position limits the dance's keyposes lie outside of: no weighting can
    meet them, yet the performer dances (degraded) within the limits."""
    traj, d = dance
    lim = hrp2.limits.subset(traj.joint_names)
    q = traj.positions[:, [traj.index(n) for n in lim.names]]
    lo, hi = lim.lower.copy(), lim.upper.copy()
    moving = np.flatnonzero(np.ptp(q, axis=0) > 0.3)[:3]
    lo[moving] = q[:, moving].min(axis=0) + 0.4 * np.ptp(q[:, moving], axis=0)
    tight = JointLimits(lim.names, lo, hi, lim.velocity)
    with pytest.raises(retempo.InfeasibleError):
        retempo.scale(traj, d.beats, speed=1.0, limits=tight, rate=200.0, policy="error")
    offline = retempo.scale(traj, d.beats, speed=1.0, limits=tight, rate=200.0, policy="clamp")
    p = Performer(traj, d.beats, limits=tight, rate=200.0)
    heard = np.concatenate([[d.beats.times[0] - 0.6], d.beats.times])
    with caplog.at_level("WARNING", logger="retempo.perform"):
        rows = list(p.stream(heard))
    t = np.array([r[0] for r in rows])
    assert [e["reason"] for e in p.log if e["kind"] == "stop"] == ["motion ended"]
    tt, _, v, _ = assert_dense_limits(p, t[0], t[-1])
    dancing = (tt >= heard[1]) & (tt <= heard[-1])
    rms = np.sqrt(np.mean(v[dancing] ** 2))
    vo = offline.evaluate(offline.trajectory.times, 1)
    assert rms >= 0.5 * np.sqrt(np.mean(vo**2))
    # one warning per cause, however many beats degrade
    messages = [r.message for r in caplog.records]
    assert len(messages) == len(set(messages))
    warned = {e["cause"] for e in p.log if e["kind"] == "warning"}
    assert "degraded" in warned or not [e for e in p.log if e.get("action") == "degraded"]


def test_a_failed_replan_pauses_and_reenters(performer, dance, monkeypatch):
    """When no transition keeps the limits for several beats the current plan
    runs out: the robot halts, holds, and re-enters the dance from rest."""
    nominal = nominal_beats(dance)
    real = Performer._switch

    def failing(self, old, new, now, *args):
        if nominal[10] - 1e-9 <= now < nominal[14] - 1e-9:
            return None
        return real(self, old, new, now, *args)

    monkeypatch.setattr(Performer, "_switch", failing)
    t, q, v = run_dense(performer, nominal, density=4)
    assert_within_limits(performer, t, q, v)
    kinds = [e["kind"] for e in performer.log]
    assert "pause" in kinds
    assert [e["reason"] for e in performer.log if e["kind"] == "stop"] == ["motion ended"]
    rp = [e for e in performer.log if e["kind"] == "replan"]
    assert rp[-1]["beat"] == dance[1].beats.n_beats - 2
    # it moves again after the pause
    pause = next(e for e in performer.log if e["kind"] == "pause")
    after = t > nominal[15]
    assert np.abs(v[after]).max() > 0.1
    assert pause["halt"] < nominal[15]


def test_loop_fills_a_longer_song(hrp2, dance):
    traj, d = dance
    heard = ramp_beats(d.beats.n_beats * 2 + 10, 110.0, 120.0)
    once = Performer(traj, d.beats, robot=hrp2)
    t, q, v = run_dense(once, heard, density=2)
    assert [e["reason"] for e in once.log if e["kind"] == "stop"] == ["motion ended"]
    moving = t[np.abs(v).max(axis=1) > 1e-6]
    assert moving[-1] < heard[-1] - 5.0  # the motion ran out long before the music
    p = Performer(traj, d.beats, robot=hrp2, loop=True)
    assert p.loop and p._period == d.beats.n_beats - 2
    t, q, v = run_dense(p, heard, density=16)
    assert_within_limits(p, t, q, v)
    assert_c2_at_replans(p)
    stops = [e for e in p.log if e["kind"] == "stop"]
    assert [e["reason"] for e in stops] == ["beats stopped"]
    assert stops[0]["time"] >= heard[-1]
    rp = [e for e in p.log if e["kind"] == "replan"]
    assert rp[-1]["beat"] == heard.size - 1 - p.count_in  # every heard beat danced
    # it keeps dancing through every join: no pose held for a whole beat
    dancing = (t >= heard[2]) & (t <= heard[-1])
    still = np.abs(v[dancing]).max(axis=1) < 1e-3
    run = longest = 0
    for s in still:
        run = run + 1 if s else 0
        longest = max(longest, run)
    assert longest * (t[1] - t[0]) < 0.5
    # the looped hierarchy repeats itself where later passes re-use its second period
    lo, per = p._u_range[0], p._period
    u = np.linspace(lo + per - 0.5, lo + per + p.lookahead_beats + 3.0, 2001)

    def played(x: np.ndarray) -> np.ndarray:  # the kernel's layers, summed
        return sum(
            UniformBSpline(c, p._spacing / n, origin=p._origin)(x)
            for c, n in zip(p._layers, p._per_interval, strict=True)
        )

    assert np.abs(played(u) - played(u + per)).max() < 1e-3
    with pytest.raises(RetempoError, match="loop"):
        Performer(traj, d.beats, robot=hrp2, loop="yes")


def test_loop_needs_two_beats(hrp2, dance):
    traj, d = dance
    short = traj.times < d.beats.times[1] + 0.3
    tr = retempo.JointTrajectory(traj.positions[short], traj.joint_names, times=traj.times[short])
    with pytest.raises(RetempoError, match="loop"):
        Performer(tr, d.beats.times[:2], robot=hrp2, loop=True)


def test_perform_cli_loop(tmp_path, dance):
    traj, d = dance
    motion = tmp_path / "dance.npz"
    traj.save(motion)
    heard = ramp_beats(d.beats.n_beats + 20, 110.0, 110.0)
    beats_file = tmp_path / "beats.txt"
    beats_file.write_text("\n".join(f"{x:.6f}" for x in heard) + "\n")
    data = _perform(
        str(motion), "--robot", "hrp2", "--beats", str(beats_file), "--source-bpm", "100",
        "-o", str(tmp_path / "out.npz"), "--loop",
    )  # fmt: skip
    assert [s["reason"] for s in data["stops"]] == ["beats stopped"]
    assert data["max_velocity_ratio"] <= 1 + 1e-6
    assert data["replans"] >= heard.size - 3
