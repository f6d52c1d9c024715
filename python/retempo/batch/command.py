"""``retempo batch``."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import RetempoError
from .cases import BEAT_SOURCES, SPEEDS, corpus_cases, default_data
from .runner import SCHEDULER_ENV, run, summary


@click.command("batch")
@click.option(
    "--data",
    "data_dir",
    type=click.Path(exists=True, file_okay=False),
    default=default_data,
    required=default_data() is None,
    show_default="../shared/data if it exists",
    help="The data folder (cmu/, bvh/).",
)
@click.option("--robot", "robots", multiple=True, help="Robot name or URDF/MJCF path (repeat).")
@click.option("--speed", "speeds", type=float, multiple=True, help="Speed-up factor (repeat).")
@click.option(
    "--beats", "beat_sources", multiple=True, help="Beat source: motion or NNNbpm (repeat)."
)
@click.option("--policy", default=None, help="scale's policy (default: scale's own default).")
@click.option("--jobs", "-j", type=int, default=None, help="Worker processes [default: all cores].")
@click.option("--scheduler", default=None, help=f"Dask scheduler address (or ${SCHEDULER_ENV}).")
@click.option("--simulate", is_flag=True, help="Also play each result in MuJoCo.")
@click.option(
    "--perform",
    is_flag=True,
    help="Also follow the target beats live (and a +-20 % tempo ramp) with the performer.",
)
@click.option(
    "--compare",
    is_flag=True,
    help="Also run the clip and Pollard baselines and measure detail, range and plateaus.",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False),
    default="batch.csv",
    show_default=True,
    help="CSV of the rows; the JSON goes beside it (same name, .json).",
)
@click.option("--resume/--no-resume", default=True, show_default=True)
@click.option(
    "--take",
    "take_globs",
    multiple=True,
    metavar="GLOB",
    help="Only takes whose file name (or stem) matches GLOB (repeat).",
)
def batch_command(
    data_dir: str | None,
    robots: tuple[str, ...],
    speeds: tuple[float, ...],
    beat_sources: tuple[str, ...],
    policy: str | None,
    jobs: int | None,
    scheduler: str | None,
    simulate: bool,
    perform: bool,
    compare: bool,
    output: str,
    resume: bool,
    take_globs: tuple[str, ...],
) -> None:
    """Run every take of the data folder on each robot, speed and beat source;
    write one row per case to a CSV and JSON and print a summary table."""
    if data_dir is None:
        raise click.UsageError("give --data DIR (../shared/data does not exist here)")
    cases = corpus_cases(
        data_dir,
        robots=robots or None,
        speeds=speeds or SPEEDS,
        beat_sources=beat_sources or BEAT_SOURCES,
        simulate=simulate,
        policy=policy,
        take=take_globs or None,
        perform=perform,
        compare=compare,
    )
    if not cases:
        raise RetempoError(
            f"no takes in {data_dir}" + (f" match {', '.join(take_globs)}" if take_globs else "")
        )
    out_csv = Path(output)
    out_json = out_csv.with_suffix(".json")
    click.echo(f"{len(cases)} cases -> {out_csv}, {out_json}", err=True)
    rows = run(
        cases, jobs=jobs, out_csv=out_csv, out_json=out_json, resume=resume, scheduler=scheduler
    )
    click.echo(summary(rows))
