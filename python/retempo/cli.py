"""The ``retempo`` command line.

Bad input exits with status 1 and a one-line message on stderr, never a
traceback; ``--debug`` shows the traceback. Every argument is checked before
any work is done (loading, retargeting, scaling, rendering), so bad input
writes nothing. Steps that take longer than a second show a progress bar when
stderr is a terminal. A run ends by listing the files it wrote, one per line.
"""

from __future__ import annotations

import contextlib
import inspect as _inspect
import io
import math
import os
import re
import sys
from pathlib import Path
from typing import Any

import click
import numpy as np

from . import _progress
from .errors import InfeasibleError, RetempoError
from .scale import POLICIES
from .scale import scale as _scale

SPEED_RANGE = (0.1, 10.0)
"""Tempo ratios (target / source) the command line accepts."""

BPM_RANGE = (10.0, 600.0)
"""Tempi [beats/min] the command line accepts."""

FPS_RANGE = (1.0, 1000.0)
"""Frame rates [Hz] of motion files the command line accepts."""

RENDER_FPS_RANGE = (1.0, 120.0)
"""Frame rates [Hz] of rendered video."""

TRAJECTORY_SUFFIXES = (".npz", ".csv")
"""What :meth:`retempo.JointTrajectory.save` writes."""

REPORT_SUFFIXES = (".json",)
MOTION_SUFFIXES = (".amc", ".bvh")

DEFAULT_POLICY: str = _inspect.signature(_scale).parameters["policy"].default
"""The limit policy of :func:`retempo.scale`, also the default of ``--policy``."""


def _plot_suffixes() -> tuple[str, ...]:
    from .plot import FORMATS

    return tuple(FORMATS)


def _render_suffixes() -> tuple[str, ...]:
    from .render import VIDEO_SUFFIXES

    return tuple(VIDEO_SUFFIXES)


# -- messages in the command line's spelling -------------------------------------------

_CLI_SPELLING: tuple[tuple[re.Pattern[str], str], ...] = (
    # policy='clamp' (...) or 'stretch'  ->  --policy clamp (...) or --policy stretch
    (re.compile(r"\bpolicy='(\w+)'((?: \([^)]*\))?) or '(\w+)'"), r"--policy \1\2 or --policy \3"),
    (re.compile(r"\bpolicy=['\"]?(\w+)['\"]?"), r"--policy \1"),
    (re.compile(r"\bskeleton=(?=[\s(),;:]|$)"), "--skeleton"),
    (re.compile(r"\bskeleton=(?=\S)"), "--skeleton "),
    (re.compile(r"\bspeed= and target_beats="), "--speed, --bpm and --beats"),
    (re.compile(r"\b(fps|levels|speed)=(?=[\s(),;:]|$)"), r"--\1"),
    (re.compile(r"^(fps|levels|speed|bpm|policy): ", re.M), r"--\1: "),
)
"""Python-API spellings in error messages and the flags they mean here."""


def cli_text(message: str) -> str:
    """``message`` (written for the Python API) with its advice in flags:
    ``policy='clamp'`` becomes ``--policy clamp``, ``skeleton=`` ``--skeleton``."""
    for pattern, replacement in _CLI_SPELLING:
        message = pattern.sub(replacement, message)
    return message


def _fail(message: str) -> None:
    click.echo(f"retempo: error: {message}", err=True)


