"""The dance measures `compare` prints: range kept, velocity plateaus and
per-keypose errors, on signals whose answer is known in closed form, and
through `compare` and `retempo compare --json`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from retempo import JointLimits, JointTrajectory
from retempo.cli import main
from retempo.examples import synthetic_dance
from retempo.scaling.compare import compare
from retempo.scaling.measures import keypose_errors, plateau, range_kept

RATE = 200.0


@given(st.floats(0.05, 1.0), st.floats(0.3, 2.0))
def test_range_kept_is_the_amplitude_ratio_over_joints_that_move(share, amp):
    t = np.arange(0, 4, 1 / RATE)
    ref = np.stack([amp * np.sin(2 * np.pi * t), 0.01 * np.sin(3 * t)], axis=1)
    # The second joint moves less than 10 degrees and does not count.
    q = np.stack([share * ref[:, 0], np.zeros_like(t)], axis=1)
    assert range_kept(q, ref) == pytest.approx(share, rel=1e-9)
    assert np.isnan(range_kept(q, ref[:, 1:]))


@given(st.floats(0.1, 1.5), st.floats(0.5, 3.0))
def test_plateau_is_the_longest_run_at_the_limit(hold, vmax):
    # Rest, a ramp at exactly v_max for `hold` s, rest again, on two joints:
    # the second only creeps.
    n = int(round(hold * RATE))
    steps = np.concatenate([np.zeros(50), np.full(n, vmax / RATE), np.zeros(50)])
    q = np.stack([np.cumsum(steps), np.cumsum(0.5 * steps)], axis=1)
    assert plateau(q, RATE, np.array([vmax, vmax])) == pytest.approx(n / RATE)
    # A smooth move that touches the limit only at its peak has no plateau.
    t = np.arange(0, 2, 1 / RATE)
    s = (vmax / (2 * np.pi)) * np.sin(2 * np.pi * t)[:, None]
    assert plateau(s, RATE, np.array([vmax])) < 0.05


def test_keypose_errors_take_the_worst_joint_in_degrees():
    at = np.array([[0.0, 0.1], [0.2, 0.2]])
    target = np.array([[0.0, 0.0], [0.2, 0.25]])
    assert np.allclose(keypose_errors(at, target), np.degrees([0.1, 0.05]))
    assert keypose_errors(np.empty((0, 2)), np.empty((0, 2))).size == 0


def _dance():
    d = synthetic_dance(n_joints=4, n_beats=12, bpm=110.0, fps=120.0)
    traj = JointTrajectory(d.positions, d.joint_names, rate=d.fps)
    peak = np.abs(np.gradient(d.positions, 1 / d.fps, axis=0)).max(axis=0)
    lim = JointLimits(
        d.joint_names, d.positions.min(axis=0) - 0.3, d.positions.max(axis=0) + 0.3, 0.6 * peak
    )
    return d, traj, lim


def test_compare_reports_range_plateau_and_every_keypose():
    d, traj, lim = _dance()
    table = compare(traj, d.beats, speed=1.5, limits=lim, rate=RATE, keyposes=d.keypose_beats)
    ours, clip = table.rows["retempo"], table.rows["clip"]
    # The clip saturates at the limit; retempo's C2 output does not plateau.
    assert clip["plateau_s"] > 0.1
    assert ours["plateau_s"] < clip["plateau_s"]
    for row in table.rows.values():
        errs = row["keypose_errors_deg"]
        assert len(errs) == d.keypose_beats.size
        assert row["keypose_error_max_deg"] == pytest.approx(max(errs))
        assert row["keypose_error_deg"] == pytest.approx(float(np.median(errs)))
        assert 0.0 < row["range_kept"] <= 1.5
    assert table.rows["naive"]["range_kept"] == pytest.approx(1.0)
    assert "range kept" in table.format() and "plateau" in table.format()


def test_compare_cli_writes_the_table_as_json(tmp_path):
    import retempo
    from retempo.examples import robot_dance

    traj, dance = robot_dance(retempo.load_robot("hrp2"), n_beats=8)
    motion = tmp_path / "dance.npz"
    traj.save(motion)
    beats = tmp_path / "beats.txt"
    np.savetxt(beats, dance.beats.times)
    out = tmp_path / "table.json"
    args = ["compare", str(motion), "--robot", "hrp2", "--speed", "1.2"]
    res = CliRunner().invoke(main, [*args, "--source-beats", str(beats), "--json", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    assert set(data["methods"]) == {"retempo", "naive", "clip", "pollard"}
    assert {"range_kept", "plateau_s", "keypose_error_max_deg"} <= set(data["methods"]["clip"])
    assert str(out) in res.output  # listed among the files written
    bad = CliRunner().invoke(main, [*args, "--json", str(tmp_path / "t.txt")])
    assert bad.exit_code != 0 and "must be .json" in bad.output
