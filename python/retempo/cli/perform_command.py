"""``retempo perform``: the online performer on heard beats, offline."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from .. import _progress
from ..errors import RetempoError
from .app import (
    BPM_RANGE,
    Number,
    Written,
    beats_of_source,
    beats_spec,
    check_motion,
    check_outputs,
    check_renderable,
    cli_robot,
    fps_option,
    main,
    motion_argument,
    render_type,
    report_type,
    robot_option,
    skeleton_option,
    source_trajectory,
    trajectory_type,
)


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
    "--source-bpm", type=Number(*BPM_RANGE), help="Tempo of the source motion [beats/min]."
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
    from .. import beats as beat_sources
    from .._io import write_json
    from ..perform import Performer, performance_report
    from ..trajectory import JointTrajectory

    if (audio is None) == (beats_file is None):
        raise RetempoError("give exactly one of --audio and --beats")
    check_motion(motion, skeleton, fps)
    check_outputs(output=output, report=report_path, render=render_path)
    source_bpm, source_grid = beats_spec(source_bpm, source_beats, "--source-bpm", "--source-beats")
    robot = cli_robot(robot_name)
    check_renderable(robot, render_path)
    # The beats first: a bad audio file fails before any other work.
    if audio is not None:
        with _progress.step("tracking beats"):
            heard = beat_sources.from_audio(audio)
    else:
        heard = beat_sources.from_file(beats_file)  # type: ignore[arg-type]
    traj, mocap = source_trajectory(motion, skeleton, fps, robot)
    source = beats_of_source(traj, mocap, source_bpm, source_grid)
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
    written = Written()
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
            from ..physics.rendering import AUDIO_SUFFIXES, render

            # The song plays in the video (trajectory time is song time); .gif/.png are silent.
            song = audio if Path(render_path).suffix.lower() in AUDIO_SUFFIXES else None
            render(out, robot, render_path, audio=song)
            written.add(render_path)
    finally:
        written.echo()
