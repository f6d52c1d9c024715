"""Beat tracking from audio files (the ``"audio"`` beat source).

Needs the ``audio`` extra (``pip install 'retempo[audio]'``: librosa and
soundfile); this module is imported only when audio is actually analysed.

The tracker follows tempo changes within a piece:

1. an onset-strength envelope (spectral flux on a mel spectrogram);
2. a local tempo curve: a windowed autocorrelation tempogram, weighted by a
   log-normal tempo prior, resampled onto a log-tempo grid and decoded with a
   Viterbi path that favours slow tempo changes but allows sudden steps;
3. librosa's dynamic-programming beat tracker driven by that time-varying
   tempo (``beat_track(bpm=curve)``), since a single global tempo drifts off
   the beats as soon as the music speeds up or slows down;
4. every beat moved onto the strongest onset within a short window of a
   sharper (short-FFT) onset envelope, with parabolic sub-frame refinement,
   for ~10 ms precision.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from ._beatgrid import BeatGrid
from ._validate import FloatArray, finite_scalar, positive_scalar
from .errors import RetempoError

__all__ = ["from_audio", "load_audio", "tempo_curve"]

_INSTALL_HINT = "install the audio extra: pip install 'retempo[audio]'"


def _libs() -> tuple[Any, Any]:
    try:
        import librosa
        import soundfile
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise RetempoError(
            f"beat tracking from audio needs librosa and soundfile ({exc}); {_INSTALL_HINT}"
        ) from None
    return librosa, soundfile


def load_audio(path: str | os.PathLike[str], *, sr: float = 22050.0) -> tuple[FloatArray, int]:
    """Mono samples of a WAV/FLAC/OGG (any libsndfile format) file, resampled to ``sr`` [Hz].

    Returns ``(samples, sr)``. Raises :class:`RetempoError` naming the file when
    it is missing, unreadable, not audio, empty or not finite.
    """
    librosa, sf = _libs()
    name = os.fspath(path)
    rate = int(round(positive_scalar("sr", sr)))
    if not os.path.exists(name):
        raise RetempoError(f"{name}: audio file not found")
    if os.path.isdir(name):
        raise RetempoError(f"{name}: is a directory, not an audio file")
    try:
        data, native = sf.read(name, dtype="float32", always_2d=True)
    except (RuntimeError, OSError, ValueError, TypeError) as exc:
        # soundfile raises LibsndfileError (a RuntimeError) for non-audio content.
        raise RetempoError(f"{name}: cannot read audio ({exc})") from None
    if data.shape[0] == 0 or data.shape[1] == 0:
        raise RetempoError(f"{name}: the audio file holds no samples")
    if not np.all(np.isfinite(data)):
        raise RetempoError(f"{name}: the audio holds NaN or infinite samples")
    y = data.mean(axis=1)
    if native != rate:
        y = librosa.resample(y, orig_sr=native, target_sr=rate, res_type="soxr_hq")
    return np.ascontiguousarray(y, dtype=np.float64), rate


def _log_normal_prior(bpm: FloatArray, centre: float, octaves: float) -> FloatArray:
    return np.exp(-0.5 * (np.log2(bpm / centre) / octaves) ** 2)


def _viterbi(log_obs: FloatArray, log_trans: FloatArray) -> Any:
    """Most likely state path; ``log_obs`` is (states, steps), ``log_trans[i, j]``
    the log probability of moving from state ``i`` to ``j``."""
    n_states, n_steps = log_obs.shape
    back = np.empty((n_steps, n_states), dtype=np.int64)
    score = log_obs[:, 0] - math.log(n_states)
    for k in range(1, n_steps):
        cand = score[:, None] + log_trans
        back[k] = np.argmax(cand, axis=0)
        score = cand[back[k], np.arange(n_states)] + log_obs[:, k]
    path = np.empty(n_steps, dtype=np.int64)
    path[-1] = int(np.argmax(score))
    for k in range(n_steps - 1, 0, -1):
        path[k - 1] = back[k, path[k]]
    return path


def tempo_curve(
    onset_env: Any,
    frame_rate: float,
    *,
    bpm_range: tuple[float, float] = (50.0, 220.0),
    start_bpm: float = 120.0,
    prior_octaves: float = 1.0,
    window: float = 6.0,
    step_prob: float = 1e-3,
) -> FloatArray:
    """Local tempo in [BPM] for every frame of an onset envelope.

    Args:
        onset_env: Onset strength, one value per frame.
        frame_rate: Frames per second [Hz].
        bpm_range: Tempi considered [BPM].
        start_bpm, prior_octaves: Centre [BPM] and width [octaves] of the
            log-normal prior that settles the metrical level (half/double tempo).
        window: Length of the autocorrelation window [s].
        step_prob: Probability per frame of a sudden tempo jump; otherwise the
            tempo moves by a few tenths of a percent per frame at most.
    """
    librosa, _ = _libs()
    env = np.asarray(onset_env, dtype=np.float64)
    lo, hi = (positive_scalar("bpm_range", b) for b in bpm_range)
    if not lo < hi:
        raise RetempoError(f"bpm_range: need low < high, got {bpm_range!r}")
    win = max(int(round(window * frame_rate)), int(math.ceil(2 * 60.0 * frame_rate / lo)))
    tg = librosa.feature.tempogram(
        onset_envelope=env, sr=frame_rate, hop_length=1, win_length=win, norm=None
    )
    # A log-tempo grid of ~0.5 % steps; lag (frames) of each grid tempo.
    n_bins = int(math.ceil(math.log(hi / lo) / math.log(1.005))) + 1
    grid = lo * (hi / lo) ** (np.arange(n_bins) / (n_bins - 1))
    lags = 60.0 * frame_rate / grid
    i0 = np.clip(np.floor(lags).astype(np.int64), 1, win - 2)
    frac = np.clip(lags - i0, 0.0, 1.0)[:, None]
    ac = np.maximum(tg[i0] * (1 - frac) + tg[i0 + 1] * frac, 0.0)
    # Autocorrelation also peaks at 2x, 3x the beat lag; favour a tempo whose
    # half-tempo (twice the lag) also shows, and weight by the prior.
    lag2 = np.clip(2 * lags, 1, win - 2)
    j0 = np.floor(lag2).astype(np.int64)
    f2 = (lag2 - j0)[:, None]
    ac2 = np.maximum(tg[j0] * (1 - f2) + tg[j0 + 1] * f2, 0.0)
    sal = (ac + 0.5 * ac2) * _log_normal_prior(grid, start_bpm, prior_octaves)[:, None]
    sal /= np.maximum(sal.max(axis=0, keepdims=True), 1e-12)
    # Decode on a coarser frame step: tempo does not change every 10 ms.
    stride = max(1, int(round(0.05 * frame_rate)))
    obs = sal[:, ::stride] + 1e-3
    obs /= obs.sum(axis=0, keepdims=True)
    d = np.arange(n_bins)[:, None] - np.arange(n_bins)[None, :]
    trans = np.exp(-0.5 * (d / 2.0) ** 2) + step_prob / n_bins
    trans /= trans.sum(axis=1, keepdims=True)
    path = _viterbi(np.log(obs), np.log(trans))
    coarse = grid[path]
    t_coarse = np.arange(coarse.shape[0]) * stride
    return np.asarray(
        np.exp(np.interp(np.arange(env.shape[0]), t_coarse, np.log(coarse))), dtype=float
    )


def _refine(beats_t: FloatArray, env: FloatArray, fr: float, radius: float) -> FloatArray:
    """Move each beat [s] onto the strongest peak of ``env`` within ``radius`` [s]."""
    out = beats_t.copy()
    r = max(1, int(round(radius * fr)))
    n = env.shape[0]
    for k, t in enumerate(beats_t):
        c = int(round(t * fr))
        a, b = max(c - r, 1), min(c + r + 1, n - 1)
        if b - a < 1:
            continue
        i = a + int(np.argmax(env[a:b]))
        if env[i] <= 0:
            continue
        y0, y1, y2 = env[i - 1], env[i], env[i + 1]
        den = y0 - 2 * y1 + y2
        shift = 0.5 * (y0 - y2) / den if den < 0 else 0.0
        out[k] = (i + float(np.clip(shift, -0.5, 0.5))) / fr
    return out


def _peak_value(env: FloatArray, t: float, fr: float) -> float:
    i = int(round(t * fr))
    return float(env[min(max(i, 0), env.shape[0] - 1)])


def _extend(
    beat_t: FloatArray, env: FloatArray, fr: float, snap: float, duration: float
) -> FloatArray:
    """Add beats before the first and after the last tracked one while an onset
    sits one local period away that rises above the envelope's median by at
    least 40 % of a typical beat's rise.

    The DP tracker trims weak beats at the ends, and the music often starts
    right on its first beat.
    """
    floor = float(np.median(env))
    typical = float(np.median([_peak_value(env, t, fr) for t in beat_t]))
    level = floor + 0.4 * (typical - floor)
    out = list(beat_t)
    for forward in (False, True):
        while len(out) < 100_000:
            a, b = (out[-2], out[-1]) if forward else (out[1], out[0])
            guess = b + (b - a)
            if not 0.0 <= guess <= duration:
                break
            t = float(_refine(np.array([guess]), env, fr, snap)[0])
            if _peak_value(env, t, fr) < level or abs(t - b) < 0.5 * abs(b - a):
                break
            if forward:
                out.append(t)
            else:
                out.insert(0, t)
    return np.asarray(out, dtype=float)


def from_audio(
    path: str | os.PathLike[str],
    *,
    bpm_range: tuple[float, float] = (50.0, 220.0),
    start_bpm: float = 120.0,
    tightness: float = 100.0,
    snap: float = 0.05,
    min_beats: int = 4,
    sr: float = 22050.0,
) -> BeatGrid:
    """Beats of the music in an audio file (WAV, FLAC, OGG, ...), following tempo changes.

    Args:
        path: Audio file; multi-channel audio is mixed to mono.
        bpm_range: Tempi considered [BPM].
        start_bpm: Centre of the tempo prior [BPM]; picks between half and
            double tempo when the music is ambiguous.
        tightness: How strictly beats follow the local tempo (librosa's DP
            tracker; larger is stricter).
        snap: Largest move [s] of a beat onto the nearest onset peak.
        min_beats: Fewest beats accepted (at least 2).
        sr: Analysis sampling rate [Hz].

    Returns:
        A :class:`~retempo.beats.BeatGrid` of beat times [s] from the start of the file.

    Raises:
        RetempoError: the file is missing, unreadable, not audio or empty, or
            fewer than ``min_beats`` beats were found (silence, no rhythm).
    """
    librosa, _ = _libs()
    name = os.fspath(path)
    tightness = positive_scalar("tightness", tightness)
    start_bpm = positive_scalar("start_bpm", start_bpm)
    snap = finite_scalar("snap", snap)
    if snap < 0:
        raise RetempoError(f"snap: must be >= 0 [s], got {snap!r}")
    if isinstance(min_beats, bool) or not isinstance(min_beats, (int, np.integer)):
        raise RetempoError(f"min_beats: must be an integer, got {min_beats!r}")
    min_beats = max(int(min_beats), 2)
    lo, hi = (positive_scalar("bpm_range", b) for b in bpm_range)
    if not lo < hi:
        raise RetempoError(f"bpm_range: need low < high, got {bpm_range!r}")
    y, rate = load_audio(name, sr=sr)
    duration = y.shape[0] / rate
    hop = 256
    fr = rate / hop
    if duration < min_beats * 60.0 / hi:
        raise RetempoError(
            f"{name}: too few beats: {duration:.3g} s of audio cannot hold {min_beats} beats "
            f"at up to {hi:g} BPM"
        )
    if float(np.max(np.abs(y))) < 1e-6:
        raise RetempoError(f"{name}: too few beats: the audio is silent")
    # Flux of the mel *amplitude* rather than of its decibels: log compression
    # makes quiet off-beat hats as strong as the kick and doubles the tempo.
    mel = librosa.feature.melspectrogram(y=y, sr=rate, hop_length=hop, n_fft=2048)
    env = librosa.onset.onset_strength(S=np.sqrt(mel), sr=rate, hop_length=hop)
    curve = tempo_curve(env, fr, bpm_range=(lo, hi), start_bpm=start_bpm)
    _, frames = librosa.beat.beat_track(
        onset_envelope=env, sr=rate, hop_length=hop, bpm=curve, tightness=tightness, trim=True
    )
    beat_t = np.asarray(frames, dtype=float) / fr
    # A shorter FFT window places onsets more sharply in time than the tracking envelope.
    fine_hop = 64
    fine = librosa.onset.onset_strength(
        y=y, sr=rate, hop_length=fine_hop, n_fft=512, n_mels=64, lag=1
    )
    fine_fr = rate / fine_hop
    # The jump from the zero padding into the file is no onset.
    fine[: int(math.ceil(512 / fine_hop)) + 1] = 0.0
    if beat_t.size:
        beat_t = _refine(beat_t, fine, fine_fr, snap)
        beat_t = np.unique(np.round(beat_t, 6))
    if beat_t.shape[0] >= 3:
        beat_t = _extend(beat_t, fine, fine_fr, snap, duration)
    # The flux between two frames belongs half a frame before the later one.
    beat_t = beat_t - 0.5 / fine_fr
    beat_t = beat_t[beat_t >= 0.0]
    if beat_t.shape[0] < min_beats:
        raise RetempoError(
            f"{name}: too few beats: found {beat_t.shape[0]} in {duration:.3g} s of audio, "
            f"need at least {min_beats} (is there a steady rhythm?)"
        )
    return BeatGrid(beat_t)
