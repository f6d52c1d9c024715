"""retempo's scaling against the baselines, on the same input and limits."""

from __future__ import annotations

import inspect
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._interp import interp_rows
from .._io import atomic_write_text
from ..errors import InfeasibleError
from ..trajectory import JointTrajectory
from . import baselines
from .decomposition import keypose_beats
from .measures import keypose_errors, plateau, range_kept
from .plan import resolve
from .temporal import infeasible_policy, scale

__all__ = ["Comparison", "compare"]

METHODS = ("retempo", "naive", "clip", "pollard")

_SCALE_POLICY: str = inspect.signature(scale).parameters["policy"].default
"""The default ``policy`` of :func:`retempo.scale`, which :func:`compare` shares."""


@dataclass
class Comparison:
    """One row per method; see :meth:`format`."""

    rows: dict[str, dict[str, Any]]
    trajectories: dict[str, JointTrajectory]
    joints: tuple[str, ...]
    most_limited_joint: str
    notes: list[str] = field(default_factory=list)
    feasible: bool = True
    """Whether retempo's result meets the limits (``report.feasible``)."""
    infeasible: str | None = None
    """Why not: the message of the :class:`InfeasibleError` it raised, if any."""

    def format(self) -> str:
        head = (
            f"{'method':<9} {'max v/vmax':>10} {'pos. viol.':>11} {'keypose err med/max':>20} "
            f"{'detail kept':>12} {'range kept':>11} {'plateau':>8} {'tempo err':>10}"
        )
        lines = [head, "-" * len(head)]
        for name, r in self.rows.items():
            lines.append(
                f"{name:<9} {r['velocity_ratio']:>10.3f} {r['position_violation']:>7.4f} rad"
                f" {r['keypose_error_deg']:>7.2f} / {r['keypose_error_max_deg']:>6.2f} deg"
                f" {r['detail']:>12.1%} {r['range_kept']:>11.1%} {r['plateau_s']:>6.2f} s"
                f" {r['tempo_error_ms']:>7.1f} ms"
            )
        lines += self.notes
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The table as plain data (units in the keys), with each method's
        per-keypose errors, for JSON."""
        return {
            "methods": {k: dict(v) for k, v in self.rows.items()},
            "joints": list(self.joints),
            "most_limited_joint": self.most_limited_joint,
            "feasible": self.feasible,
            "infeasible": self.infeasible,
            "notes": list(self.notes),
        }

    def save(self, path: Any) -> None:
        """Write :meth:`to_dict` as JSON, atomically."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")


def _stop_times(traj: JointTrajectory, cols: list[int], around: np.ndarray, half: float):
    """Time of the slowest moment within ``half`` s of each time in ``around``."""
    speed = np.linalg.norm(np.gradient(traj.positions[:, cols], traj.times, axis=0), axis=1)
    out = np.empty(around.size)
    for i, t in enumerate(around):
        win = np.flatnonzero(np.abs(traj.times - t) <= half)
        out[i] = traj.times[win[np.argmin(speed[win])]] if win.size else np.nan
    return out


