"""Beat grids: the musical time axis that the B-spline knots follow (Sec. II-A).

A :class:`BeatGrid` maps seconds to a *beat parameter* ``u``: beat ``i`` sits at
``times[i]`` and ``u`` follows a C2 time warp between neighbouring beats
(linear where the tempo is constant), so integer ``u`` are the beats and
knots at integer beats follow the music even when the tempo drifts.

Beat sources are plugins (kind ``"beat_sources"``); this module registers the
built-in ones:

- ``"bpm"``: a fixed tempo (:func:`from_bpm`);
- ``"file"``: beat times read from a text, CSV or JSON file (:func:`from_file`);
- ``"motion"``: beats estimated from the motion itself (:func:`from_motion`),
  so that mocap without music still gets a grid;
- ``"audio"``: beats tracked in an audio file (:func:`from_audio`; needs the
  ``audio`` extra), following tempo changes.

Use :func:`load` to get a grid from any installed source by name.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from . import plugins
from ._beatgrid import BeatGrid
from ._validate import FloatArray, finite_scalar, positive_scalar
from .errors import RetempoError

__all__ = [
    "BeatGrid",
    "from_audio",
    "from_bpm",
    "from_file",
    "from_motion",
    "load",
    "motion_tempo",
    "sources",
]


def from_bpm(
    bpm: float,
    *,
    start: float = 0.0,
    count: int | None = None,
    duration: float | None = None,
) -> BeatGrid:
    """A fixed-tempo grid; see :meth:`BeatGrid.from_bpm`."""
    return BeatGrid.from_bpm(bpm, start=start, count=count, duration=duration)


_COLUMNS = ("time", "times", "beat", "beats", "seconds", "beat_time", "beat_times", "t")


def _grid_from_entries(path: str, entries: list[tuple[float, str]]) -> BeatGrid:
    if len(entries) < 2:
        raise RetempoError(f"{path}: a beat file needs at least 2 beat times, found {len(entries)}")
    for k in range(1, len(entries)):
        (prev, prev_at), (cur, at) = entries[k - 1], entries[k]
        if not cur > prev:
            raise RetempoError(
                f"{path}:{at}: beat time {cur!r} is not after the previous beat {prev!r} "
                f"({prev_at}); beat times must be strictly increasing"
            )
    return BeatGrid([v for v, _ in entries])


def _number(path: str, where: str, text: Any) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise RetempoError(
            f"{path}:{where}: cannot read {text!r} as a beat time in seconds"
        ) from None
    if isinstance(text, bool) or not math.isfinite(v):
        raise RetempoError(f"{path}:{where}: beat time {text!r} is not a finite number")
    return v


def _parse_json(path: str, text: str) -> BeatGrid:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RetempoError(
            f"{path}:{exc.lineno}: invalid JSON ({exc.msg}, column {exc.colno})"
        ) from None
    key = "beats"
    if isinstance(doc, dict):
        for k in ("beats", "times", "beat_times"):
            if k in doc:
                key, doc = k, doc[k]
                break
        else:
            raise RetempoError(
                f"{path}:1: JSON object has no 'beats' list (keys: {sorted(doc)[:10]})"
            )
    if not isinstance(doc, list):
        raise RetempoError(
            f"{path}:1: expected a JSON list of beat times, got {type(doc).__name__}"
        )
    # JSON values carry no line numbers; find them by scanning for each number in order.
    lines = _json_number_lines(text, len(doc))
    entries = []
    for i, value in enumerate(doc):
        where = f"{lines[i]} ({key}[{i}])" if i < len(lines) else f"? ({key}[{i}])"
        if isinstance(value, dict):
            value = value.get("time", value.get("t"))
        entries.append((_number(path, where, value), where))
    return _grid_from_entries(path, entries)


def _json_number_lines(text: str, count: int) -> list[int]:
    """Line numbers of the array elements of a flat JSON list (best effort)."""
    start = text.find("[")
    if start < 0:
        return []
    lines: list[int] = []
    line = text.count("\n", 0, start) + 1
    depth, i, expect = 0, start, True
    while i < len(text) and len(lines) < count:
        ch = text[i]
        if ch == "\n":
            line += 1
        elif ch == '"':
            if depth == 1 and expect:
                lines.append(line)
                expect = False
            i += 1
            while i < len(text) and text[i] != '"':
                i += 2 if text[i] == "\\" else 1
        elif ch in "[{":
            depth += 1
            if depth == 2 and expect:
                lines.append(line)
                expect = False
        elif ch in "]}":
            depth -= 1
            if depth == 0:
                break
        elif ch == ",":
            if depth == 1:
                expect = True
        elif not ch.isspace() and depth == 1 and expect:
            lines.append(line)
            expect = False
        i += 1
    return lines


def _parse_text(path: str, text: str, column: str | int | None) -> BeatGrid:
    rows = [
        (n, line.strip())
        for n, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise RetempoError(f"{path}: no beat times found (empty file)")
    first_line, first = rows[0]
    delim = "," if "," in first else ("\t" if "\t" in first else ";" if ";" in first else None)
    cells = next(csv.reader(io.StringIO(first), delimiter=delim)) if delim else first.split()
    try:
        [float(c) for c in cells]
        header = None
    except ValueError:
        header = [c.strip().lower() for c in cells]
    col = 0
    if header is not None:
        rows = rows[1:]
        if column is not None:
            if isinstance(column, int):
                col = column
            elif column.lower() in header:
                col = header.index(column.lower())
            else:
                raise RetempoError(f"{path}:{first_line}: no column {column!r} in header {cells}")
        else:
            found = [header.index(c) for c in _COLUMNS if c in header]
            if not found:
                raise RetempoError(
                    f"{path}:{first_line}: header {cells} has no beat time column; "
                    f"name it one of {', '.join(_COLUMNS[:5])} or pass column="
                )
            col = found[0]
    elif isinstance(column, int):
        col = column
    elif column is not None:
        raise RetempoError(f"{path}: column={column!r} given but the file has no header row")
    entries = []
    for n, line in rows:
        values = next(csv.reader(io.StringIO(line), delimiter=delim)) if delim else line.split()
        if header is None and column is None and len(values) != 1:
            raise RetempoError(
                f"{path}:{n}: expected one beat time per line, got {len(values)} values"
            )
        if col >= len(values):
            raise RetempoError(
                f"{path}:{n}: expected at least {col + 1} columns, got {len(values)}"
            )
        entries.append((_number(path, str(n), values[col].strip()), str(n)))
    return _grid_from_entries(path, entries)


def from_file(path: str | os.PathLike[str], *, column: str | int | None = None) -> BeatGrid:
    """Beat times [s] from a file.

    Formats: one time per line (``#`` comments and blank lines skipped); CSV
    (comma, tab or semicolon) with a header naming the column ``time``,
    ``beat`` or ``seconds`` (or ``column=``); JSON, either a list of times or
    ``{"beats": [...]}``. Errors name the file and line.
    """
    name = os.fspath(path)
    try:
        with open(name, encoding="utf-8-sig") as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise RetempoError(f"{name}: cannot read beat file ({exc})") from None
    stripped = text.lstrip()
    if name.lower().endswith(".json") or stripped[:1] in ("[", "{"):
        return _parse_json(name, text)
    return _parse_text(name, text, column)


# --------------------------------------------------------------------------- from motion

PRIOR_BPM = 130.0
"""Default centre of :func:`from_motion`'s tempo prior [beats/min]. A tempo is
reported in the octave around it, 91.9..183.8 BPM; the boundaries are where a
take's level flips. On the CMU corpus this keeps both partners of every salsa
recording (about 158..174 BPM, the music's beat) and the repeated phrases
05_09/05_10 at least 5.8 % inside the window, where centres of 110..120 BPM
put a boundary within 1 % of some of them. Motion slower than 92 BPM gets its
double-time level; pass ``prior_bpm`` (or ``bpm_range``) to choose another."""

# Tempogram weighting: body rhythm shows most near 110 BPM (log-Gaussian, 1 octave).
_EVIDENCE_BPM, _EVIDENCE_OCTAVES = 110.0, 1.0
_EVIDENCE_RANGE = (30.0, 400.0)  # [BPM] tempi whose periodicities count as evidence

_CLASS_BINS = 600  # tempo classes per octave (0.12 % apart)
_CLASS_SMOOTH = 0.02  # [octaves] about the tempogram's resolution: merges split peaks
_TILT = 1.0  # tempogram weighting by bpm ** _TILT: the spectrum of the signal's derivative
_EDGE_OCTAVES = 0.5  # the evidence band's ends fade out over this many octaves
_MIN_CYCLES = 3.0  # slowest periodicity considered: 3 cycles in the analysed span
_ACTIVE_SMOOTH = 0.5  # [s] envelope smoothing that finds the active span
_ACTIVE_LEVEL = 0.25  # active: envelope above this share of its 90th percentile
_ACTIVE_PAD = 0.5  # [s] kept either side of the active span


def _gaussian(x: FloatArray, sigma_samples: float) -> FloatArray:
    if sigma_samples <= 0:
        return x
    from scipy.ndimage import gaussian_filter1d

    return np.asarray(gaussian_filter1d(x, sigma_samples, axis=0, mode="nearest"), dtype=float)


def _rhythm_signal(data: Any, smooth: float) -> tuple[FloatArray, FloatArray]:
    """Whole-body speed: the mean over joints of each joint's smoothed speed
    divided by its mean speed, so every moving joint counts the same."""
    from .analysis import joint_speeds

    speeds, times = joint_speeds(data)
    dt = float(np.median(np.diff(times)))
    speeds = _gaussian(speeds, smooth / dt)
    scale = speeds.mean(axis=0)
    moving = scale > 1e-9 * max(float(scale.max()), 1e-300)
    if not moving.any():
        return np.zeros(times.shape[0]), times
    return (speeds[:, moving] / scale[moving]).mean(axis=1), times


def _stop_strength(signal: FloatArray) -> FloatArray:
    """How far the whole-body speed is below its median: large at the stops
    (a speed-minima strength signal, the motion's counterpart of an onset
    strength envelope)."""
    return np.maximum(float(np.median(signal)) - signal, 0.0)


def _active_span(signal: FloatArray, times: FloatArray) -> tuple[int, int]:
    """Frames ``[i0, i1)`` of the active part: standing still before or after
    the dance would otherwise blur the tempogram and add spurious stops."""
    dt = float(np.median(np.diff(times)))
    env = _gaussian(signal, _ACTIVE_SMOOTH / dt)
    on = np.flatnonzero(env >= _ACTIVE_LEVEL * float(np.percentile(env, 90)))
    if on.size == 0:
        return 0, signal.shape[0]
    pad = int(round(_ACTIVE_PAD / dt))
    return max(int(on[0]) - pad, 0), min(int(on[-1]) + pad + 1, signal.shape[0])


def _log_prior(bpm: FloatArray, centre: float, octaves: float) -> FloatArray:
    return np.asarray(-0.5 * (np.log2(bpm / centre) / octaves) ** 2, dtype=float)


def _tempogram(signal: FloatArray, times: FloatArray, bpm: FloatArray) -> FloatArray:
    """Magnitude of the Fourier transform of the (Hann-windowed, mean-free)
    signal at the tempi ``bpm``: a global Fourier tempogram."""
    dt = float(np.median(np.diff(times)))
    n = int(round((times[-1] - times[0]) / dt)) + 1
    tu = times[0] + dt * np.arange(n)
    x = np.interp(tu, times, signal)
    x = (x - x.mean()) * np.hanning(n)
    f = bpm / 60.0
    # Zero-padding samples the spectrum finely enough for linear interpolation.
    df = float(f.min()) * (2.0 ** (1.0 / _CLASS_BINS) - 1.0) / 4.0
    nfft = 1 << int(math.ceil(math.log2(min(max(4 * n, 1.0 / (dt * df), 16), 1 << 23))))
    nfft = max(nfft, 1 << int(math.ceil(math.log2(n))))
    spec = np.abs(np.fft.rfft(x, nfft))
    return np.asarray(np.interp(f, np.arange(spec.shape[0]) / (nfft * dt), spec), dtype=float)


def _estimate_bpm(
    signal: FloatArray,
    times: FloatArray,
    lo_bpm: float,
    hi_bpm: float,
    prior_bpm: float,
    prior_octaves: float,
) -> float:
    span = float(times[-1] - times[0])
    dt = float(np.median(np.diff(times)))
    # Evidence: 30..400 BPM, or an octave beyond the tempo range either side
    # when that is wider (so narrowing the range does not change the evidence),
    # with at least 3 cycles in the span and well below the Nyquist rate.
    ev_lo = max(min(_EVIDENCE_RANGE[0], lo_bpm / 2.0), 60.0 * _MIN_CYCLES / span)
    ev_hi = min(max(_EVIDENCE_RANGE[1], hi_bpm * 2.0), 0.8 * 30.0 / dt)
    if not (ev_lo < ev_hi and ev_lo <= hi_bpm):
        raise RetempoError(
            f"data: {span:.3g} s at {1 / dt:.3g} frames/s is too short or too coarse to "
            f"find a tempo in bpm_range {lo_bpm:g}..{hi_bpm:g}"
        )
    classes = np.arange(_CLASS_BINS) / _CLASS_BINS
    octaves = np.arange(math.floor(math.log2(min(ev_lo, lo_bpm))), math.ceil(math.log2(hi_bpm)) + 1)
    bpm = 2.0 ** (octaves[:, None] + classes[None, :])  # (octave, class)
    inside = (bpm >= ev_lo) & (bpm <= ev_hi)
    weight = np.zeros(bpm.shape)
    weight[inside] = _tempogram(signal, times, bpm[inside]) * (bpm[inside] / _EVIDENCE_BPM) ** _TILT
    weight *= np.exp(_log_prior(bpm, _EVIDENCE_BPM, _EVIDENCE_OCTAVES))
    # Taper the band's ends over half an octave: a hard edge would favour the
    # class of the edge tempo (slow trends leak into the lowest tempi).
    edge = np.log2(np.clip(np.minimum(bpm / ev_lo, ev_hi / bpm), 1.0, None)) / _EDGE_OCTAVES
    weight *= np.sin(0.5 * np.pi * np.clip(edge, 0.0, 1.0)) ** 2
    # Cyclic tempogram: every octave of a tempo supports the same tempo class,
    # so evidence at half or double the beat (bars, steps) adds up. A tempo
    # drifting within a take splits its peak; smoothing over about the
    # resolution of the tempogram joins the parts.
    from scipy.ndimage import gaussian_filter1d

    evidence = gaussian_filter1d(weight.sum(axis=0), _CLASS_SMOOTH * _CLASS_BINS, mode="wrap")
    if not evidence.max() > 0:
        raise RetempoError("data: found no periodic motion (no stops) to estimate beats from")
    log_ev = np.log(np.maximum(evidence / evidence.max(), 1e-12))
    # Posterior over tempi in range: the prior picks the octave (all octaves of a
    # class have the same evidence) and weighs the classes.
    allowed = (bpm >= lo_bpm) & (bpm <= hi_bpm)
    if not allowed.any():
        raise RetempoError(f"bpm_range: {lo_bpm:g}..{hi_bpm:g} is too narrow")
    post = np.where(allowed, _log_prior(bpm, prior_bpm, prior_octaves) + log_ev[None, :], -np.inf)
    o, k = (int(i) for i in np.unravel_index(int(np.argmax(post)), post.shape))
    # The evidence alone places the tempo: climb to its peak, inside the range.
    n = _CLASS_BINS
    flat = np.where(allowed.ravel(), np.tile(evidence, bpm.shape[0]), -np.inf)
    i = o * n + k
    while True:
        left = flat[i - 1] if i > 0 else -np.inf
        right = flat[i + 1] if i + 1 < flat.shape[0] else -np.inf
        if left > flat[i] and left >= right:
            i -= 1
        elif right > flat[i]:
            i += 1
        else:
            break
    step = 0.0
    if 0 < i < flat.shape[0] - 1 and np.isfinite(flat[i - 1]) and np.isfinite(flat[i + 1]):
        a, b, c = flat[i - 1], flat[i], flat[i + 1]
        denom = a - 2 * b + c
        if denom < 0:
            step = float(np.clip(0.5 * (a - c) / denom, -0.5, 0.5))
    return float(bpm.ravel()[i] * 2.0 ** (step / n))


def _phase(t: FloatArray, w: FloatArray, period: float) -> float:
    """Offset of the beat grid of ``period`` that best fits the events ``t``
    (weights ``w``): their weighted circular mean, refined on the events
    within a quarter period of a beat."""
    z = np.exp(2j * np.pi * t / period) @ w
    offset = float(np.angle(z)) / (2 * np.pi) * period
    for _ in range(3):
        r = t - offset
        resid = r - period * np.round(r / period)
        near = np.abs(resid) <= 0.25 * period
        if not near.any():
            break
        offset += float(np.average(resid[near], weights=w[near]))
    return offset


def motion_tempo(
    data: Any,
    *,
    bpm_range: tuple[float, float] = (60.0, 200.0),
    prior_bpm: float = PRIOR_BPM,
    prior_octaves: float = 2.0,
    smooth: float = 0.03,
) -> float:
    """The tempo [beats/min] that :func:`from_motion` builds its grid on
    (before the beats move onto stops); see there for the method and the
    arguments."""
    lo_bpm, hi_bpm, prior_bpm, prior_octaves, smooth = _tempo_args(
        bpm_range, prior_bpm, prior_octaves, smooth
    )
    signal, times = _rhythm_signal(data, smooth)
    i0, i1 = _active_span(signal, times)
    if i1 - i0 < 3:
        i0, i1 = 0, signal.shape[0]
    sig, t = signal[i0:i1], times[i0:i1]
    return _estimate_bpm(_stop_strength(sig), t, lo_bpm, hi_bpm, prior_bpm, prior_octaves)


def _tempo_args(
    bpm_range: Any, prior_bpm: Any, prior_octaves: Any, smooth: Any
) -> tuple[float, float, float, float, float]:
    try:
        lo, hi = bpm_range
    except (TypeError, ValueError):
        raise RetempoError(f"bpm_range: expected (low, high) in BPM, got {bpm_range!r}") from None
    lo_bpm, hi_bpm = positive_scalar("bpm_range", lo), positive_scalar("bpm_range", hi)
    if not lo_bpm < hi_bpm:
        raise RetempoError(f"bpm_range: need low < high, got {bpm_range!r}")
    # By default the prior sits at the centre of the range (in octaves).
    centre = (
        math.sqrt(lo_bpm * hi_bpm) if prior_bpm is None else positive_scalar("prior_bpm", prior_bpm)
    )
    width = positive_scalar("prior_octaves", prior_octaves)
    sigma = finite_scalar("smooth", smooth)
    if sigma < 0:
        raise RetempoError(f"smooth: must be >= 0 [s], got {smooth!r}")
    return lo_bpm, hi_bpm, centre, width, sigma


def _beats_on_stops(
    sig: FloatArray,
    t: FloatArray,
    times: FloatArray,
    bpm: float,
    threshold: float,
    percentile: float,
    snap: float,
) -> FloatArray:
    """Beat times [s] at ``bpm`` over ``times``, phased to the stops of the
    rhythm signal ``sig`` (at ``t``), each beat snapped to a stop within
    ``snap`` of a beat."""
    from .analysis import speed_minima

    period = 60.0 / bpm
    # Real mocap rarely comes to a full stop: relax the level until stops show.
    for relax in (1.0, 1.5, 2.0, 3.0):
        level_rel = min(threshold * relax, 1.0)
        idx, stop_speed = speed_minima(
            sig,
            t,
            threshold=level_rel,
            percentile=percentile,
            min_separation=0.5 * period,
            smooth=0.0,
        )
        if idx.shape[0] >= 4 or level_rel >= 1.0:
            break
    if idx.shape[0] >= 2:
        level = level_rel * float(np.percentile(sig, percentile))
        t_stop = t[idx]
        w = np.clip(1.0 - stop_speed / level, 0.05, 1.0)
    else:
        # No clear stops: align the beats with the slow moments of the signal.
        t_stop = np.zeros(0)
        w = np.maximum(float(np.median(sig)) - sig, 0.0) + 1e-12
    offset = _phase(t_stop if t_stop.size else t, w, period)
    k = np.arange(
        math.ceil((times[0] - offset) / period - 1e-9),
        math.floor((times[-1] - offset) / period + 1e-9) + 1,
    )
    beat_t = offset + period * k
    for i, bt in enumerate(beat_t):
        near = np.flatnonzero(np.abs(t_stop - bt) <= snap * period)
        if near.size:
            beat_t[i] = t_stop[near[np.argmin(np.abs(t_stop[near] - bt))]]
    return beat_t


def from_motion(
    data: Any,
    *,
    bpm_range: tuple[float, float] = (60.0, 200.0),
    threshold: float = 0.35,
    percentile: float = 50.0,
    smooth: float = 0.03,
    agreement: float | None = None,
    snap: float = 0.15,
    prior_bpm: float = PRIOR_BPM,
    prior_octaves: float = 2.0,
) -> BeatGrid:
    """Beats estimated from the motion's kinematic rhythm (its stops).

    Signal. Every joint's speed (its world position for a motion with
    ``positions()``, else its joint angles) is smoothed by a Gaussian of
    ``smooth`` [s], divided by its mean and averaged over the joints: the
    whole-body speed. Its *stop strength*, how far it falls below its median,
    is the motion's counterpart of an audio onset-strength envelope. Standing
    still before or after the dance is left out of the analysis.

    Tempo. The Fourier magnitude of the stop strength over the take (a global
    Fourier tempogram over 30..400 BPM, weighted by ``bpm``, i.e. the spectrum
    of its derivative, and by a broad log-Gaussian around 110 BPM) is folded
    onto *tempo classes*, tempi modulo octaves (a cyclic tempogram; Grosche,
    Müller and Kurth, ICASSP 2010): the bar, step and beat periodicities of a
    dance add up in one class instead of competing as octave errors. The
    class evidence is smoothed over 0.02 octave (about the tempogram's
    resolution), so a tempo that drifts a little within the take gives one
    peak. The tempo maximises, over ``bpm_range``, the log-Gaussian prior
    ``exp(-0.5 * (log2(bpm / prior_bpm) / prior_octaves) ** 2)`` times the
    class evidence, and is then placed on the evidence's peak. All octaves
    of a class have the same evidence, so the **prior alone picks the
    metrical level**: the octave nearest ``prior_bpm`` that lies in
    ``bpm_range`` (with the default :data:`PRIOR_BPM`, 130, a tempo lands in
    91.9..183.8 BPM). Takes of one recording, or two dancers of one song, therefore get
    the same level unless their tempo sits right at a boundary
    ``prior_bpm * 2 ** (k + 1/2)``; move ``prior_bpm`` (or narrow
    ``bpm_range`` to one octave) to choose another level.

    Phase. The stops (local minima of the whole-body speed below ``threshold
    * percentile(speed, percentile)``, see
    :func:`retempo.analysis.speed_minima`; the level is raised up to 3 times
    when fewer than 4 show) fix the grid's offset by their weighted circular
    mean, refined on the stops within a quarter beat. The beats, one period
    apart, cover the whole take; each moves onto a stop within ``±snap``
    beat periods.

    Args:
        data: ``(values (frames, joints[, dim]), frame_times [s])``, an object
            with ``.times`` and ``.positions`` (joint trajectory), or a motion
            with ``.times`` (or ``.frame_times``) and ``.positions()`` or ``.log_angles()``.
        bpm_range: Tempi the result may have, in beats per minute.
        threshold, percentile: Stop detection (relative level and percentile).
        smooth: Gaussian smoothing of the joint speeds [s].
        agreement: Deprecated and ignored (it tuned the former rule "slowest
            tempo that fits nearly as well", which the prior replaces).
        snap: Largest move of a beat onto a stop, in beat periods.
        prior_bpm: Centre of the tempo prior [beats/min]. Set it near the
            expected tempo to choose the metrical level, e.g. twice the
            default for the double-time level of the same dance.
        prior_octaves: Standard deviation of the prior in octaves. It only
            weighs competing tempo classes (the octave is always the one
            nearest ``prior_bpm``); smaller values pull ambiguous motion
            towards ``prior_bpm``.

    See :func:`motion_tempo` for the tempo alone.
    """

    lo_bpm, hi_bpm, prior_bpm, prior_octaves, smooth = _tempo_args(
        bpm_range, prior_bpm, prior_octaves, smooth
    )
    if agreement is not None:
        import warnings

        warnings.warn(
            "from_motion: agreement= is deprecated and has no effect; the tempo prior "
            "(prior_bpm=, prior_octaves=) picks the metrical level",
            DeprecationWarning,
            stacklevel=2,
        )
    snap = finite_scalar("snap", snap)
    if not 0 <= snap < 0.5:
        raise RetempoError(f"snap: must be in [0, 0.5), got {snap!r}")
    threshold = positive_scalar("threshold", threshold)
    signal, times = _rhythm_signal(data, smooth)
    span = float(times[-1] - times[0])
    if not signal.max() > 0:
        raise RetempoError(
            f"data: found 0 stops (speed minima) in {span:.3g} s of motion: nothing moves"
        )
    i0, i1 = _active_span(signal, times)
    if i1 - i0 < 3:
        i0, i1 = 0, signal.shape[0]
    sig, t = signal[i0:i1], times[i0:i1]
    bpm = _estimate_bpm(_stop_strength(sig), t, lo_bpm, hi_bpm, prior_bpm, prior_octaves)
    beat_t = _beats_on_stops(sig, t, times, bpm, threshold, percentile, snap)
    if beat_t.shape[0] < 2:
        raise RetempoError(
            f"data: the motion ({span:.3g} s) is shorter than two beats at {bpm:.4g} BPM"
        )
    return BeatGrid(beat_t)


def from_audio(path: str | os.PathLike[str], **options: Any) -> BeatGrid:
    """Beats tracked in an audio file (WAV/FLAC/OGG), following tempo changes.

    See :func:`retempo.audio.from_audio` for the options. Needs the ``audio``
    extra (``pip install 'retempo[audio]'``).
    """
    from .audio import from_audio as _from_audio

    return _from_audio(path, **options)


# --------------------------------------------------------------------------- registry


def sources() -> list[str]:
    """Names of the installed beat sources, sorted."""
    return sorted(plugins.get("beat_sources"))


def load(name: str, *args: Any, **options: Any) -> BeatGrid:
    """A :class:`BeatGrid` from the beat source ``name`` (see :func:`sources`)."""
    source: Callable[..., Any] = plugins.lookup("beat_sources", name)
    grid = source(*args, **options)
    if not isinstance(grid, BeatGrid):
        raise RetempoError(
            f"beat source {name!r} returned {type(grid).__name__}, expected a BeatGrid"
        )
    return grid