class _Group(click.Group):
    """Exit status 1 for every kind of bad input, usage errors included, so
    that status 2 can mean "infeasible" for the commands that scale motion."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except click.UsageError as exc:
            exc.show()
            sys.exit(1)
        except click.ClickException as exc:
            exc.show()
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("Aborted!", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            with _progress.reporting():
                return super().invoke(ctx)
        except (RetempoError, OSError) as exc:
            if ctx.params.get("debug"):
                raise
            _fail(cli_text(str(exc)))
            ctx.exit(1)


# -- argument checks (all before any work) ----------------------------------------------


class _Number(click.ParamType):
    """A finite number in ``[low, high]`` (``(low, high]`` with ``low_open``)."""

    name = "number"

    def __init__(self, low: float, high: float, *, low_open: bool = False, unit: str = ""):
        self.low, self.high, self.low_open, self.unit = low, high, low_open, unit

    def _interval(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]{unit}"

    def convert(self, value: Any, param: Any, ctx: Any) -> float:
        if isinstance(value, float) and math.isfinite(value) and self._inside(value):
            return value
        try:
            v = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(v):
            self.fail(f"must be a finite number, got {value!r}", param, ctx)
        if not self._inside(v):
            self.fail(f"must be in {self._interval()}, got {value!r}", param, ctx)
        return v

    def _inside(self, v: float) -> bool:
        above = v > self.low if self.low_open else v >= self.low
        return above and v <= self.high


def _either(items: Any) -> str:
    """``a``, ``a or b``, ``a, b or c``."""
    items = list(items)
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"


def _folder_problem(folder: Path) -> str | None:
    """Why files cannot be written into ``folder``, or None."""
    if not folder.exists():
        return f"folder {str(folder)!r} does not exist"
    if not folder.is_dir():
        return f"{str(folder)!r} is not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"folder {str(folder)!r} is not writable"
    return None


class _OutputFile(click.ParamType):
    """A file to write: one of ``suffixes``, in an existing writable folder."""

    name = "file"

    def __init__(self, suffixes: Any, what: str) -> None:
        self._suffixes = suffixes
        self.what = what

    @property
    def suffixes(self) -> tuple[str, ...]:
        s = self._suffixes() if callable(self._suffixes) else self._suffixes
        return tuple(s)

    def convert(self, value: Any, param: Any, ctx: Any) -> str:
        path = Path(os.fspath(value))
        suffix = path.suffix.lower()
        allowed = self.suffixes
        if suffix not in allowed:
            got = f"{suffix!r}" if suffix else "no suffix"
            self.fail(f"{value}: {self.what} must be {_either(allowed)}, not {got}", param, ctx)
        if path.is_dir():
            self.fail(f"{value}: is a folder", param, ctx)
        problem = _folder_problem(path.parent if str(path.parent) else Path("."))
        if problem:
            self.fail(f"{value}: {problem}", param, ctx)
        return os.fspath(value)


class _OutputFolder(click.ParamType):
    """A folder to write into; created (with its parents) if missing."""

    name = "folder"

    def convert(self, value: Any, param: Any, ctx: Any) -> str:
        path = Path(os.fspath(value))
        if path.exists() and not path.is_dir():
            self.fail(f"{value}: is not a folder", param, ctx)
        existing = path
        while not existing.exists() and existing != existing.parent:
            existing = existing.parent
        problem = _folder_problem(existing if str(existing) else Path("."))
        if problem:
            self.fail(f"{value}: {problem}", param, ctx)
        return os.fspath(value)


class _RobotName(click.ParamType):
    """An installed robot's name (checked in the plugin registry, nothing is
    loaded) or a robot file (.urdf, MJCF .xml) that exists."""

    name = "robot"

    def __init__(self, allow_empty: bool = False) -> None:
        self.allow_empty = allow_empty

    def convert(self, value: Any, param: Any, ctx: Any) -> str:
        from . import plugins
        from .robots import looks_like_path

        name = os.fspath(value)
        if name == "" and self.allow_empty:
            return name
        if looks_like_path(name):
            path = Path(name)
            # The file types are those the installed loader plugins handle.
            loaders = sorted(plugins.get("robot_loaders"))
            if path.suffix.lower() not in loaders:
                self.fail(f"{name}: unknown robot file type (use {', '.join(loaders)})", param, ctx)
            if not path.is_file():
                self.fail(f"{name}: robot file not found", param, ctx)
            return name
        try:
            plugins.lookup("robots", name)
        except RetempoError as exc:
            self.fail(str(exc), param, ctx)
        return name


def _check_motion(path: str, skeleton: str | None, fps: float | None) -> None:
    """The motion argument names a trajectory (.npz/.csv) or mocap (.amc with
    --skeleton, .bvh) file and the mocap options fit it."""
    suffix = Path(path).suffix.lower()
    if suffix in TRAJECTORY_SUFFIXES:
        for flag, given in (("--skeleton", skeleton), ("--fps", fps)):
            if given is not None:
                raise RetempoError(f"{path}: {flag} is only for motion capture (.amc, .bvh)")
        return
    if suffix == ".amc":
        if skeleton is None:
            raise RetempoError(f"{path}: an .amc motion needs --skeleton (its .asf file)")
    elif suffix == ".bvh":
        if skeleton is not None:
            raise RetempoError(f"{path}: --skeleton is only for .amc files (a .bvh has its own)")
    elif suffix == ".asf":
        raise RetempoError(f"{path}: an .asf file is a skeleton; give the .amc with --skeleton")
    else:
        known = ", ".join(TRAJECTORY_SUFFIXES + MOTION_SUFFIXES)
        raise RetempoError(f"{path}: unknown motion format {suffix!r} (expected {known})")
    if skeleton is not None and Path(skeleton).suffix.lower() != ".asf":
        raise RetempoError(f"--skeleton {skeleton}: expected an .asf file")


def _check_mocap(paths: Any, skeleton: str | None, fps: float | None) -> None:
    """Each of ``paths`` is a motion capture file (see :func:`_check_motion`)."""
    for path in paths:
        if Path(path).suffix.lower() in TRAJECTORY_SUFFIXES:
            raise RetempoError(f"{path}: expected motion capture ({', '.join(MOTION_SUFFIXES)})")
        _check_motion(path, skeleton, fps)


def _check_outputs(**paths: str | None) -> None:
    """No two outputs are the same file; plotting and rendering can run."""
    given = {flag: p for flag, p in paths.items() if p is not None}
    seen: dict[str, str] = {}
    for flag, p in given.items():
        key = os.path.realpath(p)
        if key in seen:
            raise RetempoError(f"--{seen[key]} and --{flag} both write {p}")
        seen[key] = flag
    if given.get("plot"):
        from .plot import figure_class

        figure_class()  # matplotlib is installed
    render_path = given.get("render")
    if render_path:
        import importlib.util

        suffix = Path(render_path).suffix.lower()
        needs = [("mujoco", "mujoco")]
        needs.append(
            ("imageio_ffmpeg", "imageio-ffmpeg") if suffix == ".mp4" else ("PIL", "pillow")
        )
        for module, package in needs:
            if importlib.util.find_spec(module) is None:
                raise RetempoError(
                    f"--render {render_path}: needs {package} (pip install 'retempo[render]')"
                )


def _check_renderable(robot: Any, render_path: str | None) -> None:
    if render_path and not robot.has_model:
        raise RetempoError(f"--render: robot {robot.name!r} has no MuJoCo model to render")


def _beats_spec(
    bpm: float | None, beats_file: str | None, bpm_flag: str, beats_flag: str
) -> tuple[float | None, Any]:
    """(bpm, parsed beat file) after checking that at most one is given."""
    from . import beats as beat_sources

    if bpm is not None and beats_file is not None:
        raise RetempoError(f"give at most one of {bpm_flag} and {beats_flag}")
    return bpm, None if beats_file is None else beat_sources.from_file(beats_file)


def _check_speed_ratio(source: Any, target: Any) -> None:
    """The target grid's mean tempo is within :data:`SPEED_RANGE` of the source's."""
    ratio = float(target.bpm()) / float(source.bpm())
    lo, hi = SPEED_RANGE
    if not lo <= ratio <= hi:
        raise RetempoError(
            f"the target beats are {ratio:.3g} times as fast as the source's "
            f"({float(source.bpm()):.4g} BPM); retempo plays within {lo:g}x to {hi:g}x"
        )


class _Written:
    """The files a run wrote, listed at its end (also when it fails later)."""

    def __init__(self) -> None:
        self.paths: list[str] = []

    def add(self, path: Any) -> None:
        self.paths.append(os.fspath(path))

    def echo(self) -> None:
        _progress.finish()  # no bar left open on the line the list starts on
        for p in self.paths:
            click.echo(f"wrote {p}")


def summary_text(report: Any) -> str:
    """``report.summary()`` with the worst keypose error beside the median."""
    text = report.summary()
    err = np.asarray(report.keypose_error, dtype=float)
    if err.size == 0:
        return text
    lines = text.split("\n")
    for i, line in enumerate(lines):
        if line.startswith("keypose error:") and not re.search(r"worst|max", line):
            lines[i] = (
                f"keypose error: {np.degrees(np.median(err)):.3f} deg median, "
                f"{np.degrees(np.max(err)):.3f} deg worst over {err.size} keyposes"
            )
    return "\n".join(lines)


# -- commands ---------------------------------------------------------------------------


@click.group(cls=_Group)
@click.option("--debug", is_flag=True, help="Show tracebacks.")
@click.version_option(package_name="retempo")
def main(debug: bool) -> None:
    """Make humanoid robots dance to music at any tempo, inside their joint limits."""


policy_option = click.option(
    "--policy",
    type=click.Choice(list(POLICIES)),
    default=DEFAULT_POLICY,
    show_default=True,
    help="When the limits cannot be met: fail (error), clamp the keyposes into range, "
    "or stretch the beats.",
)


@main.command()
@click.option("--levels", default=5, show_default=True, type=click.IntRange(1, 10))
@click.option(
    "--joints", default=8, show_default=True, type=click.IntRange(1, 100), help="Joints to dance."
)
@click.option(
    "--beats",
    "n_beats",
    default=32,
    show_default=True,
    type=click.IntRange(8, 1024),
    help="Beats to dance.",
)
@click.option(
    "--robot",
    "robot_name",
    default="hrp2",
    show_default=True,
    type=_RobotName(allow_empty=True),
    help="Robot to scale the dance for ('' to skip scaling).",
)
@click.option(
    "--perform",
    is_flag=True,
    help="Also follow a synthetic accelerating drum track live (100 -> 130 BPM).",
)
@click.option(
    "--out",
    "out_dir",
    default="out",
    show_default=True,
    type=_OutputFolder(),
    help="Where trajectories, reports and plots go.",
)
def demo(
    levels: int, joints: int, n_beats: int, robot_name: str, perform: bool, out_dir: str
) -> None:
    """The main job on the built-in synthetic dance: decompose it into
    hierarchical B-spline layers, then play it on a robot 1.2x and 1.5x faster
    within the joint limits, against the baselines."""
    from .bspline import fit_hierarchy
    from .examples import synthetic_dance

    if perform:
        import importlib.util

        for module, package in (("librosa", "librosa"), ("soundfile", "soundfile")):
            if importlib.util.find_spec(module) is None:
                raise RetempoError(f"--perform: needs {package} (pip install 'retempo[audio]')")
    dance = synthetic_dance(n_joints=joints, n_beats=n_beats)
    u = dance.beats.to_beats(dance.times)
    click.echo(
        f"synthetic dance: {len(dance.joint_names)} joints, {dance.times.size} frames at "
        f"{dance.fps:g} fps, {dance.beats.n_beats} beats, "
        f"{len(dance.keypose_beats)} keyposes (zero velocity)"
    )
    hier = fit_hierarchy(u, dance.positions, levels=levels, zero_velocity_at=dance.keypose_beats)
    signal = np.sqrt(np.mean(dance.positions**2))
    click.echo(f"signal RMS {np.degrees(signal):.3f} deg; knots on the beats, layer k every 2^-k")
    click.echo(f"{'layers':>6} {'knot spacing':>13} {'RMS residual':>14} {'max residual':>14}")
    acc = np.zeros_like(dance.positions)
    for k, layer in enumerate(hier.layers):
        acc += layer(u)
        r = dance.positions - acc
        click.echo(
            f"{k + 1:>6} {f'1/{2**k} beat':>13} {np.degrees(np.sqrt(np.mean(r**2))):>10.4f} deg"
            f" {np.degrees(np.abs(r).max()):>10.4f} deg"
        )
    vel = hier(dance.keypose_beats, nu=1)
    click.echo(f"max |velocity| at keyposes: {np.abs(vel).max():.2e} rad/beat")
    written = _Written()
    try:
        if robot_name:
            _demo_scale(robot_name, n_beats, levels, out_dir, written)
        if perform:
            from .examples import demo_perform

            click.echo("")
            # Its summary is printed after the bar, not onto it.
            said = io.StringIO()
            with _progress.step("performing"), contextlib.redirect_stdout(said):
                demo_perform(out_dir)
            click.echo(said.getvalue(), nl=False)
            for name in ("perform.wav", "perform.npz", "perform.json"):
                written.add(Path(out_dir) / name)
    finally:
        if written.paths:
            click.echo("")
        written.echo()


def _demo_scale(robot_name: str, n_beats: int, levels: int, out_dir: str, written: _Written):
    from .compare import compare
    from .examples import robot_dance
    from .robots import load_robot
    from .scale import scale

    robot = load_robot(robot_name)
    traj, dance = robot_dance(robot, n_beats=n_beats)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    click.echo(
        f"\n{robot.name}: the dance on {traj.n_joints} upper-body joints, limits from the "
        f"{robot.default_limit_policy!r} policy, output at {robot.control_rate:g} Hz"
    )
    for speed in (1.2, 1.5):
        with _progress.step(f"scaling {speed:g}x"):
            result = scale(
                traj,
                dance.beats,
                speed=speed,
                robot=robot,
                levels=levels,
                keyposes=dance.keypose_beats,
            )
        stem = str(out / f"{robot.name}-{speed:g}x")
        result.trajectory.save(stem + ".npz")
        written.add(stem + ".npz")
        result.report.save(stem + ".json")
        written.add(stem + ".json")
        click.echo(f"\n{speed:g}x faster -> {stem}.npz, {stem}.json")
        click.echo("  " + summary_text(result.report).replace("\n", "\n  "))
        with _progress.step(f"comparing {speed:g}x"):
            table = compare(
                traj, dance.beats, speed=speed, robot=robot, keyposes=dance.keypose_beats
            )
        click.echo("  " + table.format().replace("\n", "\n  "))
        try:
            _fig8_against_baselines(table, robot, stem + ".png")
            written.add(stem + ".png")
            click.echo(f"  plot: {stem}.png")
        except RetempoError as exc:  # matplotlib is optional
            click.echo(f"  no plot: {exc}")


@main.command("plugins")
def plugins_cmd() -> None:
    """List installed plugins and what each provides."""
    from . import plugins

    for info in plugins.plugins():
        kind = "built-in" if info.builtin else "plugin"
        provides = "; ".join(f"{k}: {', '.join(v)}" for k, v in sorted(info.provides.items()))
        line = f"{info.name} ({kind})" + (f": {provides}" if provides else "")
        click.echo(line)
        if info.error:
            click.echo(f"  BROKEN: {info.error}")


def _load(path: str, skeleton: str | None, fps: float | None = None) -> Any:
    from .motion import load_motion

    return load_motion(path, skeleton=skeleton, fps=fps)


skeleton_option = click.option(
    "--skeleton", type=click.Path(exists=True, dir_okay=False), help="The .asf of an .amc motion."
)
fps_option = click.option(
    "--fps",
    type=_Number(*FPS_RANGE, unit="Hz"),
    help="Frame rate [Hz] (AMC files do not store it).",
)
motion_argument = click.argument("motion", type=click.Path(exists=True, dir_okay=False))


@main.command()
@motion_argument
@skeleton_option
@fps_option
def inspect(motion: str, skeleton: str | None, fps: float | None) -> None:
    """Summarise a motion capture file."""
    _check_mocap([motion], skeleton, fps)
    m = _load(motion, skeleton, fps)
    click.echo(f"{motion}")
    click.echo(f"  fps:       {m.fps:g}")
    click.echo(f"  frames:    {m.n_frames}")
    click.echo(f"  duration:  {m.duration:.3f} s")
    click.echo(f"  joints:    {len(m.joint_names)} ({', '.join(m.joint_names[:6])}, ...)")
    pos = m.positions()
    height = float(np.ptp(pos[0], axis=0).max())
    click.echo(f"  extent:    {height:.3f} m (largest side of the first frame's bounding box)")


plot_type = _OutputFile(_plot_suffixes, "a plot")


@main.command()
@click.argument("motions", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@skeleton_option
@fps_option
@click.option("--method", help="Detector (see `retempo keyposes --list`); default by input.")
@click.option(
    "--bpm", type=_Number(*BPM_RANGE), help="Fixed tempo of the takes [beats/min]; else estimated."
)
@click.option("--plot", "plot_path", type=plot_type, help="Draw Fig. 4 here.")
def keyposes(
    motions: tuple[str, ...],
    skeleton: str | None,
    fps: float | None,
    method: str | None,
    bpm: float | None,
    plot_path: str | None,
) -> None:
    """Detect keyposes (stop poses) in one take, or common ones across takes."""
    from . import beats as beat_sources
    from . import keyposes as kp
    from . import plugins

    if plot_path and len(motions) < 2:
        raise RetempoError("--plot draws Fig. 4 (variance across takes): give two or more takes")
    _check_mocap(motions, skeleton, fps)
    if method is not None:
        plugins.lookup("keypose_detectors", method)
    _check_outputs(plot=plot_path)
    loaded = []
    with _progress.step("loading"):
        for p in motions:
            loaded.append(_load(p, skeleton, fps))
    grids = [
        beat_sources.from_bpm(bpm, start=m.frame_times[0], duration=m.duration)
        if bpm
        else beat_sources.from_motion(m)
        for m in loaded
    ]
    with _progress.step("detecting keyposes"):
        if len(loaded) == 1 and method != "variance-minima":
            data: Any = loaded[0]
            found = kp.detect(data, method=method or "speed-minima", beats=grids[0])
        else:
            data = [(m.log_angles(), m.frame_times, g) for m, g in zip(loaded, grids, strict=True)]
            found = kp.detect(data, method=method or "variance-minima", beats=grids[0])
    click.echo(f"{len(found.times)} keyposes ({found.method}) in {motions[0]}:")
    for i, t in enumerate(found.times):
        beat = "" if found.beats is None else f"  beat {found.beats[i]:8.3f}"
        click.echo(f"  {t:9.3f} s{beat}")
    if plot_path:
        from .plot import fig4

        with _progress.step("plotting"):
            fig4(data, keyposes=found, path=plot_path)
        click.echo(f"wrote {plot_path}")


@main.command("robots")
def robots_cmd() -> None:
    """List installed robots with their joints and control rate."""
    from .robots import load_robot, robots

    for name in robots():
        try:
            info = load_robot(name).summary()
        except RetempoError as exc:
            click.echo(f"{name}: BROKEN: {exc}")
            continue
        click.echo(
            f"{name}: {info['joints']} joints ({info['upper_body']} upper body), "
            f"{info['control_rate']:g} Hz, limits policy {info['default_limit_policy']!r}"
        )


trajectory_type = _OutputFile(TRAJECTORY_SUFFIXES, "the trajectory")
report_type = _OutputFile(REPORT_SUFFIXES, "the report")
render_type = _OutputFile(_render_suffixes, "the rendering")
robot_option = click.option(
    "--robot",
    "robot_name",
    required=True,
    type=_RobotName(),
    help="Robot name (see `retempo robots`) or URDF/MJCF path.",
)


@main.command("render")
@click.argument("trajectory", type=click.Path(exists=True, dir_okay=False))
@robot_option
@click.option("-o", "--output", required=True, type=render_type, help="Video, GIF or PNG sheet.")
@click.option("--fps", default=30.0, show_default=True, type=_Number(*RENDER_FPS_RANGE))
@click.option("--width", default=640, show_default=True, type=click.IntRange(16, 8192))
@click.option("--height", default=480, show_default=True, type=click.IntRange(16, 8192))
def render_cmd(
    trajectory: str, robot_name: str, output: str, fps: float, width: int, height: int
) -> None:
    """Render a joint trajectory (.npz/.csv) on a robot to .mp4, .gif or .png."""
    from .render import render
    from .robots import load_robot
    from .trajectory import JointTrajectory

    if Path(trajectory).suffix.lower() not in TRAJECTORY_SUFFIXES:
        raise RetempoError(
            f"{trajectory}: expected a trajectory ({', '.join(TRAJECTORY_SUFFIXES)})"
        )
    _check_outputs(render=output)
    robot = load_robot(robot_name)
    _check_renderable(robot, output)
    traj = JointTrajectory.load(trajectory)
    render(traj, robot, output, fps=fps, width=width, height=height)
    click.echo(f"wrote {output}")


def _source_trajectory(path: str, skeleton: str | None, fps: float | None, robot: Any) -> Any:
    """A joint trajectory from a trajectory file, or retargeted from mocap."""
    from .trajectory import JointTrajectory

    if Path(path).suffix.lower() in TRAJECTORY_SUFFIXES:
        return JointTrajectory.load(path), None
    from .retarget import retarget

    with _progress.step("loading motion"):
        motion = _load(path, skeleton, fps)
    with _progress.step("retargeting"):
        return retarget(motion, robot), motion


def _source_beats(
    traj: Any, motion: Any, source_bpm: float | None, source_beats: Any, beats_from: Any = None
) -> Any:
    """The source beat grid: ``source_beats`` (a BeatGrid or a beat file), a
    constant ``source_bpm``, or from the motion by the beat source
    ``beats_from`` (default ``motion``, the kinematic estimate)."""
    from . import beats as beat_sources

    if sum(x is not None for x in (source_bpm, source_beats, beats_from)) > 1:
        raise RetempoError("give at most one of --source-bpm, --source-beats and --beats-from")
    if beats_from is not None:
        with _progress.step(f"beats from {beats_from}"):
            return beat_sources.load(beats_from, motion if motion is not None else traj)
    if isinstance(source_beats, beat_sources.BeatGrid):
        return source_beats
    if source_beats is not None:
        return beat_sources.from_file(source_beats)
    t = traj.times
    if source_bpm is not None:
        return beat_sources.from_bpm(source_bpm, start=float(t[0]), duration=float(t[-1] - t[0]))
    with _progress.step("estimating beats"):
        return beat_sources.from_motion(motion if motion is not None else traj)


def _target_spec(speed: float | None, bpm: float | None, beats_file: str | None) -> Any:
    """Check that exactly one target is given; parse a beat file now."""
    from . import beats as beat_sources

    given = [x is not None for x in (speed, bpm, beats_file)]
    if sum(given) != 1:
        raise RetempoError("give exactly one of --speed, --bpm and --beats")
    if beats_file is not None:
        return {"target_beats": beat_sources.from_file(beats_file)}
    return {"speed": speed, "bpm": bpm}


def _target(source: Any, spec: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments of :func:`retempo.scale` for the target ``spec``
    (from :func:`_target_spec`), whose tempo must be within :data:`SPEED_RANGE`."""
    from . import beats as beat_sources

    if "target_beats" in spec:
        _check_speed_ratio(source, spec["target_beats"])
        return {"target_beats": spec["target_beats"]}
    if spec["speed"] is not None:
        return {"speed": spec["speed"]}
    grid = beat_sources.from_bpm(spec["bpm"], start=float(source.times[0]), count=source.n_beats)
    _check_speed_ratio(source, grid)
    return {"target_beats": grid}


