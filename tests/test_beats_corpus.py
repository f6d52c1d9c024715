"""Beats from motion on the real CMU takes: takes danced to one song agree.

60_k and 61_k are the two partners of one salsa recording (same music, same
frame count); 05_09 and 05_10 repeat one phrase. Skips without ../shared/data.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

import retempo
from retempo import beats

SALSA_FPS = 60  # the AMC files state no rate; the salsa takes are 60 fps


@pytest.fixture(scope="module")
def cmu(shared: Path) -> Path:
    return shared / "data" / "cmu"


_MOTIONS: dict[str, retempo.Motion] = {}


def take(cmu: Path, name: str) -> retempo.Motion:
    if name not in _MOTIONS:
        subject = name.split("_")[0]
        fps = SALSA_FPS if subject in ("60", "61") else 120
        _MOTIONS[name] = retempo.load_motion(
            cmu / f"{name}.amc", skeleton=cmu / f"{subject}.asf", fps=fps
        )
    return _MOTIONS[name]


def ratio(a: float, b: float) -> float:
    return max(a, b) / min(a, b)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_salsa_partners_get_one_tempo(cmu: Path, k: int) -> None:
    leader, follower = take(cmu, f"60_{k:02d}"), take(cmu, f"61_{k:02d}")
    a, b = beats.from_motion(leader), beats.from_motion(follower)
    # Same tempo within 3 %, hence the same metrical level (levels differ by 1.5x or more).
    assert ratio(a.bpm(), b.bpm()) <= 1.03, (a, b)
    assert ratio(beats.motion_tempo(leader), beats.motion_tempo(follower)) <= 1.03
    # Both grids cover the take.
    for m, g in ((leader, a), (follower, b)):
        assert g.times[0] - m.times[0] < 60 / g.bpm() + 1e-9
        assert m.times[-1] - g.times[-1] < 60 / g.bpm() + 1e-9


def test_repeats_of_a_phrase_get_one_level(cmu: Path) -> None:
    a = beats.from_motion(take(cmu, "05_09"))
    b = beats.from_motion(take(cmu, "05_10"))
    # The same phrase danced at about the same speed (05_10 some 8 % slower by
    # dynamic time warping): one level, about one tempo.
    assert ratio(a.bpm(), b.bpm()) <= 1.10, (a, b)


def test_user_prior_moves_the_level(cmu: Path) -> None:
    for k in (1, 2, 3):
        pair = [take(cmu, f"{s}_{k:02d}") for s in (60, 61)]
        base = [beats.from_motion(m).bpm() for m in pair]
        half = [beats.from_motion(m, prior_bpm=beats.PRIOR_BPM / 2).bpm() for m in pair]
        wide = (30.0, 400.0)
        double = [
            beats.from_motion(m, bpm_range=wide, prior_bpm=2 * beats.PRIOR_BPM).bpm() for m in pair
        ]
        for b0, bh, b2 in zip(base, half, double, strict=True):
            assert bh == pytest.approx(b0 / 2, rel=0.03)
            assert b2 == pytest.approx(2 * b0, rel=0.03)
        assert ratio(*half) <= 1.03 and ratio(*double) <= 1.03
    # A range one octave wide picks the level inside it, for both partners.
    pair = [take(cmu, f"{s}_03") for s in (60, 61)]
    slow = [beats.from_motion(m, bpm_range=(60.0, 120.0)).bpm() for m in pair]
    assert all(60 <= b <= 120 for b in slow) and ratio(*slow) <= 1.03


def test_every_take_lands_in_the_prior_octave(cmu: Path) -> None:
    names = [f"05_{i:02d}" for i in range(1, 18)]
    names += [f"{s}_{k:02d}" for k in (1, 2, 3) for s in (60, 61)]
    lo, hi = beats.PRIOR_BPM / math.sqrt(2), beats.PRIOR_BPM * math.sqrt(2)
    for name in names:
        tempo = beats.motion_tempo(take(cmu, name))
        assert lo <= tempo <= hi, (name, tempo)
        grid = beats.from_motion(take(cmu, name))
        assert grid.n_beats >= 4 and ratio(grid.bpm(), tempo) < 1.06, (name, grid)
