"""The ``retempo`` command group, its argument types, shared options and the
checks that run before any expensive work."""

from __future__ import annotations

import contextlib
import inspect as _inspect
import math
import os
import re
import sys
import warnings
from pathlib import Path
from typing import Any

import click
import numpy as np

from .. import _progress
from ..errors import RetempoError
from ..scaling.temporal import POLICIES
from ..scaling.temporal import scale as _scale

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
    from ..plot import FORMATS

    return tuple(FORMATS)


def _render_suffixes() -> tuple[str, ...]:
    from ..physics.rendering import VIDEO_SUFFIXES

    return tuple(VIDEO_SUFFIXES)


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


@contextlib.contextmanager
def _plain_warnings() -> Any:
    """Warnings during a command as one line each, once: Python's default
    adds the file and source line of the warning, which is noise to a user."""
    seen: set[str] = set()
    old = warnings.showwarning

    def show(message: Any, category: Any, *_: Any, **__: Any) -> None:
        text = cli_text(str(message))
        if text not in seen:
            seen.add(text)
            click.echo(f"warning: {text}", err=True)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = old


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
            with _progress.reporting(), _plain_warnings():
                return super().invoke(ctx)
        except (RetempoError, OSError) as exc:
            if ctx.params.get("debug"):
                raise
            _fail(cli_text(str(exc)))
            ctx.exit(1)


class Number(click.ParamType):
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


class OutputFolder(click.ParamType):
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


class RobotName(click.ParamType):
    """An installed robot's name (checked in the plugin registry, nothing is
    loaded) or a robot file (.urdf, MJCF .xml) that exists."""

    name = "robot"

    def __init__(self, allow_empty: bool = False) -> None:
        self.allow_empty = allow_empty

    def convert(self, value: Any, param: Any, ctx: Any) -> str:
        from .. import plugins
        from ..robot import looks_like_path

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


def check_motion(path: str, skeleton: str | None, fps: float | None) -> None:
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


def check_mocap(paths: Any, skeleton: str | None, fps: float | None) -> None:
    """Each of ``paths`` is a motion capture file (see :func:`check_motion`)."""
    for path in paths:
        if Path(path).suffix.lower() in TRAJECTORY_SUFFIXES:
            raise RetempoError(f"{path}: expected motion capture ({', '.join(MOTION_SUFFIXES)})")
        check_motion(path, skeleton, fps)


def check_outputs(**paths: str | None) -> None:
    """No two outputs are the same file; plotting and rendering can run."""
    given = {flag: p for flag, p in paths.items() if p is not None}
    seen: dict[str, str] = {}
    for flag, p in given.items():
        key = os.path.realpath(p)
        if key in seen:
            raise RetempoError(f"--{seen[key]} and --{flag} both write {p}")
        seen[key] = flag
    if given.get("plot"):
        from ..plot import figure_class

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


def check_renderable(robot: Any, render_path: str | None) -> None:
    if render_path and not robot.has_model:
        raise RetempoError(f"--render: robot {robot.name!r} has no MuJoCo model to render")


def beats_spec(
    bpm: float | None, beats_file: str | None, bpm_flag: str, beats_flag: str
) -> tuple[float | None, Any]:
    """(bpm, parsed beat file) after checking that at most one is given."""
    from .. import beats as beat_sources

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


class Written:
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


@click.group(cls=_Group)
@click.option("--debug", is_flag=True, help="Show tracebacks.")
@click.version_option(package_name="retempo")
def main(debug: bool) -> None:
    """Make humanoid robots dance to music at any tempo, inside their joint limits."""


policy_option = click.option(
    "--policy",
    "--on-infeasible",
    "policy",
    type=click.Choice(list(POLICIES)),
    default=DEFAULT_POLICY,
    show_default=True,
    help="When the limits cannot be met: degrade (attenuate what breaks them), fail "
    "(error), clamp the keyposes into range, or stretch the beats.",
)


def load(path: str, skeleton: str | None, fps: float | None = None) -> Any:
    from ..motion import load_motion

    return load_motion(path, skeleton=skeleton, fps=fps)


skeleton_option = click.option(
    "--skeleton", type=click.Path(exists=True, dir_okay=False), help="The .asf of an .amc motion."
)


fps_option = click.option(
    "--fps",
    type=Number(*FPS_RANGE, unit="Hz"),
    help="Frame rate [Hz] (AMC files do not store it).",
)


motion_argument = click.argument("motion", type=click.Path(exists=True, dir_okay=False))


plot_type = _OutputFile(_plot_suffixes, "a plot")


trajectory_type = _OutputFile(TRAJECTORY_SUFFIXES, "the trajectory")


