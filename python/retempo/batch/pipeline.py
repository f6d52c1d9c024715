"""One case through the whole pipeline (motion, robot, retarget, beats, scale,
optionally simulate) into one row."""

from __future__ import annotations

import inspect
import re
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import RetempoError
from .measure import fill_measures, perform_stats
from .rows import COLUMNS, key, one_line, robot_label


def _empty_row(case: Case) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update(
        take=str(case.take),
        robot=str(case.robot),
        speed=float(case.speed),
        beat_source=str(case.beat_source),
        policy=str(case.policy),
        simulate=bool(case.simulate),
        perform=bool(case.perform),
        compare=bool(case.compare),
        take_name=Path(str(case.take)).stem,
        robot_name=robot_label(case.robot),
        skeleton=None if case.skeleton is None else str(case.skeleton),
        fps=None if case.fps is None else float(case.fps),
        ok=False,
        feasible=False,
    )
    return row


# Per-process caches (a worker runs many cases of the same take and robot).
# Each entry keeps the warnings its creation raised, re-raised on every use,
# so that a row does not depend on which cases its worker ran before.
_ROBOTS: dict[str, tuple[Any, list[str]]] = {}


_TRAJECTORIES: dict[tuple, tuple[Any, Any, list[str]]] = {}


_MAX_TRAJECTORIES = 6


def default_policy() -> str:
    """The ``policy`` :func:`retempo.scale` uses when none is given."""
    from ..scaling.temporal import scale

    return str(inspect.signature(scale).parameters["policy"].default)


@dataclass(frozen=True)
class Case:
    """One run of the pipeline.

    Attributes:
        take: Motion file (``.amc`` or ``.bvh``).
        skeleton: The ``.asf`` of an ``.amc`` take, else ``None``.
        fps: Frame rate [Hz] to read the take at, or ``None`` for the file's.
        robot: Robot name (``"hrp2"``) or robot file path (``.urdf``, MJCF).
        speed: Play this many times faster.
        beat_source: ``"motion"`` (:func:`retempo.beats.from_motion`) or
            ``"NNNbpm"`` (a fixed grid from the take's first frame).
        policy: :func:`retempo.scale`'s ``policy``; default its own default.
        simulate: Also play the result in MuJoCo (:func:`retempo.simulate`).
        perform: Also follow the target beats live with a
            :class:`retempo.Performer`, once as they are and once under a
            +-20 % tempo ramp, and measure it against the offline result
            (see :func:`perform_stats`).
        compare: Also run the baselines (clip and Pollard's filter) on the
            same input and measure the detail kept, the range of motion
            kept and the longest velocity plateau of retempo and of the
            better baseline (:func:`compare_stats`).
    """

    take: str
    skeleton: str | None = None
    fps: float | None = None
    robot: str = "hrp2"
    speed: float = 1.0
    beat_source: str = "motion"
    policy: str = field(default_factory=default_policy)
    simulate: bool = False
    perform: bool = False
    compare: bool = False

    @property
    def key(self) -> tuple[str, str, float, str, str, bool, bool, bool]:
        """The values of :data:`KEY_COLUMNS`."""
        return key(
            self.take,
            self.robot,
            self.speed,
            self.beat_source,
            self.policy,
            self.simulate,
            self.perform,
            self.compare,
        )

    def execute(self, row: dict[str, Any]) -> None:
        """Run the pipeline, filling ``row`` (see :data:`COLUMNS`) as it goes;
        raises on failure (:func:`run_case` catches it)."""
        run_pipeline(self, row)


def clear_caches() -> None:
    """Forget the robots and retargeted takes this process keeps for reuse
    (for timing runs that must not profit from an earlier one)."""
    _ROBOTS.clear()
    _TRAJECTORIES.clear()


def _recording(func: Callable[[], Any]) -> tuple[Any, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = func()
    return value, [f"{w.category.__name__}: {one_line(str(w.message))}" for w in caught]


def _robot(spec: str) -> tuple[Any, list[str]]:
    from ..robot import load_robot

    if spec not in _ROBOTS:
        _ROBOTS[spec] = _recording(lambda: load_robot(spec))
    return _ROBOTS[spec]


def _motion_and_trajectory(case: Case, robot: Any, row: dict[str, Any]) -> tuple[Any, Any, list]:
    from ..motion import load_motion
    from ..retargeting import retarget

    key = (str(case.take), case.skeleton, case.fps, str(case.robot))
    hit = _TRAJECTORIES.get(key)
    if hit is not None:
        return hit
    row["stage"] = "load"
    motion, w1 = _recording(lambda: load_motion(case.take, case.skeleton, fps=case.fps))
    row["stage"] = "retarget"
    traj, w2 = _recording(lambda: retarget(motion, robot))
    if len(_TRAJECTORIES) >= _MAX_TRAJECTORIES:
        _TRAJECTORIES.pop(next(iter(_TRAJECTORIES)))
    _TRAJECTORIES[key] = (motion, traj, w1 + w2)
    return motion, traj, w1 + w2


def beat_grid(source: str, motion: Any, trajectory: Any) -> Any:
    """The source beat grid ``source`` names (see :attr:`Case.beat_source`)."""
    from .. import beats

    if source == "motion":
        return beats.from_motion(motion)
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?)\s*bpm\s*", source, flags=re.IGNORECASE)
    if m:
        t = trajectory.times
        return beats.BeatGrid.from_bpm(
            float(m.group(1)), start=float(t[0]), duration=float(t[-1] - t[0])
        )
    raise RetempoError(
        f"beat_source: expected 'motion' or 'NNNbpm' (e.g. '120bpm'), got {source!r}"
    )


