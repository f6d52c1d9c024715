"""Corpus runner: every take x robot x speed x beat source through :func:`retempo.scale`.

Each :class:`Case` runs the whole pipeline (load the motion, load the robot,
:func:`retempo.retarget`, a beat grid, :func:`retempo.scale`, optionally
:func:`retempo.simulate`) and becomes one flat row (a ``dict``): what was
asked, whether it worked, and what came out, measured here independently of
the scaler's own report (limits on a grid 16x denser than the output,
keypose timing, posture and velocity, detail kept). A failing case, a bad
file, even a worker process that dies, becomes an error row; the batch goes on.

:func:`run` runs cases on a local process pool (or a Dask cluster), writes
the rows to CSV and/or JSON after each case (atomically) and, with
``resume=True``, skips cases already written there. :func:`corpus_cases`
enumerates the shared data folder, :func:`summary` tabulates rows per robot
and speed, and :data:`batch_command` is the ``retempo batch`` command line.

Column names carry their units (``_s``, ``_ms``, ``_deg``, ``_rad``); ratios
and fractions are plain numbers.
"""

from __future__ import annotations

import csv
import fnmatch
import inspect
import io
import json
import math
import multiprocessing
import os
import re
import statistics
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click
import numpy as np

from ._interp import interp_rows
from .errors import RetempoError

__all__ = [
    "COLUMNS",
    "KEY_COLUMNS",
    "Case",
    "batch_command",
    "corpus_cases",
    "default_policy",
    "keypose_stats",
    "longest_hold",
    "measure_limits",
    "perform_stats",
    "read_rows",
    "run",
    "run_case",
    "summary",
]

DENSITY = 16
"""The independent limit check samples each output interval this many times."""
KEPT_TIME_MS = 5.0
"""A keypose is kept when it is on its target beat within this [ms] ..."""
KEPT_POSTURE_DEG = 0.5
"""... its posture is within this [deg] of the original (every joint) ..."""
KEPT_VELOCITY = 0.01
"""... and every joint's |v| is at most this fraction of its limit."""
SCHEDULER_ENV = "RETEMPO_SCHEDULER"
"""Environment variable naming a Dask scheduler address (``tcp://host:8786``)."""
WRITE_INTERVAL_S = 1.0
"""Rows are rewritten at most this often [s] while a batch runs (and at its end)."""

HRP4C_URDF = Path("robots") / "hrp4c" / "HRP4Cmain.urdf"
"""The HRP-4C model beside the data folder (``<shared>/robots/...``)."""
SPEEDS = (0.5, 1.0, 1.2, 1.5, 2.0)
BEAT_SOURCES = ("motion", "120bpm")
SUBJECT_FPS = {"05": 120.0, "60": 60.0, "61": 60.0}
"""Frame rates of the CMU subjects in the shared data (AMC files do not store it)."""

KEY_COLUMNS = ("take", "robot", "speed", "beat_source", "policy", "simulate", "perform")
"""A case's identity: rows with the same values are the same case (for resume)."""

# Column name -> type, in output order.
_TYPES: dict[str, type] = {
    "take": str,
    "robot": str,
    "speed": float,
    "beat_source": str,
    "policy": str,
    "simulate": bool,
    "perform": bool,
    "take_name": str,
    "robot_name": str,
    "skeleton": str,
    "fps": float,
    "ok": bool,
    "feasible": bool,
    "stage": str,
    "error_type": str,
    "error": str,
    "duration_s": float,
    "output_duration_s": float,
    "source_bpm": float,
    "n_joints_scaled": int,
    "max_velocity_ratio": float,
    "max_acceleration_ratio": float,
    "max_position_violation_rad": float,
    "report_max_velocity_ratio": float,
    "report_max_acceleration_ratio": float,
    "report_max_position_violation_rad": float,
    "n_keyposes": int,
    "n_pinned": int,
    "n_kept": int,
    "kept_fraction": float,
    "keypose_error_median_deg": float,
    "keypose_error_max_deg": float,
    "keypose_timing_error_max_ms": float,
    "keypose_velocity_ratio_max": float,
    "n_keyposes_reported": int,
    "keyposes_missed": str,
    "retained_energy": str,
    "retained_energy_min": float,
    "detail_kept_fraction": float,
    "adjustments": str,
    "sim_fell": bool,
    "sim_fall_time_s": float,
    "sim_max_tracking_error_rad": float,
    "perform_stop": str,
    "perform_rms_velocity_ratio": float,
    "perform_hold_beats": float,
    "perform_hold_offline_beats": float,
    "perform_max_velocity_ratio": float,
    "perform_max_position_violation_rad": float,
    "warnings": str,
    "seconds": float,
}
COLUMNS = tuple(_TYPES)
"""Every row has exactly these keys (``None`` where a value does not apply)."""