scale_options = [
    motion_argument,
    skeleton_option,
    fps_option,
    robot_option,
    click.option(
        "--speed",
        type=_Number(*SPEED_RANGE),
        help=f"Play this many times faster ({SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g}).",
    ),
    click.option("--bpm", type=_Number(*BPM_RANGE), help="Target tempo [beats/min]."),
    click.option(
        "--beats",
        "beats_file",
        type=click.Path(exists=True, dir_okay=False),
        help="Target beat times file.",
    ),
    click.option(
        "--source-bpm", type=_Number(*BPM_RANGE), help="Tempo of the source motion [beats/min]."
    ),
    click.option(
        "--source-beats",
        type=click.Path(exists=True, dir_okay=False),
        help="Beat times of the source motion; default estimated from the motion.",
    ),
]


def _with_scale_options(f: Any) -> Any:
    for option in reversed(scale_options):
        f = option(f)
    return f


def _prepare(
    motion: str,
    skeleton: str | None,
    fps: float | None,
    robot_name: str,
    speed: float | None,
    bpm: float | None,
    beats_file: str | None,
    source_bpm: float | None,
    source_beats: str | None,
    render_path: str | None = None,
    beats_from: str | None = None,
) -> tuple[Any, Any, Any, dict[str, Any]]:
    """Check the input arguments (cheaply), then load: (robot, source
    trajectory, source beats, target keyword arguments)."""
    from .robots import load_robot

    _check_motion(motion, skeleton, fps)
    if beats_from is not None:
        _check_registered("beat_sources", beats_from, "--beats-from")
    spec = _target_spec(speed, bpm, beats_file)
    source_bpm, source_grid = _beats_spec(
        source_bpm, source_beats, "--source-bpm", "--source-beats"
    )
    robot = load_robot(robot_name)
    _check_renderable(robot, render_path)
    traj, mocap = _source_trajectory(motion, skeleton, fps, robot)
    source = _source_beats(traj, mocap, source_bpm, source_grid, beats_from)
    return robot, traj, source, _target(source, spec)


