"""``retempo demo``, ``plugins``, ``inspect``, ``keyposes``, ``robots`` and
``render``."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import click
import numpy as np

from .. import _progress
from ..errors import RetempoError
from .app import (
    BPM_RANGE,
    RENDER_FPS_RANGE,
    TRAJECTORY_SUFFIXES,
    Number,
    OutputFolder,
    RobotName,
    Written,
    check_mocap,
    check_outputs,
    check_renderable,
    cli_robot,
    fps_option,
    load,
    main,
    motion_argument,
    plot_type,
    render_type,
    robot_option,
    robot_spec_option,
    skeleton_option,
    summary_text,
)
from .scale_commands import fig8_against_baselines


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
    type=RobotName(allow_empty=True),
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
    type=OutputFolder(),
    help="Where trajectories, reports and plots go.",
)
def demo(
    levels: int, joints: int, n_beats: int, robot_name: str, perform: bool, out_dir: str
) -> None:
    """The main job on the built-in synthetic dance: decompose it into
    hierarchical B-spline layers, then play it on a robot 1.2x and 1.5x faster
    within the joint limits, against the baselines."""
    from ..bspline import fit_hierarchy
    from ..examples import synthetic_dance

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
    written = Written()
    try:
        if robot_name:
            _demo_scale(robot_name, n_beats, levels, out_dir, written)
        if perform:
            from ..examples import demo_perform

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


def _demo_scale(robot_name: str, n_beats: int, levels: int, out_dir: str, written: Written):
    from ..examples import robot_dance
    from ..scaling.compare import compare
    from ..scaling.temporal import scale

    robot = cli_robot(robot_name)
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
            fig8_against_baselines(table, robot, stem + ".png")
            written.add(stem + ".png")
            click.echo(f"  plot: {stem}.png")
        except RetempoError as exc:  # matplotlib is optional
            click.echo(f"  no plot: {exc}")


@main.command("plugins")
def plugins_cmd() -> None:
    """List installed plugins and what each provides."""
    from .. import plugins

    for info in plugins.plugins():
        kind = "built-in" if info.builtin else "plugin"
        provides = "; ".join(f"{k}: {', '.join(v)}" for k, v in sorted(info.provides.items()))
        line = f"{info.name} ({kind})" + (f": {provides}" if provides else "")
        click.echo(line)
        if info.error:
            click.echo(f"  BROKEN: {info.error}")


@main.command()
@motion_argument
@skeleton_option
@fps_option
def inspect(motion: str, skeleton: str | None, fps: float | None) -> None:
    """Summarise a motion capture file."""
    check_mocap([motion], skeleton, fps)
    m = load(motion, skeleton, fps)
    click.echo(f"{motion}")
    click.echo(f"  fps:       {m.fps:g}")
    click.echo(f"  frames:    {m.n_frames}")
    click.echo(f"  duration:  {m.duration:.3f} s")
    click.echo(f"  joints:    {len(m.joint_names)} ({', '.join(m.joint_names[:6])}, ...)")
    pos = m.positions()
    height = float(np.ptp(pos[0], axis=0).max())
    click.echo(f"  extent:    {height:.3f} m (largest side of the first frame's bounding box)")


@main.command()
@click.argument("motions", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@skeleton_option
@fps_option
@click.option("--method", help="Detector (see `retempo keyposes --list`); default by input.")
@click.option(
    "--bpm", type=Number(*BPM_RANGE), help="Fixed tempo of the takes [beats/min]; else estimated."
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
    from .. import beats as beat_sources
    from .. import keyposes as kp
    from .. import plugins

    if plot_path and len(motions) < 2:
        raise RetempoError("--plot draws Fig. 4 (variance across takes): give two or more takes")
    check_mocap(motions, skeleton, fps)
    if method is not None:
        plugins.lookup("keypose_detectors", method)
    check_outputs(plot=plot_path)
    loaded = []
    with _progress.step("loading"):
        for p in motions:
            loaded.append(load(p, skeleton, fps))
    grids = [
        beat_sources.from_bpm(bpm, start=m.times[0], duration=m.duration)
        if bpm
        else beat_sources.from_motion(m)
        for m in loaded
    ]
    with _progress.step("detecting keyposes"):
        if len(loaded) == 1 and method != "variance-minima":
            data: Any = loaded[0]
            found = kp.detect(data, method=method or "speed-minima", beats=grids[0])
        else:
            data = [(m.log_angles(), m.times, g) for m, g in zip(loaded, grids, strict=True)]
            found = kp.detect(data, method=method or "variance-minima", beats=grids[0])
    click.echo(f"{len(found.times)} keyposes ({found.method}) in {motions[0]}:")
    for i, t in enumerate(found.times):
        beat = "" if found.beats is None else f"  beat {found.beats[i]:8.3f}"
        click.echo(f"  {t:9.3f} s{beat}")
    if plot_path:
        from ..plot import fig4

        with _progress.step("plotting"):
            fig4(data, keyposes=found, path=plot_path)
        click.echo(f"wrote {plot_path}")


def _check_robot(robot_name: str, png: str | None) -> None:
    from .._optional import import_mujoco

    robot = cli_robot(robot_name)
    info = robot.summary()
    lim = robot.limits
    how = str(info["roles"])
    found = {"tree": "found in the kinematic tree", "given": "given by the robot or spec"}
    click.echo(f"{robot.name}: {info['joints']} joints, {info['upper_body']} upper body")
    click.echo(f"  roles (upper body, segments): {found.get(how, 'guessed from ' + how)}")
    click.echo(f"  control rate: {robot.control_rate:g} Hz ({info['control_rate_from']})")
    click.echo(f"  limits from {info['limits_from']}")
    mujoco = import_mujoco()
    model = robot.model()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    click.echo("  segments (length in the zero pose):")
    for seg, (a, b) in sorted(robot.segments.items()):
        ia, ib = (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, x) for x in (a, b))
        length = float(np.linalg.norm(data.xpos[ib] - data.xpos[ia])) if min(ia, ib) >= 0 else 0
        click.echo(f"    {seg}: {a} -> {b} ({length:.3f} m)")
    click.echo("  upper body: joint [lower, upper] rad, velocity rad/s, rest rad")
    for j in robot.upper_body:
        i = robot.joint_index(j)
        click.echo(
            f"    {j}: [{lim.lower[i]:.4g}, {lim.upper[i]:.4g}], {lim.velocity[i]:.4g},"
            f" rest {robot.rest_pose[i]:.4g}"
        )
    if png:
        from ..plot import robot_sketch

        robot_sketch(robot, path=png)
        click.echo(f"wrote {png}")


@main.command("robots")
@click.option(
    "--check",
    "check",
    type=RobotName(),
    help="Print what retempo found in this robot (segments, upper body, limits and "
    "their sources) instead of the list.",
)
@click.option("--png", type=plot_type, help="With --check: draw the rest pose and segments.")
@robot_spec_option
def robots_cmd(check: str | None, png: str | None) -> None:
    """List installed robots (joints, control rate, where their limits come
    from) and the loaders for robot files; or check one robot."""
    from .. import plugins
    from ..robot import load_robot, robots

    if png and not check:
        raise RetempoError("--png: needs --check ROBOT")
    if check:
        _check_robot(check, png)
        return
    for name in robots():
        try:
            info = load_robot(name).summary()
        except RetempoError as exc:
            click.echo(f"{name}: BROKEN: {exc}")
            continue
        how = str(info["roles"])
        roles = ", roles from the kinematic tree" if how == "tree" else ""
        roles = ", roles from joint names" if how.startswith("names") else roles
        click.echo(
            f"{name}: {info['joints']} joints ({info['upper_body']} upper body"
            f"{roles}), {info['control_rate']:g} Hz "
            f"({info['control_rate_from']}), limits from {info['limits_from']}, "
            f"limits policy {info['default_limit_policy']!r}"
            + (f", licence {info['licence']}" if info["licence"] else "")
        )
    loaders = plugins.get("robot_loaders")
    for suffix in sorted(loaders):
        where = getattr(loaders[suffix], "__module__", "?")
        click.echo(f"files *{suffix}: {where}")


@main.command("render")
@click.argument("trajectory", type=click.Path(exists=True, dir_okay=False))
@robot_option
@click.option("-o", "--output", required=True, type=render_type, help="Video, GIF or PNG sheet.")
@click.option("--fps", default=30.0, show_default=True, type=Number(*RENDER_FPS_RANGE))
@click.option("--width", default=640, show_default=True, type=click.IntRange(16, 8192))
@click.option("--height", default=480, show_default=True, type=click.IntRange(16, 8192))
def render_cmd(
    trajectory: str, robot_name: str, output: str, fps: float, width: int, height: int
) -> None:
    """Render a joint trajectory (.npz/.csv) on a robot to .mp4, .gif or .png."""
    from ..physics.rendering import render
    from ..trajectory import JointTrajectory

    if Path(trajectory).suffix.lower() not in TRAJECTORY_SUFFIXES:
        raise RetempoError(
            f"{trajectory}: expected a trajectory ({', '.join(TRAJECTORY_SUFFIXES)})"
        )
    check_outputs(render=output)
    robot = cli_robot(robot_name)
    check_renderable(robot, output)
    traj = JointTrajectory.load(trajectory)
    render(traj, robot, output, fps=fps, width=width, height=height)
    click.echo(f"wrote {output}")
