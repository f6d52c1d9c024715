"""Latency of the online performer (issue 6, "Speed").

The case: a 30-joint synthetic dance (``retempo.examples.synthetic_dance``,
256 beats at 110 BPM, 120 fps: a 2-minute performance) under velocity
limits of 60 % of its own peak
speed (so the weight search binds), position limits of its range + 0.2 rad,
at a 200 Hz control rate. The heard beats ramp from 110 to 130 BPM with
+-10 ms jitter, after one count-in beat.

- ``command(t)`` latency: every 200 Hz tick of a whole performance, timed one
  call at a time with ``time.perf_counter_ns``. Target p99 <= 50 us.
- ``push_beat`` latency: each heard beat (prediction, kernel re-plan over the
  window, transition checks). Target p99 <= 2 ms. The first push that plans
  (from rest, once per performance) is also printed on its own: it is the
  slowest, as its transition from rest fails and a second plan is tried.

Prints the percentiles; never fails on a missed target.
Run: ``.venv/bin/python benches/bench_perform.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import retempo.perform
from retempo import JointLimits, JointTrajectory
from retempo.examples import synthetic_dance
from retempo.perform import Performer


def build(n_beats: int) -> tuple[Performer, np.ndarray]:
    dance = synthetic_dance(n_joints=30, n_beats=n_beats, bpm=110.0, fps=120.0)
    traj = JointTrajectory(dance.positions, dance.joint_names, rate=dance.fps)
    peak = np.abs(np.gradient(dance.positions, 1 / dance.fps, axis=0)).max(axis=0)
    lim = JointLimits(
        dance.joint_names,
        dance.positions.min(axis=0) - 0.2,
        dance.positions.max(axis=0) + 0.2,
        np.maximum(0.6 * peak, 0.05),
    )
    performer = Performer(traj, dance.beats, limits=lim, rate=200.0, keyposes=dance.keypose_beats)
    bpm = np.linspace(110.0, 130.0, n_beats)
    heard = np.concatenate([[0.5], 0.5 + np.cumsum(60.0 / bpm)])
    heard += np.random.default_rng(0).uniform(-0.01, 0.01, heard.size)
    return performer, heard


def run(performer: Performer, heard: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    performer.reset()
    step = 1.0 / performer.rate
    command_ns, push_ns = [], []
    i, k = 0, 0
    clock = time.perf_counter_ns
    while True:
        t = heard[0] + k * step
        while i < heard.size and heard[i] <= t:
            t0 = clock()
            performer.push_beat(float(heard[i]))
            push_ns.append(clock() - t0)
            i += 1
        t0 = clock()
        performer.command(t)
        command_ns.append(clock() - t0)
        if (i == heard.size and t >= performer.rest_time) or t > heard[-1] + 30.0:
            break
        k += 1
    return np.array(command_ns) / 1e3, np.array(push_ns) / 1e3


def kernel_times(performer: Performer, heard: np.ndarray) -> np.ndarray:
    """Wall time [us] of each call of the re-plan kernel in a second run: how
    much of ``push_beat`` the Rust kernel is, and how much Python around it."""
    core = retempo._core
    kernel = core.scale_layers
    times: list[int] = []

    def timed(*args: object, **kwargs: object) -> object:
        t0 = time.perf_counter_ns()
        try:
            return kernel(*args, **kwargs)
        finally:
            times.append(time.perf_counter_ns() - t0)

    core.scale_layers = timed
    try:
        run(performer, heard)
    finally:
        core.scale_layers = kernel
    return np.array(times) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="16 beats instead of 256")
    args = ap.parse_args()
    performer, heard = build(16 if args.quick else 256)
    run(performer, heard)  # warm-up
    cmd, push = run(performer, heard)
    kernel = kernel_times(performer, heard)
    replans = sum(1 for e in performer.log if e["kind"] == "replan")
    adjust = sum(1 for e in performer.log if e["kind"] == "adjustment")
    print(f"30 joints, {heard.size} heard beats, {cmd.size} commands at {performer.rate:g} Hz")
    print(f"re-plans: {replans}, adjustments: {adjust}")
    for name, x, target in (("command(t)", cmd, 50.0), ("push_beat", push[1:], 2000.0)):
        p50, p99, mx = np.percentile(x, 50), np.percentile(x, 99), x.max()
        ok = "meets" if p99 <= target else "MISSES"
        print(
            f"{name:>11}: p50 {p50:8.1f} us  p99 {p99:8.1f} us  max {mx:8.1f} us"
            f"  ({ok} the {target:g} us p99 target)"
        )
    print(
        f"  of which the Rust re-plan kernel (one call per plan): p50 "
        f"{np.percentile(kernel, 50):8.1f} us  p99 {np.percentile(kernel, 99):8.1f} us"
    )
    print(f"  the first plan, from rest (push 1, once per performance): {push[1]:8.1f} us")


if __name__ == "__main__":
    main()