def default_policy() -> str:
    """The ``policy`` :func:`retempo.scale` uses when none is given."""
    from .scale import scale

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

    @property
    def key(self) -> tuple[str, str, float, str, str, bool, bool]:
        """The values of :data:`KEY_COLUMNS`."""
        return _key(
            self.take,
            self.robot,
            self.speed,
            self.beat_source,
            self.policy,
            self.simulate,
            self.perform,
        )

    def execute(self, row: dict[str, Any]) -> None:
        """Run the pipeline, filling ``row`` (see :data:`COLUMNS`) as it goes;
        raises on failure (:func:`run_case` catches it)."""
        _pipeline(self, row)


def _key(
    take: Any, robot: Any, speed: Any, beats: Any, policy: Any, sim: Any, perform: Any = False
) -> tuple:
    return (
        str(take),
        str(robot),
        float(speed),
        str(beats),
        str(policy),
        _as_bool(sim),
        _as_bool(perform),
    )


def _as_bool(v: Any) -> bool:
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "yes")
    return bool(v)


def _row_key(row: Mapping[str, Any]) -> tuple:
    # Rows written before the performer column have none: they did not perform.
    return _key(*(row.get(c) if c != "perform" else row.get(c) or False for c in KEY_COLUMNS))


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
        take_name=Path(str(case.take)).stem,
        robot_name=_robot_label(case.robot),
        skeleton=None if case.skeleton is None else str(case.skeleton),
        fps=None if case.fps is None else float(case.fps),
        ok=False,
        feasible=False,
    )
    return row


def _robot_label(spec: str) -> str:
    s = str(spec)
    return Path(s).stem if ("/" in s or os.sep in s or "." in Path(s).name) else s


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# ---------------------------------------------------------------- the pipeline

# Per-process caches (a worker runs many cases of the same take and robot).
# Each entry keeps the warnings its creation raised, re-raised on every use,
# so that a row does not depend on which cases its worker ran before.
_ROBOTS: dict[str, tuple[Any, list[str]]] = {}
_TRAJECTORIES: dict[tuple, tuple[Any, Any, list[str]]] = {}
_MAX_TRAJECTORIES = 6


