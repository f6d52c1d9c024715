"""The command line checks every argument before any work and writes nothing
on bad input; speaks in flags; exits 2 when infeasible (scale and compare);
plots the original on the output time axis; shows progress only on a
terminal, never mixing errors into a bar; lists the files it wrote."""

from __future__ import annotations

import importlib
import inspect
import io
import json
import os
import pty
import re
import select
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import retempo
from retempo import _progress
from retempo.cli import cli_text, main
from retempo.errors import RetempoError
from retempo.examples import robot_dance


def _module(name: str):
    """The module itself (``retempo.scale`` etc. are the functions)."""
    return importlib.import_module(f"retempo.{name}")


@pytest.fixture(scope="module")
def hrp2():
    return retempo.load_robot("hrp2")


@pytest.fixture(scope="module")
def files(tmp_path_factory, hrp2):
    """A synthetic dance on HRP-2 (.npz), its beats, and a copy whose first
    upper-body joint sits beyond its upper limit (infeasible under 'error')."""
    d = tmp_path_factory.mktemp("inputs")
    traj, dance = robot_dance(hrp2, n_beats=8)
    traj.save(d / "dance.npz")
    (d / "beats.txt").write_text("\n".join(f"{t:.6f}" for t in dance.beats.times) + "\n")
    q = np.array(traj.positions)
    name = hrp2.upper_body[0]
    q[:, traj.index(name)] = hrp2.limits.subset([name]).upper[0] + 0.5
    retempo.JointTrajectory(q, traj.joint_names, times=traj.times).save(d / "bad.npz")
    (d / "m.amc").write_text("")  # checked by suffix before it is read
    return d


@pytest.fixture()
def no_work(monkeypatch):
    """Make every expensive step fail loudly: validation must come first."""

    def forbidden(*_a, **_k):
        raise AssertionError("expensive work ran before the arguments were checked")

    targets = [
        ("scaling.temporal", "scale"),
        ("scaling.compare", "compare"),
        ("retargeting", "retarget"),
        ("motion", "load_motion"),
        ("physics.rendering", "render"),
        ("scaling.baselines", "naive"),
        ("beats", "from_audio"),
        ("beats", "from_motion"),
    ]
    modules = {m: _module(m) for m, _ in targets}  # all imported before any is patched
    for module, name in targets:
        monkeypatch.setattr(modules[module], name, forbidden)
    monkeypatch.setattr(retempo.JointTrajectory, "load", classmethod(forbidden))


def _listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def _scale_args(files: Path, out: Path) -> list[str]:
    return [
        "scale",
        str(files / "dance.npz"),
        "--robot",
        "hrp2",
        "--source-beats",
        str(files / "beats.txt"),
        "-o",
        str(out / "o.npz"),
    ]


# -- 1. every argument is checked before any work, and nothing is written ---------------

BAD_SCALE_ARGS = [
    (["--speed", "0"], "--speed"),
    (["--speed", "-1"], "--speed"),
    (["--speed", "nan"], "finite"),
    (["--speed", "inf"], "finite"),
    (["--speed", "1000"], "--speed"),
    (["--speed", "fast"], "not a number"),
    (["--speed", "1.2", "--report", "{out}/r.txt"], ".json"),
    (["--speed", "1.2", "--plot", "{out}/p.jpg"], ".png"),
    (["--speed", "1.2", "--render", "{out}/v.avi"], ".mp4"),
    (["--speed", "1.2", "--plot", "{out}/same.png", "--render", "{out}/same.png"], "both write"),
    (["--speed", "1.2", "--robot", "nao"], "no robot named 'nao'"),
    (["--speed", "1.2", "--robot", "{out}/robot.sdf"], "robot file"),
    (["--speed", "1.2", "--bpm", "100"], "exactly one of --speed"),
    (["--bpm", "0"], "--bpm"),
    (["--levels", "0"], "--levels"),
    (["--speed", "1.2", "--policy", "maybe"], "--policy"),
    (["--speed", "1.2", "--source-bpm", "120"], "at most one of --source-bpm"),
    (["--speed", "1.2", "--skeleton", "{inputs}/beats.txt"], "--skeleton is only for"),
    (["--speed", "1.2", "--fps", "0"], "--fps"),
]


