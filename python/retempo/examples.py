"""A synthetic dance with known ground truth: the built-in demo data.

:func:`synthetic_dance` builds a deterministic upper-body dance of robot joint
angles on a beat grid. It has what Sec. II observes in real dancers:

- **Keyposes** ("stop poses") at chosen beats, where *every* joint's velocity
  is exactly zero (Insight 2). The coarse motion moves between keypose
  postures along a quintic ease ``10x^3 - 15x^4 + 6x^5``; detail and take
  variation are multiplied by an envelope
  ``e(u) = prod_k (1 - exp(-((u - u_k) / sigma)^2))`` that vanishes with zero
  derivative at each keypose ``u_k``.
- **Detail** in bands of period 1, 1/2, 1/4 and 1/8 beat. At ``speed > 1`` band
  ``k`` is scaled by ``exp(-0.15 * (speed - 1) * 2**k)``, so the finest detail
  fades first as the tempo rises (Insight 1).
- **Take-to-take variation** (timing warp, amplitude and phase jitter, a little
  extra wobble), all under the envelope, so the variance across takes has its
  minima at the keyposes (Fig. 4).

Everything is a closed-form function of the beat parameter ``u``, so the
velocities are exact (no finite differences).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._validate import FloatArray, int_at_least, positive_scalar
from .beats import BeatGrid
from .errors import RetempoError

__all__ = [
    "SyntheticDance",
    "click_track",
    "demo_perform",
    "robot_dance",
    "synthetic_dance",
    "synthetic_takes",
]

_JOINT_NAMES = [
    "l_shoulder_pitch",
    "l_shoulder_roll",
    "l_shoulder_yaw",
    "l_elbow",
    "r_shoulder_pitch",
    "r_shoulder_roll",
    "r_shoulder_yaw",
    "r_elbow",
    "l_wrist_yaw",
    "r_wrist_yaw",
    "neck_yaw",
    "neck_pitch",
    "chest_yaw",
    "chest_pitch",
]

BAND_PERIODS = (1.0, 0.5, 0.25, 0.125)
"""Periods of the detail bands, in beats."""

_BAND_AMPLITUDE = (0.10, 0.06, 0.035, 0.02)  # [rad]
ATTENUATION = 0.15
"""``c`` of the per-band attenuation ``exp(-c * (speed - 1) * 2**k)``."""

ENVELOPE_WIDTH = 0.35
"""``sigma`` of the keypose envelope, in beats."""


@dataclass(frozen=True, eq=False)
class SyntheticDance:
    """One take of the synthetic dance.

    Attributes:
        joint_names: Joint names, one per column of :attr:`positions`.
        times: Frame times in [s], shape ``(frames,)``, starting at 0.
        positions: Joint angles in [rad], shape ``(frames, joints)``.
        velocities: Exact joint angular velocities in [rad/s], same shape.
        fps: Frame rate in [1/s].
        beats: The take's beat grid, at ``bpm * speed``.
        keypose_beats: Beat parameters (integers) of the keyposes.
        keypose_times: Times of the keyposes in [s].
        speed: Playback speed relative to ``bpm``.
        bpm: Reference tempo (speed 1) in beats per minute.
        seed: Seed of the choreography (keyposes, postures, detail).
        take: Index of the take (its variation).
    """

    joint_names: list[str]
    times: FloatArray
    positions: FloatArray
    velocities: FloatArray
    fps: float
    beats: BeatGrid
    keypose_beats: FloatArray
    keypose_times: FloatArray
    speed: float
    bpm: float
    seed: int
    take: int

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_joints(self) -> int:
        return int(self.positions.shape[1])

    def __repr__(self) -> str:
        return (
            f"SyntheticDance(joints={self.n_joints}, frames={self.n_frames}, fps={self.fps:g}, "
            f"bpm={self.bpm:g}, speed={self.speed:g}, keyposes={len(self.keypose_beats)}, "
            f"seed={self.seed}, take={self.take})"
        )


def _keypose_beats(rng: np.random.Generator, n_beats: int) -> FloatArray:
    # Gaps of 1-3 beats; the first and last two beats stay free so every
    # keypose is an interior event.
    beats = []
    k = 2 + int(rng.integers(0, 2))
    while k <= n_beats - 3:
        beats.append(k)
        k += int(rng.choice([1, 2, 2, 2, 3, 3]))
    return np.asarray(beats, dtype=float)


def _envelope(u: FloatArray, keys: FloatArray) -> tuple[FloatArray, FloatArray]:
    """e(u) and e'(u): product of ``1 - exp(-z^2)`` dips at the keyposes."""
    z = (u[:, None] - keys[None, :]) / ENVELOPE_WIDTH
    g = 1.0 - np.exp(-(z**2))
    dg = 2.0 * z * np.exp(-(z**2)) / ENVELOPE_WIDTH
    e = np.prod(g, axis=1)
    de = np.zeros_like(u)
    for k in range(keys.shape[0]):
        others = np.prod(np.delete(g, k, axis=1), axis=1)
        de += dg[:, k] * others
    return e, de


