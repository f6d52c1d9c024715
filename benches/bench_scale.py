"""Speed of ``retempo.scale`` against TOPP-RA re-timing of the same path.

The case (issue 5, "Speed"): a 3-minute, 30-joint synthetic dance
(``retempo.examples.synthetic_dance``, 120 fps, 110 BPM) played 1.5x faster
at a 200 Hz output rate, under velocity limits of 60 % of each joint's naive
1.5x peak, so the limits bind everywhere the dance is fast. Position limits
are the dance's range plus 0.2 rad; acceleration is not limited.

- retempo: ``retempo.scale(traj, beats, speed=1.5, limits=..., rate=200,
  keyposes=dance.keypose_beats)`` -- beat-synchronous, limits in continuous time.
- toppra: ``retempo.baselines.toppra`` on the same inputs: time-optimal
  re-timing of the naive 1.5x path (velocity limits plus toppra's default
  50 x v_max acceleration), once on a grid of as many gridpoints as output
  samples (``refine=0``, the same resolution), and once with the default
  gridpoint refinement that makes the limits hold between gridpoints.

Times are medians of repeated ``time.perf_counter`` runs (7 for retempo, 3
for each toppra) after ``WARMUP`` seconds of calls (at least one), in one
process. The bench also breaks one ``scale`` call into its
stages (python orchestration vs Rust kernels, the exact verification inside
the Rust call) and one toppra call likewise. It never fails on a missed
target.

Run: ``.venv/bin/python benches/bench_scale.py [--quick]``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import os
import platform
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

import retempo
from retempo.examples import synthetic_dance
from retempo.scaling import baselines

JOINTS = 30
FPS = 120.0
BPM = 110.0
SECONDS = 180.0
SPEED = 1.5
RATE = 200.0
VELOCITY_FRACTION = 0.6
POSITION_MARGIN = 0.2  # [rad]
SEED = 7
TARGET = 10.0
# After a pause or a single-threaded stretch (building the case, the toppra
# side) the shared VM runs a second core slowly for a while, which a single
# warm-up call does not cover (see benches/bench_bspline.py).
WARMUP = 0.3

FloatPair = tuple[float, float]


@dataclass
class Case:
    dance: Any
    trajectory: retempo.JointTrajectory
    limits: retempo.JointLimits


def make_case() -> Case:
    n_beats = int(round(SECONDS * BPM / 60.0)) + 1
    dance = synthetic_dance(n_joints=JOINTS, n_beats=n_beats, bpm=BPM, fps=FPS, seed=SEED)
    traj = retempo.JointTrajectory(dance.positions, dance.joint_names, rate=FPS)
    peak = SPEED * np.abs(dance.velocities).max(axis=0)  # naive 1.5x peak [rad/s]
    limits = retempo.JointLimits(
        dance.joint_names,
        dance.positions.min(axis=0) - POSITION_MARGIN,
        dance.positions.max(axis=0) + POSITION_MARGIN,
        VELOCITY_FRACTION * peak,
    )
    return Case(dance, traj, limits)


def timeit(fn: Callable[[], Any], repeats: int, warmup: float = WARMUP) -> tuple[float, Any]:
    """Median wall time [s] of ``repeats`` calls after calling ``fn`` for
    ``warmup`` seconds (at least once), and the last result."""
    end = time.perf_counter() + warmup
    out = fn()
    while time.perf_counter() < end:
        out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def sample_velocity_ratio(traj: retempo.JointTrajectory, limits: retempo.JointLimits) -> float:
    """max |finite-difference velocity| / v_max over the output samples."""
    cols = [traj.index(n) for n in limits.names]
    v = np.diff(traj.positions[:, cols], axis=0) / np.diff(traj.times)[:, None]
    return float(np.max(np.abs(v) / limits.velocity))


# --- stage timing by wrapping module attributes (restored afterwards) --------


class Stopwatch:
    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    def wrap(self, label: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[label] += time.perf_counter() - t0

        return timed


@contextmanager
def patched(target: Any, name: str, value: Any) -> Iterator[None]:
    old = getattr(target, name)
    setattr(target, name, value)
    try:
        yield
    finally:
        setattr(target, name, old)


def scale_breakdown(case: Case) -> tuple[float, list[tuple[str, float]]]:
    mod = importlib.import_module("retempo.scaling.temporal")
    watch = Stopwatch()
    core = mod._core

    class CoreProxy:
        scale_layers = staticmethod(
            watch.wrap("Rust scale_layers (weights, blend)", core.scale_layers)
        )

        def __getattr__(self, name: str) -> Any:
            return getattr(core, name)

    dec = importlib.import_module("retempo.scaling.decomposition")
    # (module, name, label); indented labels are parts of the stage above.
    stages = [
        (mod, "resolve", "resolve (arguments, beat grids)"),
        (mod, "keypose_beats", "keypose beats"),
        (mod, "sample_weights", "dense/sparse sample weights"),
        (mod, "decompose", "decomposition"),
        (dec, "fit_hierarchy", "  fit_hierarchy (Rust LSQ, 5 levels)"),
        (dec, "_reference", "  reference curve (numpy + Rust fit)"),
        (dec, "keypose_layers", "  keypose correction (banded solve)"),
        (mod, "_missed_keyposes", "report: keyposes missed"),
        (mod, "_retained", "report: retained energy (Rust segment energies)"),
        (mod, "ScaleResult", "result: trajectory from those samples"),
    ]
    with ExitStack() as stack:
        stack.enter_context(patched(mod, "_core", CoreProxy()))
        for owner, attr, label in stages:
            stack.enter_context(patched(owner, attr, watch.wrap(label, getattr(owner, attr))))
        t0 = time.perf_counter()
        retempo.scale(
            case.trajectory,
            case.dance.beats,
            speed=SPEED,
            limits=case.limits,
            rate=RATE,
            keyposes=case.dance.keypose_beats,
        )
        total = time.perf_counter() - t0
    order = [label for _, _, label in stages[:7]] + ["Rust scale_layers (weights, blend)"]
    order += [label for _, _, label in stages[7:]]
    rows = [(label, watch.seconds.get(label, 0.0)) for label in order]
    accounted = sum(s for label, s in rows if not label.startswith("  "))
    rows.append(("other python (keypose error, bookkeeping)", total - accounted))
    return total, rows


def toppra_breakdown(case: Case) -> tuple[float, list[tuple[str, float]]]:
    import toppra.algorithm
    import toppra.parametrizer

    watch = Stopwatch()
    base = toppra.algorithm.TOPPRA
    init = watch.wrap("TOPPRA setup: constraint parameters on the grid", base.__init__)
    solve = watch.wrap(
        "TOPPRA solve: controllable sets, forward pass, parametrizer", base.compute_trajectory
    )

    class TimedTOPPRA(base):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            init(self, *args, **kwargs)

        def compute_trajectory(self, *args: Any, **kwargs: Any) -> Any:
            return solve(self, *args, **kwargs)

    pca = toppra.parametrizer.ParametrizeConstAccel
    call = watch.wrap("evaluate the re-timed path (toppra, python loop)", pca.__call__)
    spline = watch.wrap("SplineInterpolator through the naive samples", toppra.SplineInterpolator)
    excess = watch.wrap("refinement checks between gridpoints", baselines._toppra_excess)
    with (
        patched(toppra.algorithm, "TOPPRA", TimedTOPPRA),
        patched(pca, "__call__", call),
        patched(toppra, "SplineInterpolator", spline),
        patched(baselines, "_toppra_excess", excess),
    ):
        t0 = time.perf_counter()
        baselines.toppra(
            case.trajectory, case.dance.beats, speed=SPEED, limits=case.limits, rate=RATE
        )
        total = time.perf_counter() - t0
    rows = list(watch.seconds.items())
    rows.append(("other (resolve, naive samples, output)", total - sum(s for _, s in rows)))
    return total, rows


def keypose_drift(case: Case, naive: Any, timed: Any) -> FloatPair:
    """Median and max |time the re-timed motion passes each keypose posture
    - its target beat time| [s]."""
    beats = case.dance.beats.scaled(SPEED)
    kp_t = np.asarray(beats.to_time(case.dance.keypose_beats), dtype=float)
    kp_q = np.stack([np.interp(kp_t, naive.times, col) for col in naive.positions.T], axis=1)
    _, idx = cKDTree(timed.positions).query(kp_q)
    drift = np.abs(timed.times[idx] - kp_t)
    return float(np.median(drift)), float(np.max(drift))


def environment() -> None:
    print("retempo scale bench (issue 5, Speed)")
    try:
        tv = importlib.metadata.version("toppra")
    except importlib.metadata.PackageNotFoundError:
        tv = "not installed"
    print(
        f"  python {platform.python_version()}, numpy {np.__version__}, retempo "
        f"{retempo.__version__}, toppra {tv}, {os.cpu_count()} CPUs, {platform.machine()}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one timed repeat per method")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else 3
    start = time.perf_counter()
    environment()
    try:
        import toppra  # noqa: F401
    except ImportError:
        print("toppra is not installed: pip install 'retempo[compare]'; nothing to compare")
        return 0

    case = make_case()
    d = case.dance
    print(
        f"\ncase: {d.n_joints} joints, {d.times[-1]:.0f} s at {FPS:g} fps, {BPM:g} BPM, "
        f"{len(d.keypose_beats)} keyposes; speed {SPEED}x, output {RATE:g} Hz; v_max = "
        f"{VELOCITY_FRACTION:.0%} of the naive {SPEED}x peak per joint, no acceleration limit"
    )
    common = dict(speed=SPEED, limits=case.limits, rate=RATE)
    naive = baselines.naive(case.trajectory, d.beats, **common)
    target = float(naive.times[-1] - naive.times[0])
    print(
        f"  naive {SPEED}x: {naive.positions.shape[0]} samples, {target:.2f} s, "
        f"max |v|/v_max {sample_velocity_ratio(naive, case.limits):.3f} on the samples"
    )

    def run_scale() -> Any:
        return retempo.scale(case.trajectory, d.beats, keyposes=d.keypose_beats, **common)

    t_scale, result = timeit(run_scale, 1 if args.quick else 7)
    t_grid, grid_out = timeit(
        lambda: baselines.toppra(case.trajectory, d.beats, refine=0, **common), repeats
    )
    t_ref, ref_out = timeit(lambda: baselines.toppra(case.trajectory, d.beats, **common), repeats)

    header = (
        f"{'case':<44} {'retempo [s]':>11} {'toppra [s]':>10} {'toppra/retempo':>14} "
        f"{'target':>7} {'status':>6}"
    )
    print()
    print(header)
    print("-" * len(header))
    rows = [
        (f"toppra on the output grid ({naive.positions.shape[0]} gridpoints)", t_grid),
        ("toppra with gridpoint refinement (default)", t_ref),
    ]
    for label, t in rows:
        ratio = t / t_scale
        status = "PASS" if ratio >= TARGET else "MISS"
        print(
            f"{label:<44} {t_scale:>11.3f} {t:>10.3f} {ratio:>13.2f}x {TARGET:>6.0f}x {status:>6}"
        )
    print(
        f"(medians of {1 if args.quick else 7} / {repeats} timed runs after a {WARMUP:g} s "
        "warm-up; the machine may be shared)"
    )

    rep = result.report
    print(
        f"\nretempo: feasible {rep.feasible}, report max |v|/v_max {rep.max_velocity_ratio:.6f} "
        f"(exact, continuous time), {sample_velocity_ratio(result.trajectory, case.limits):.6f} on "
        f"the samples; position violation {rep.max_position_violation:.2g} rad; duration "
        f"{result.trajectory.times[-1] - result.trajectory.times[0]:.2f} s (on the beat); "
        f"detail kept per layer {', '.join(f'{e:.2f}' for e in rep.retained_energy)}"
    )
    for label, out in (("toppra (grid)", grid_out), ("toppra (refined)", ref_out)):
        med, worst = keypose_drift(case, naive, out)
        dur = float(out.times[-1])
        print(
            f"{label}: duration {dur:.2f} s vs beat-synchronous target {target:.2f} s "
            f"({(dur / target - 1):+.1%}); keyposes off their beat by {med:.2f} s median, "
            f"{worst:.2f} s max (a beat is {60 / (BPM * SPEED):.3f} s); max |v|/v_max "
            f"{sample_velocity_ratio(out, case.limits):.4f} on the samples"
        )

    total, stages = scale_breakdown(case)
    print(f"\nwhere one retempo.scale call spends its time ({total:.3f} s):")
    for label, s in stages:
        print(f"  {label:<48} {s:>7.3f} s {s / total:>6.1%}")
    total, stages = toppra_breakdown(case)
    print(
        f"\nwhere one baselines.toppra call (default refinement) spends its time ({total:.3f} s):"
    )
    for label, s in stages:
        print(f"  {label:<62} {s:>7.3f} s {s / total:>6.1%}")
    print(f"\ntotal bench time {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
