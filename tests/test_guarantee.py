"""The guarantee over the whole Python API: whatever the motion, limits, tempo
and policy, a result said to be feasible never breaks a limit, checked on a
grid 64x denser than the output, independently of the kernel's exact
verification; the report's maxima are at least what the grid sees; every
reason the strict policy gives is a value the output reaches; and the
performer keeps the limits at every command under jitter, dropouts,
near-duplicate beats and far-future command times."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import retempo
from retempo import Performer
from retempo import testing as rt
from retempo.errors import InfeasibleError, RetempoError
from retempo.scaling.temporal import POLICIES

DENSE = 64
KINDS = ("position", "velocity", "acceleration")


def _naive_peak(q: np.ndarray, rate: float = 100.0) -> np.ndarray:
    return np.abs(np.diff(q, axis=0)).max(axis=0) * rate + 1e-6


problems = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 10_000),
        "joints": st.integers(1, 3),
        "beats": st.integers(4, 9),
        "bpm": st.floats(70, 170),
        "t0": st.sampled_from([0.0, 3.0, 0.37]),
        "fmax": st.floats(0.3, 2.0),
        "vfrac": st.floats(0.3, 3.0),
        "afrac": st.one_of(st.none(), st.floats(0.3, 3.0)),
        "pcut": st.floats(0.0, 0.4),
        "speed": st.floats(0.5, 2.0),
        "tempo": st.sampled_from(["constant", "step", "ramp", "jitter"]),
        "rate": st.sampled_from([50.0, 100.0, 200.0]),
        "oversample": st.integers(1, 4),
        "policy": st.sampled_from(POLICIES),
    }
)


@given(problems)
def test_every_policy_respects_the_limits_or_gives_true_reasons(p):
    traj, grid = rt.dance(p["seed"], p["joints"], p["beats"], p["bpm"], p["t0"], p["fmax"])
    acc = None if p["afrac"] is None else p["afrac"] * p["speed"]
    limits = rt.limits_for(traj, p["vfrac"] * p["speed"], acc, p["pcut"])
    target = rt.target_grid(grid, p["speed"], p["tempo"], p["seed"] + 1)
    kw = dict(target_beats=target, limits=limits, rate=p["rate"], oversample=p["oversample"])
    try:
        result = retempo.scale(traj, grid, policy=p["policy"], **kw)
    except InfeasibleError as exc:
        assert p["policy"] == "error"
        assert exc.problems
        res = exc.result
        for d in exc.problems:
            nu = KINDS.index(d["kind"])
            at = res.evaluate([d["time"]], nu)[0, res.joint_names.index(d["joint"])]
            assert abs(at - d["value"]) <= 1e-9 * (1 + abs(at))
            beyond = d["value"] > d["limit"] if d["limit"] > 0 else d["value"] < d["limit"]
            if nu == 0:
                j = limits.index(d["joint"])
                beyond = d["value"] > limits.upper[j] or d["value"] < limits.lower[j]
            assert beyond, d
        return
    except RetempoError as exc:
        # Only a tempo change too abrupt for a monotone warp is bad input here.
        assert "time warp is not increasing" in str(exc), exc
        return
    assert result.report.feasible
    rt.assert_within_limits(result, limits, DENSE)


@given(
    seed=st.integers(0, 10_000),
    bpm=st.floats(80, 160),
    t0=st.sampled_from([0.0, 3.0]),
)
def test_plainly_feasible_input_never_fails(seed, bpm, t0):
    """Speed <= 1, the velocity limit at twice the motion's own peak and half
    its range to spare: the strict policy finds it feasible."""
    traj, grid = rt.dance(seed, 2, 6, bpm, t0, 1.5)
    q = traj.positions
    lo, hi = q.min(axis=0), q.max(axis=0)
    room = 0.5 * (hi - lo) + 1e-3
    limits = retempo.JointLimits(traj.joint_names, lo - room, hi + room, 2 * _naive_peak(q))
    result = retempo.scale(traj, grid, speed=1.0, limits=limits, rate=100, policy="error")
    assert result.report.feasible and not result.report.degraded
    rt.assert_within_limits(result, limits, DENSE)


@given(
    seed=st.integers(0, 10_000),
    jitter=st.floats(0.0, 0.08),
    drop=st.floats(0.0, 0.3),
    dup=st.booleans(),
    acc=st.booleans(),
)
def test_performer_keeps_the_limits_under_jitter_dropouts_and_duplicates(
    seed, jitter, drop, dup, acc
):
    traj, grid = rt.dance(seed, 2, 8, 120.0, 0.0, 1.2)
    q = traj.positions
    rng = np.random.default_rng(seed)
    peak = _naive_peak(q)
    a = 60.0 * peak if acc else None
    limits = retempo.JointLimits(
        traj.joint_names, q.min(axis=0) - 0.2, q.max(axis=0) + 0.2, 1.2 * peak, a
    )
    perf = Performer(traj, grid, limits=limits, rate=100.0)
    heard = []
    t = 1.0
    for _ in range(12):
        t += 0.5 * (1 + rng.uniform(-jitter, jitter))
        if rng.uniform() >= drop:
            heard.append(t)
            if dup and rng.uniform() < 0.2:
                heard.append(t + 1e-9)
    tc = np.arange(0.0, heard[-1] + 2.0, 0.01) if heard else np.arange(0.0, 2.0, 0.01)
    qs = []
    logging.disable(logging.WARNING)
    try:
        k = 0
        for tt in tc:
            while k < len(heard) and heard[k] <= tt:
                perf.push_beat(heard[k])
                k += 1
            qs.append(perf.command(float(tt)))
        # A far-future command is an error or clamped, never a silent stop.
        try:
            far = perf.command(1e9)
            assert np.all(np.isfinite(far))
        except RetempoError:
            pass
    finally:
        logging.disable(logging.NOTSET)
    qs = np.asarray(qs)
    cols = [perf.joint_names.index(n) for n in limits.names]
    assert np.all(qs[:, cols] <= limits.upper + 1e-9)
    assert np.all(qs[:, cols] >= limits.lower - 1e-9)
    v = np.diff(qs[:, cols], axis=0) / 0.01
    # Finite differences of a limit-respecting command: within the limit.
    assert np.all(np.abs(v) <= limits.velocity * (1 + 1e-6) + 1e-9)


def test_bad_arguments_are_named():
    traj, grid = rt.dance(1, 1, 6, 120.0, 0.0, 1.0)
    limits = retempo.JointLimits(traj.joint_names, [-2.0], [2.0], [10.0])
    kw = dict(limits=limits, rate=100)
    for bad, word in [
        (dict(speed=1.0, levels=22), "levels"),
        (dict(speed=1.0, oversample=-1), "oversample"),
        (dict(speed=1.0, oversample=2.5), "oversample"),
        (dict(speed=1e-9), "speed"),
        (dict(speed=1e9), "speed"),
        (dict(speed=1.0, keyposes=[-5.0, 2.0]), "keyposes"),
        (dict(speed=1.0, margin=0.7), "margin"),
    ]:
        with pytest.raises(RetempoError, match=word):
            retempo.scale(traj, grid, **kw, **bad)