def _check_registered(kind: str, name: str, flag: str) -> None:
    """A plugin name given on the command line must name an installed one."""
    from . import plugins

    known = plugins.get(kind)
    if name not in known:
        raise RetempoError(
            f"{flag}: no {name!r} is installed (installed: {', '.join(sorted(known))})"
        )


plugin_options = [
    click.option(
        "--limit-policy",
        metavar="NAME",
        help="Limit policy that gives the robot's limits (see `retempo plugins`); "
        "default the robot's own.",
    ),
    click.option(
        "--keyposes",
        "keypose_detector",
        metavar="DETECTOR",
        help="Keypose detector (see `retempo plugins`); default speed-minima.",
    ),
    click.option(
        "--beats-from",
        metavar="SOURCE",
        help="Beat source that estimates the source beats from the motion "
        "(see `retempo plugins`); default motion.",
    ),
]


def _with_plugin_options(f: Any) -> Any:
    for option in reversed(plugin_options):
        f = option(f)
    return f


@main.command("scale")
@_with_scale_options
@click.option(
    "-o",
    "--output",
    required=True,
    type=trajectory_type,
    help="Output trajectory (.npz or .csv).",
)
@click.option("--report", "report_path", type=report_type, help="JSON report.")
@click.option(
    "--plot",
    "plot_path",
    type=plot_type,
    help="Fig. 8-style angle/velocity plot of the most limited joint (.png, .pdf, .svg).",
)
@click.option(
    "--render",
    "render_path",
    type=render_type,
    help="Video (.mp4/.gif) or contact sheet (.png) of the robot.",
)
@policy_option
@click.option("--levels", default=5, show_default=True, type=click.IntRange(1, 10))
@_with_plugin_options
def scale_cmd(
    motion: str,
    skeleton: str | None,
    fps: float | None,
    robot_name: str,
    speed: float | None,
    bpm: float | None,
    beats_file: str | None,
    source_bpm: float | None,
    source_beats: str | None,
    output: str,
    report_path: str | None,
    plot_path: str | None,
    render_path: str | None,
    policy: str,
    levels: int,
    limit_policy: str | None,
    keypose_detector: str | None,
    beats_from: str | None,
) -> None:
    """Play MOTION on ROBOT at a new tempo within its joint limits.

    Exit status: 0 on success, 2 when the limits cannot be met (the report is
    still written, the trajectory is not), 1 on bad input.
    """
    from .scale import scale

    _check_outputs(output=output, report=report_path, plot=plot_path, render=render_path)
    if limit_policy is not None:
        _check_registered("limit_policies", limit_policy, "--limit-policy")
    if keypose_detector is not None:
        _check_registered("keypose_detectors", keypose_detector, "--keyposes")
    robot, traj, source, target = _prepare(
        motion,
        skeleton,
        fps,
        robot_name,
        speed,
        bpm,
        beats_file,
        source_bpm,
        source_beats,
        render_path,
        beats_from,
    )
    written = _Written()
    return_code = 0
    try:
        with _progress.step("scaling"):
            try:
                result = scale(
                    traj,
                    source,
                    robot=robot,
                    levels=levels,
                    policy=policy,
                    limit_policy=limit_policy,
                    keypose_detector=keypose_detector,
                    **target,
                )
                infeasible: str | None = None
            except InfeasibleError as exc:
                if exc.result is None:
                    raise
                result, infeasible = exc.result, str(exc)
        if infeasible is None and not result.report.feasible:
            infeasible = "the limits are not met (see above)"
        if infeasible is None:
            result.trajectory.save(output)
            written.add(output)
        if report_path:
            result.report.save(report_path)
            written.add(report_path)
        click.echo(summary_text(result.report))
        if infeasible is not None:
            _print_infeasible(infeasible)
            return_code = 2
        else:
            if plot_path:
                with _progress.step("plotting"):
                    _fig8_original_and_result(traj, source, target, robot, result, plot_path)
                written.add(plot_path)
            if render_path:
                from .render import render

                render(result.trajectory, robot, render_path)
                written.add(render_path)
    finally:
        written.echo()
    if return_code:
        sys.exit(return_code)


