"""``retempo scale`` and ``retempo compare``."""

from __future__ import annotations

import sys
from typing import Any

import click
import numpy as np

from .. import _progress
from ..errors import InfeasibleError
from .app import (
    Written,
    check_outputs,
    check_registered,
    cli_text,
    main,
    plot_type,
    policy_option,
    prepare,
    render_type,
    report_type,
    summary_text,
    table_type,
    trajectory_type,
    with_plugin_options,
    with_scale_options,
)


@main.command("scale")
@with_scale_options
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
@with_plugin_options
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
    from ..scaling.temporal import scale

    check_outputs(output=output, report=report_path, plot=plot_path, render=render_path)
    if limit_policy is not None:
        check_registered("limit_policies", limit_policy, "--limit-policy")
    if keypose_detector is not None:
        check_registered("keypose_detectors", keypose_detector, "--keyposes")
    robot, traj, source, target = prepare(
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
    written = Written()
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
                from ..physics.rendering import render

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
    from ..plot import fig8

    fig8([t for t, _ in series], [label for _, label in series], joint, limits=limits, path=path)


def fig8_against_baselines(table: Any, robot: Any, path: str) -> None:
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
    from ..scaling.baselines import naive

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
@with_scale_options
@click.option(
    "--plot",
    "plot_path",
    type=plot_type,
    help="Fig. 8-style plot of ours against the baselines (.png, .pdf, .svg).",
)
@click.option(
    "--json",
    "json_path",
    type=table_type,
    help="Also write the table, with each keypose's error, as JSON.",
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
    json_path: str | None,
    policy: str,
) -> None:
    """Compare retempo's scaling with the naive, clip and Pollard baselines.

    Exit status: 0 on success, 2 when retempo cannot meet the limits (the
    table is still printed), 1 on bad input.
    """
    from ..scaling.compare import compare

    check_outputs(plot=plot_path, json=json_path)
    robot, traj, source, target = prepare(
        motion, skeleton, fps, robot_name, speed, bpm, beats_file, source_bpm, source_beats
    )
    written = Written()
    try:
        with _progress.step("comparing"):
            table = compare(traj, source, robot=robot, policy=policy, **target)
        click.echo(table.format())
        if json_path:
            table.save(json_path)
            written.add(json_path)
        if plot_path:
            with _progress.step("plotting"):
                fig8_against_baselines(table, robot, plot_path)
            written.add(plot_path)
    finally:
        written.echo()
    if not table.feasible:
        _print_infeasible(table.infeasible or "retempo cannot meet the limits")
        sys.exit(2)
