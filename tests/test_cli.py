"""The command line: the demo runs, and bad input gives one line and status 1."""

from __future__ import annotations

import re

from click.testing import CliRunner

from retempo.cli import main


def test_demo_decomposes_the_synthetic_dance(tmp_path):
    result = CliRunner().invoke(
        main, ["demo", "--levels", "4", "--beats", "12", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    # It ends by listing every file it wrote.
    written = [f"wrote {tmp_path / f'hrp2-{s}x.{e}'}" for s in (1.2, 1.5) for e in ("npz", "json")]
    lines = result.stdout.splitlines()
    listed = [ln for ln in lines if ln.startswith("wrote ")]
    assert lines[-len(listed) :] == listed
    assert [ln for ln in listed if not ln.endswith(".png")] == written
    assert {p.name for p in tmp_path.iterdir()} == {ln.rsplit("/", 1)[1] for ln in listed}
    assert "deg worst over" in result.output
    rms = [float(m) for m in re.findall(r"1/\d+ beat\s+([\d.]+) deg", result.output)]
    assert len(rms) == 4
    assert all(a > b for a, b in zip(rms, rms[1:], strict=False)), rms
    vel = float(re.search(r"keyposes: ([\d.e+-]+)", result.output).group(1))
    assert vel < 1e-9


def test_bad_option_value_is_one_line_without_traceback():
    result = CliRunner().invoke(main, ["demo", "--levels", "0"])
    assert result.exit_code == 1
    assert "levels" in result.output and "Traceback" not in result.output


def test_plugins_lists_builtins():
    result = CliRunner().invoke(main, ["plugins"])
    assert result.exit_code == 0, result.output
    assert "retempo.builtin.beats (built-in)" in result.output


def test_inspect_and_keyposes_on_real_mocap(shared, tmp_path):
    amc, asf = shared / "data/cmu/05_09.amc", shared / "data/cmu/05.asf"
    result = CliRunner().invoke(main, ["inspect", str(amc), "--skeleton", str(asf)])
    assert result.exit_code == 0, result.output
    assert "fps:       120" in result.output and "frames:    1143" in result.output
    result = CliRunner().invoke(main, ["keyposes", str(amc), "--skeleton", str(asf)])
    assert result.exit_code == 0, result.output
    assert "keyposes (speed-minima)" in result.output
    plot = tmp_path / "fig4.png"
    other = shared / "data/cmu/05_10.amc"
    result = CliRunner().invoke(
        main, ["keyposes", str(amc), str(other), "--skeleton", str(asf), "--plot", str(plot)]
    )
    assert result.exit_code == 0, result.output
    assert "keyposes (variance-minima)" in result.output and plot.stat().st_size > 10_000
    result = CliRunner().invoke(main, ["inspect", str(amc)])
    assert result.exit_code == 1 and "skeleton" in result.output


def test_robots_lists_the_bundled_plugins():
    result = CliRunner().invoke(main, ["robots"])
    assert result.exit_code == 0, result.output
    assert "hrp2: 30 joints" in result.output