def _print_infeasible(message: str) -> None:
    click.echo(f"retempo: infeasible: {cli_text(message)}", err=True)


def _most_limited(naive: Any, joints: Any, limits: Any) -> str:
    """The joint whose time-scaled original goes furthest beyond its velocity limit."""
    cols = [naive.index(n) for n in joints]
    q = naive.positions[:, cols]
    v = np.abs(np.diff(q, axis=0)) / np.diff(naive.times)[:, None]
    return str(joints[int(np.argmax(v.max(axis=0) / limits.velocity))])


def _fig8(series: list[tuple[Any, str]], joint: str, limits: Any, path: str) -> None:
    """Fig. 8 of ``series`` ((trajectory, label) pairs on the output time axis)."""
    from .plot import fig8

    fig8([t for t, _ in series], [label for _, label in series], joint, limits=limits, path=path)


def _fig8_against_baselines(table: Any, robot: Any, path: str) -> None:
    """``compare --plot``: the time-scaled original, retempo and Pollard et al."""
    _fig8(
        [
            (table.trajectories["naive"], "original (time-scaled)"),
            (table.trajectories["retempo"], "retempo"),
            (table.trajectories["pollard"], "Pollard et al."),
        ],
        table.most_limited_joint,
        robot.limits.subset(table.joints),
        path,
    )


