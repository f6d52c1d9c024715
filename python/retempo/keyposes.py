"""Keyposes: the "stop motions" that survive any tempo (Insight 2).

Detectors are plugins (kind ``"keypose_detectors"``); this module registers:

- ``"variance-minima"``: common local minima of the variance across takes
  (Sec. II-B, Fig. 4). ``data`` is a list of takes ``(angles, frame_times,
  BeatGrid)`` (or objects with ``.positions``, ``.times`` and ``.beats``).
- ``"speed-minima"``: one take; local minima of the joint speed below a
  threshold ("velocity ~ 0 at keyposes", Sec. III-A). For a motion with world
  ``positions()`` the end-effector speed is used.
- ``"manual"``: keyposes given as ``times=`` [s] or beat parameters.

:func:`detect` runs any of them by name; :func:`methods` lists them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import analysis, plugins
from ._validate import FloatArray, as_float_array, check_finite, finite_scalar
from .beats import BeatGrid
from .errors import RetempoError

__all__ = ["Keyposes", "detect", "manual", "methods", "speed_minima", "variance_minima"]


@dataclass(frozen=True, eq=False)
class Keyposes:
    """Detected keyposes.

    Attributes:
        times: Keypose times in [s], increasing.
        beats: Their beat parameters, when a beat grid is known, else ``None``.
        method: Name of the detector.
        scores: Per-keypose value the detector minimised (speed, variance), if any.
    """

    times: FloatArray
    beats: FloatArray | None = None
    method: str = "manual"
    scores: FloatArray | None = None

    def __post_init__(self) -> None:
        t = as_float_array("times", self.times, (0, 1)).reshape(-1)
        check_finite("times", t)
        object.__setattr__(self, "times", t)
        for name in ("beats", "scores"):
            value = getattr(self, name)
            if value is None:
                continue
            arr = as_float_array(name, value, (0, 1)).reshape(-1)
            if arr.shape != t.shape:
                raise RetempoError(f"{name}: has {arr.shape[0]} values but times has {t.shape[0]}")
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return int(self.times.shape[0])

    def __repr__(self) -> str:
        shown = ", ".join(f"{x:.3f}" for x in self.times[:6]) + (", ..." if len(self) > 6 else "")
        return f"Keyposes(method={self.method!r}, n={len(self)}, times=[{shown}] s)"


def _looks_like_take(item: Any) -> bool:
    if isinstance(item, (tuple, list)):
        return len(item) == 3 and hasattr(item[2], "to_beats")
    return hasattr(item, "beats") and hasattr(item, "positions")


def _is_takes(data: Any) -> bool:
    # A 2-tuple of (values, frame_times) is one take without a grid, not a list of takes.
    return (
        isinstance(data, (list, tuple))
        and len(data) > 0
        and all(_looks_like_take(item) for item in data)
    )


def methods() -> list[str]:
    """Names of the installed keypose detectors, sorted."""
    return sorted(plugins.get("keypose_detectors"))


def detect(data: Any, method: str | None = None, *, beats: Any = None, **options: Any) -> Keyposes:
    """Keyposes of ``data`` by the detector ``method`` (see :func:`methods`).

    Args:
        data: A motion (``.times``, ``.log_angles()``), a joint trajectory
            (``.times``, ``.positions``), ``(array, frame_times)``, or for
            ``"variance-minima"`` a list of takes ``(angles, frame_times, BeatGrid)``.
        method: Detector name; default ``"variance-minima"`` for a list of takes,
            else ``"speed-minima"``.
        beats: A :class:`BeatGrid` for the result's beat parameters (for
            ``"manual"`` also beat parameters to place keyposes at).
        options: Passed to the detector.
    """
    if method is None:
        method = "variance-minima" if _is_takes(data) else "speed-minima"
    detector: Callable[..., Any] = plugins.lookup("keypose_detectors", method)
    if beats is not None:
        options["beats"] = beats
    result = detector(data, **options)
    if not isinstance(result, Keyposes):
        raise RetempoError(
            f"keypose detector {method!r} returned {type(result).__name__}, expected Keyposes"
        )
    if result.beats is None and isinstance(beats, BeatGrid):
        result = Keyposes(result.times, beats.to_beats(result.times), result.method, result.scores)
    return result


def _signal(data: Any, signal: str) -> tuple[FloatArray, FloatArray]:
    """Speed [rad/s or m/s] per frame and frame times [s]."""
    if signal not in ("auto", "angles", "positions"):
        raise RetempoError(f"signal: must be 'auto', 'angles' or 'positions', got {signal!r}")
    positions = getattr(data, "positions", None)
    world = callable(positions) and hasattr(data, "log_angles")
    if signal == "positions" and not world:
        raise RetempoError("signal='positions' needs a motion with a positions() method")
    if world and signal != "angles":
        assert positions is not None
        pos = np.asarray(positions(), dtype=float)
        parents = getattr(data, "parents", None)
        if parents is not None and pos.ndim == 3:
            has_child = set(int(p) for p in parents if int(p) >= 0)
            leaves = [j for j in range(pos.shape[1]) if j not in has_child]
            if leaves:
                pos = pos[:, leaves]
        return analysis.joint_speed((pos, analysis.motion_times(data)))
    return analysis.joint_speed(data)


def speed_minima(
    data: Any,
    *,
    beats: BeatGrid | None = None,
    threshold: float = 0.35,
    percentile: float = 50.0,
    min_separation: float = 0.2,
    smooth: float = 0.03,
    signal: str = "auto",
) -> Keyposes:
    """Keyposes of one take at the local minima of its speed.

    The speed is the norm over joints of the joint-angle velocity, or, for a
    motion with world ``positions()`` (and ``signal`` ``"auto"`` or
    ``"positions"``), of the end-effector (leaf joint) velocities. A minimum
    counts when it is below ``threshold * percentile(speed, percentile)``
    after Gaussian smoothing over ``smooth`` [s]; of minima closer than
    ``min_separation`` [s] the slowest wins (see
    :func:`retempo.analysis.speed_minima`). ``scores`` are the smoothed speeds.
    """
    speed, times = _signal(data, signal)
    idx, values = analysis.speed_minima(
        speed,
        times,
        threshold=threshold,
        percentile=percentile,
        min_separation=min_separation,
        smooth=smooth,
    )
    t = times[idx]
    u = None if beats is None else _grid(beats).to_beats(t)
    return Keyposes(t, u, "speed-minima", values)


def _grid(beats: Any) -> BeatGrid:
    if not isinstance(beats, BeatGrid):
        raise RetempoError(f"beats: expected a BeatGrid, got {type(beats).__name__}")
    return beats


def _local_minima(v: FloatArray) -> Any:
    return np.flatnonzero((v[1:-1] <= v[:-2]) & (v[1:-1] < v[2:])) + 1


def group_labels(takes: Sequence[Any], groups: Any) -> list[Any]:
    if groups is not None:
        labels = list(groups)
        if len(labels) != len(takes):
            raise RetempoError(f"groups: has {len(labels)} labels but there are {len(takes)} takes")
        return labels
    labels = []
    for take in takes:
        grid = take[2] if isinstance(take, (tuple, list)) else take.beats
        # Takes danced to the same tempo (within 1 %) form one group.
        labels.append(round(math.log(grid.bpm()) / math.log(1.01)))
    return labels


def variance_minima(
    data: Any,
    *,
    beats: BeatGrid | None = None,
    levels: int = 5,
    samples_per_beat: int = 32,
    groups: Any = None,
    threshold: float = 0.25,
    tolerance: float = 0.125,
    min_separation: float = 0.25,
    align: bool = True,
) -> Keyposes:
    """Common local minima of the variance across takes (Sec. II-B, Fig. 4).

    Every take is decomposed into a ``levels``-layer hierarchical B-spline with
    knots on its beats, reconstructed on a common beat axis, and the variance
    of Eq. 9 is summed over joints: once over all takes, and once per group
    (per tempo by default, or by the ``groups`` labels). A keypose is a local
    minimum of the all-takes variance that lies below ``threshold`` times its
    median and has, in every group of at least two takes, a local minimum within
    ``tolerance`` beats. Of minima closer than ``min_separation`` beats the
    lowest wins.

    With ``align`` (the default) the takes are first put in step by whole
    beats (:func:`retempo.analysis.beat_offsets`): grids estimated from each
    take's own motion count from the take's first beat, so repeats of a
    phrase that start at different points of it would otherwise be compared
    out of step and share no minima. Takes already in step keep their beats.

    Args:
        data: List of takes ``(angles, frame_times, BeatGrid)``.
        beats: Grid for the returned times; default the first take's grid.
        align: Put the other takes' beat labels in step with the first take's.

    Returns:
        :class:`Keyposes` with beat parameters and times on the first take's
        (or ``beats``') time axis; ``scores`` are the all-takes variance.
    """
    if not _is_takes(data) or len(data) < 2:
        raise RetempoError(
            "data: variance-minima needs a list of at least 2 takes "
            "(angles, frame_times, BeatGrid), not one motion"
        )
    thr = finite_scalar("threshold", threshold)
    tol = finite_scalar("tolerance", tolerance)
    sep = finite_scalar("min_separation", min_separation)
    if thr <= 0 or tol < 0 or sep < 0:
        raise RetempoError("threshold must be > 0; tolerance and min_separation >= 0")
    labels = group_labels(data, groups)
    takes: Any = data
    if align:
        offsets = analysis.beat_offsets(data)
        if offsets.any():
            takes = analysis.shift_beats(data, offsets)
    aligned, u = analysis.reconstruct_takes(takes, levels, samples_per_beat, return_beats=True)
    var_all = analysis.mean_variance(aligned)[1].sum(axis=1)
    group_minima = []
    for label in dict.fromkeys(labels):
        members = [i for i, lab in enumerate(labels) if lab == label]
        if len(members) >= 2:
            var_g = analysis.mean_variance(aligned[members])[1].sum(axis=1)
            group_minima.append(u[_local_minima(var_g)])
    cand = _local_minima(var_all)
    cand = cand[var_all[cand] < thr * float(np.median(var_all))]
    common = [
        i
        for i in cand
        if all(m.size and np.min(np.abs(m - u[i])) <= tol + 1e-12 for m in group_minima)
    ]
    kept: list[int] = []
    for i in sorted(common, key=lambda i: var_all[i]):
        if all(abs(u[i] - u[k]) >= sep for k in kept):
            kept.append(int(i))
    kept.sort()
    ub = u[kept]
    first = data[0]
    grid = (
        _grid(beats)
        if beats is not None
        else (first[2] if isinstance(first, (tuple, list)) else first.beats)
    )
    return Keyposes(grid.to_time(ub), ub, "variance-minima", var_all[kept])


def manual(
    data: Any = None,
    *,
    times: Any = None,
    beats: Any = None,
    grid: BeatGrid | None = None,
) -> Keyposes:
    """Keyposes given by hand: ``times=`` [s], or beat parameters.

    Beat parameters come as ``beats=`` (an array) with ``grid=`` the
    :class:`BeatGrid`; when ``beats=`` is itself a grid it only labels
    ``times=`` with beat parameters. ``data`` is ignored (it may carry a
    ``.beats`` grid, used when no grid is given).
    """
    if isinstance(beats, BeatGrid):
        grid, beats = beats, None
    if grid is None and isinstance(getattr(data, "beats", None), BeatGrid):
        grid = data.beats
    if (times is None) == (beats is None):
        raise RetempoError("manual: give exactly one of times= [s] or beats= (beat parameters)")
    if times is not None:
        t = np.sort(as_float_array("times", times, (0, 1)).reshape(-1))
        check_finite("times", t)
        u = None if grid is None else np.asarray(_grid(grid).to_beats(t), dtype=float)
        return Keyposes(t, u, "manual")
    if grid is None:
        raise RetempoError("manual: beats= (beat parameters) needs grid= (a BeatGrid)")
    u = np.sort(as_float_array("beats", beats, (0, 1)).reshape(-1))
    check_finite("beats", u)
    return Keyposes(np.asarray(_grid(grid).to_time(u), dtype=float), u, "manual")
