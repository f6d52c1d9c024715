"""The corpus targets of issue 13 on a representative slice of ../shared/data,
run as ordinary tests: six takes covering both rigs (ASF/AMC and BVH) and
both frame rates (120 fps CMU, 60 fps salsa), on HRP-2 and JVRC-1, at 1.0x
and 1.5x with the take's own beats. ``make corpus`` runs the whole corpus.

Every case returns a result (no exception); the result keeps every limit on
a grid 16x denser than the output; at 1.0x at least 90 % of the detected
keyposes land on their target beat within 5 ms, 0.5 deg and 1 % of v_max;
and every keypose not kept is listed in the report with its reason.
"""

from __future__ import annotations

import re

import pytest

from retempo import batch

TAKES = ["05_02", "05_04", "05_10", "60_01", "61_03", "005_09"]
# Attenuating detail never moves a pinned keypose: a keypose is lost only to
# a move the limits cannot make (or, in the degrade step, to its joint being
# drawn toward a centre pose).
REASONS = (
    "unreachable: ",
    "too far for a smooth move: ",
    "attenuated to ",
    "follows the keypose at beat",
)
_MOVE = re.compile(r"in ([0-9.e+-]+) s; .*needs ([0-9.e+-]+) s")


@pytest.fixture(scope="module")
def rows(shared):
    cases = batch.corpus_cases(
        shared / "data",
        robots=["hrp2", "jvrc1"],
        speeds=[1.0, 1.5],
        beat_sources=["motion"],
        take=TAKES,
    )
    assert len(cases) == len(TAKES) * 2 * 2
    return batch.run(cases, progress=False)


def test_slice_covers_both_rigs_and_frame_rates(rows):
    assert {r["fps"] for r in rows} >= {60.0, 120.0}
    assert any(r["take"].endswith(".bvh") for r in rows)
    assert any(r["take"].endswith(".amc") for r in rows)


def test_every_case_returns_a_limit_respecting_result(rows):
    for r in rows:
        where = f"{r['take_name']} {r['robot_name']} {r['speed']}x"
        assert r["ok"], f"{where}: {r['error']}"
        assert r["feasible"], where
        assert r["max_position_violation_rad"] <= 1e-9, where
        assert r["max_velocity_ratio"] <= 1 + 1e-9, where
        if r["max_acceleration_ratio"] is not None:
            assert r["max_acceleration_ratio"] <= 1 + 1e-9, where


@pytest.mark.parametrize("robot", ["hrp2", "jvrc1"])
def test_nine_in_ten_keyposes_are_kept_at_the_dance_tempo(rows, robot):
    at = [r for r in rows if r["robot_name"] == robot and r["speed"] == 1.0]
    detected = sum(r["n_keyposes"] for r in at)
    kept = sum(r["n_kept"] for r in at)
    assert detected > 20
    assert kept >= 0.9 * detected, [
        (r["take_name"], r["n_kept"], r["n_keyposes"], r["keyposes_missed"]) for r in at
    ]


def test_every_keypose_not_kept_is_reported_with_its_reason(rows):
    for r in rows:
        where = f"{r['take_name']} {r['robot_name']} {r['speed']}x"
        assert r["keypose_timing_error_max_ms"] is None or r["keypose_timing_error_max_ms"] <= 5
        assert r["n_keyposes_reported"] == r["n_keyposes"] - r["n_kept"], where
        for reason in (r["keyposes_missed"] or "").split("; beat ")[: r["n_keyposes_reported"]]:
            assert any(k in reason for k in REASONS), f"{where}: {reason}"
            move = _MOVE.search(reason)
            if "unreachable: " in reason:
                # Any rest-to-rest move needs more time than there is.
                assert move and float(move[2]) > float(move[1]), f"{where}: {reason}"
            if "too far for a smooth move: " in reason:
                # Only a move with jumps in acceleration would make it, and
                # the reason says how far the smooth one goes.
                assert move and float(move[2]) <= float(move[1]), f"{where}: {reason}"
                assert " covers " in reason, f"{where}: {reason}"
