"""retempo.batch: the corpus runner's rows, files, error rows, resume, Dask and CLI."""

from __future__ import annotations

import csv
import json
import os
import shutil
from dataclasses import dataclass

import numpy as np
import pytest
from click.testing import CliRunner

import retempo
from retempo import batch
from retempo.examples import robot_dance

# The two shortest subject-05 takes keep the real-data tests quick.
SMALL_TAKES = ("05_03", "05_16")


@dataclass(frozen=True)
class DyingCase(batch.Case):
    """A case whose worker process dies (no exception to catch)."""

    def execute(self, row):
        os._exit(3)


def _garbage(tmp_path, name="broken.amc"):
    path = tmp_path / name
    path.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 not-a-number\nlhumerus x\n")
    return path


def _bad_case(tmp_path, shared=None, name="broken.amc", speed=1.0):
    skeleton = (
        shared / "data" / "cmu" / "05.asf" if shared is not None else tmp_path / "missing.asf"
    )
    return batch.Case(str(_garbage(tmp_path, name)), str(skeleton), 120.0, "hrp2", speed)


def _without_seconds(rows):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


@pytest.fixture(scope="module")
def small_batch(shared, tmp_path_factory):
    """2 shared takes x hrp2 x 1.0 x motion beats on a 2-worker pool."""
    out = tmp_path_factory.mktemp("batch")
    cases = [
        c
        for t in SMALL_TAKES
        for c in batch.corpus_cases(
            shared / "data", robots=["hrp2"], speeds=[1.0], beat_sources=["motion"], take=t
        )
    ]
    assert len(cases) == 2
    rows = batch.run(cases, jobs=2, out_csv=out / "rows.csv", out_json=out / "rows.json")
    return cases, rows, out


