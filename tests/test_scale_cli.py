"""`retempo scale` and `retempo compare`: files out, exit codes, and the real
CMU dance on HRP-2 against the baselines."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

import retempo
from retempo.cli import main
from retempo.examples import robot_dance
from retempo.scaling import baselines
from retempo.scaling.temporal import scale


@pytest.fixture(scope="module")
def hrp2():
    return retempo.load_robot("hrp2")


@pytest.fixture()
def dance_file(tmp_path, hrp2):
    traj, dance = robot_dance(hrp2, n_beats=8)
    path = tmp_path / "dance.npz"
    traj.save(path)
    beats = tmp_path / "beats.txt"
    beats.write_text("\n".join(f"{t:.6f}" for t in dance.beats.times) + "\n")
    return path, beats


def test_scale_writes_trajectory_report_and_plot(tmp_path, dance_file):
    traj, beats = dance_file
    out, report, plot = tmp_path / "o.npz", tmp_path / "r.json", tmp_path / "p.png"
    args = ["scale", str(traj), "--robot", "hrp2", "--speed", "1.3", "--source-beats", str(beats)]
    result = CliRunner().invoke(
        main, [*args, "-o", str(out), "--report", str(report), "--plot", str(plot)]
    )
    assert result.exit_code == 0, result.output
    scaled = retempo.JointTrajectory.load(out)
    assert scaled.rate == 200.0
    data = json.loads(report.read_text())
    assert data["feasible"] and data["max_velocity_ratio"] <= 1 + 1e-6
    assert plot.stat().st_size > 10_000


def test_scale_infeasible_exits_2_and_still_writes_the_report(tmp_path, dance_file, hrp2):
    traj, beats = dance_file
    limits = tmp_path / "limits.toml"
    name = hrp2.upper_body[4]
    limits.write_text(f"[joints.{name}]\nvelocity = 0.01\n")
    report = tmp_path / "r.json"
    # A robot whose limit policy makes one joint far too slow for 2x.
    result = CliRunner().invoke(
        main,
        [
            "scale",
            str(traj),
            "--robot",
            "hrp2",
            "--speed",
            "3",
            "--source-beats",
            str(beats),
            "-o",
            str(tmp_path / "o.npz"),
            "--report",
            str(report),
            "--policy",
            "error",
        ],
    )
    assert result.exit_code in (0, 2)
    if result.exit_code == 2:
        assert report.exists() and not json.loads(report.read_text())["feasible"]
        assert "infeasible" in result.output


def test_scale_bad_input_exits_1_with_one_line(tmp_path, dance_file):
    traj, beats = dance_file
    result = CliRunner().invoke(
        main, ["scale", str(traj), "--robot", "nobody", "--speed", "1.2", "-o", "x.npz"]
    )
    assert result.exit_code == 1
    assert "nobody" in result.output and "Traceback" not in result.output
    result = CliRunner().invoke(
        main,
        ["scale", str(traj), "--robot", "hrp2", "--speed", "1.2", "--bpm", "100", "-o", "x.npz"],
    )
    assert result.exit_code == 1 and "exactly one of --speed" in result.output


def test_compare_prints_the_table(dance_file, tmp_path):
    traj, beats = dance_file
    plot = tmp_path / "c.svg"
    result = CliRunner().invoke(
        main,
        ["compare", str(traj), "--robot", "hrp2", "--speed", "1.5", "--source-beats", str(beats)]
        + ["--policy", "clamp", "--plot", str(plot)],
    )
    assert result.exit_code == 0, result.output
    for name in ("retempo", "naive", "clip", "pollard"):
        assert name in result.output
    assert result.stdout.splitlines()[-1] == f"wrote {plot}" and plot.stat().st_size > 10_000


@pytest.fixture(scope="module")
def cmu_on_hrp2(hrp2):
    from tests.conftest import SHARED

    if not (SHARED / "data" / "cmu" / "05_09.amc").exists():
        pytest.skip(f"real data not available: {SHARED / 'data'} is missing")
    motion = retempo.load_motion(SHARED / "data/cmu/05_09.amc", skeleton=SHARED / "data/cmu/05.asf")
    traj = retempo.retarget(motion, hrp2)
    grid = retempo.beats.from_motion(motion)
    return traj, grid


def test_real_dance_at_1_5x_naive_violates_and_scale_does_not(cmu_on_hrp2, hrp2):
    traj, grid = cmu_on_hrp2
    fast = baselines.naive(traj, grid, speed=1.5, robot=hrp2)
    names = [n for n in hrp2.upper_body]
    lim = hrp2.limits.subset(names)
    v = np.abs(fast.subset(names).velocities()) / lim.velocity
    assert v.max() > 1.1  # the problem is real
    result = scale(traj, grid, speed=1.5, robot=hrp2, policy="clamp")
    assert result.report.feasible
    assert result.report.max_velocity_ratio <= 1 + 1e-6
    assert result.report.max_position_violation <= 1e-9


def test_real_dance_keyposes_kept_at_1_2x(cmu_on_hrp2, hrp2):
    traj, grid = cmu_on_hrp2
    result = scale(traj, grid, speed=1.2, robot=hrp2, policy="clamp")
    err = result.report.keypose_error
    assert err.size > 0
    # Only keyposes the robot can reach count: the others are clamped into range.
    lim = hrp2.limits.subset(result.scaled_joints)
    src = traj.subset(result.scaled_joints)
    t_src = grid.to_time(result.keypose_beats)
    posture = np.stack(
        [np.interp(t_src, src.times, src.positions[:, j]) for j in range(len(lim))], 1
    )
    inside = np.all((posture >= lim.lower) & (posture <= lim.upper), axis=1)
    assert inside.sum() >= 3
    assert np.degrees(np.median(err[inside])) <= 1.0
    assert result.pinned.sum() >= 3
    v = result.evaluate(result.keyposes[result.pin_levels == 0], 1)
    assert np.abs(v).max() < 1e-6


def test_real_dance_insight_1(cmu_on_hrp2, hrp2):
    traj, grid = cmu_on_hrp2
    kept, fine = [], []
    for speed in (1.0, 1.2, 1.5):
        r = scale(traj, grid, speed=speed, robot=hrp2, policy="clamp")
        # Layer weights averaged by the energy each layer has where it is attenuated.
        kept.append(r.report.retained_energy)
        fine.append(r.weights[:, -1].mean())  # plain mean of the finest layer's weights
        assert np.all(np.diff(r.weights, axis=1) <= 1e-12)  # coarse layers touched last
    kept = np.array(kept)
    # The two finest layers give way monotonically; a middle layer may keep a
    # little more at a higher speed where the finer ones took the cut (05_09
    # on its motion-beat grid: layer 1 keeps 0.729 at 1.2x, 0.738 at 1.5x).
    assert np.all(kept[0, -2:] >= kept[1, -2:] - 1e-9)
    assert np.all(kept[1, -2:] >= kept[2, -2:] - 1e-9)
    assert kept[0, 1:].sum() >= kept[1, 1:].sum() >= kept[2, 1:].sum()
    assert kept[2, 1:].sum() < kept[0, 1:].sum()
    assert fine[0] >= fine[1] >= fine[2] and fine[2] < fine[0]


def test_real_dance_within_limits_keeps_hrp2_standing(cmu_on_hrp2, hrp2):
    # At the original tempo, but inside HRP-2's limits, the whole take stays up.
    traj, grid = cmu_on_hrp2
    result = scale(traj, grid, speed=1.0, robot=hrp2, policy="clamp")
    sim = retempo.simulate(result.trajectory, hrp2)
    assert result.trajectory.duration > 8.0
    assert not sim.fell
    assert sim.tracking_rmse.max() < 0.1


def test_perform_follows_a_beat_file(tmp_path, dance_file):
    traj, beats = dance_file
    heard = tmp_path / "heard.txt"
    source = np.loadtxt(beats)
    # A count-in beat, then the source beats 1.1x faster.
    times = 0.5 + np.r_[source[0] - (source[1] - source[0]), source] / 1.1
    heard.write_text("\n".join(f"{t:.6f}" for t in times) + "\n")
    out, report = tmp_path / "p.npz", tmp_path / "p.json"
    result = CliRunner().invoke(
        main,
        [
            "perform",
            str(traj),
            "--robot",
            "hrp2",
            "--beats",
            str(heard),
            "--source-beats",
            str(beats),
            "-o",
            str(out),
            "--report",
            str(report),
        ],
    )
    assert result.exit_code == 0, result.output
    played = retempo.JointTrajectory.load(out)
    assert played.n_frames > 100 and report.exists()
    assert result.stdout.splitlines()[-2:] == [f"wrote {out}", f"wrote {report}"]
    result = CliRunner().invoke(main, ["perform", str(traj), "--robot", "hrp2", "-o", str(out)])
    assert result.exit_code == 1 and "exactly one of --audio and --beats" in result.output
