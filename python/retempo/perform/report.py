"""A performance as a trajectory, and its report."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validate import FloatArray
from ..trajectory import JointTrajectory
from .performer import Performer


def stream_trajectory(performer: Performer, beat_times: Any) -> JointTrajectory:
    """The commands of :meth:`Performer.stream` over ``beat_times`` [s] as a
    :class:`JointTrajectory` over :attr:`Performer.joint_names`."""
    rows = list(performer.stream(beat_times))
    times = np.array([t for t, _ in rows])
    q = np.stack([p for _, p in rows])
    return JointTrajectory(q, performer.joint_names, times=times)


def performance_report(
    performer: Performer, beat_times: FloatArray, traj: JointTrajectory
) -> dict[str, Any]:
    """Summary of a performance: beat prediction errors, re-plans, and the
    limits measured on a grid 8x denser than the commands."""
    lim = performer.limits
    t = traj.times
    q_d, v_d = performer.sample(np.linspace(t[0], t[-1], (t.size - 1) * 8 + 1))
    errors = [e["error"] for e in performer.log if e["kind"] == "beat" and e["error"] is not None]
    replans = [e for e in performer.log if e["kind"] == "replan"]
    return {
        "beats": int(beat_times.size),
        "duration_s": float(t[-1] - t[0]),
        "rate_hz": performer.rate,
        "replans": len(replans),
        "adjustments": [e for e in performer.log if e["kind"] == "adjustment"],
        "stops": [e for e in performer.log if e["kind"] == "stop"],
        "pauses": [e for e in performer.log if e["kind"] == "pause"],
        "warnings": [e["detail"] for e in performer.log if e["kind"] == "warning"],
        "beat_prediction_error_s": {
            "median_abs": float(np.median(np.abs(errors))) if errors else None,
            "max_abs": float(np.max(np.abs(errors))) if errors else None,
        },
        "max_position_violation_rad": float(
            max(0.0, np.max(q_d - lim.upper), np.max(lim.lower - q_d))
        ),
        "max_velocity_ratio": float(np.max(np.abs(v_d) / lim.velocity)),
        "tempo_bpm": {
            "start": float(60.0 / np.diff(beat_times[:3]).mean()),
            "end": float(60.0 / np.diff(beat_times[-3:]).mean()),
        },
    }