def _coarse(
    w: FloatArray, nodes: FloatArray, postures: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Quintic ease between keypose postures: zero velocity at every node."""
    i = np.clip(np.searchsorted(nodes, w, side="right") - 1, 0, nodes.shape[0] - 2)
    length = nodes[i + 1] - nodes[i]
    x = np.clip((w - nodes[i]) / length, 0.0, 1.0)
    s = x**3 * (10.0 - 15.0 * x + 6.0 * x**2)
    ds = 30.0 * x**2 * (1.0 - x) ** 2 / length
    step = postures[i + 1] - postures[i]
    return postures[i] + step * s[:, None], step * ds[:, None]


def synthetic_dance(
    *,
    n_joints: int = 8,
    n_beats: int = 32,
    bpm: float = 100.0,
    fps: float = 120.0,
    speed: float = 1.0,
    seed: int = 0,
    take: int = 0,
) -> SyntheticDance:
    """A deterministic synthetic dance of ``n_joints`` robot joints.

    Args:
        n_joints: Number of joints (>= 1).
        n_beats: Beats of music (>= 8); the dance lasts ``n_beats - 1`` beats.
        bpm: Reference tempo in beats per minute.
        fps: Frame rate in [1/s].
        speed: Playback speed; the take is danced at ``bpm * speed`` and its
            fine detail is attenuated when ``speed > 1``.
        seed: Choreography seed: keyposes, postures and detail are the same for
            all takes and speeds of one seed.
        take: Take index; each (seed, take, speed) has its own small variation.

    Returns:
        A :class:`SyntheticDance`; joint angles in [rad], times in [s].
    """
    n_joints = int_at_least("n_joints", n_joints, 1)
    n_beats = int_at_least("n_beats", n_beats, 8)
    seed = int_at_least("seed", seed, 0)
    take = int_at_least("take", take, 0)
    bpm = positive_scalar("bpm", bpm)
    fps = positive_scalar("fps", fps)
    speed = positive_scalar("speed", speed)

    choreo = np.random.default_rng([seed, 0x5EED])
    keys = _keypose_beats(choreo, n_beats)
    nodes = np.concatenate([[0.0], keys, [float(n_beats - 1)]])
    postures = choreo.uniform(-0.6, 0.6, size=(nodes.shape[0], n_joints))
    nb = len(BAND_PERIODS)
    amp = np.asarray(_BAND_AMPLITUDE)[None, :] * choreo.uniform(0.6, 1.0, size=(n_joints, nb))
    phase = choreo.uniform(0.0, 2.0 * math.pi, size=(n_joints, nb))

    variation = np.random.default_rng([seed, 1 + take, int(round(speed * 1000))])
    amp = amp * (1.0 + 0.15 * variation.standard_normal((n_joints, nb)))
    phase = phase + 0.25 * variation.standard_normal((n_joints, nb))
    wobble_amp = variation.uniform(0.01, 0.03, size=(n_joints, 2))
    wobble_freq = 1.0 / variation.uniform(0.7, 2.5, size=(n_joints, 2))
    wobble_phase = variation.uniform(0.0, 2.0 * math.pi, size=(n_joints, 2))
    warp_amp = 0.04 * variation.standard_normal()
    warp_freq = 1.0 / variation.uniform(3.0, 6.0)
    warp_phase = variation.uniform(0.0, 2.0 * math.pi)

    rate = bpm * speed / 60.0  # beats per second
    grid = BeatGrid.from_bpm(bpm * speed, count=n_beats)
    n_frames = int(math.floor(grid.duration * fps + 1e-9)) + 1
    times = np.arange(n_frames, dtype=float) / fps
    u = times * rate

    # Timing variation: a slow warp of the beat axis that is pinned at keyposes.
    e_u, de_u = _envelope(u, keys)
    j = warp_amp * np.sin(2 * math.pi * warp_freq * u + warp_phase)
    dj = warp_amp * 2 * math.pi * warp_freq * np.cos(2 * math.pi * warp_freq * u + warp_phase)
    w = u + e_u * j
    dw = 1.0 + de_u * j + e_u * dj

    coarse, dcoarse = _coarse(w, nodes, postures)
    freqs = 1.0 / np.asarray(BAND_PERIODS)
    atten = np.exp(-ATTENUATION * max(speed - 1.0, 0.0) * 2.0 ** np.arange(nb))
    arg = 2 * math.pi * w[:, None, None] * freqs[None, None, :] + phase[None]
    band_amp = (amp * atten[None, :])[None]
    detail = (band_amp * np.sin(arg)).sum(axis=2)
    ddetail = (band_amp * 2 * math.pi * freqs[None, None, :] * np.cos(arg)).sum(axis=2)
    warg = 2 * math.pi * w[:, None, None] * wobble_freq[None] + wobble_phase[None]
    detail = detail + (wobble_amp[None] * np.sin(warg)).sum(axis=2)
    ddetail = ddetail + (wobble_amp[None] * 2 * math.pi * wobble_freq[None] * np.cos(warg)).sum(
        axis=2
    )
    e_w, de_w = _envelope(w, keys)
    positions = coarse + e_w[:, None] * detail
    dpos_dw = dcoarse + de_w[:, None] * detail + e_w[:, None] * ddetail
    velocities = dpos_dw * (dw * rate)[:, None]

    names = [_JOINT_NAMES[i] if i < len(_JOINT_NAMES) else f"joint_{i}" for i in range(n_joints)]
    keys_ro, key_t = keys.copy(), np.asarray(grid.to_time(keys), dtype=float)
    for arr in (times, positions, velocities, keys_ro, key_t):
        arr.setflags(write=False)
    return SyntheticDance(
        joint_names=names,
        times=times,
        positions=positions,
        velocities=velocities,
        fps=fps,
        beats=grid,
        keypose_beats=keys_ro,
        keypose_times=key_t,
        speed=speed,
        bpm=bpm,
        seed=seed,
        take=take,
    )


def synthetic_takes(
    speeds: Iterable[float] = (1.0, 1.2, 1.5),
    takes_per_speed: int = 5,
    **kwargs: Any,
) -> list[SyntheticDance]:
    """Several takes of one choreography, like the paper's 3 speeds x 5 takes.

    Ordered by speed, then take index ``0 .. takes_per_speed - 1``; other keyword
    arguments go to :func:`synthetic_dance`.
    """
    n = int_at_least("takes_per_speed", takes_per_speed, 1)
    for bad in ("speed", "take"):
        if bad in kwargs:
            raise RetempoError(f"{bad}: set by synthetic_takes; pass speeds= / takes_per_speed=")
    return [synthetic_dance(speed=s, take=i, **kwargs) for s in speeds for i in range(n)]


def robot_dance(robot: Any, **kwargs: Any) -> tuple[Any, SyntheticDance]:
    """The synthetic dance mapped onto a robot's arms: joint ``k`` of the dance
    drives the ``k``-th upper-body joint, centred in its range and scaled to
    at most 40 % of its half-range (so HRP-2 can reach its keyposes on the
    beat at 1.5x). Returns ``(JointTrajectory, dance)``.

    ``kwargs`` go to :func:`synthetic_dance` (``n_joints`` defaults to the
    robot's upper-body joint count, at most 12).
    """
    from .trajectory import JointTrajectory

    names = list(robot.upper_body)
    kwargs.setdefault("n_joints", min(len(names), 12))
    dance = synthetic_dance(**kwargs)
    names = names[: dance.n_joints]
    lim = robot.limits.subset(names)
    lo = np.where(np.isfinite(lim.lower), lim.lower, -np.pi)
    hi = np.where(np.isfinite(lim.upper), lim.upper, np.pi)
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    peak = np.maximum(np.abs(dance.positions).max(axis=0), 1e-9)
    gain = np.minimum(1.0, 0.4 * half / peak)
    positions = centre + dance.positions * gain
    if dance.times[0] == 0.0:
        return JointTrajectory(positions, names, rate=dance.fps), dance
    return JointTrajectory(positions, names, times=dance.times), dance


def click_track(path: str | os.PathLike[str], beat_times: FloatArray, sr: int = 22050) -> None:
    """A drum-like WAV at ``path``: a kick on every beat [s], a hi-hat
    between, a little noise; written atomically. Needs ``soundfile``."""
    import soundfile

    from ._io import atomic_write_path

    n = int((beat_times[-1] + 1.0) * sr)
    y = np.random.default_rng(0).normal(0.0, 0.01, n)
    k = np.arange(int(0.15 * sr)) / sr
    kick = np.sin(2 * np.pi * (60 + 90 * np.exp(-k * 30)) * k) * np.exp(-k * 25)
    hat = np.random.default_rng(1).normal(0.0, 1.0, int(0.04 * sr)) * np.exp(
        -np.arange(int(0.04 * sr)) / sr * 120
    )
    for i, t in enumerate(beat_times):
        s = int(t * sr)
        y[s : s + kick.size] += 0.8 * kick[: max(0, min(kick.size, n - s))]
        if i + 1 < beat_times.size:
            m = int(0.5 * (t + beat_times[i + 1]) * sr)
            y[m : m + hat.size] += 0.2 * hat[: max(0, min(hat.size, n - m))]
    y /= max(1.0, float(np.max(np.abs(y))))
    pcm = y.astype(np.float32)
    atomic_write_path(path, lambda tmp: soundfile.write(tmp, pcm, sr, format="WAV"))


def demo_perform(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """``retempo demo --perform``: synthesise a drum track accelerating from
    100 to 130 BPM, track its beats, perform the synthetic dance on ``hrp2``,
    write ``perform.wav``, ``perform.npz`` and ``perform.json`` into
    ``out_dir`` and print a summary. Returns the report."""
    from ._io import write_json
    from .beats import from_audio
    from .perform import Performer, performance_report, stream_trajectory
    from .robot import load_robot

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot("hrp2")
    traj, dance = robot_dance(robot)
    # Tempo rises linearly 100 -> 130 BPM over the beats the dance needs (+ count-in).
    n = dance.beats.n_beats + 2
    bpm = np.linspace(100.0, 130.0, n - 1)
    truth = np.concatenate([[0.5], 0.5 + np.cumsum(60.0 / bpm)])
    wav = out / "perform.wav"
    click_track(wav, truth)
    tracked = from_audio(wav)
    performer = Performer(traj, dance.beats, robot=robot)
    result = stream_trajectory(performer, tracked.times)
    result.save(out / "perform.npz")
    data = performance_report(performer, tracked.times, result)
    hits = np.min(np.abs(tracked.times[:, None] - truth[None, :]), axis=0) <= 0.03
    data["tracked_beats_within_30ms"] = float(np.mean(hits))
    data["log"] = performer.log
    write_json(out / "perform.json", data)
    hit = 100 * data["tracked_beats_within_30ms"]
    bpm0, bpm1 = data["tempo_bpm"]["start"], data["tempo_bpm"]["end"]
    print(
        f"perform demo: {tracked.n_beats} beats tracked ({hit:.0f} % within 30 ms), "
        f"tempo {bpm0:.0f} -> {bpm1:.0f} BPM, {data['replans']} re-plans, "
        f"max velocity / limit {data['max_velocity_ratio']:.3f}, "
        f"position violation {data['max_position_violation_rad']:.2g} rad; "
        f"wrote {wav}, {out / 'perform.npz'}, {out / 'perform.json'}"
    )
    return data
