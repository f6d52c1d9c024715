"""Keypose detectors against the synthetic dance's known keyposes."""

from __future__ import annotations

import numpy as np
import pytest

import retempo
from retempo import BeatGrid, Keyposes, RetempoError, keyposes
from retempo.examples import synthetic_dance, synthetic_takes

TOLERANCE = 1 / 8  # beats


def recall_precision(found: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Share of true keyposes matched within TOLERANCE, and share of detections that match."""
    found, truth = np.asarray(found, dtype=float), np.asarray(truth, dtype=float)
    if found.size == 0:
        return 0.0, 0.0
    hit = np.abs(found[:, None] - truth[None, :]) <= TOLERANCE
    return float(hit.any(axis=0).mean()), float(hit.any(axis=1).mean())


def test_methods_are_plugins() -> None:
    assert {"manual", "speed-minima", "variance-minima"} <= set(keyposes.methods())
    assert keyposes.methods() == sorted(keyposes.methods())
    with pytest.raises(RetempoError, match="no keypose detector named 'psychic'"):
        keyposes.detect(None, "psychic")


@pytest.mark.parametrize(
    ("speed", "seed", "take"), [(1.0, 0, 0), (1.0, 3, 2), (1.2, 1, 4), (1.5, 2, 1), (1.5, 5, 3)]
)
def test_speed_minima_finds_the_keyposes(speed: float, seed: int, take: int) -> None:
    d = synthetic_dance(speed=speed, seed=seed, take=take)
    kp = keyposes.detect(d, "speed-minima", beats=d.beats)
    assert kp.method == "speed-minima"
    recall, precision = recall_precision(kp.beats, d.keypose_beats)
    assert recall >= 0.9 and precision >= 0.9
    np.testing.assert_allclose(kp.beats, d.beats.to_beats(kp.times))
    assert kp.scores is not None and np.all(np.diff(kp.times) > 0)


def test_speed_minima_without_a_grid_gives_times_only() -> None:
    d = synthetic_dance(seed=1)
    kp = keyposes.detect((d.positions, d.times))
    assert kp.method == "speed-minima" and kp.beats is None
    recall, precision = recall_precision(d.beats.to_beats(kp.times), d.keypose_beats)
    assert recall >= 0.9 and precision >= 0.9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_variance_minima_finds_the_keyposes(seed: int) -> None:
    takes = synthetic_takes(seed=seed)  # 3 speeds x 5 takes, as in the paper
    data = [(d.positions, d.times, d.beats) for d in takes]
    kp = keyposes.detect(data, "variance-minima")
    assert kp.method == "variance-minima"
    recall, precision = recall_precision(kp.beats, takes[0].keypose_beats)
    assert recall >= 0.9 and precision >= 0.9
    # Times are on the first take's time axis.
    np.testing.assert_allclose(kp.times, takes[0].beats.to_time(kp.beats))


def test_variance_minima_defaults_and_groups() -> None:
    takes = synthetic_takes(speeds=(1.0, 1.5), takes_per_speed=3, seed=4)
    auto = keyposes.detect(takes)  # a list of takes picks variance-minima
    assert auto.method == "variance-minima"
    pair = tuple((d.positions, d.times, d.beats) for d in takes[:2])
    assert keyposes.detect(pair).method == "variance-minima"
    recall, precision = recall_precision(auto.beats, takes[0].keypose_beats)
    assert recall >= 0.9 and precision >= 0.9
    # Times follow the first take: here the faster one.
    reordered = takes[3:] + takes[:3]
    fast = keyposes.detect(reordered, "variance-minima")
    np.testing.assert_allclose(fast.times, reordered[0].beats.to_time(fast.beats))
    one_group = keyposes.detect(takes, "variance-minima", groups=["a"] * len(takes))
    assert recall_precision(one_group.beats, takes[0].keypose_beats)[0] >= 0.9
    with pytest.raises(RetempoError, match="groups: has 2 labels"):
        keyposes.detect(takes, "variance-minima", groups=["a", "b"])
    with pytest.raises(RetempoError, match="at least 2 takes"):
        keyposes.detect(takes[:1], "variance-minima")


def test_end_effector_speed_for_a_motion() -> None:
    """With world positions() the leaf joints decide: here only the hand stops."""
    t = np.arange(0, 4, 1 / 100)
    n = t.size
    root = np.stack([t, np.zeros(n), np.zeros(n)], axis=1)  # walks steadily
    stops = (1.0, 2.0, 3.0)
    hand_x = t - np.sin(2 * np.pi * t) / (2 * np.pi)  # velocity 1 - cos: zero at integers
    hand = np.stack([hand_x, np.ones(n), np.zeros(n)], axis=1)

    class Motion:
        frame_times = t
        parents = [-1, 0]

        def positions(self) -> np.ndarray:
            return np.stack([root, hand], axis=1)

        def log_angles(self) -> np.ndarray:
            return np.zeros((n, 2, 3))

    kp = keyposes.detect(Motion(), "speed-minima")
    np.testing.assert_allclose(kp.times, stops, atol=0.011)
    with pytest.raises(RetempoError, match="signal"):
        keyposes.detect(Motion(), "speed-minima", signal="feet")
    with pytest.raises(RetempoError, match="positions\\(\\) method"):
        keyposes.detect((np.zeros((n, 2)), t), "speed-minima", signal="positions")


def test_manual() -> None:
    grid = BeatGrid.from_bpm(120.0, count=16)
    by_time = keyposes.detect(None, "manual", times=[2.0, 1.0], beats=grid)
    np.testing.assert_allclose(by_time.times, [1.0, 2.0])
    np.testing.assert_allclose(by_time.beats, [2.0, 4.0])
    by_beat = keyposes.detect(None, "manual", beats=[3, 6.5], grid=grid)
    np.testing.assert_allclose(by_beat.times, [1.5, 3.25])
    d = synthetic_dance(n_beats=12)
    from_dance = keyposes.manual(d, beats=d.keypose_beats)
    np.testing.assert_allclose(from_dance.times, d.keypose_times)
    assert keyposes.detect(None, "manual", times=[0.5]).beats is None
    with pytest.raises(RetempoError, match="exactly one"):
        keyposes.detect(None, "manual")
    with pytest.raises(RetempoError, match="needs grid="):
        keyposes.detect(None, "manual", beats=[1.0, 2.0])
    with pytest.raises(RetempoError, match=r"times\[0\]"):
        keyposes.detect(None, "manual", times=[float("nan")])


def test_third_party_detector_gets_beats_filled_in() -> None:
    class Plugin:
        @retempo.hookimpl
        def register_keypose_detectors(self, register):  # type: ignore[no-untyped-def]
            register("every-second", lambda data, **_: Keyposes(data[1][::2], method="every"))
            register("wrong", lambda data, **_: [1.0])

    name = retempo.plugins.register_plugin(Plugin(), name="test-keypose-plugin")
    try:
        assert "every-second" in keyposes.methods()
        grid = BeatGrid.from_bpm(60.0, count=10)
        kp = keyposes.detect((np.zeros((4, 1)), np.arange(4.0)), "every-second", beats=grid)
        np.testing.assert_allclose(kp.times, [0.0, 2.0])
        np.testing.assert_allclose(kp.beats, [0.0, 2.0])
        with pytest.raises(RetempoError, match="expected Keyposes"):
            keyposes.detect((np.zeros((4, 1)), np.arange(4.0)), "wrong")
    finally:
        retempo.plugins.unregister_plugin(name)


def test_keyposes_dataclass() -> None:
    kp = Keyposes([0.5, 1.0], beats=[1, 2], method="x", scores=[0.0, 0.1])
    assert len(kp) == 2 and kp.times.dtype == np.float64
    assert "n=2" in repr(kp)
    with pytest.raises(RetempoError, match="beats: has 1 values"):
        Keyposes([0.5, 1.0], beats=[1])
    with pytest.raises(RetempoError, match=r"times\[1\]"):
        Keyposes([0.5, float("inf")])


def _late_starts(starts: tuple[int, ...], seed: int = 0) -> list:
    """Takes of one choreography captured from different beats on, each with a
    grid counting from its own first beat (as grids estimated from the motion do)."""
    takes = synthetic_takes(speeds=(1.0,), takes_per_speed=len(starts), seed=seed)
    out = []
    for d, s in zip(takes, starts, strict=True):
        keep = d.times >= d.beats.times[s] - 1e-9
        out.append((d.positions[keep], d.times[keep], BeatGrid(d.beats.times[s:])))
    return out


def test_variance_minima_puts_late_starting_repeats_in_step() -> None:
    takes = synthetic_takes(speeds=(1.0,), takes_per_speed=3, seed=0)
    in_step = keyposes.detect([(d.positions, d.times, d.beats) for d in takes], "variance-minima")
    # Keyposes in the beats all takes cover (music beats 5 and on).
    truth = takes[0].keypose_beats[takes[0].keypose_beats > 5.5]
    shifted = _late_starts((0, 3, 5))
    np.testing.assert_array_equal(retempo.analysis.beat_offsets(shifted), [0, 3, 5])
    found = keyposes.detect(shifted, "variance-minima")
    recall, precision = recall_precision(found.beats, truth)
    assert recall == 1.0 and precision >= 0.75
    np.testing.assert_allclose(found.times, takes[0].beats.to_time(found.beats))
    # Away from the start of the shared beats, the in-step result exactly.
    np.testing.assert_allclose(found.beats[found.beats > 7], in_step.beats[in_step.beats > 7])
    # Compared out of step, the takes share (almost) no minima: the bug this fixes.
    blind = keyposes.detect(shifted, "variance-minima", align=False)
    assert recall_precision(blind.beats, truth)[0] < 0.5
    # The first take is the reference even when it starts late.
    later = _late_starts((4, 0, 2))
    np.testing.assert_array_equal(retempo.analysis.beat_offsets(later), [0, -4, -2])
    found = keyposes.detect(later, "variance-minima")
    assert recall_precision(found.beats + 4, truth)[0] == 1.0
    np.testing.assert_allclose(found.beats[found.beats > 3] + 4, in_step.beats[in_step.beats > 7])


def test_takes_in_step_are_not_shifted() -> None:
    for seed in (0, 1, 2):
        takes = synthetic_takes(seed=seed)  # 3 speeds x 5 takes, grids from the music
        data = [(d.positions, d.times, d.beats) for d in takes]
        assert not retempo.analysis.beat_offsets(data).any()


@pytest.fixture(scope="module")
def repeats(shared):  # type: ignore[no-untyped-def]
    """05_09 and 05_10 repeat one phrase; 05_09 stands still for its first 4 s."""
    cmu = shared / "data" / "cmu"
    out = {}
    for name in ("05_09", "05_10"):
        m = retempo.load_motion(cmu / f"{name}.amc", skeleton=cmu / "05.asf", fps=120)
        out[name] = (m.log_angles(), m.times, retempo.beats.from_motion(m))
    return out


def test_repeats_of_a_phrase_share_keyposes(repeats) -> None:  # type: ignore[no-untyped-def]
    a, b = repeats["05_09"], repeats["05_10"]
    k = retempo.analysis.beat_offsets([a, b])
    # 05_10 starts about 4 s later in the phrase than 05_09 (dynamic time warping
    # of the two takes: 3.8 s): its beat 0 is 05_09's beat k[1].
    assert k[0] == 0
    assert 3.4 <= a[2].to_time(float(k[1])) - b[2].to_time(0.0) <= 4.6
    ab = keyposes.detect([a, b], "variance-minima")
    ba = keyposes.detect([b, a], "variance-minima")
    assert len(ab) >= 2 and len(ba) >= 2
    # In the part both takes cover (05_09 from about 4 s on), mostly in the dance.
    assert np.all(ab.times > 3.5) and np.sum(ab.times > 4.3) >= 2
    # The same keyposes whichever take is the reference: beat u of 05_09 is
    # beat u - k of 05_10.
    # (One may differ at the start of the part both cover.)
    mapped = ab.beats - k[1]
    matched = np.min(np.abs(mapped[:, None] - ba.beats[None, :]), axis=1) <= TOLERANCE
    assert matched.sum() >= max(2, len(ab) - 1)
    # Three takes (one repeated) find the same ones.
    abb = keyposes.detect([a, b, b], "variance-minima")
    assert len(abb) >= 2
