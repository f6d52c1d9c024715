"""Beat grids, beat files and beats estimated from motion."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

import retempo
from retempo import BeatGrid, RetempoError, beats
from retempo import testing as rt
from retempo.examples import synthetic_dance

grids = rt.beat_grids


@given(grids(), st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=30))
def test_round_trip_time_beats_time(grid: BeatGrid, fractions: list[float]) -> None:
    # Times inside the grid and up to a few beats beyond either end.
    lo, hi = grid.times[0] - 3.0, grid.times[-1] + 3.0
    t = lo + (np.asarray(fractions) + 1.0) / 2.0 * (hi - lo)
    u = grid.to_beats(t)
    np.testing.assert_allclose(grid.to_time(u), t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(grid.to_beats(grid.to_time(u)), u, rtol=0, atol=1e-8)


@given(grids())
def test_beats_sit_at_integer_parameters(grid: BeatGrid) -> None:
    np.testing.assert_allclose(grid.to_beats(grid.times), np.arange(grid.n_beats), atol=1e-9)
    np.testing.assert_allclose(grid.to_time(np.arange(grid.n_beats)), grid.times, atol=1e-12)


@given(grids(), st.lists(st.floats(-200.0, 200.0), min_size=2, max_size=40))
def test_map_is_monotone(grid: BeatGrid, ts: list[float]) -> None:
    t = np.sort(np.asarray(ts))
    u = grid.to_beats(t)
    assert np.all(np.diff(u) >= 0)
    strict = np.diff(t) > 1e-9  # below that, rounding may tie
    assert np.all(np.diff(u)[strict] > 0)


@given(grids(), st.floats(0.1, 10.0))
def test_scaled_divides_every_interval(grid: BeatGrid, speed: float) -> None:
    fast = grid.scaled(speed)
    assert fast.n_beats == grid.n_beats
    assert fast.times[0] == grid.times[0]
    np.testing.assert_allclose(fast.intervals, grid.intervals / speed, rtol=1e-9)
    np.testing.assert_allclose(
        fast.bpm(np.arange(grid.n_beats - 1) + 0.5),
        grid.bpm(np.arange(grid.n_beats - 1) + 0.5) * speed,
        rtol=1e-9,
    )


@given(grids(), st.floats(0.0, 0.999))
def test_bpm_is_that_of_the_containing_interval(grid: BeatGrid, frac: float) -> None:
    i = np.arange(grid.n_beats - 1)
    np.testing.assert_allclose(grid.bpm(i + frac), 60.0 / grid.intervals, rtol=1e-12)


@given(
    st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=20),
    st.integers(1, 19),
)
def test_non_increasing_times_name_the_index(values: list[float], k: int) -> None:
    t = np.sort(np.asarray(values))
    assume(k < len(t))
    t[k] = t[k - 1]  # a repeated beat
    with pytest.raises(RetempoError, match=r"times\[\d+\]"):
        BeatGrid(t)


@pytest.mark.parametrize(
    ("times", "pattern"),
    [
        ([0.0], "at least 2"),
        ([], "at least 2"),
        ([0.0, float("nan"), 2.0], r"times\[1\] is not finite"),
        ([0.0, 1.0, float("inf")], r"times\[2\] is not finite"),
        ([0.0, 2.0, 1.0], r"times\[2\] = 1.0 is not after times\[1\]"),
        ([[0.0, 1.0]], "1-D"),
        (["a", "b"], "cannot be read"),
    ],
)
def test_bad_times(times: object, pattern: str) -> None:
    with pytest.raises(RetempoError, match=pattern):
        BeatGrid(times)


def test_scalars_and_arrays() -> None:
    g = BeatGrid.from_bpm(120.0, count=5)
    assert isinstance(g.to_beats(0.75), float)
    assert g.to_beats(0.75) == pytest.approx(1.5)
    assert isinstance(g.to_time(1.5), float)
    assert g.to_beats(np.zeros((2, 3))).shape == (2, 3)
    assert g.bpm(0.2) == pytest.approx(120.0)
    assert g.bpm() == pytest.approx(120.0)


def test_extrapolation_uses_first_and_last_interval() -> None:
    g = BeatGrid([1.0, 2.0, 2.5])
    assert g.to_beats(0.0) == pytest.approx(-1.0)  # first interval: 1 s per beat
    assert g.to_beats(3.5) == pytest.approx(4.0)  # last interval: 0.5 s per beat
    assert g.to_time(-2.0) == pytest.approx(-1.0)
    assert g.bpm(10.0) == pytest.approx(120.0)
    assert g.bpm(-3.0) == pytest.approx(60.0)


def test_from_bpm() -> None:
    g = BeatGrid.from_bpm(100.0, start=0.5, count=4)
    np.testing.assert_allclose(g.times, [0.5, 1.1, 1.7, 2.3])
    assert g.duration == pytest.approx(1.8) and len(g) == 4
    d = BeatGrid.from_bpm(120.0, duration=2.0)
    np.testing.assert_allclose(d.times, [0.0, 0.5, 1.0, 1.5, 2.0])
    with pytest.raises(RetempoError, match="exactly one"):
        BeatGrid.from_bpm(120.0)
    with pytest.raises(RetempoError, match="exactly one"):
        BeatGrid.from_bpm(120.0, count=3, duration=2.0)
    with pytest.raises(RetempoError, match="bpm"):
        BeatGrid.from_bpm(0.0, count=3)
    with pytest.raises(RetempoError, match="count"):
        BeatGrid.from_bpm(120.0, count=1)
    with pytest.raises(RetempoError, match="duration"):
        BeatGrid.from_bpm(60.0, duration=0.5)


def test_equality_and_repr() -> None:
    a = BeatGrid.from_bpm(90.0, count=8)
    b = BeatGrid(a.times.copy())
    assert a == b and hash(a) == hash(b)
    assert a != a.scaled(1.1)
    assert a.allclose(BeatGrid(a.times + 1e-12))
    assert "n_beats=8" in repr(a)
    assert a.times.flags.writeable is False


# --------------------------------------------------------------------------- files


def test_file_one_time_per_line(tmp_path: Path) -> None:
    p = tmp_path / "beats.txt"
    p.write_text("# beat times\n0.5\n\n1.0\n1.52  \n")
    np.testing.assert_allclose(beats.from_file(p).times, [0.5, 1.0, 1.52])


def test_file_csv_with_header(tmp_path: Path) -> None:
    p = tmp_path / "beats.csv"
    p.write_text("index,Time,strength\n0,0.25,1\n1,0.75,0.5\n2,1.25,1\n")
    np.testing.assert_allclose(beats.from_file(p).times, [0.25, 0.75, 1.25])
    q = tmp_path / "tabs.tsv"
    q.write_text("seconds\tlabel\n1\ta\n2\tb\n")
    np.testing.assert_allclose(beats.from_file(q).times, [1.0, 2.0])
    np.testing.assert_allclose(beats.from_file(p, column="index").times, [0.0, 1.0, 2.0])
    with pytest.raises(RetempoError, match=r"beats\.csv:1: no column 'bpm'"):
        beats.from_file(p, column="bpm")


def test_file_json(tmp_path: Path) -> None:
    p = tmp_path / "beats.json"
    p.write_text(json.dumps([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(beats.from_file(p).times, [0.0, 0.5, 1.0])
    q = tmp_path / "song.json"
    q.write_text(json.dumps({"bpm": 120, "beats": [1, 2, 3, 4]}, indent=2))
    np.testing.assert_allclose(beats.from_file(q).times, [1, 2, 3, 4])


@pytest.mark.parametrize(
    ("name", "text", "pattern"),
    [
        ("a.txt", "0.0\n0.5\nabc\n1.5\n", r"a\.txt:3: cannot read 'abc'"),
        ("b.txt", "0.0\n0.5\n# c\n0.4\n", r"b\.txt:4: beat time 0\.4 is not after"),
        ("c.txt", "0.0\n0.5 0.7\n", r"c\.txt:2: expected one beat time per line"),
        ("d.csv", "a,b\n1,2\n", r"d\.csv:1: header .* no beat time column"),
        ("e.csv", "x,time\n1,0.0\n0.5\n1,1.0\n", r"e\.csv:3: expected at least 2 columns"),
        ("f.csv", "time\n0\nnan\n", r"f\.csv:3: beat time 'nan' is not a finite"),
        ("g.json", '[0.0,\n 0.5,\n "x"]', r"g\.json:3 \(beats\[2\]\)"),
        ("h.json", "[0.0,\n 0.5,\n", r"h\.json:\d+: invalid JSON"),
        ("i.json", '{"tempo": 3}', r"i\.json:1: JSON object has no 'beats'"),
        ("j.txt", "\n# only a comment\n", r"j\.txt: no beat times"),
        ("k.txt", "1.0\n", r"k\.txt: a beat file needs at least 2"),
        ("l.json", "[1.0,\n 0.5]", r"l\.json:2 \(beats\[1\]\): beat time 0\.5 is not after"),
    ],
)
def test_file_errors_name_file_and_line(tmp_path: Path, name: str, text: str, pattern: str) -> None:
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(RetempoError, match=pattern):
        beats.from_file(p)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RetempoError, match="nope.txt: cannot read beat file"):
        beats.from_file(tmp_path / "nope.txt")


# --------------------------------------------------------------------------- plugins


def test_sources_are_plugins(tmp_path: Path) -> None:
    assert {"bpm", "file", "motion"} <= set(beats.sources())
    assert beats.load("bpm", 120.0, count=4) == BeatGrid.from_bpm(120.0, count=4)
    p = tmp_path / "b.txt"
    p.write_text("0\n1\n2\n")
    assert beats.load("file", p).n_beats == 3
    with pytest.raises(RetempoError, match="no beat source named 'nope'"):
        beats.load("nope")


def test_third_party_source_is_found() -> None:
    class Plugin:
        @retempo.hookimpl
        def register_beat_sources(self, register):  # type: ignore[no-untyped-def]
            register("twice", lambda: BeatGrid([0.0, 2.0]))
            register("broken", lambda: [0.0, 1.0])

    name = retempo.plugins.register_plugin(Plugin(), name="test-beats-plugin")
    try:
        assert "twice" in beats.sources()
        assert beats.load("twice").duration == 2.0
        with pytest.raises(RetempoError, match="expected a BeatGrid"):
            beats.load("broken")
    finally:
        retempo.plugins.unregister_plugin(name)
    assert "twice" not in beats.sources()


# --------------------------------------------------------------------------- from motion


@pytest.mark.parametrize(("speed", "seed"), [(1.0, 0), (1.0, 3), (1.2, 1), (1.5, 2), (0.8, 4)])
def test_from_motion_recovers_the_tempo(speed: float, seed: int) -> None:
    d = synthetic_dance(speed=speed, seed=seed, take=1)
    true_bpm = d.bpm * speed
    # The default prior reports the level in PRIOR_BPM / sqrt(2) .. PRIOR_BPM * sqrt(2):
    # the 80 BPM dance at double time.
    level = 2 if true_bpm < beats.PRIOR_BPM / np.sqrt(2) else 1
    near = beats.from_motion(d, prior_bpm=true_bpm)  # a prior at the right tempo
    for grid, factor in ((beats.from_motion(d), level), (near, 1)):
        assert grid.bpm() == pytest.approx(factor * true_bpm, rel=0.03)
        median = np.median(grid.bpm(np.arange(grid.n_beats - 1)))
        assert median == pytest.approx(factor * true_bpm, rel=0.03)
        # Beats land on the music's beats (or half beats at double time), not between them.
        phase = factor * d.beats.to_beats(grid.times)
        assert np.abs(phase - np.round(phase)).max() < 0.1 * factor


def test_from_motion_accepts_every_data_form() -> None:
    d = synthetic_dance(seed=0)

    class MotionLike:
        frame_times = d.times

        def log_angles(self) -> np.ndarray:
            return np.stack([d.positions, 0.5 * d.positions, -d.positions], axis=2)

    expect = beats.from_motion(d).bpm()
    assert beats.from_motion((d.positions, d.times)).bpm() == pytest.approx(expect)
    assert beats.from_motion(MotionLike()).bpm() == pytest.approx(expect, rel=0.01)
    assert beats.load("motion", d).bpm() == pytest.approx(expect)


def test_from_motion_errors() -> None:
    t = np.arange(200) / 100.0
    with pytest.raises(RetempoError, match="stops"):
        beats.from_motion((np.zeros((200, 3)), t))
    with pytest.raises(RetempoError, match="bpm_range"):
        beats.from_motion((np.zeros((200, 3)), t), bpm_range=(120.0, 60.0))
    with pytest.raises(RetempoError, match="frame_times"):
        beats.from_motion((np.zeros((200, 3)), t[:-1]))
    with pytest.raises(RetempoError, match="expected"):
        beats.from_motion("not a motion")


def test_from_motion_prior_picks_the_metrical_level() -> None:
    d = synthetic_dance(seed=0, take=1)  # 100 BPM
    wide = (30.0, 400.0)
    assert beats.PRIOR_BPM == 130.0
    assert beats.from_motion(d).bpm() == pytest.approx(100, rel=0.03)
    # Moving the prior by an octave moves the level by an octave, nothing else.
    assert beats.from_motion(d, bpm_range=wide, prior_bpm=200).bpm() == pytest.approx(200, rel=0.03)
    assert beats.from_motion(d, bpm_range=wide, prior_bpm=50).bpm() == pytest.approx(50, rel=0.03)
    # A range one octave wide leaves one level.
    assert beats.from_motion(d, bpm_range=(150, 290)).bpm() == pytest.approx(200, rel=0.03)
    # Beats of the double level are half a beat apart, still on the music's beats.
    fast = beats.from_motion(d, bpm_range=wide, prior_bpm=200)
    half = 2 * d.beats.to_beats(fast.times)
    assert np.abs(half - np.round(half)).max() < 0.2


@pytest.mark.parametrize("speed", [1.0, 1.2, 1.5])
def test_motion_tempo_is_the_grid_tempo(speed: float) -> None:
    d = synthetic_dance(speed=speed, seed=2, take=0)
    tempo = beats.motion_tempo(d)
    assert tempo == pytest.approx(100 * speed, rel=0.01)
    assert beats.from_motion(d).bpm() == pytest.approx(tempo, rel=0.02)


def test_from_motion_ignores_standing_still() -> None:
    # The dance preceded and followed by 4 s of standing still: same tempo and phase.
    d = synthetic_dance(seed=3, take=1)
    fps = d.fps
    pad = int(4 * fps)
    values = np.concatenate([np.repeat(d.positions[:1], pad, 0), d.positions])
    values = np.concatenate([values, np.repeat(d.positions[-1:], pad, 0)])
    rng = np.random.default_rng(0)
    values = values + 1e-4 * rng.standard_normal(values.shape)  # mocap noise
    times = np.arange(values.shape[0]) / fps - pad / fps
    grid = beats.from_motion((values, times))
    assert grid.bpm() == pytest.approx(100, rel=0.03)
    inside = (grid.times > 0.5) & (grid.times < d.times[-1] - 0.5)
    phase = d.beats.to_beats(grid.times[inside])
    assert np.abs(phase - np.round(phase)).max() < 0.1


def test_from_motion_keywords() -> None:
    d = synthetic_dance(seed=0)
    with pytest.warns(DeprecationWarning, match="agreement"):
        beats.from_motion(d, agreement=0.8)
    for kw, name in [
        ({"prior_bpm": 0.0}, "prior_bpm"),
        ({"prior_octaves": -1.0}, "prior_octaves"),
        ({"smooth": -0.1}, "smooth"),
        ({"snap": 0.5}, "snap"),
        ({"bpm_range": (60.0,)}, "bpm_range"),
        ({"bpm_range": (100.0, 100.001)}, "bpm_range"),
    ]:
        with pytest.raises(RetempoError, match=name):
            beats.from_motion(d, **kw)
    with pytest.raises(RetempoError, match="too short"):
        beats.from_motion((d.positions[:60], d.times[:60]))