def test_small_batch_writes_csv_and_json(small_batch):
    cases, rows, out = small_batch
    assert [r["take"] for r in rows] == [c.take for c in cases]
    with open(out / "rows.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == batch.COLUMNS
    for col in (
        "take",
        "robot",
        "speed",
        "beat_source",
        "policy",
        "feasible",
        "error_type",
        "error",
        "max_velocity_ratio",
        "max_acceleration_ratio",
        "max_position_violation_rad",
        "n_keyposes",
        "n_kept",
        "kept_fraction",
        "keypose_error_median_deg",
        "keypose_error_max_deg",
        "keypose_timing_error_max_ms",
        "keypose_velocity_ratio_max",
        "retained_energy",
        "detail_kept_fraction",
        "seconds",
    ):
        assert col in header
    data = json.loads((out / "rows.json").read_text())
    assert [tuple(r) for r in data] == [batch.COLUMNS] * 2
    assert batch.read_rows(out / "rows.json") == rows
    assert batch.read_rows(out / "rows.csv") == rows  # typed back, floats exactly
    for r in rows:
        assert r["ok"], r["error"]
        assert r["robot"] == "hrp2" and r["speed"] == 1.0 and r["beat_source"] == "motion"
        assert r["policy"] == batch.default_policy()
        assert r["error_type"] is None and r["seconds"] > 0
        assert len(r["retained_energy"].split(";")) == 5
        assert 0 <= r["n_kept"] <= r["n_keyposes"]
        assert r["max_velocity_ratio"] <= 1 + 1e-6
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries
    text = batch.summary(rows)
    assert "hrp2" in text and "100.0" in text


def test_independent_measure_agrees_with_the_report(small_batch):
    _, rows, _ = small_batch
    feasible = [r for r in rows if r["feasible"]]
    assert feasible
    for r in feasible:
        # The report's maxima are exact: a 16x dense grid never sees more,
        # and barely less.
        assert r["max_velocity_ratio"] <= r["report_max_velocity_ratio"] * (1 + 1e-9)
        assert r["max_velocity_ratio"] >= r["report_max_velocity_ratio"] - 1e-3
        assert r["max_position_violation_rad"] <= 1e-9
        assert r["report_max_position_violation_rad"] <= 1e-9


def test_measure_limits_on_a_synthetic_dance():
    robot = retempo.load_robot("hrp2")
    traj, dance = robot_dance(robot, n_beats=8)
    result = retempo.scale(traj, dance.beats, speed=1.5, robot=robot)
    lim = retempo.limits_for(robot).subset(result.scaled_joints)
    pos, vel, acc = batch.measure_limits(result, lim)
    assert result.report.feasible
    assert result.report.max_velocity_ratio - 1e-3 <= vel <= 1 + 1e-6
    assert vel <= result.report.max_velocity_ratio * (1 + 1e-9)
    assert pos <= 1e-9
    assert (acc is None) == (result.report.max_acceleration_ratio is None)
    # Tighter limits than the result was made for: the measure must see it.
    tight = retempo.JointLimits(lim.names, lim.lower, lim.upper, lim.velocity / 2, lim.acceleration)
    assert batch.measure_limits(result, tight)[1] == pytest.approx(2 * vel)
    stats = batch.keypose_stats(result, traj, dance.beats, dance.beats.scaled(1.5), lim)
    assert stats["n_keyposes"] == len(result.keyposes) > 0
    assert stats["keypose_timing_error_max_ms"] < 1.0
    # Keyposes carried by layer 0 survive any weighting of the detail.
    assert stats["n_kept"] >= int(np.sum(result.pin_levels == 0))


def test_bad_file_becomes_an_error_row_and_the_batch_goes_on(shared, tmp_path):
    bad = _bad_case(tmp_path, shared)
    good = batch.corpus_cases(
        shared / "data", robots=["hrp2"], speeds=[1.0], beat_sources=["120bpm"], take="05_03"
    )
    missing = batch.Case(str(tmp_path / "nowhere.bvh"), None, None, "hrp2", 1.0)
    rows = batch.run([bad, *good, missing], jobs=2, out_json=tmp_path / "rows.json")
    assert [r["take"] for r in rows] == [bad.take, good[0].take, missing.take]
    assert not rows[0]["ok"] and not rows[0]["feasible"]
    assert rows[0]["error_type"] == "RetempoError"
    assert "broken.amc" in rows[0]["error"]
    assert rows[0]["stage"] == "load"
    assert rows[1]["ok"], rows[1]["error"]
    assert rows[2]["error_type"] == "FileNotFoundError" and "nowhere.bvh" in rows[2]["error"]
    assert len(json.loads((tmp_path / "rows.json").read_text())) == 3
    assert "RetempoError 1" in batch.summary(rows)


def test_a_dying_worker_becomes_an_error_row(tmp_path):
    cases = [
        _bad_case(tmp_path, name="a.amc"),
        DyingCase(str(tmp_path / "dies.amc"), None, None, "hrp2", 1.0),
        _bad_case(tmp_path, name="b.amc"),
        _bad_case(tmp_path, name="c.amc"),
    ]
    rows = batch.run(cases, jobs=2, out_csv=tmp_path / "rows.csv")
    assert [r["take"] for r in rows] == [c.take for c in cases]
    assert rows[1]["error_type"] == "WorkerDied" and "died" in rows[1]["error"]
    assert rows[1]["stage"] == "worker"
    for r in rows[0:1] + rows[2:]:
        assert r["error_type"] == "FileNotFoundError", r  # ran normally (no .asf)
    assert len(batch.read_rows(tmp_path / "rows.csv")) == 4


def test_resume_skips_written_cases(tmp_path, monkeypatch):
    calls = []
    real = batch.run_case

    def counting(case):
        calls.append(case.key)
        return real(case)

    monkeypatch.setattr(batch.runner, "run_case", counting)
    a, b = (_bad_case(tmp_path, speed=s) for s in (1.0, 1.5))
    out = dict(out_csv=tmp_path / "r.csv", out_json=tmp_path / "r.json")
    first = batch.run([a], jobs=0, **out)
    assert calls == [a.key]
    both = batch.run([a, b], jobs=0, **out)
    assert calls == [a.key, b.key]  # a was skipped
    assert both[0] == first[0]
    assert [r["speed"] for r in both] == [1.0, 1.5]
    assert batch.run([b, a], jobs=0, **out) == [both[1], both[0]]
    assert len(calls) == 2
    # The CSV alone is enough to resume from.
    (tmp_path / "r.json").unlink()
    batch.run([a, b], jobs=0, out_csv=tmp_path / "r.csv")
    assert len(calls) == 2
    # Without resume everything runs again and the files start afresh.
    batch.run([b], jobs=0, resume=False, **out)
    assert calls[2:] == [b.key]
    assert [r["speed"] for r in batch.read_rows(tmp_path / "r.json")] == [1.5]
    # On the process pool: only the missing case reaches a worker.
    done = []
    batch.run([a, b], jobs=2, progress=lambda n, total, row: done.append(row["speed"]), **out)
    assert done == [1.0]


def test_dask_gives_the_rows_of_the_local_pool(small_batch):
    distributed = pytest.importorskip(
        "distributed", reason="distributed not installed (the 'batch' extra)"
    )
    cases, rows, _ = small_batch
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        on_dask = batch.run(cases, scheduler=cluster, progress=False)
    assert _without_seconds(on_dask) == _without_seconds(rows)


def test_corpus_cases_enumerates_the_shared_data(shared):
    cases = batch.corpus_cases(shared / "data")
    takes = {c.take: c for c in cases}
    assert len(takes) == 17 + 6 + 2
    assert len(cases) == 25 * 3 * 5 * 2
    assert {os.path.basename(c.robot) for c in cases} == {"hrp2", "jvrc1", "HRP4Cmain.urdf"}
    by_name = {os.path.basename(t): c for t, c in takes.items()}
    assert by_name["05_09.amc"].fps == 120.0 and by_name["05_09.amc"].skeleton.endswith("05.asf")
    assert by_name["61_02.amc"].fps == 60.0 and by_name["61_02.amc"].skeleton.endswith("61.asf")
    assert by_name["005_10.bvh"].skeleton is None and by_name["005_10.bvh"].fps is None
    assert all(c.policy == batch.default_policy() and not c.simulate for c in cases)
    assert len({c.key for c in cases}) == len(cases)
    assert len(batch.corpus_cases(shared / "data", take="*.bvh", robots=["hrp2"])) == 2 * 5 * 2


def test_cli_resumes_and_prints_the_summary(small_batch, tmp_path):
    _, rows, out = small_batch
    shutil.copy(out / "rows.csv", tmp_path / "rows.csv")
    shutil.copy(out / "rows.json", tmp_path / "rows.json")
    data = os.path.dirname(os.path.dirname(rows[0]["take"]))
    args = ["--data", data, "--robot", "hrp2", "--speed", "1.0", "--beats", "motion"]
    args += ["--take", "05_03", "--take", "05_16.amc"]
    result = CliRunner().invoke(
        batch.batch_command, [*args, "--jobs", "1", "-o", str(tmp_path / "rows.csv")]
    )
    assert result.exit_code == 0, result.output
    assert "hrp2" in result.output and "cases" in result.output
    assert batch.read_rows(tmp_path / "rows.json") == rows  # nothing re-ran


def test_summary_counts_per_robot_and_speed():
    base = dict.fromkeys(batch.COLUMNS)
    rows = [
        {**base, "robot_name": "hrp2", "speed": 1.0, "ok": True, "feasible": True,
         "max_velocity_ratio": 0.9, "n_keyposes": 4, "n_kept": 3, "seconds": 1.0},
        {**base, "robot_name": "hrp2", "speed": 1.0, "ok": False, "feasible": False,
         "error_type": "InfeasibleError", "max_velocity_ratio": 1.2, "n_keyposes": 4,
         "n_kept": 1, "seconds": 3.0},
        {**base, "robot_name": "jvrc1", "speed": 1.5, "ok": False, "error_type": "RetempoError"},
    ]  # fmt: skip
    lines = batch.summary(rows).splitlines()
    hrp2 = next(line for line in lines if line.startswith("hrp2")).split()
    assert hrp2[:5] == ["hrp2", "1", "2", "50.0", "50.0"]
    assert hrp2[5:] == ["1.200", "-", "0.500", "2.00"]
    assert lines[-1] == "errors: InfeasibleError 1, RetempoError 1"


def test_perform_columns_measure_the_live_performer(shared):
    """``perform=True`` follows the target beats, and a +-20 % ramp of them,
    and measures the performance independently: limits on a 16x grid, how
    much it dances against the offline result, the longest pose held."""
    (case,) = batch.corpus_cases(
        shared / "data",
        robots=["hrp2"],
        speeds=[1.2],
        beat_sources=["120bpm"],
        take="05_05",
        perform=True,
    )
    row = batch.run_case(case)
    assert row["ok"], row["error"]
    assert row["perform"] is True
    assert row["perform_max_position_violation_rad"] <= 1e-9
    assert row["perform_max_velocity_ratio"] <= 1 + 1e-6
    assert row["perform_rms_velocity_ratio"] >= 0.5
    assert row["perform_hold_beats"] <= max(2.0, row["perform_hold_offline_beats"])
    assert row["perform_stop"].split("; ") == ["motion ended", "motion ended"]
    # Not performing is another case (another key), with empty columns.
    plain = batch.Case(case.take, case.skeleton, case.fps, "hrp2", 1.2, "120bpm")
    assert plain.key != case.key
    row2 = batch.run_case(plain)
    assert row2["perform_stop"] is None and row2["perform"] is False


def test_longest_hold():
    t = np.linspace(0.0, 4.0, 401)
    v = np.ones((t.size, 2))
    v[(t >= 1.0) & (t <= 2.5), :] = 0.0
    assert batch.longest_hold(t, v, [1.0, 1.0]) == pytest.approx(1.5, abs=0.011)
    assert batch.longest_hold(t, np.ones((t.size, 2)), [1.0, 1.0]) == 0.0


def test_compare_columns_measure_against_the_baselines(shared):
    """``compare=True`` adds retempo's detail, range of motion and plateau
    against the better of clip and Pollard, equal to what `compare` prints,
    as another case (another key)."""
    from retempo.batch.runner import compare_summary

    (case,) = batch.corpus_cases(
        shared / "data",
        robots=["hrp2"],
        speeds=[1.5],
        beat_sources=["120bpm"],
        take="05_05",
        compare=True,
    )
    row = batch.run_case(case)
    assert row["ok"], row["error"]
    assert row["compare"] is True
    best = row["compare_detail_best_baseline"]
    assert row["compare_detail_vs_best"] == pytest.approx(row["compare_detail"] / best)
    kept = row["compare_range_kept_best_baseline"]
    assert row["compare_range_vs_best"] == pytest.approx(row["compare_range_kept"] / kept)
    assert 0.0 < row["compare_range_kept"] <= 1.5 and 0.0 < kept <= 1.5
    # retempo's output is C2 within the limits: no plateau like the clip's.
    assert row["compare_plateau_s"] < row["compare_plateau_best_baseline_s"]
    plain = batch.Case(case.take, case.skeleton, case.fps, "hrp2", 1.5, "120bpm")
    assert plain.key != case.key
    text = compare_summary([row, batch.run_case(plain)])
    assert "detail/best" in text and text.count("\n") == 3  # title, head, rule, one group
