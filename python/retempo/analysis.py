"""The observation analysis of Sec. II-B: takes on a common beat axis, their
mean and variance (Eq. 8-9), and the energy of each hierarchical layer.

A *take* is ``(angles, frame_times, beat_grid)``: joint angles of shape
``(frames, joints, dim)`` (e.g. the 3-D log-space angles of Sec. II) or
``(frames, joints)`` (1-D robot joint angles), their frame times [s], and the
:class:`retempo.BeatGrid` of the music it was danced to. Objects with
``.positions``, ``.times`` and ``.beats`` (such as
:class:`retempo.examples.SyntheticDance`) are accepted as takes too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ._interp import interp_rows
from ._validate import FloatArray, as_float_array, check_finite, check_increasing, int_at_least
from .errors import RetempoError

__all__ = [
    "align_takes",
    "beat_offsets",
    "common_beats",
    "joint_speed",
    "joint_speeds",
    "layer_energy",
    "mean_variance",
    "motion_samples",
    "reconstruct_takes",
    "shift_beats",
    "smooth_speed",
    "speed_minima",
]


def _frame_times(name: str, times: Any, frames: int) -> FloatArray:
    t = as_float_array(name, times, 1)
    if t.shape[0] != frames:
        raise RetempoError(f"{name}: has {t.shape[0]} times but the motion has {frames} frames")
    check_finite(name, t)
    check_increasing(name, t)
    return t


def motion_times(data: Any) -> Any:
    """A motion's frame times: ``.times``, or the older ``.frame_times`` of a
    motion-like object written for earlier versions (a method or a value)."""
    times = getattr(data, "times", None)
    if times is None:
        times = data.frame_times
    return times() if callable(times) else times


def _samples(data: Any, name: str) -> tuple[FloatArray, FloatArray]:
    """Like :func:`motion_samples`, but values keep their trailing axes
    (``(frames, joints)`` or ``(frames, joints, dim)``; 1-D values become
    ``(frames, 1)``)."""
    if isinstance(data, tuple) and len(data) == 2:
        values, times = data
    elif hasattr(data, "log_angles"):
        times = motion_times(data)
        values = data.log_angles()
    elif hasattr(data, "times") and hasattr(data, "positions"):
        times = data.times
        values = data.positions() if callable(data.positions) else data.positions
    else:
        raise RetempoError(
            f"{name}: expected (values, frame_times), a joint trajectory (.times, .positions) "
            f"or a motion (.times, .log_angles()), got {type(data).__name__}"
        )
    v = as_float_array(f"{name} values", values, (1, 2, 3))
    if v.ndim == 1:
        v = v.reshape(-1, 1)
    if v.shape[0] < 2 or math.prod(v.shape[1:]) < 1:
        raise RetempoError(f"{name}: need at least 2 frames and 1 channel, got shape {v.shape}")
    check_finite(f"{name} values", v)
    return v, _frame_times(f"{name} frame_times", times, v.shape[0])


def motion_samples(data: Any, name: str = "data") -> tuple[FloatArray, FloatArray]:
    """``(values (frames, channels), frame_times (frames,) [s])`` from any motion-like ``data``.

    Accepted: a ``(values, frame_times)`` tuple with values ``(frames, ...)``; an
    object with ``.times`` and ``.positions`` (a joint trajectory); an object
    with ``.frame_times`` and ``.log_angles()`` (a motion). Trailing axes are
    flattened into channels.
    """
    v, t = _samples(data, name)
    return v.reshape(v.shape[0], -1), t


def _take(take: Any, i: int) -> tuple[FloatArray, FloatArray, Any]:
    if isinstance(take, (tuple, list)) and len(take) == 3:
        angles, times, grid = take
    elif hasattr(take, "beats") and hasattr(take, "times") and hasattr(take, "positions"):
        angles, times, grid = take.positions, take.times, take.beats
    else:
        raise RetempoError(
            f"takes[{i}]: expected (angles, frame_times, BeatGrid), got {type(take).__name__}"
        )
    a = as_float_array(f"takes[{i}] angles", angles, (2, 3))
    if a.ndim == 2:
        a = a[:, :, None]
    if a.shape[0] < 2 or a.shape[1] < 1 or a.shape[2] < 1:
        raise RetempoError(f"takes[{i}] angles: need (frames >= 2, joints, dim), got {a.shape}")
    check_finite(f"takes[{i}] angles", a)
    t = _frame_times(f"takes[{i}] frame_times", times, a.shape[0])
    if not hasattr(grid, "to_beats") or not hasattr(grid, "n_beats"):
        raise RetempoError(f"takes[{i}]: third item must be a BeatGrid, got {type(grid).__name__}")
    return a, t, grid


def _takes(takes: Any) -> list[tuple[FloatArray, FloatArray, Any, FloatArray]]:
    if isinstance(takes, (str, bytes)) or not isinstance(takes, Sequence) or len(takes) == 0:
        raise RetempoError("takes: expected a non-empty list of (angles, frame_times, BeatGrid)")
    out = []
    shape = None
    for i, take in enumerate(takes):
        a, t, grid = _take(take, i)
        if shape is None:
            shape = a.shape[1:]
        elif a.shape[1:] != shape:
            raise RetempoError(
                f"takes[{i}] angles: joints x dim {a.shape[1:]} differ from takes[0]'s {shape}"
            )
        out.append((a, t, grid, np.asarray(grid.to_beats(t), dtype=float)))
    return out


def _common_grid(prepared: list[tuple[Any, Any, Any, FloatArray]], spb: int) -> FloatArray:
    lo = max(max(0.0, float(u[0])) for *_, u in prepared)
    hi = min(min(float(g.n_beats - 1), float(u[-1])) for _, _, g, u in prepared)
    k0, k1 = math.ceil(lo * spb - 1e-9), math.floor(hi * spb + 1e-9)
    if k1 - k0 < 1:
        raise RetempoError(
            f"takes: they share no common beat range (beats {lo:g}..{hi:g}); "
            f"each take must cover the same beats of its grid"
        )
    # Ends within rounding of a take's first/last frame count as covered.
    return np.arange(k0, k1 + 1, dtype=float) / spb


def common_beats(takes: Any, samples_per_beat: int = 32) -> FloatArray:
    """The beat parameters ``k / samples_per_beat`` inside the beats every take covers."""
    return _common_grid(_takes(takes), int_at_least("samples_per_beat", samples_per_beat, 1))


def align_takes(takes: Any, samples_per_beat: int = 32, *, return_beats: bool = False) -> Any:
    """Resample every take onto the common beat parameter ``u = k / samples_per_beat``.

    Each take's frames get beat parameters ``grid.to_beats(frame_times)``; the
    angles are interpolated linearly in beat space over the beats that all
    takes share (clipped to ``[0, n_beats - 1]`` of every grid).

    Args:
        takes: List of ``(angles (frames, joints, dim) or (frames, joints),
            frame_times [s], BeatGrid)``.
        samples_per_beat: Samples per beat of the common axis.
        return_beats: Also return the common beat parameters.

    Returns:
        ``aligned`` of shape ``(takes, samples, joints, dim)`` (``dim = 1`` for
        2-D angles), or ``(aligned, u)`` with ``return_beats=True``.
    """
    prepared = _takes(takes)
    u = _common_grid(prepared, int_at_least("samples_per_beat", samples_per_beat, 1))
    aligned = np.stack([interp_rows(u, uf, a) for a, _, _, uf in prepared])
    return (aligned, u) if return_beats else aligned


def beat_offsets(
    takes: Any,
    samples_per_beat: int = 8,
    *,
    max_shift: int | None = None,
    min_overlap: float = 0.5,
    keep: float = 0.05,
) -> Any:
    """Whole-beat shifts that put repeats of a phrase on common beat labels.

    :func:`align_takes` compares beat ``u`` of every take with beat ``u`` of
    the others, which assumes every grid counts from the same beat of the
    music. Grids estimated from each take's own motion
    (:func:`retempo.beats.from_motion`) do not: their beat 0 is the take's
    first beat, so repeats that start at different points of the phrase (a
    dancer standing still first, a capture started late) are compared out of
    step and their variance shows no common minima.

    For each take ``i`` this returns the integer ``k_i`` (``k_0 = 0``) such
    that its beat ``u`` matches beat ``u + k_i`` of the first take: the shift
    minimising the mean squared difference of the angles, sampled
    ``samples_per_beat`` times per beat, over the beats both cover (at least
    ``min_overlap`` of the shorter take and 2 beats). A shift of 0 is kept
    unless another one is better by more than ``keep`` (relative), so takes
    that are already in step, or whose choreography repeats, stay as they are.

    Args:
        takes: List of ``(angles, frame_times, BeatGrid)`` (see :func:`align_takes`).
        max_shift: Largest shift tried [beats]; default any with enough overlap.

    Returns:
        Integer array of shape ``(takes,)``; apply it with :func:`shift_beats`.
    """
    prepared = _takes(takes)
    spb = int_at_least("samples_per_beat", samples_per_beat, 1)
    overlap = float(min_overlap)
    if not 0 < overlap <= 1:
        raise RetempoError(f"min_overlap: must be in (0, 1], got {min_overlap!r}")
    tol = float(keep)
    if not (math.isfinite(tol) and tol >= 0):
        raise RetempoError(f"keep: must be >= 0, got {keep!r}")
    limit = None if max_shift is None else int_at_least("max_shift", max_shift, 0)
    sampled = []
    for a, _, _, uf in prepared:
        k0, k1 = math.ceil(float(uf[0]) * spb - 1e-9), math.floor(float(uf[-1]) * spb + 1e-9)
        u = np.arange(k0, k1 + 1, dtype=float) / spb
        sampled.append((k0, interp_rows(u, uf, a).reshape(u.shape[0], -1)))
    ref_k0, ref = sampled[0]
    out = np.zeros(len(prepared), dtype=np.int64)
    for i, (k0, x) in enumerate(sampled[1:], start=1):
        need = max(2 * spb, int(overlap * min(ref.shape[0], x.shape[0])))
        best: tuple[float, int] | None = None
        zero = math.inf
        # Take i's sample j sits at beat (k0 + j) / spb; shifted by k beats it
        # meets the reference's sample j + k0 - ref_k0 + k * spb.
        lo = -((k0 - ref_k0) // spb) - x.shape[0] // spb - 1
        hi = (ref_k0 - k0) // spb + ref.shape[0] // spb + 1
        for k in range(lo, hi + 1):
            if limit is not None and abs(k) > limit:
                continue
            d = k0 - ref_k0 + k * spb
            j0, j1 = max(0, -d), min(x.shape[0], ref.shape[0] - d)
            if j1 - j0 < need:
                continue
            err = float(np.mean((x[j0:j1] - ref[j0 + d : j1 + d]) ** 2))
            if k == 0:
                zero = err
            if best is None or err < best[0]:
                best = (err, k)
        if best is not None and not zero <= (1.0 + tol) * best[0]:
            out[i] = best[1]
    return out


def _shift_grid(grid: Any, k: int, i: int) -> Any:
    from ._beatgrid import BeatGrid

    t = np.asarray(grid.times, dtype=float)
    if k > 0:
        # Beat labels grow by k: k more beats in front, one first interval apart.
        t = np.concatenate([t[0] - (t[1] - t[0]) * np.arange(k, 0, -1), t])
    elif k < 0:
        if t.shape[0] + k < 2:
            raise RetempoError(f"offsets[{i}] = {k}: the grid has only {t.shape[0]} beats")
        t = t[-k:]
    return BeatGrid(t)


def shift_beats(takes: Any, offsets: Any) -> list[tuple[FloatArray, FloatArray, Any]]:
    """The takes with their beat grids relabelled: beat ``u`` of take ``i``
    becomes beat ``u + offsets[i]`` (beat times unchanged; the map before the
    first beat continues with the first interval, as :class:`BeatGrid` does).
    Returns ``(angles, frame_times, BeatGrid)`` tuples."""
    prepared = _takes(takes)
    k = np.asarray(offsets)
    if k.shape != (len(prepared),) or not np.issubdtype(k.dtype, np.integer):
        raise RetempoError(f"offsets: expected {len(prepared)} integers, got {offsets!r}")
    return [
        (a, t, _shift_grid(grid, int(k[i]), i) if k[i] else grid)
        for i, (a, t, grid, _) in enumerate(prepared)
    ]


def reconstruct_takes(
    takes: Any,
    levels: int = 5,
    samples_per_beat: int = 32,
    *,
    spacing: float = 1.0,
    return_beats: bool = False,
) -> Any:
    """Like :func:`align_takes`, but each take is first decomposed into a
    ``levels``-layer hierarchical B-spline in beat space (knots on the beats,
    Sec. II-A) and the reconstruction is sampled on the common beat axis, as
    for the variance sequences of Fig. 4."""
    from .bspline import fit_hierarchy

    prepared = _takes(takes)
    u = _common_grid(prepared, int_at_least("samples_per_beat", samples_per_beat, 1))
    out = []
    for a, _, _, uf in prepared:
        frames, joints, dim = a.shape
        h = fit_hierarchy(uf, a.reshape(frames, -1), levels=levels, spacing=spacing)
        lo, hi = h.domain
        out.append(h(np.clip(u, lo, hi)).reshape(u.shape[0], joints, dim))
    aligned = np.stack(out)
    return (aligned, u) if return_beats else aligned


def _homogeneous(a: FloatArray) -> FloatArray:
    """h(a) = (a, 1) / |(a, 1)| along the last axis (Sec. II-B)."""
    ones = np.ones(a.shape[:-1] + (1,))
    v = np.concatenate([a, ones], axis=-1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def mean_variance(aligned: Any) -> tuple[FloatArray, FloatArray]:
    """Mean (Eq. 8) and variance (Eq. 9) over the takes axis.

    ``d_j(u) = 1/(N-1) * sum_i (1 - h(v_j^i(u)) . h(mean_j(u)))`` with the
    homogeneous map ``h(a) = (a, 1)/|(a, 1)|``, which counts both magnitude and
    direction differences.

    Args:
        aligned: ``(takes, samples, joints, dim)`` or ``(takes, samples, joints)``
            (1-D angles), ``takes >= 2``; see :func:`align_takes`.

    Returns:
        ``(mean, variance)``: mean of shape ``aligned.shape[1:]`` and variance of
        shape ``(samples, joints)``.
    """
    arr = as_float_array("aligned", aligned, (3, 4))
    check_finite("aligned", arr)
    if arr.shape[0] < 2:
        raise RetempoError(f"aligned: need at least 2 takes for a variance, got {arr.shape[0]}")
    v = arr if arr.ndim == 4 else arr[..., None]
    n = v.shape[0]
    mean = v.mean(axis=0)
    dots = np.einsum("isjd,sjd->isj", _homogeneous(v), _homogeneous(mean))
    # Each term is >= 0 in exact arithmetic; clip the rounding so log plots work.
    variance = np.maximum((1.0 - dots).sum(axis=0) / (n - 1), 0.0)
    return (mean if arr.ndim == 4 else mean[..., 0]), variance


def layer_energy(
    hierarchy: Any,
    u: Any = None,
    *,
    per_channel: bool = False,
    center: bool = False,
) -> FloatArray:
    """Each layer's share of the signal energy.

    The energy of layer ``k`` is the mean of ``f_k(u)**2`` over ``u``; shares
    are the energies divided by their sum over layers, so they add up to 1 (an
    all-zero hierarchy gives zeros). Comparing takes at different tempi shows
    Insight 1: the fine layers' shares fall as the tempo rises.

    Args:
        hierarchy: A :class:`retempo.Hierarchy` (from :func:`retempo.fit_hierarchy`).
        u: Parameters to average over; default a dense uniform grid over the
            domain (16 samples per finest knot interval).
        per_channel: Shares per channel, shape ``(levels, channels)``, instead of
            over all channels together, shape ``(levels,)``.
        center: Remove each channel's mean from layer 0 first, so the posture
            offset does not count as energy.
    """
    layers = getattr(hierarchy, "layers", None)
    if not layers:
        raise RetempoError(
            f"hierarchy: expected a retempo Hierarchy, got {type(hierarchy).__name__}"
        )
    lo, hi = hierarchy.domain
    if u is None:
        finest = layers[-1]
        uu = np.linspace(lo, hi, 16 * finest.n_intervals + 1)
    else:
        uu = as_float_array("u", u, 1)
        check_finite("u", uu)
        if uu.shape[0] == 0:
            raise RetempoError("u: must contain at least one parameter")
        outside = np.flatnonzero((uu < lo) | (uu > hi))
        if outside.size:
            i = int(outside[0])
            raise RetempoError(f"u[{i}] = {float(uu[i])!r} is outside the domain [{lo:g}, {hi:g}]")
    energy = []
    for k, layer in enumerate(layers):
        f = layer(uu)
        if center and k == 0:
            f = f - f.mean(axis=0, keepdims=True)
        energy.append((f**2).mean(axis=0))
    e = np.asarray(energy)
    if not per_channel:
        e = e.sum(axis=1)
    total = e.sum(axis=0, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(total > 0, e / np.where(total > 0, total, 1.0), 0.0)
    return share


def joint_speed(data: Any, name: str = "data") -> tuple[FloatArray, FloatArray]:
    """``(speed (frames,), frame_times [s])``: the Euclidean norm over all channels
    of the velocity (central differences), in channel units per second.

    ``data`` is anything :func:`motion_samples` accepts; for a motion with a
    ``positions()`` method and ``parents`` (world joint positions), pass
    ``(motion.positions()[:, leaves], motion.times)`` to get end-effector
    speed in [m/s].
    """
    values, times = motion_samples(data, name)
    if values.shape[0] < 3:
        raise RetempoError(f"{name}: need at least 3 frames for a speed, got {values.shape[0]}")
    velocity = np.gradient(values, times, axis=0)
    return np.linalg.norm(velocity, axis=1), times


def joint_speeds(data: Any, name: str = "data") -> tuple[FloatArray, FloatArray]:
    """``(speeds (frames, joints), frame_times [s])``: the speed of every joint.

    For a motion with world ``positions()`` (and ``frame_times``), the speed of
    each joint's world position [m/s], root included. Otherwise ``data`` is
    anything :func:`motion_samples` accepts, with values ``(frames, joints[,
    dim])``, and a joint's speed is the norm of its velocity over ``dim`` (for
    1-D joints, the absolute velocity). Velocities are central differences.
    """
    positions = getattr(data, "positions", None)
    if callable(positions) and hasattr(data, "log_angles"):
        ft = motion_times(data)
        values = as_float_array(f"{name} positions()", positions(), 3)
        check_finite(f"{name} positions()", values)
        times = _frame_times(f"{name} frame_times", ft, values.shape[0])
    else:
        values, times = _samples(data, name)
    if values.shape[0] < 3:
        raise RetempoError(f"{name}: need at least 3 frames for a speed, got {values.shape[0]}")
    velocity = np.gradient(values, times, axis=0)
    if velocity.ndim == 2:
        return np.abs(velocity), times
    return np.linalg.norm(velocity, axis=2), times


def smooth_speed(speed: Any, times: Any, smooth: float) -> FloatArray:
    """``speed`` low-passed by a Gaussian of standard deviation ``smooth`` [s]
    (0 returns it unchanged); mocap jitter otherwise makes many tiny minima."""
    s = as_float_array("speed", speed, 1)
    t = as_float_array("times", times, 1)
    if s.shape != t.shape:
        raise RetempoError(f"speed: has {s.shape[0]} values but times has {t.shape[0]}")
    check_finite("speed", s)
    sigma = float(smooth)
    if not (math.isfinite(sigma) and sigma >= 0):
        raise RetempoError(f"smooth: must be >= 0 [s], got {smooth!r}")
    if sigma == 0 or s.shape[0] < 3:
        return s
    from scipy.ndimage import gaussian_filter1d

    dt = float(np.median(np.diff(t)))
    return np.asarray(gaussian_filter1d(s, sigma / dt, mode="nearest"), dtype=float)


def speed_minima(
    speed: Any,
    times: Any,
    *,
    threshold: float = 0.35,
    percentile: float = 50.0,
    min_separation: float = 0.2,
    smooth: float = 0.03,
) -> tuple[Any, FloatArray]:
    """Frames where the speed has a local minimum below a threshold ("stops").

    The speed is first smoothed (Gaussian, standard deviation ``smooth`` [s]).
    A frame counts when its smoothed speed is a local minimum (not at either
    end) and below ``threshold * percentile(smoothed speed, percentile)``; of
    minima closer than ``min_separation`` [s], only the slowest is kept.

    Returns:
        ``(frame_indices, smoothed_speeds)``, sorted by time.
    """
    s = smooth_speed(speed, times, smooth)
    t = as_float_array("times", times, 1)
    thr = float(threshold)
    if not (math.isfinite(thr) and thr > 0):
        raise RetempoError(f"threshold: must be > 0, got {threshold!r}")
    pct = float(percentile)
    if not 0 <= pct <= 100:
        raise RetempoError(f"percentile: must be in [0, 100], got {percentile!r}")
    sep = float(min_separation)
    if not (math.isfinite(sep) and sep >= 0):
        raise RetempoError(f"min_separation: must be >= 0 [s], got {min_separation!r}")
    if s.shape[0] < 3:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    level = thr * float(np.percentile(s, pct))
    # Plateaus count once, at their first frame.
    inner = np.flatnonzero((s[1:-1] <= s[:-2]) & (s[1:-1] < s[2:])) + 1
    cand = inner[s[inner] < level]
    kept: list[int] = []
    for i in cand[np.argsort(s[cand], kind="stable")]:
        if all(abs(t[i] - t[k]) >= sep for k in kept):
            kept.append(int(i))
    idx = np.asarray(sorted(kept), dtype=np.int64)
    return idx, s[idx]