@pytest.mark.parametrize(("extra", "expected"), BAD_SCALE_ARGS)
def test_scale_checks_arguments_before_any_work(tmp_path, files, no_work, extra, expected):
    extra = [a.format(out=tmp_path, inputs=files) for a in extra]
    result = CliRunner().invoke(main, [*_scale_args(files, tmp_path), *extra])
    assert result.exit_code == 1, result.output
    assert expected in result.output
    assert "Traceback" not in result.output
    assert _listing(tmp_path) == set()


def test_scale_trajectory_suffix_is_checked(tmp_path, files, no_work):
    args = _scale_args(files, tmp_path)
    args[-1] = str(tmp_path / "e.txt")
    result = CliRunner().invoke(main, [*args, "--speed", "1.2"])
    assert result.exit_code == 1
    assert "e.txt" in result.output and ".npz" in result.output
    assert _listing(tmp_path) == set()


def test_missing_output_folder_is_named_without_temporary_files(tmp_path, files, no_work):
    args = _scale_args(files, tmp_path)
    args[-1] = str(tmp_path / "nonexistent" / "dir" / "e.npz")
    result = CliRunner().invoke(main, [*args, "--speed", "1.2"])
    assert result.exit_code == 1
    assert "does not exist" in result.output and "nonexistent" in result.output
    assert ".e.npz" not in result.output and ".tmp" not in result.output
    assert _listing(tmp_path) == set()


def test_unwritable_output_folder(tmp_path, files, no_work, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    # (root may write anywhere: make the folder read-only as os.access sees it)
    monkeypatch.setattr(
        os, "access", lambda p, mode: False if Path(p) == locked else real_access(p, mode)
    )
    args = _scale_args(files, tmp_path)
    args[-1] = str(locked / "e.npz")
    result = CliRunner().invoke(main, [*args, "--speed", "1.2"])
    assert result.exit_code == 1 and "not writable" in result.output
    assert _listing(tmp_path) == {"locked"}


def test_mocap_input_is_checked_before_loading(tmp_path, files, no_work):
    amc = str(files / "m.amc")
    result = CliRunner().invoke(
        main, ["scale", amc, "--robot", "hrp2", "--speed", "1.2", "-o", str(tmp_path / "o.npz")]
    )
    assert result.exit_code == 1 and "needs --skeleton" in result.output
    result = CliRunner().invoke(
        main,
        ["scale", str(files / "beats.txt"), "--robot", "hrp2", "--speed", "1.2"]
        + ["-o", str(tmp_path / "o.npz")],
    )
    assert result.exit_code == 1 and "unknown motion format" in result.output
    assert _listing(tmp_path) == set()


def test_target_tempo_out_of_range_is_refused_before_scaling(tmp_path, files, monkeypatch):
    def forbidden(*_a, **_k):
        raise AssertionError("scaled")

    monkeypatch.setattr(_module("scaling.temporal"), "scale", forbidden)
    args = _scale_args(files, tmp_path)
    args[args.index("--source-beats") : args.index("--source-beats") + 2] = ["--source-bpm", "30"]
    result = CliRunner().invoke(main, [*args, "--bpm", "600"])
    assert result.exit_code == 1, result.output
    assert "20 times as fast" in result.output
    assert _listing(tmp_path) == set()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--speed", "0"], "--speed"),
        (["--speed", "1.2", "--plot", "{out}/p.jpg"], ".png"),
        (["--speed", "1.2", "--robot", "nao"], "nao"),
        (["--speed", "1.2", "--policy", "never"], "--policy"),
    ],
)
def test_compare_checks_arguments_before_any_work(tmp_path, files, no_work, args, expected):
    base = ["compare", str(files / "dance.npz"), "--robot", "hrp2"]
    base += ["--source-beats", str(files / "beats.txt")]
    result = CliRunner().invoke(main, [*base, *[a.format(out=tmp_path) for a in args]])
    assert result.exit_code == 1, result.output
    assert expected in result.output
    assert _listing(tmp_path) == set()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["-o", "{out}/p.txt"], ".npz"),
        (["-o", "{out}/p.npz", "--render", "{out}/v.avi"], ".mp4"),
        (["-o", "{out}/p.npz", "--report", "{out}/r.yaml"], ".json"),
        (["-o", "{out}/missing/p.npz"], "does not exist"),
    ],
)
def test_perform_checks_arguments_before_any_work(tmp_path, files, no_work, args, expected):
    base = ["perform", str(files / "dance.npz"), "--robot", "hrp2"]
    base += ["--beats", str(files / "beats.txt")]
    result = CliRunner().invoke(main, [*base, *[a.format(out=tmp_path) for a in args]])
    assert result.exit_code == 1, result.output
    assert expected in result.output
    assert _listing(tmp_path) == set()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--robot", "hrp2", "-o", "{out}/v.avi"], ".mp4"),
        (["--robot", "nao", "-o", "{out}/v.gif"], "nao"),
        (["--robot", "hrp2", "-o", "{out}/v.gif", "--fps", "0"], "--fps"),
        (["--robot", "hrp2", "-o", "{out}/v.gif", "--width", "4"], "--width"),
    ],
)
def test_render_checks_arguments_before_any_work(tmp_path, files, no_work, args, expected):
    base = ["render", str(files / "dance.npz")]
    result = CliRunner().invoke(main, [*base, *[a.format(out=tmp_path) for a in args]])
    assert result.exit_code == 1, result.output
    assert expected in result.output
    assert _listing(tmp_path) == set()