def run_pipeline(case: Case, row: dict[str, Any]) -> None:
    from ..errors import InfeasibleError
    from ..limits import limits_for
    from ..scaling.temporal import scale

    if case.policy is None:
        raise RetempoError("policy: not given")
    messages: list[str] = []
    try:
        row["stage"] = "robot"
        robot, w = _robot(str(case.robot))
        messages += w
        row["robot_name"] = str(robot.name)
        motion, traj, w = _motion_and_trajectory(case, robot, row)
        messages += w
        row["duration_s"] = float(traj.times[-1] - traj.times[0])
        row["stage"] = "beats"
        grid = beat_grid(str(case.beat_source), motion, traj)
        row["source_bpm"] = float(np.median(60.0 / np.diff(grid.times)))
        row["stage"] = "scale"
        error: Exception | None = None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                result = scale(traj, grid, speed=case.speed, robot=robot, policy=case.policy)
            except InfeasibleError as exc:
                if exc.result is None:
                    raise
                result, error = exc.result, exc
        messages += [f"{c.category.__name__}: {one_line(str(c.message))}" for c in caught]
        row["feasible"] = bool(result.report.feasible) and error is None
        row["stage"] = "measure"
        limits = limits_for(robot).subset(result.scaled_joints)
        fill_measures(row, result, traj, grid, limits, case.speed)
        if case.perform:
            row["stage"] = "perform"
            row.update(perform_stats(traj, grid, robot, case.speed))
        if case.compare:
            row["stage"] = "compare"
            row.update(compare_stats(traj, grid, robot, case, result))
        if case.simulate:
            row["stage"] = "simulate"
            from ..physics.simulation import simulate

            sim = simulate(result.trajectory, robot)
            row["sim_fell"] = bool(sim.fell)
            row["sim_fall_time_s"] = None if sim.fall_time is None else float(sim.fall_time)
            row["sim_max_tracking_error_rad"] = float(sim.max_tracking_error)
        if error is not None:
            row["stage"] = "scale"
            raise error
        row["stage"] = "done"
        row["ok"] = True
    finally:
        if messages:
            row["warnings"] = "; ".join(dict.fromkeys(messages))


def compare_stats(traj: Any, grid: Any, robot: Any, case: Case, result: Any) -> dict[str, Any]:
    """The ``compare_*`` columns: :func:`retempo.compare`'s detail kept,
    range of motion kept and longest velocity plateau for retempo's
    ``result`` and for the better of the clip and Pollard baselines (the
    larger detail and range, the shorter plateau), and retempo's share of
    the better baseline's detail and range."""
    from ..scaling.compare import compare

    rows = compare(traj, grid, speed=case.speed, robot=robot, policy=case.policy, ours=result).rows
    ours, base = rows["retempo"], [rows["clip"], rows["pollard"]]
    detail = max(b["detail"] for b in base)
    kept = max(b["range_kept"] for b in base)
    return {
        "compare_detail": ours["detail"],
        "compare_detail_best_baseline": detail,
        "compare_detail_vs_best": ours["detail"] / detail if detail > 0 else None,
        "compare_range_kept": ours["range_kept"],
        "compare_range_kept_best_baseline": kept,
        "compare_range_vs_best": ours["range_kept"] / kept if kept > 0 else None,
        "compare_plateau_s": ours["plateau_s"],
        "compare_plateau_best_baseline_s": min(b["plateau_s"] for b in base),
    }


def run_case(case: Case) -> dict[str, Any]:
    """Run one case and return its row; never raises for a failing case (the
    row then has ``ok=False``, ``error_type``, ``error`` and the ``stage``
    that failed). This is the function workers and Dask run."""
    start = time.perf_counter()
    try:
        row = _empty_row(case)
    except Exception as exc:  # a malformed case object
        row = dict.fromkeys(COLUMNS)
        row.update(ok=False, feasible=False, error_type=type(exc).__name__, error=str(exc))
        return row
    try:
        case.execute(row)
    except Exception as exc:
        row["ok"] = False
        row["error_type"] = type(exc).__name__
        row["error"] = one_line(str(exc)) or one_line(traceback.format_exc(limit=-1))
    row["seconds"] = time.perf_counter() - start
    return row


def error_row(case: Case, exc: BaseException | str, stage: str) -> dict[str, Any]:
    try:
        row = _empty_row(case)
    except Exception:
        row = dict.fromkeys(COLUMNS)
    row.update(ok=False, feasible=False, stage=stage)
    if isinstance(exc, BaseException):
        row["error_type"] = type(exc).__name__
        row["error"] = one_line(str(exc)) or type(exc).__name__
    else:
        row["error_type"], row["error"] = "WorkerDied", exc
    return row
