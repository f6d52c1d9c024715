"""Throughput of the corpus runner (``retempo.batch.run``).

Case: about 8 cases from ``../shared/data`` (default: the two shortest
subject-05 takes, 05_03 and 05_16, x HRP-2 x speeds 1.0 and 1.5 x beats from
the motion and a 120 BPM grid). The same cases run three ways:

- serially in this process (``jobs=0``, the baseline: no pool, no pickling);
- on the local process pool (``jobs=2``, forkserver workers);
- on a 2-worker Dask ``LocalCluster`` (processes, one thread each), when
  ``distributed`` is installed (the ``batch`` extra).

Each run starts from cold caches (the pool and the cluster start fresh
workers and their time is counted: that is what a batch costs; the serial run
clears the per-process caches first). The rows of all three are checked
equal apart from ``seconds``. Prints cases/s and the speed-up over serial;
on a 2-core machine shared with others the ideal is 2x, less the workers'
start-up and the longer take's tail.

Run: ``.venv/bin/python benches/bench_corpus.py [--data DIR] [--take GLOB ...] [--jobs N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from retempo import batch

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _strip(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def _timed(label: str, func: Any) -> tuple[float, list[dict[str, Any]]]:
    start = time.perf_counter()
    rows = func()
    elapsed = time.perf_counter() - start
    bad = [r for r in rows if not r["ok"] and r["error_type"] != "InfeasibleError"]
    for r in bad:
        print(f"  {label}: {r['take_name']} {r['speed']}: {r['error_type']}: {r['error']}")
    return elapsed, rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--take", action="append", default=None, help="take glob (repeat)")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    if not args.data.is_dir():
        print(f"bench_corpus: skipped, {args.data} is missing")
        return 0
    cases = batch.corpus_cases(
        args.data,
        robots=["hrp2"],
        speeds=(1.0, 1.5),
        beat_sources=("motion", "120bpm"),
        take=args.take or ["05_03", "05_16"],
    )
    n = len(cases)
    print(f"{n} cases: {sorted({c.take.rsplit('/', 1)[-1] for c in cases})} x hrp2 x 1.0, 1.5")

    batch.pipeline.clear_caches()
    t_serial, serial = _timed("serial", lambda: batch.run(cases, jobs=0, progress=False))
    batch.pipeline.clear_caches()
    t_pool, pool = _timed("pool", lambda: batch.run(cases, jobs=args.jobs, progress=False))
    if _strip(pool) != _strip(serial):
        print("bench_corpus: the pool's rows differ from the serial ones", file=sys.stderr)
        return 1
    results = [("serial, in-process", t_serial), (f"process pool, {args.jobs} workers", t_pool)]
    try:
        import distributed
    except ImportError:
        print("Dask: skipped (distributed not installed; the 'batch' extra)")
    else:

        def on_dask() -> list[dict[str, Any]]:
            with distributed.LocalCluster(
                n_workers=args.jobs, threads_per_worker=1, processes=True, dashboard_address=None
            ) as cluster:
                return batch.run(cases, scheduler=cluster, progress=False)

        t_dask, dask_rows = _timed("dask", on_dask)
        if _strip(dask_rows) != _strip(serial):
            print("bench_corpus: Dask's rows differ from the serial ones", file=sys.stderr)
            return 1
        results.append((f"Dask LocalCluster, {args.jobs} workers", t_dask))

    print(f"{'runner':<30} {'time':>8} {'cases/s':>8} {'speed-up':>9}")
    for label, t in results:
        print(f"{label:<30} {t:>7.2f}s {n / t:>8.3f} {t_serial / t:>8.2f}x")
    print("rows equal across runners (excluding seconds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