def test_demo_checks_robot_and_folder_first(tmp_path, monkeypatch):
    def forbidden(*_a, **_k):
        raise AssertionError("the demo ran")

    monkeypatch.setattr(_module("examples"), "synthetic_dance", forbidden)
    result = CliRunner().invoke(main, ["demo", "--robot", "nao", "--out", str(tmp_path / "o")])
    assert result.exit_code == 1 and "no robot named 'nao'" in result.output
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = CliRunner().invoke(main, ["demo", "--out", str(blocker / "sub")])
    assert result.exit_code == 1 and "not a folder" in result.output
    assert _listing(tmp_path) == {"file"}


# -- 2. messages in the command line's spelling -----------------------------------------


def test_api_advice_is_translated_to_flags():
    msg = "no weighting ...; use policy='clamp' (keyposes out of range) or 'stretch', or looser"
    assert cli_text(msg) == (
        "no weighting ...; use --policy clamp (keyposes out of range) or --policy stretch,"
        " or looser"
    )
    assert cli_text("a.amc: an .amc motion needs skeleton= (its .asf file)") == (
        "a.amc: an .amc motion needs --skeleton (its .asf file)"
    )
    assert cli_text("x.asf: load the .amc with skeleton=x.asf") == (
        "x.asf: load the .amc with --skeleton x.asf"
    )
    assert cli_text("give exactly one of speed= and target_beats=") == (
        "give exactly one of --speed, --bpm and --beats"
    )


def test_errors_from_the_api_carry_flags(tmp_path, files):
    # Caught before loading, in flags (retempo.load_motion would say skeleton=).
    result = CliRunner().invoke(main, ["inspect", str(files / "m.amc")])
    assert result.exit_code == 1
    assert "--skeleton" in result.output and "skeleton=" not in result.output
    args = ["scale", str(files / "bad.npz"), "--robot", "hrp2", "--speed", "1.2"]
    args += ["--source-beats", str(files / "beats.txt"), "-o", str(tmp_path / "o.npz")]
    result = CliRunner().invoke(main, [*args, "--policy", "error"])
    assert result.exit_code == 2, result.output
    assert "--policy clamp" in result.output and "policy='clamp'" not in result.output


# -- 3. compare exits like scale and takes --policy -------------------------------------


def _option_default(command: str, name: str):
    cmd = main.commands[command]
    return next(p for p in cmd.params if p.name == name).default


def test_policy_defaults_follow_retempo_scale():
    default = inspect.signature(retempo.scale).parameters["policy"].default
    assert _option_default("scale", "policy") == default
    assert _option_default("compare", "policy") == default
    from retempo.scaling.compare import compare

    assert inspect.signature(compare).parameters["policy"].default == default


def test_compare_exits_2_when_retempo_is_infeasible(files):
    args = ["compare", str(files / "bad.npz"), "--robot", "hrp2", "--speed", "1.2"]
    args += ["--source-beats", str(files / "beats.txt")]
    result = CliRunner().invoke(main, [*args, "--policy", "error"])
    assert result.exit_code == 2, result.output
    assert "pollard" in result.output  # the table is still printed
    assert "retempo: infeasible:" in result.stderr
    result = CliRunner().invoke(main, [*args, "--policy", "clamp"])
    assert result.exit_code == 0, result.output