report_type = _OutputFile(REPORT_SUFFIXES, "the report")
table_type = _OutputFile(REPORT_SUFFIXES, "the table")


render_type = _OutputFile(_render_suffixes, "the rendering")


_SPEC_KEY = "retempo.robot_spec"


def _keep_spec(ctx: click.Context, param: Any, value: Any) -> Any:
    if value is not None:
        ctx.meta[_SPEC_KEY] = value
    return value


robot_spec_option = click.option(
    "--robot-spec",
    type=click.Path(exists=True, dir_okay=False),
    expose_value=False,
    callback=_keep_spec,
    help="TOML file of overrides for the robot: segments, torso, upper body, rest pose, "
    "limits, control rate.",
)


def robot_option(f: Any) -> Any:
    """``--robot`` and ``--robot-spec``; load the robot with :func:`cli_robot`."""
    f = robot_spec_option(f)
    return click.option(
        "--robot",
        "robot_name",
        required=True,
        type=RobotName(),
        help="Robot name (see `retempo robots`) or URDF/MJCF path.",
    )(f)


def cli_robot(name: str) -> Any:
    """The robot ``name``, with the command's ``--robot-spec`` applied."""
    from ..robot import load_robot

    ctx = click.get_current_context(silent=True)
    # Context.meta is one dictionary shared by a command and its group.
    return load_robot(name, spec=None if ctx is None else ctx.meta.get(_SPEC_KEY))


def source_trajectory(path: str, skeleton: str | None, fps: float | None, robot: Any) -> Any:
    """A joint trajectory from a trajectory file, or retargeted from mocap."""
    from ..trajectory import JointTrajectory

    if Path(path).suffix.lower() in TRAJECTORY_SUFFIXES:
        return JointTrajectory.load(path), None
    from ..retargeting import retarget

    with _progress.step("loading motion"):
        motion = load(path, skeleton, fps)
    with _progress.step("retargeting"):
        return retarget(motion, robot), motion


def beats_of_source(
    traj: Any, motion: Any, source_bpm: float | None, source_beats: Any, beats_from: Any = None
) -> Any:
    """The source beat grid: ``source_beats`` (a BeatGrid or a beat file), a
    constant ``source_bpm``, or from the motion by the beat source
    ``beats_from`` (default ``motion``, the kinematic estimate)."""
    from .. import beats as beat_sources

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
    from .. import beats as beat_sources

    given = [x is not None for x in (speed, bpm, beats_file)]
    if sum(given) != 1:
        raise RetempoError("give exactly one of --speed, --bpm and --beats")
    if beats_file is not None:
        return {"target_beats": beat_sources.from_file(beats_file)}
    return {"speed": speed, "bpm": bpm}


def _target(source: Any, spec: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments of :func:`retempo.scale` for the target ``spec``
    (from :func:`_target_spec`), whose tempo must be within :data:`SPEED_RANGE`."""
    from .. import beats as beat_sources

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
        type=Number(*SPEED_RANGE),
        help=f"Play this many times faster ({SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g}).",
    ),
    click.option("--bpm", type=Number(*BPM_RANGE), help="Target tempo [beats/min]."),
    click.option(
        "--beats",
        "beats_file",
        type=click.Path(exists=True, dir_okay=False),
        help="Target beat times file.",
    ),
    click.option(
        "--source-bpm", type=Number(*BPM_RANGE), help="Tempo of the source motion [beats/min]."
    ),
    click.option(
        "--source-beats",
        type=click.Path(exists=True, dir_okay=False),
        help="Beat times of the source motion; default estimated from the motion.",
    ),
]


def with_scale_options(f: Any) -> Any:
    for option in reversed(scale_options):
        f = option(f)
    return f


def prepare(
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

    check_motion(motion, skeleton, fps)
    if beats_from is not None:
        check_registered("beat_sources", beats_from, "--beats-from")
    spec = _target_spec(speed, bpm, beats_file)
    source_bpm, source_grid = beats_spec(source_bpm, source_beats, "--source-bpm", "--source-beats")
    robot = cli_robot(robot_name)
    check_renderable(robot, render_path)
    traj, mocap = source_trajectory(motion, skeleton, fps, robot)
    source = beats_of_source(traj, mocap, source_bpm, source_grid, beats_from)
    return robot, traj, source, _target(source, spec)


def check_registered(kind: str, name: str, flag: str) -> None:
    """A plugin name given on the command line must name an installed one."""
    from .. import plugins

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


def with_plugin_options(f: Any) -> Any:
    for option in reversed(plugin_options):
        f = option(f)
    return f