def _fig8_original_and_result(
    traj: Any, source: Any, target: dict[str, Any], robot: Any, result: Any, path: str
) -> None:
    """``scale --plot``: the original time-warped onto the target beats (as in
    ``compare --plot``) and the result, on the output time axis."""
    from .baselines import naive

    original = naive(traj, source, robot=robot, **target)
    lim = robot.limits.subset(result.scaled_joints)
    same_tempo = target.get("speed") == 1.0
    _fig8(
        [
            (original, "original" if same_tempo else "original (time-scaled)"),
            (result.trajectory, "retempo"),
        ],
        _most_limited(original, result.scaled_joints, lim),
        lim,
        path,
    )


@main.command("compare")
@_with_scale_options
@click.option(
    "--plot",
    "plot_path",
    type=plot_type,
    help="Fig. 8-style plot of ours against the baselines (.png, .pdf, .svg).",
)
@policy_option
def compare_cmd(
    motion: str,
    skeleton: str | None,
    fps: float | None,
    robot_name: str,
    speed: float | None,
    bpm: float | None,
    beats_file: str | None,
    source_bpm: float | None,
    source_beats: str | None,
    plot_path: str | None,
    policy: str,
) -> None:
    """Compare retempo's scaling with the naive, clip and Pollard baselines.

    Exit status: 0 on success, 2 when retempo cannot meet the limits (the
    table is still printed), 1 on bad input.
    """
    from .compare import compare

    _check_outputs(plot=plot_path)
    robot, traj, source, target = _prepare(
        motion, skeleton, fps, robot_name, speed, bpm, beats_file, source_bpm, source_beats
    )
    written = _Written()
    try:
        with _progress.step("comparing"):
            table = compare(traj, source, robot=robot, policy=policy, **target)
        click.echo(table.format())
        if plot_path:
            with _progress.step("plotting"):
                _fig8_against_baselines(table, robot, plot_path)
            written.add(plot_path)
    finally:
        written.echo()
    if not table.feasible:
        _print_infeasible(table.infeasible or "retempo cannot meet the limits")
        sys.exit(2)