def test_compare_api_passes_the_policy_on(files, hrp2):
    from retempo.scaling.compare import compare

    bad = retempo.JointTrajectory.load(files / "bad.npz")
    beats = retempo.beats.from_file(files / "beats.txt")
    strict = compare(bad, beats, speed=1.2, robot=hrp2, policy="error")
    assert not strict.feasible and strict.infeasible and "infeasible" in strict.format()
    clamped = compare(bad, beats, speed=1.2, robot=hrp2, policy="clamp")
    assert clamped.feasible and clamped.infeasible is None
    assert clamped.rows["retempo"]["position_violation"] <= 1e-9
    with pytest.raises(RetempoError, match="policy"):
        compare(bad, beats, speed=1.2, robot=hrp2, policy="sometimes")


# -- 4. scale --plot draws the original on the output time axis -------------------------


def test_scale_plot_time_warps_the_original(tmp_path, files, hrp2, monkeypatch):
    drawn = {}

    def fake_fig8(trajectories, labels, joint, limits=None, path=None, **_):
        drawn.update(trajectories=trajectories, labels=labels, joint=joint)
        Path(path).write_bytes(b"plot")

    monkeypatch.setattr(_module("plot"), "fig8", fake_fig8)
    out = tmp_path / "o.npz"
    args = _scale_args(files, tmp_path)
    result = CliRunner().invoke(main, [*args, "--speed", "1.5", "--plot", str(tmp_path / "p.png")])
    assert result.exit_code == 0, result.output
    original, ours = drawn["trajectories"]
    assert drawn["labels"][0] == "original (time-scaled)"
    scaled = retempo.JointTrajectory.load(out)
    np.testing.assert_allclose(original.times, scaled.times)
    np.testing.assert_allclose(ours.times, scaled.times)
    source = retempo.JointTrajectory.load(files / "dance.npz")
    assert original.duration == pytest.approx(source.duration / 1.5, rel=0.1)
    beats = retempo.beats.from_file(files / "beats.txt")
    naive = retempo.baselines.naive(source, beats, speed=1.5, robot=hrp2)
    np.testing.assert_allclose(original.positions, naive.positions)


# -- 5. progress: a bar on a terminal only, errors on their own line --------------------


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture()
def quick_bars(monkeypatch):
    monkeypatch.setattr(_progress, "DELAY", 0.05)
    monkeypatch.setattr(_progress, "REFRESH", 0.02)


def test_progress_shows_long_steps_only_on_a_terminal(quick_bars):
    term = _Terminal()
    with _progress.reporting(term) as on:
        assert on
        with _progress.step("quick"):
            pass
        with _progress.step("slow one"):
            time.sleep(0.3)
        items = list(_progress.track(iter(range(5)), "counting", total=5, unit="frames"))
        with _progress.step("slow frames", total=3, unit="frames") as s:
            for _ in range(3):
                time.sleep(0.1)
                s.advance()
    assert items == list(range(5))
    text = term.getvalue()
    assert "quick" not in text
    assert "slow one: 00:00, done\n" in text
    assert "slow frames: 100%" in text and "3/3 frames" in text
    assert not _progress.active() and not _progress._open
    piped = io.StringIO()
    with _progress.reporting(piped) as on:
        assert not on
        with _progress.step("slow"):
            time.sleep(0.2)
        assert list(_progress.track([1, 2], "t")) == [1, 2]
    assert piped.getvalue() == ""


def test_a_failed_step_ends_its_line(quick_bars):
    term = _Terminal()
    with pytest.raises(RuntimeError), _progress.reporting(term):
        with _progress.step("doomed"):
            time.sleep(0.2)
            raise RuntimeError("boom")
    assert term.getvalue().endswith(", failed\n")


def test_a_suspended_track_is_closed_before_anything_else_prints(quick_bars):
    term = _Terminal()
    with _progress.reporting(term):
        frames = _progress.track(iter(range(10)), "frames", total=10)
        next(frames)
        time.sleep(0.2)
        _progress.finish()
        term.write("next line")
    assert ", failed\nnext line" in term.getvalue()


def test_render_reports_its_frames(quick_bars, hrp2, monkeypatch, tmp_path):
    pytest.importorskip("PIL")

    def frames(trajectory, robot, times, *, width, height, simulation=None):
        for _ in times:
            time.sleep(0.01)
            yield np.zeros((height, width, 3), dtype=np.uint8)

    monkeypatch.setattr(_module("physics.rendering"), "render_frames", frames)
    traj = retempo.JointTrajectory(np.zeros((21, 1)), [hrp2.upper_body[0]], rate=10.0)
    term = _Terminal()
    with _progress.reporting(term):
        retempo.render(traj, hrp2, tmp_path / "v.gif", fps=10, width=16, height=16)
    assert "rendering frames: 100%" in term.getvalue() and "21/21 frames" in term.getvalue()
    # The library alone stays quiet.
    retempo.render(traj, hrp2, tmp_path / "w.gif", fps=10, width=16, height=16)