def _recording(func: Callable[[], Any]) -> tuple[Any, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = func()
    return value, [f"{w.category.__name__}: {_one_line(str(w.message))}" for w in caught]


def _robot(spec: str) -> tuple[Any, list[str]]:
    from .robots import load_robot

    if spec not in _ROBOTS:
        _ROBOTS[spec] = _recording(lambda: load_robot(spec))
    return _ROBOTS[spec]


def _motion_and_trajectory(case: Case, robot: Any, row: dict[str, Any]) -> tuple[Any, Any, list]:
    from .motion import load_motion
    from .retarget import retarget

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
    from . import beats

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


def _pipeline(case: Case, row: dict[str, Any]) -> None:
    from .errors import InfeasibleError
    from .limits import limits_for
    from .scale import scale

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
        messages += [f"{c.category.__name__}: {_one_line(str(c.message))}" for c in caught]
        row["feasible"] = bool(result.report.feasible) and error is None
        row["stage"] = "measure"
        limits = limits_for(robot).subset(result.scaled_joints)
        _fill_measures(row, result, traj, grid, limits, case.speed)
        if case.perform:
            row["stage"] = "perform"
            row.update(perform_stats(traj, grid, robot, case.speed))
        if case.simulate:
            row["stage"] = "simulate"
            from .sim import simulate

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


def _finite(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _fill_measures(
    row: dict[str, Any], result: Any, traj: Any, grid: Any, limits: Any, speed: float
) -> None:
    rep = result.report
    row["n_joints_scaled"] = len(result.scaled_joints)
    t = result.trajectory.times
    row["output_duration_s"] = float(t[-1] - t[0])
    row["report_max_velocity_ratio"] = _finite(rep.max_velocity_ratio)
    row["report_max_acceleration_ratio"] = _finite(rep.max_acceleration_ratio)
    row["report_max_position_violation_rad"] = _finite(rep.max_position_violation)
    pos, vel, acc = measure_limits(result, limits)
    row["max_position_violation_rad"] = pos
    row["max_velocity_ratio"] = vel
    row["max_acceleration_ratio"] = acc
    target = grid.scaled(speed)
    row.update(keypose_stats(result, traj, grid, target, limits))
    missed = getattr(rep, "keyposes_missed", None) or []
    row["n_keyposes_reported"] = len(missed)
    if missed:
        row["keyposes_missed"] = "; ".join(
            f"beat {m['beat']:.4g}: {m['error_deg']:.3g} deg, {_one_line(m['reason'])}"
            for m in missed
        )
    energy = np.asarray(rep.retained_energy, dtype=float)
    row["retained_energy"] = ";".join(f"{e:.4f}" for e in energy)
    row["retained_energy_min"] = _finite(energy.min()) if energy.size else None
    row["detail_kept_fraction"] = detail_kept(result, traj, grid, target)
    if rep.adjustments:
        row["adjustments"] = "; ".join(
            _one_line(str(a.get("detail") or a.get("kind"))) for a in rep.adjustments
        )


def measure_limits(
    result: Any, limits: Any, density: int = DENSITY, chunk: int = 1 << 15
) -> tuple[float, float, float | None]:
    """``(max position violation [rad], max |v|/v_max, max |a|/a_max or None)``
    of a :class:`retempo.ScaleResult` over its scaled joints, on a grid
    ``density`` times denser than its output samples (each output interval
    split evenly), evaluated from the continuous result in chunks."""
    t = np.asarray(result.trajectory.times, dtype=float)
    cols = np.array([result.joint_names.index(n) for n in limits.names], dtype=int)
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    vmax = np.asarray(limits.velocity)
    amax = None if limits.acceleration is None else np.asarray(limits.acceleration)
    frac = np.arange(density) / density
    pos = vel = acc = 0.0
    per = max(1, chunk // density)
    n = t.size - 1
    for a in range(0, max(n, 1), per):
        b = min(a + per, n)
        dense = (t[a:b, None] + np.diff(t[a : b + 1])[:, None] * frac).ravel()
        if b == n:
            dense = np.append(dense, t[-1])
        if dense.size == 0:
            dense = t[-1:]
        q = result.evaluate(dense, 0)[:, cols]
        pos = max(pos, float(np.max(q - hi, initial=0.0)), float(np.max(lo - q, initial=0.0)))
        v = result.evaluate(dense, 1)[:, cols]
        vel = max(vel, float(np.max(np.abs(v) / vmax, initial=0.0)))
        if amax is not None:
            a2 = result.evaluate(dense, 2)[:, cols]
            acc = max(acc, float(np.max(np.abs(a2) / amax, initial=0.0)))
    return pos, vel, (acc if amax is not None else None)


def keypose_stats(result: Any, trajectory: Any, source: Any, target: Any, limits: Any):
    """Keypose columns of a row: each keypose of ``result`` (output times
    ``result.keyposes``, source beats ``result.keypose_beats``) against its
    target beat time ``target.to_time(beat)``, the original ``trajectory``'s
    posture at ``source.to_time(beat)`` and the velocity limit. A keypose is
    kept when all three are within :data:`KEPT_TIME_MS`,
    :data:`KEPT_POSTURE_DEG` and :data:`KEPT_VELOCITY`."""
    kb = np.asarray(result.keypose_beats, dtype=float)
    out: dict[str, Any] = {
        "n_keyposes": int(kb.size),
        "n_pinned": int(np.sum(getattr(result, "pinned", np.zeros(0, dtype=bool)))),
        "n_kept": 0,
        "kept_fraction": None,
        "keypose_error_median_deg": None,
        "keypose_error_max_deg": None,
        "keypose_timing_error_max_ms": None,
        "keypose_velocity_ratio_max": None,
    }
    if kb.size == 0:
        return out
    t_out = np.asarray(result.keyposes, dtype=float)
    timing_ms = np.abs(t_out - np.asarray(target.to_time(kb), dtype=float)) * 1e3
    cols = np.array([result.joint_names.index(n) for n in limits.names], dtype=int)
    src_cols = [trajectory.index(n) for n in limits.names]
    original = interp_rows(
        np.asarray(source.to_time(kb), dtype=float),
        np.asarray(trajectory.times, dtype=float),
        np.asarray(trajectory.positions, dtype=float)[:, src_cols],
    )
    # A keypose may fall after the last output sample: the result's curve
    # spans up to the last beat played.
    at = t_out
    posture_deg = np.degrees(np.abs(result.evaluate(at, 0)[:, cols] - original).max(axis=1))
    vratio = (np.abs(result.evaluate(at, 1)[:, cols]) / np.asarray(limits.velocity)).max(axis=1)
    kept = (
        (timing_ms <= KEPT_TIME_MS) & (posture_deg <= KEPT_POSTURE_DEG) & (vratio <= KEPT_VELOCITY)
    )
    out.update(
        n_kept=int(kept.sum()),
        kept_fraction=float(kept.mean()),
        keypose_error_median_deg=float(np.median(posture_deg)),
        keypose_error_max_deg=float(posture_deg.max()),
        keypose_timing_error_max_ms=float(timing_ms.max()),
        keypose_velocity_ratio_max=float(vratio.max()),
    )
    return out


def longest_hold(t: Any, v: Any, velocity: Any) -> float:
    """Longest time [s] over which every joint moves at under 1 % of its
    ``velocity`` limit, from velocities ``v`` ``(len(t), joints)`` at the
    sorted times ``t`` [s]."""
    t = np.asarray(t, dtype=float)
    still = np.all(np.abs(np.asarray(v)) <= 0.01 * np.asarray(velocity), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
    runs = edges.reshape(-1, 2)
    if not runs.size:
        return 0.0
    return float(max(t[min(b, t.size - 1)] - t[a] for a, b in runs))


RAMP = 0.2
"""Tempo ramp of the performer's second run: the heard beat intervals go
from ``1 - RAMP`` to ``1 + RAMP`` times the target's."""


def perform_stats(trajectory: Any, source: Any, robot: Any, speed: float) -> dict[str, Any]:
    """Performer columns of a row: a :class:`retempo.Performer` of
    ``trajectory`` (source beats ``source``) hears the target beats
    (``source.scaled(speed)``), then the same under a +-:data:`RAMP` tempo
    ramp. Per run, on a grid 16x denser than its control rate from the
    first beat on: the largest position violation and ``|v| / v_max``; the
    RMS joint velocity while dancing (from the end of the count-in to the end
    of the performance) over the offline
    :func:`retempo.scale` result's at the same beats; the longest pose held
    (every joint under 1 % of its limit) in beats, beside the offline
    result's. The columns hold the worse of the two runs, and the stop
    reasons of both."""
    from .perform import Performer
    from .scale import scale

    target = np.asarray(source.scaled(speed).times, dtype=float)
    d = np.diff(target) / np.linspace(1.0 - RAMP, 1.0 + RAMP, target.size - 1)
    ramped = np.concatenate([[target[0]], target[0] + np.cumsum(d)])
    out: dict[str, Any] = {
        "perform_rms_velocity_ratio": math.inf,
        "perform_hold_beats": 0.0,
        "perform_hold_offline_beats": 0.0,
        "perform_max_velocity_ratio": 0.0,
        "perform_max_position_violation_rad": 0.0,
    }
    stops = []
    p = Performer(trajectory, source, robot=robot)
    lim = p.limits
    for heard in (target, ramped):
        t_end = float(list(p.stream(heard))[-1][0])
        stop = [e["reason"] for e in p.log if e["kind"] == "stop"]
        stops.append(stop[-1] if stop else "none")
        t = np.arange(float(heard[0]), t_end, 1.0 / (16.0 * p.rate))
        q, v = p.sample(t)
        pos = np.maximum(q - lim.upper, lim.lower - q).max(initial=0.0)
        out["perform_max_position_violation_rad"] = max(
            out["perform_max_position_violation_rad"], float(max(pos, 0.0))
        )
        out["perform_max_velocity_ratio"] = max(
            out["perform_max_velocity_ratio"], float((np.abs(v) / lim.velocity).max(initial=0.0))
        )
        offline = scale(trajectory, source, target_beats=heard, robot=robot)
        to = offline.trajectory.times
        ocols = [offline.joint_names.index(n) for n in lim.names]
        vo = offline.evaluate(to, 1)[:, ocols]
        # From the first beat danced to the end of the performance (it goes
        # on past the last heard beat while the motion lasts).
        dancing = (t >= heard[min(p.count_in, heard.size - 1)]) & (t <= min(p.rest_time, t_end))
        rms = float(np.sqrt(np.mean(v[dancing] ** 2))) if dancing.any() else 0.0
        rms_offline = float(np.sqrt(np.mean(vo**2)))
        if rms_offline > 0:
            out["perform_rms_velocity_ratio"] = min(
                out["perform_rms_velocity_ratio"], rms / rms_offline
            )
        beat = float(np.mean(np.diff(heard)))
        out["perform_hold_beats"] = max(
            out["perform_hold_beats"], longest_hold(t[dancing], v[dancing], lim.velocity) / beat
        )
        out["perform_hold_offline_beats"] = max(
            out["perform_hold_offline_beats"], longest_hold(to, vo, lim.velocity) / beat
        )
    out["perform_stop"] = "; ".join(stops)
    if not math.isfinite(out["perform_rms_velocity_ratio"]):
        out["perform_rms_velocity_ratio"] = None
    return out


def detail_kept(result: Any, trajectory: Any, source: Any, target: Any) -> float | None:
    """The share of the original's detail (the band above a quarter beat) that
    the output reproduces, as in :mod:`retempo.compare`: the original played at
    the target tempo (plain time scaling) minus its Gaussian smoothing over a
    quarter beat is the reference, projected onto the output's own detail."""
    from scipy.ndimage import gaussian_filter1d

    names = list(result.scaled_joints)
    t = np.asarray(result.trajectory.times, dtype=float)
    if t.size < 3:
        return None
    out_cols = [result.trajectory.index(n) for n in names]
    q = np.asarray(result.trajectory.positions, dtype=float)[:, out_cols]
    src_t = np.asarray(source.to_time(target.to_beats(t)), dtype=float)
    ref = interp_rows(
        src_t,
        np.asarray(trajectory.times, dtype=float),
        np.asarray(trajectory.positions, dtype=float)[:, [trajectory.index(n) for n in names]],
    )
    rate = 1.0 / float(np.median(np.diff(t)))
    sigma = 0.25 * float(np.median(np.diff(target.times))) * rate
    d_ref = ref - gaussian_filter1d(ref, sigma, axis=0, mode="nearest")
    d_out = q - gaussian_filter1d(q, sigma, axis=0, mode="nearest")
    den = float(np.sum(d_ref * d_ref))
    return float(np.sum(d_out * d_ref) / den) if den > 0 else None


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
        row["error"] = _one_line(str(exc)) or _one_line(traceback.format_exc(limit=-1))
    row["seconds"] = time.perf_counter() - start
    return row


def _error_row(case: Case, exc: BaseException | str, stage: str) -> dict[str, Any]:
    try:
        row = _empty_row(case)
    except Exception:
        row = dict.fromkeys(COLUMNS)
    row.update(ok=False, feasible=False, stage=stage)
    if isinstance(exc, BaseException):
        row["error_type"] = type(exc).__name__
        row["error"] = _one_line(str(exc)) or type(exc).__name__
    else:
        row["error_type"], row["error"] = "WorkerDied", exc
    return row


# ---------------------------------------------------------------- enumeration


def corpus_cases(
    data_dir: str | os.PathLike[str],
    robots: Sequence[str] | None = None,
    speeds: Sequence[float] = SPEEDS,
    beat_sources: Sequence[str] = BEAT_SOURCES,
    simulate: bool = False,
    *,
    policy: str | None = None,
    take: str | Sequence[str] | None = None,
    perform: bool = False,
) -> list[Case]:
    """Every take of the shared data folder x ``robots`` x ``speeds`` x ``beat_sources``.

    Takes: ``cmu/SS_NN.amc`` with skeleton ``cmu/SS.asf`` at the subject's
    frame rate (:data:`SUBJECT_FPS`: 05 at 120 fps, the salsa 60 and 61 at
    60 fps), and ``bvh/*.bvh`` at their own rate. ``robots`` default:
    ``("hrp2", "jvrc1", <data_dir>/../robots/hrp4c/HRP4Cmain.urdf)``.
    ``policy``: default :func:`default_policy`. ``take``: a glob (or several) on
    the file name or stem (``"05_*"``, ``"*.bvh"``) keeps only the takes matched.
    ``perform``: also measure the live performer (:attr:`Case.perform`).
    """
    root = Path(os.path.abspath(os.fspath(data_dir)))
    if not root.is_dir():
        raise RetempoError(f"data_dir: {root} is not a folder")
    if robots is None:
        robots = ("hrp2", "jvrc1", str(root.parent / HRP4C_URDF))
    specs = [os.path.abspath(r) if _robot_label(r) != r else str(r) for r in robots]
    policy = default_policy() if policy is None else str(policy)
    takes: list[tuple[str, str | None, float | None]] = []
    for amc in sorted((root / "cmu").glob("*.amc")):
        subject = amc.stem.split("_")[0]
        takes.append((str(amc), str(amc.with_name(f"{subject}.asf")), SUBJECT_FPS.get(subject)))
    for bvh in sorted((root / "bvh").glob("*.bvh")):
        takes.append((str(bvh), None, None))
    if take is not None:
        globs = [take] if isinstance(take, str) else list(take)
        takes = [
            t
            for t in takes
            if any(
                fnmatch.fnmatch(Path(t[0]).name, g) or fnmatch.fnmatch(Path(t[0]).stem, g)
                for g in globs
            )
        ]
    return [
        Case(path, skel, fps, robot, float(speed), str(beats), policy, bool(simulate), perform)
        for path, skel, fps in takes
        for robot in specs
        for speed in speeds
        for beats in beat_sources
    ]


# ---------------------------------------------------------------- files


def _typed(column: str, value: Any) -> Any:
    if value is None or value == "":
        return None
    kind = _TYPES.get(column)
    try:
        if kind is bool:
            return _as_bool(value)
        if kind is int:
            return int(float(value))
        if kind is float:
            return float(value)
    except (TypeError, ValueError):
        return value
    return value if kind is None or kind is str else value


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Rows of a batch ``.json`` or ``.csv`` file (typed as :data:`COLUMNS`)."""
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    if p.suffix.lower() == ".json":
        data = json.loads(text) if text.strip() else []
        rows = data["rows"] if isinstance(data, dict) else data
        if not isinstance(rows, list):
            raise RetempoError(f"{p}: expected a list of rows")
        return [dict(r) for r in rows if isinstance(r, dict)]
    reader = csv.DictReader(io.StringIO(text))
    return [{k: _typed(k, v) for k, v in r.items() if k is not None} for r in reader]


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.generic):
        return _json_value(v.item())
    return v


class _Writer:
    """Keeps every row and rewrites the output files atomically."""

    def __init__(self, csv_path: Path | None, json_path: Path | None, old: list[dict]) -> None:
        self.csv_path, self.json_path = csv_path, json_path
        self.old = old
        self.new: dict[int, dict[str, Any]] = {}
        self.last = 0.0
        self.dirty = False

    def add(self, index: int, row: dict[str, Any]) -> None:
        self.new[index] = row
        self.dirty = True
        if time.monotonic() - self.last >= WRITE_INTERVAL_S:
            self.flush()

    def rows(self) -> list[dict[str, Any]]:
        return self.old + [self.new[i] for i in sorted(self.new)]

    def flush(self, force: bool = False) -> None:
        if not (self.dirty or force):
            return
        from .trajectory import atomic_write_text

        rows = self.rows()
        columns = list(COLUMNS) + sorted({k for r in rows for k in r} - set(COLUMNS))
        if self.json_path is not None:
            plain = [{k: _json_value(r.get(k)) for k in columns} for r in rows]
            atomic_write_text(self.json_path, json.dumps(plain, indent=1, allow_nan=False) + "\n")
        if self.csv_path is not None:
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
            w.writeheader()
            for r in rows:
                w.writerow({k: _csv_value(r.get(k)) for k in columns})
            atomic_write_text(self.csv_path, buf.getvalue())
        self.last = time.monotonic()
        self.dirty = False


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return v


def _existing(paths: Iterable[Path | None]) -> list[dict[str, Any]]:
    """Rows already written (JSON first, then CSV rows the JSON lacks), one per key."""
    rows: dict[tuple, dict[str, Any]] = {}
    for p in paths:
        if p is None or not p.exists():
            continue
        try:
            found = read_rows(p)
        except (OSError, ValueError, KeyError) as exc:
            raise RetempoError(f"{p}: cannot resume from it ({exc}); use resume=False") from None
        for r in found:
            try:
                k = _row_key(r)
            except (KeyError, TypeError, ValueError):
                continue
            rows.setdefault(k, r)
    return list(rows.values())


# ---------------------------------------------------------------- execution

Task = list[tuple[int, Case]]
"""Cases of one take on one robot (they share the loaded motion and its
retargeting, the costly part), each with its index in the batch."""


def run_cases(cases: Sequence[Case]) -> list[dict[str, Any]]:
    """:func:`run_case` of each case, in one process (so cases of the same take
    and robot retarget once): the function pool workers and Dask run."""
    return [run_case(c) for c in cases]


def _tasks(todo: Task) -> list[Task]:
    """``todo`` grouped by take and robot, longest takes (by file size) first."""
    groups: dict[tuple, Task] = {}
    for i, c in todo:
        groups.setdefault((str(c.take), c.skeleton, c.fps, str(c.robot)), []).append((i, c))

    def size(task: Task) -> int:
        try:
            return os.path.getsize(task[0][1].take)
        except (OSError, TypeError, ValueError):
            return 0

    return sorted(groups.values(), key=lambda t: (-size(t), t[0][0]))


def _worker_init(threads: int | None) -> None:
    # Several workers share the cores: the kernels' thread pools (sized on
    # first use, rayon's default) get an even share unless the user set it.
    if threads is not None:
        os.environ.setdefault("RAYON_NUM_THREADS", str(threads))
    warnings.simplefilter("ignore")  # rows record the warnings; keep stderr clean


def _mp_context() -> Any:
    # Not "fork": the parent may hold the kernels' helper threads, MuJoCo
    # state or a Dask client. forkserver starts workers from a clean server
    # process that has imported retempo once; spawn where that is missing.
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["retempo.batch"])
        return ctx
    return multiprocessing.get_context("spawn")


def _run_local(todo: Task, jobs: int) -> Iterator[tuple[int, dict[str, Any]]]:
    """Rows from a process pool, at most ``jobs`` tasks in flight. When a
    worker dies the pool breaks: each case of the tasks in flight is re-run
    alone in a fresh one-worker pool, the one that kills it again becomes an
    error row, and the other tasks go on in a new pool."""
    ctx = _mp_context()
    threads = max(1, (os.cpu_count() or 1) // jobs)

    def pool(n: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(n, mp_context=ctx, initializer=_worker_init, initargs=(threads,))

    pending = list(reversed(_tasks(todo)))  # pop() from the end keeps the order
    suspects: Task = []
    while pending or suspects:
        if suspects:
            ex = pool(1)
            try:
                while suspects:
                    i, case = suspects.pop(0)
                    try:
                        row = ex.submit(run_cases, [case]).result()[0]
                    except BrokenProcessPool as exc:
                        row = _error_row(
                            case,
                            f"the worker process died running this case ({_one_line(str(exc))})",
                            "worker",
                        )
                        ex.shutdown(wait=True)
                        ex = pool(1)
                    except Exception as exc:
                        row = _error_row(case, exc, "worker")
                    yield i, row
            finally:
                ex.shutdown(wait=True, cancel_futures=True)
            continue
        ex = pool(min(jobs, len(pending)))
        running: dict[Future, Task] = {}
        try:
            while pending or running:
                while pending and len(running) < jobs:
                    task = pending.pop()
                    running[ex.submit(run_cases, [c for _, c in task])] = task
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                broken = False
                for fut in done:
                    task = running.pop(fut)
                    try:
                        rows = fut.result()
                    except BrokenProcessPool:
                        suspects += task
                        broken = True
                        continue
                    except Exception as exc:  # e.g. a case that cannot be pickled
                        rows = [_error_row(c, exc, "worker") for _, c in task]
                    for (i, _), row in zip(task, rows, strict=True):
                        yield i, row
                if broken:
                    for task in running.values():
                        suspects += task
                    running.clear()
                    suspects.sort(key=lambda ic: ic[0])
                    break
        finally:
            for fut in running:
                fut.cancel()
            ex.shutdown(wait=True, cancel_futures=True)


def _run_inline(todo: Task) -> Iterator[tuple[int, dict[str, Any]]]:
    for task in _tasks(todo):
        for i, case in task:
            yield i, run_case(case)


def _dask_client(scheduler: Any) -> tuple[Any, bool]:
    """``(client, owned)`` for an address, a ``distributed.Client`` or a cluster."""
    try:
        import distributed
    except ImportError:
        raise RetempoError(
            "scheduler: running on Dask needs the 'distributed' package "
            "(pip install 'retempo[batch]' or 'distributed>=2024.1')"
        ) from None
    if isinstance(scheduler, distributed.Client):
        return scheduler, False
    if isinstance(scheduler, str):
        return distributed.Client(scheduler), True
    if hasattr(scheduler, "scheduler_address"):  # LocalCluster, SpecCluster, ...
        return distributed.Client(scheduler), True
    raise RetempoError(
        "scheduler: expected an address, a distributed.Client or a cluster, "
        f"got {type(scheduler).__name__}"
    )


def _run_dask(todo: Task, scheduler: Any) -> Iterator[tuple[int, dict[str, Any]]]:
    """Rows from ``distributed.Client.map`` of the same task function. A task
    that fails anyway (its worker died more often than the scheduler's
    ``allowed-failures``) gives error rows."""
    from distributed import as_completed

    client, owned = _dask_client(scheduler)
    try:
        tasks = _tasks(todo)
        futures = client.map(run_cases, [[c for _, c in t] for t in tasks], pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        for fut in as_completed(futures):
            task = by_key[fut.key]
            try:
                rows = fut.result()
            except Exception as exc:
                rows = [_error_row(c, exc, "worker") for _, c in task]
            fut.release()
            for (i, _), row in zip(task, rows, strict=True):
                yield i, row
    finally:
        if owned:
            client.close()


def _progress_bar(enabled: Any, total: int, initial: int) -> Any:
    if enabled is False or callable(enabled) or total == 0:
        return None
    if enabled is None and not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()):
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=initial, unit="case", desc="retempo batch", file=sys.stderr)


def run(
    cases: Iterable[Case],
    jobs: int | None = None,
    out_csv: str | os.PathLike[str] | None = None,
    out_json: str | os.PathLike[str] | None = None,
    resume: bool = True,
    scheduler: Any = None,
    progress: Any = None,
) -> list[dict[str, Any]]:
    """Run ``cases`` and return their rows, in the order of ``cases``.

    Cases of the same take and robot run in one worker, one after another,
    so the take is loaded and retargeted once.

    Args:
        cases: :class:`Case` objects (duplicates by :attr:`Case.key` run once).
        jobs: Worker processes (default ``os.cpu_count()``); ``0`` runs the
            cases one after another in this process (no isolation).
        out_csv, out_json: Files the rows are written to, atomically (a
            temporary file in the same folder, then ``os.replace``), at most
            every :data:`WRITE_INTERVAL_S` while running and at the end.
            Rows already in these files from other cases are kept.
        resume: Skip cases whose key (:data:`KEY_COLUMNS`) is already in
            ``out_json`` or ``out_csv``; their written rows are returned.
            ``False`` starts the files afresh.
        scheduler: Run on Dask instead: a scheduler address
            (``"tcp://host:8786"``), a ``distributed.Client`` or a cluster
            (``LocalCluster``); default the :data:`SCHEDULER_ENV` environment
            variable. Needs the ``batch`` extra (``distributed``).
        progress: ``None``: a tqdm bar when stderr is a terminal and tqdm is
            installed; ``True``/``False``: always/never (the bar needs tqdm);
            a callable: called as ``progress(done, total, row)`` after each case.
    """
    cases = list(cases)
    for c in cases:
        if not isinstance(c, Case):
            raise RetempoError(
                f"cases: expected retempo.batch.Case objects, got {type(c).__name__}"
            )
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 0):
        raise RetempoError(f"jobs: must be a non-negative integer or None, got {jobs!r}")
    csv_path = None if out_csv is None else Path(out_csv)
    json_path = None if out_json is None else Path(out_json)
    for p in (csv_path, json_path):
        if p is not None:
            p.parent.mkdir(parents=True, exist_ok=True)
    unique: dict[tuple, Case] = {}
    for c in cases:
        unique.setdefault(c.key, c)
    keys = list(unique)
    old = _existing([json_path, csv_path]) if resume else []
    written = {_row_key(r): r for r in old}
    todo = [(i, unique[k]) for i, k in enumerate(keys) if k not in written]
    writer = _Writer(csv_path, json_path, old)
    if scheduler is None:
        scheduler = os.environ.get(SCHEDULER_ENV) or None
    total = len(keys)
    done = total - len(todo)
    bar = _progress_bar(progress, total, done)
    results: dict[tuple, dict[str, Any]] = {}
    try:
        rows: Iterator[tuple[int, dict[str, Any]]]
        if not todo:
            rows = iter(())
        elif scheduler is not None:
            rows = _run_dask(todo, scheduler)
        elif jobs == 0:
            rows = _run_inline(todo)
        else:
            n = (os.cpu_count() or 1) if jobs is None else jobs
            rows = _run_local(todo, max(1, min(n, len(todo))))
        for i, row in rows:
            results[keys[i]] = row
            writer.add(i, row)
            done += 1
            if bar is not None:
                bar.set_postfix_str(
                    f"{row.get('take_name')} {row.get('robot_name')}", refresh=False
                )
                bar.update(1)
            elif callable(progress):
                progress(done, total, row)
    finally:
        if bar is not None:
            bar.close()
        writer.flush(force=csv_path is not None or json_path is not None)
    return [results[k] if k in results else written[k] for k in keys]


# ---------------------------------------------------------------- summary


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def summary(rows: Iterable[Mapping[str, Any]]) -> str:
    """A table per robot x speed: cases, feasible %, result without exception
    (ok) %, worst velocity ratio and position violation (the independent
    16x-dense measure), kept keypose fraction (over all keyposes), median
    seconds per case; a total line at the end."""
    rows = list(rows)
    groups: dict[tuple[str, float], list[Mapping[str, Any]]] = {}
    for r in rows:
        label = r.get("robot_name") or _robot_label(str(r.get("robot")))
        groups.setdefault((str(label), float(r.get("speed") or 0.0)), []).append(r)

    def line(name: str, speed: str, rs: list[Mapping[str, Any]]) -> str:
        n = len(rs)
        feas = 100.0 * sum(bool(r.get("feasible")) for r in rs) / n
        ok = 100.0 * sum(bool(r.get("ok")) for r in rs) / n
        vel = [r["max_velocity_ratio"] for r in rs if r.get("max_velocity_ratio") is not None]
        pos = [
            r["max_position_violation_rad"]
            for r in rs
            if r.get("max_position_violation_rad") is not None
        ]
        nk = sum(int(r.get("n_keyposes") or 0) for r in rs)
        kept = sum(int(r.get("n_kept") or 0) for r in rs)
        secs = [r["seconds"] for r in rs if r.get("seconds") is not None]
        return (
            f"{name:<12} {speed:>5} {n:>5} {feas:>7.1f} {ok:>6.1f} "
            f"{_fmt(max(vel) if vel else None, '.3f'):>8} "
            f"{_fmt(max(pos) if pos else None, '.2e'):>10} "
            f"{_fmt(kept / nk if nk else None, '.3f'):>7} "
            f"{_fmt(statistics.median(secs) if secs else None, '.2f'):>7}"
        )

    head = (
        f"{'robot':<12} {'speed':>5} {'cases':>5} {'feas.%':>7} {'ok %':>6} "
        f"{'max v/vm':>8} {'pos. viol.':>10} {'kp kept':>7} {'med. s':>7}"
    )
    out = [head, "-" * len(head)]
    for (name, speed), rs in sorted(groups.items()):
        out.append(line(name, f"{speed:g}", rs))
    if rows:
        out.append("-" * len(head))
        out.append(line("all", "", rows))
    errors: dict[str, int] = {}
    for r in rows:
        if not r.get("ok") and r.get("error_type"):
            errors[str(r["error_type"])] = errors.get(str(r["error_type"]), 0) + 1
    if errors:
        out.append("errors: " + ", ".join(f"{k} {v}" for k, v in sorted(errors.items())))
    return "\n".join(out)


# ---------------------------------------------------------------- command line


def _default_data() -> str | None:
    p = Path("..") / "shared" / "data"
    return str(p) if p.is_dir() else None


@click.command("batch")
@click.option(
    "--data",
    "data_dir",
    type=click.Path(exists=True, file_okay=False),
    default=_default_data,
    required=_default_data() is None,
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