@main.command("perform")
@motion_argument
@skeleton_option
@fps_option
@robot_option
@click.option("--audio", type=click.Path(exists=True, dir_okay=False), help="Song to follow.")
@click.option(
    "--beats",
    "beats_file",
    type=click.Path(exists=True, dir_okay=False),
    help="Heard beat times file (instead of --audio).",
)
@click.option(
    "--source-bpm", type=_Number(*BPM_RANGE), help="Tempo of the source motion [beats/min]."
)
@click.option(
    "--source-beats",
    type=click.Path(exists=True, dir_okay=False),
    help="Beat times of the source motion; default estimated from the motion.",
)
@click.option("-o", "--output", required=True, type=trajectory_type, help="Commanded trajectory.")
@click.option("--report", "report_path", type=report_type, help="JSON report.")
@click.option("--render", "render_path", type=render_type, help="Video (.mp4 has the song).")
@click.option("--loop", is_flag=True, help="Repeat the take (C2 join) to fill a longer song.")
def perform_cmd(
    motion: str,
    skeleton: str | None,
    fps: float | None,
    robot_name: str,
    audio: str | None,
    beats_file: str | None,
    source_bpm: float | None,
    source_beats: str | None,
    output: str,
    report_path: str | None,
    render_path: str | None,
    loop: bool,
) -> None:
    """Follow live beats (from a song or a beat file) with MOTION on ROBOT,
    re-planning at every beat within the joint limits."""
    from . import beats as beat_sources
    from ._io import write_json
    from .perform import Performer, performance_report
    from .robots import load_robot
    from .trajectory import JointTrajectory

    if (audio is None) == (beats_file is None):
        raise RetempoError("give exactly one of --audio and --beats")
    _check_motion(motion, skeleton, fps)
    _check_outputs(output=output, report=report_path, render=render_path)
    source_bpm, source_grid = _beats_spec(
        source_bpm, source_beats, "--source-bpm", "--source-beats"
    )
    robot = load_robot(robot_name)
    _check_renderable(robot, render_path)
    # The beats first: a bad audio file fails before any other work.
    if audio is not None:
        with _progress.step("tracking beats"):
            heard = beat_sources.from_audio(audio)
    else:
        heard = beat_sources.from_file(beats_file)  # type: ignore[arg-type]
    traj, mocap = _source_trajectory(motion, skeleton, fps, robot)
    source = _source_beats(traj, mocap, source_bpm, source_grid)
    performer = Performer(traj, source, robot=robot, loop=loop)
    beat_times = np.asarray(heard.times, dtype=float)
    times, rows = [], []
    with _progress.step("performing", total=beat_times.size, unit="beats") as bar:
        reached = 0
        for t, q in performer.stream(beat_times):
            times.append(t)
            rows.append(q)
            now = int(np.searchsorted(beat_times, t, side="right"))
            if now > reached:
                bar.advance(now - reached)
                reached = now
    out = JointTrajectory(np.stack(rows), performer.joint_names, times=np.array(times))
    written = _Written()
    try:
        out.save(output)
        written.add(output)
        if report_path:
            with _progress.step("measuring"):
                data = performance_report(performer, beat_times, out)
            data["log"] = performer.log
            write_json(report_path, data)
            written.add(report_path)
        if render_path:
            from .render import AUDIO_SUFFIXES, render

            # The song plays in the video (trajectory time is song time); .gif/.png are silent.
            song = audio if Path(render_path).suffix.lower() in AUDIO_SUFFIXES else None
            render(out, robot, render_path, audio=song)
            written.add(render_path)
    finally:
        written.echo()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


def _add_batch() -> None:
    from .batch import batch_command

    main.add_command(batch_command)


_add_batch()