def test_cli_bars_go_to_a_terminal_and_errors_start_a_new_line(
    tmp_path, files, quick_bars, monkeypatch
):
    scale_module = _module("scaling.temporal")
    real_scale = scale_module.scale

    def slow_scale(*args, **kwargs):
        time.sleep(0.3)
        return real_scale(*args, **kwargs)

    monkeypatch.setattr(scale_module, "scale", slow_scale)
    args = [*_scale_args(files, tmp_path), "--speed", "1.2"]
    result = CliRunner().invoke(main, args)  # stderr is not a terminal: no bar
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    monkeypatch.setattr(_progress, "_is_terminal", lambda stream: True)
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "scaling: 00:00, done\n" in result.stderr

    def failing_scale(*args, **kwargs):
        time.sleep(0.3)
        raise RetempoError("policy='stretch' ran out of beats")

    monkeypatch.setattr(scale_module, "scale", failing_scale)
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1
    assert re.search(
        r"scaling: 00:00, failed\nretempo: error: --policy stretch ran out", result.stderr
    ), repr(result.stderr)


def _run_on_terminal(args: list[str], cwd: Path) -> tuple[int, str, str]:
    """Run the CLI with stderr on a pseudo-terminal (80 x 24); quick bars."""
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    code = "import sys, retempo._progress as p; p.DELAY = 0.0; from retempo.cli import main; main()"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *args],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=slave,
        cwd=cwd,
    )
    os.close(slave)
    err = b""
    while True:
        ready, _, _ = select.select([master], [], [], 0.1)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the child closed its end
                break
            if not chunk:
                break
            err += chunk
        elif proc.poll() is not None:
            break
    out = proc.stdout.read() if proc.stdout else b""
    proc.wait()
    os.close(master)
    return proc.returncode, out.decode(), err.decode()


def test_bars_on_a_real_terminal(tmp_path, files):
    args = [*_scale_args(files, tmp_path), "--speed", "1.2"]
    code, out, err = _run_on_terminal(args, tmp_path)
    assert code == 0, err
    assert "scaling: " in err and ", done" in err
    assert out.splitlines()[-1] == f"wrote {tmp_path / 'o.npz'}"
    # Not a terminal: quiet.
    proc = subprocess.run(
        [sys.executable, "-m", "retempo.cli", *args], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0 and proc.stderr == ""


# -- 6 and 7. the files written, and the worst keypose error ----------------------------


def test_scale_lists_every_file_and_the_worst_keypose_error(tmp_path, files, monkeypatch):
    def fake_render(trajectory, robot, path, **_):
        Path(path).write_bytes(b"video")
        return Path(path)

    monkeypatch.setattr(_module("physics.rendering"), "render", fake_render)
    paths = [tmp_path / n for n in ("o.npz", "r.json", "p.png", "v.mp4")]
    args = [*_scale_args(files, tmp_path), "--speed", "1.3", "--report", str(paths[1])]
    args += ["--plot", str(paths[2]), "--render", str(paths[3])]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[-4:] == [f"wrote {p}" for p in paths]
    assert all(p.exists() for p in paths)
    err = np.array(json.loads(paths[1].read_text())["keypose_error_deg"])
    line = next(ln for ln in lines if ln.startswith("keypose error:"))
    m = re.search(r"([\d.]+) deg median, ([\d.]+) deg worst over (\d+) keyposes", line)
    assert m, line
    assert float(m.group(1)) == pytest.approx(np.median(err), abs=1e-3)
    assert float(m.group(2)) == pytest.approx(np.max(err), abs=1e-3)
    assert int(m.group(3)) == err.size


def test_infeasible_scale_lists_the_report_only(tmp_path, files):
    report = tmp_path / "r.json"
    args = ["scale", str(files / "bad.npz"), "--robot", "hrp2", "--speed", "1.2"]
    args += ["--source-beats", str(files / "beats.txt"), "-o", str(tmp_path / "o.npz")]
    result = CliRunner().invoke(main, [*args, "--report", str(report), "--policy", "error"])
    assert result.exit_code == 2
    assert result.stdout.splitlines()[-1] == f"wrote {report}"
    assert _listing(tmp_path) == {"r.json"}