def compare(
    trajectory: JointTrajectory,
    beats: Any,
    *,
    speed: float | None = None,
    target_beats: Any = None,
    robot: Any = None,
    limits: Any = None,
    rate: float | None = None,
    keyposes: Any = "auto",
    policy: str = _SCALE_POLICY,
    on_infeasible: str | None = None,
    ours: Any = None,
) -> Comparison:
    """Scale ``trajectory`` with :func:`retempo.scale` and each baseline, and
    measure: the largest velocity / limit and position violation (on the
    samples), the median and worst keypose posture error against the
    original [deg] (and each keypose's, in ``keypose_errors_deg``), the
    detail kept (the share of the original's detail above a quarter beat
    that the output reproduces), the range of motion kept (median over the
    joints that move of the 5-95 % range against the time-scaled
    original's, :func:`retempo.scaling.measures.range_kept`), the longest
    velocity plateau (some joint within 1 % of v_max [s],
    :func:`retempo.scaling.measures.plateau`), and the tempo error (mean
    distance between each target keypose time and the slowest moment of the
    output near it [ms]).

    ``policy`` (or its newer name ``on_infeasible``) is passed to
    :func:`retempo.scale` (same default). When retempo
    cannot meet the limits its best effort is measured, a note says so and
    :attr:`Comparison.feasible` is False.

    ``ours``: a :class:`retempo.ScaleResult` of :func:`retempo.scale` with
    these same arguments, measured instead of scaling again (the corpus
    runner has one already)."""
    policy = infeasible_policy(policy, on_infeasible)
    common = dict(speed=speed, target_beats=target_beats, robot=robot, limits=limits, rate=rate)
    plan = resolve(trajectory, beats, **common)
    kp = keypose_beats(keyposes, plan, plan.source_columns())
    notes = []
    outputs: dict[str, JointTrajectory] = {}
    infeasible = None
    if ours is None:
        try:
            ours = scale(trajectory, beats, keyposes=kp, policy=policy, **common)
        except InfeasibleError as exc:
            if exc.result is None:
                raise
            ours, infeasible = exc.result, str(exc)
    feasible = infeasible is None and bool(ours.report.feasible)
    if not feasible:
        notes.append(f"retempo: infeasible ({len(ours.report.problems)} segment/joint pairs)")
    outputs["retempo"] = ours.trajectory
    outputs["naive"] = baselines.naive(trajectory, beats, **common)
    outputs["clip"] = baselines.clip(trajectory, beats, **common)
    outputs["pollard"] = baselines.pollard(trajectory, beats, **common)
    lim = plan.limits
    src = plan.source_columns()
    kp_src = interp_rows(plan.source.to_time(kp), trajectory.times, src)
    kp_times = np.asarray(plan.target.to_time(kp), dtype=float)
    beat = float(np.median(np.diff(plan.target.times)))

    from scipy.ndimage import gaussian_filter1d

    sigma = 0.25 * beat * plan.rate

    def detail(x: np.ndarray) -> np.ndarray:
        return x - gaussian_filter1d(x, sigma, axis=0, mode="nearest")

    original = outputs["naive"].positions[:, [outputs["naive"].index(n) for n in plan.scaled]]
    reference = detail(original)

    rows = {}
    for name in ("naive", "retempo", "clip", "pollard"):
        t = outputs[name]
        cols = [t.index(n) for n in plan.scaled]
        q = t.positions[:, cols]
        v = np.diff(q, axis=0) / np.diff(t.times)[:, None]
        viol = float(max(0.0, np.max(q - lim.upper), np.max(lim.lower - q)))
        errs = keypose_errors(interp_rows(kp_times, t.times, q), kp_src) if kp.size else None
        if errs is not None:
            stops = _stop_times(t, cols, kp_times, 0.25 * beat)
            tempo = float(np.nanmean(np.abs(stops - kp_times)) * 1e3)
        else:
            tempo = float("nan")
        # The original's detail (band above a quarter beat) that the output reproduces.
        kept = float(np.sum(detail(q) * reference) / np.sum(reference * reference))
        rows[name] = {
            "velocity_ratio": float(np.max(np.abs(v) / lim.velocity)),
            "position_violation": viol,
            "keypose_error_deg": float(np.median(errs)) if errs is not None else float("nan"),
            "keypose_error_max_deg": float(np.max(errs)) if errs is not None else float("nan"),
            "keypose_errors_deg": [] if errs is None else [float(e) for e in errs],
            "detail": kept,
            "range_kept": range_kept(q, original),
            "plateau_s": plateau(q, 1.0 / float(np.median(np.diff(t.times))), lim.velocity),
            "tempo_error_ms": tempo,
        }
    fast = outputs["naive"]
    cols = [fast.index(n) for n in plan.scaled]
    ratio = np.abs(np.diff(fast.positions[:, cols], axis=0)).max(axis=0) * plan.rate / lim.velocity
    return Comparison(
        rows={k: rows[k] for k in METHODS},
        trajectories=outputs,
        joints=plan.scaled,
        most_limited_joint=plan.scaled[int(np.argmax(ratio))],
        notes=notes,
        feasible=feasible,
        infeasible=infeasible,
    )
