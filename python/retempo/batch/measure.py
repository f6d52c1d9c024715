"""What a result achieved, measured independently of the scaler's own report:
limits on a 16x denser grid, keyposes, holds and detail kept."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._interp import interp_rows
from .rows import one_line

DENSITY = 16
"""The independent limit check samples each output interval this many times."""


KEPT_TIME_MS = 5.0
"""A keypose is kept when it is on its target beat within this [ms] ..."""


KEPT_POSTURE_DEG = 0.5
"""... its posture is within this [deg] of the original (every joint) ..."""


KEPT_VELOCITY = 0.01
"""... and every joint's |v| is at most this fraction of its limit."""


def _finite(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def fill_measures(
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
            f"beat {m['beat']:.4g}: {m['error_deg']:.3g} deg, {one_line(m['reason'])}"
            for m in missed
        )
    energy = np.asarray(rep.retained_energy, dtype=float)
    row["retained_energy"] = ";".join(f"{e:.4f}" for e in energy)
    row["retained_energy_min"] = _finite(energy.min()) if energy.size else None
    row["detail_kept_fraction"] = detail_kept(result, traj, grid, target)
    if rep.adjustments:
        row["adjustments"] = "; ".join(
            one_line(str(a.get("detail") or a.get("kind"))) for a in rep.adjustments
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
    from ..perform import Performer
    from ..scaling.temporal import scale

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
