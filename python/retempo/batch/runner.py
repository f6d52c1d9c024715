"""Running cases: a local process pool, one process, or a Dask cluster; rows
written as they come, resumable; the summary table."""

from __future__ import annotations

import math
import multiprocessing
import os
import statistics
import sys
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from ..errors import RetempoError
from .pipeline import Case, error_row, run_case
from .rows import Writer, existing, one_line, robot_label, row_key

SCHEDULER_ENV = "RETEMPO_SCHEDULER"
"""Environment variable naming a Dask scheduler address (``tcp://host:8786``)."""


Task = list[tuple[int, Case]]
"""Cases of one take on one robot (they share the loaded motion and its
retargeting, the costly part), each with its index in the batch."""


def run_cases(cases: Sequence[Case]) -> list[dict[str, Any]]:
    """:func:`run_case` of each case, in one process (so cases of the same take
    and robot retarget once): the function pool workers and Dask run."""
    return [run_case(c) for c in cases]


def _tasks(todo: Task) -> list[Task]:
    """``todo`` grouped by take and robot, longest takes (by file size) first."""
    groups: dict[tuple, Task] = {}
    for i, c in todo:
        groups.setdefault((str(c.take), c.skeleton, c.fps, str(c.robot)), []).append((i, c))

    def size(task: Task) -> int:
        try:
            return os.path.getsize(task[0][1].take)
        except (OSError, TypeError, ValueError):
            return 0

    return sorted(groups.values(), key=lambda t: (-size(t), t[0][0]))


def _worker_init(threads: int | None) -> None:
    # Several workers share the cores: the kernels' thread pools (sized on
    # first use, rayon's default) get an even share unless the user set it.
    if threads is not None:
        os.environ.setdefault("RAYON_NUM_THREADS", str(threads))
    warnings.simplefilter("ignore")  # rows record the warnings; keep stderr clean


def _mp_context() -> Any:
    # Not "fork": the parent may hold the kernels' helper threads, MuJoCo
    # state or a Dask client. forkserver starts workers from a clean server
    # process that has imported retempo once; spawn where that is missing.
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["retempo.batch"])
        return ctx
    return multiprocessing.get_context("spawn")


def _run_local(todo: Task, jobs: int) -> Iterator[tuple[int, dict[str, Any]]]:
    """Rows from a process pool, at most ``jobs`` tasks in flight. When a
    worker dies the pool breaks: each case of the tasks in flight is re-run
    alone in a fresh one-worker pool, the one that kills it again becomes an
    error row, and the other tasks go on in a new pool."""
    ctx = _mp_context()
    threads = max(1, (os.cpu_count() or 1) // jobs)

    def pool(n: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(n, mp_context=ctx, initializer=_worker_init, initargs=(threads,))

    pending = list(reversed(_tasks(todo)))  # pop() from the end keeps the order
    suspects: Task = []
    while pending or suspects:
        if suspects:
            ex = pool(1)
            try:
                while suspects:
                    i, case = suspects.pop(0)
                    try:
                        row = ex.submit(run_cases, [case]).result()[0]
                    except BrokenProcessPool as exc:
                        row = error_row(
                            case,
                            f"the worker process died running this case ({one_line(str(exc))})",
                            "worker",
                        )
                        ex.shutdown(wait=True)
                        ex = pool(1)
                    except Exception as exc:
                        row = error_row(case, exc, "worker")
                    yield i, row
            finally:
                ex.shutdown(wait=True, cancel_futures=True)
            continue
        ex = pool(min(jobs, len(pending)))
        running: dict[Future, Task] = {}
        try:
            while pending or running:
                while pending and len(running) < jobs:
                    task = pending.pop()
                    running[ex.submit(run_cases, [c for _, c in task])] = task
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                broken = False
                for fut in done:
                    task = running.pop(fut)
                    try:
                        rows = fut.result()
                    except BrokenProcessPool:
                        suspects += task
                        broken = True
                        continue
                    except Exception as exc:  # e.g. a case that cannot be pickled
                        rows = [error_row(c, exc, "worker") for _, c in task]
                    for (i, _), row in zip(task, rows, strict=True):
                        yield i, row
                if broken:
                    for task in running.values():
                        suspects += task
                    running.clear()
                    suspects.sort(key=lambda ic: ic[0])
                    break
        finally:
            for fut in running:
                fut.cancel()
            ex.shutdown(wait=True, cancel_futures=True)


def _run_inline(todo: Task) -> Iterator[tuple[int, dict[str, Any]]]:
    for task in _tasks(todo):
        for i, case in task:
            yield i, run_case(case)


def _dask_client(scheduler: Any) -> tuple[Any, bool]:
    """``(client, owned)`` for an address, a ``distributed.Client`` or a cluster."""
    try:
        import distributed
    except ImportError:
        raise RetempoError(
            "scheduler: running on Dask needs the 'distributed' package "
            "(pip install 'retempo[batch]' or 'distributed>=2024.1')"
        ) from None
    if isinstance(scheduler, distributed.Client):
        return scheduler, False
    if isinstance(scheduler, str):
        return distributed.Client(scheduler), True
    if hasattr(scheduler, "scheduler_address"):  # LocalCluster, SpecCluster, ...
        return distributed.Client(scheduler), True
    raise RetempoError(
        "scheduler: expected an address, a distributed.Client or a cluster, "
        f"got {type(scheduler).__name__}"
    )


def _run_dask(todo: Task, scheduler: Any) -> Iterator[tuple[int, dict[str, Any]]]:
    """Rows from ``distributed.Client.map`` of the same task function. A task
    that fails anyway (its worker died more often than the scheduler's
    ``allowed-failures``) gives error rows."""
    from distributed import as_completed

    client, owned = _dask_client(scheduler)
    try:
        tasks = _tasks(todo)
        futures = client.map(run_cases, [[c for _, c in t] for t in tasks], pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        for fut in as_completed(futures):
            task = by_key[fut.key]
            try:
                rows = fut.result()
            except Exception as exc:
                rows = [error_row(c, exc, "worker") for _, c in task]
            fut.release()
            for (i, _), row in zip(task, rows, strict=True):
                yield i, row
    finally:
        if owned:
            client.close()


def _progress_bar(enabled: Any, total: int, initial: int) -> Any:
    if enabled is False or callable(enabled) or total == 0:
        return None
    if enabled is None and not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()):
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=initial, unit="case", desc="retempo batch", file=sys.stderr)


def run(
    cases: Iterable[Case],
    jobs: int | None = None,
    out_csv: str | os.PathLike[str] | None = None,
    out_json: str | os.PathLike[str] | None = None,
    resume: bool = True,
    scheduler: Any = None,
    progress: Any = None,
) -> list[dict[str, Any]]:
    """Run ``cases`` and return their rows, in the order of ``cases``.

    Cases of the same take and robot run in one worker, one after another,
    so the take is loaded and retargeted once.

    Args:
        cases: :class:`Case` objects (duplicates by :attr:`Case.key` run once).
        jobs: Worker processes (default ``os.cpu_count()``); ``0`` runs the
            cases one after another in this process (no isolation).
        out_csv, out_json: Files the rows are written to, atomically (a
            temporary file in the same folder, then ``os.replace``), at most
            every :data:`WRITE_INTERVAL_S` while running and at the end.
            Rows already in these files from other cases are kept.
        resume: Skip cases whose key (:data:`KEY_COLUMNS`) is already in
            ``out_json`` or ``out_csv``; their written rows are returned.
            ``False`` starts the files afresh.
        scheduler: Run on Dask instead: a scheduler address
            (``"tcp://host:8786"``), a ``distributed.Client`` or a cluster
            (``LocalCluster``); default the :data:`SCHEDULER_ENV` environment
            variable. Needs the ``batch`` extra (``distributed``).
        progress: ``None``: a tqdm bar when stderr is a terminal and tqdm is
            installed; ``True``/``False``: always/never (the bar needs tqdm);
            a callable: called as ``progress(done, total, row)`` after each case.
    """
    cases = list(cases)
    for c in cases:
        if not isinstance(c, Case):
            raise RetempoError(
                f"cases: expected retempo.batch.Case objects, got {type(c).__name__}"
            )
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 0):
        raise RetempoError(f"jobs: must be a non-negative integer or None, got {jobs!r}")
    csv_path = None if out_csv is None else Path(out_csv)
    json_path = None if out_json is None else Path(out_json)
    for p in (csv_path, json_path):
        if p is not None:
            p.parent.mkdir(parents=True, exist_ok=True)
    unique: dict[tuple, Case] = {}
    for c in cases:
        unique.setdefault(c.key, c)
    keys = list(unique)
    old = existing([json_path, csv_path]) if resume else []
    written = {row_key(r): r for r in old}
    todo = [(i, unique[k]) for i, k in enumerate(keys) if k not in written]
    writer = Writer(csv_path, json_path, old)
    if scheduler is None:
        scheduler = os.environ.get(SCHEDULER_ENV) or None
    total = len(keys)
    done = total - len(todo)
    bar = _progress_bar(progress, total, done)
    results: dict[tuple, dict[str, Any]] = {}
    try:
        rows: Iterator[tuple[int, dict[str, Any]]]
        if not todo:
            rows = iter(())
        elif scheduler is not None:
            rows = _run_dask(todo, scheduler)
        elif jobs == 0:
            rows = _run_inline(todo)
        else:
            n = (os.cpu_count() or 1) if jobs is None else jobs
            rows = _run_local(todo, max(1, min(n, len(todo))))
        for i, row in rows:
            results[keys[i]] = row
            writer.add(i, row)
            done += 1
            if bar is not None:
                bar.set_postfix_str(
                    f"{row.get('take_name')} {row.get('robot_name')}", refresh=False
                )
                bar.update(1)
            elif callable(progress):
                progress(done, total, row)
    finally:
        if bar is not None:
            bar.close()
        writer.flush(force=csv_path is not None or json_path is not None)
    return [results[k] if k in results else written[k] for k in keys]


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def summary(rows: Iterable[Mapping[str, Any]]) -> str:
    """A table per robot x speed: cases, feasible %, result without exception
    (ok) %, worst velocity ratio and position violation (the independent
    16x-dense measure), kept keypose fraction (over all keyposes), median
    seconds per case; a total line at the end."""
    rows = list(rows)
    groups: dict[tuple[str, float], list[Mapping[str, Any]]] = {}
    for r in rows:
        label = r.get("robot_name") or robot_label(str(r.get("robot")))
        groups.setdefault((str(label), float(r.get("speed") or 0.0)), []).append(r)

    def line(name: str, speed: str, rs: list[Mapping[str, Any]]) -> str:
        n = len(rs)
        feas = 100.0 * sum(bool(r.get("feasible")) for r in rs) / n
        ok = 100.0 * sum(bool(r.get("ok")) for r in rs) / n
        vel = [r["max_velocity_ratio"] for r in rs if r.get("max_velocity_ratio") is not None]
        pos = [
            r["max_position_violation_rad"]
            for r in rs
            if r.get("max_position_violation_rad") is not None
        ]
        nk = sum(int(r.get("n_keyposes") or 0) for r in rs)
        kept = sum(int(r.get("n_kept") or 0) for r in rs)
        secs = [r["seconds"] for r in rs if r.get("seconds") is not None]
        return (
            f"{name:<12} {speed:>5} {n:>5} {feas:>7.1f} {ok:>6.1f} "
            f"{_fmt(max(vel) if vel else None, '.3f'):>8} "
            f"{_fmt(max(pos) if pos else None, '.2e'):>10} "
            f"{_fmt(kept / nk if nk else None, '.3f'):>7} "
            f"{_fmt(statistics.median(secs) if secs else None, '.2f'):>7}"
        )

    head = (
        f"{'robot':<12} {'speed':>5} {'cases':>5} {'feas.%':>7} {'ok %':>6} "
        f"{'max v/vm':>8} {'pos. viol.':>10} {'kp kept':>7} {'med. s':>7}"
    )
    out = [head, "-" * len(head)]
    for (name, speed), rs in sorted(groups.items()):
        out.append(line(name, f"{speed:g}", rs))
    if rows:
        out.append("-" * len(head))
        out.append(line("all", "", rows))
    errors: dict[str, int] = {}
    for r in rows:
        if not r.get("ok") and r.get("error_type"):
            errors[str(r["error_type"])] = errors.get(str(r["error_type"]), 0) + 1
    if errors:
        out.append("errors: " + ", ".join(f"{k} {v}" for k, v in sorted(errors.items())))
    compared = compare_summary(rows)
    if compared:
        out += ["", compared]
    return "\n".join(out)


def compare_summary(rows: Iterable[Mapping[str, Any]]) -> str:
    """For the rows measured against the baselines (``compare_*``), per
    robot x speed: retempo's detail and range of motion as a share of the
    better baseline's (median, worst, and the share of cases at >= 90 %),
    and the longest velocity plateau of retempo and of the better baseline
    (worst case); empty when no row has them."""
    groups: dict[tuple[str, float], list[Mapping[str, Any]]] = {}
    for r in rows:
        if r.get("compare_detail_vs_best") is None:
            continue
        label = r.get("robot_name") or robot_label(str(r.get("robot")))
        groups.setdefault((str(label), float(r.get("speed") or 0.0)), []).append(r)
    if not groups:
        return ""

    def stats(rs: list[Mapping[str, Any]], col: str) -> str:
        x = [float(r[col]) for r in rs if r.get(col) is not None]
        if not x:
            return f"{'-':>22}"
        good = 100.0 * sum(v >= 0.9 for v in x) / len(x)
        return f"{statistics.median(x):>6.2f} {min(x):>6.2f} {good:>7.0f}%"

    def worst(rs: list[Mapping[str, Any]], col: str) -> str:
        x = [float(r[col]) for r in rs if r.get(col) is not None]
        return _fmt(max(x) if x else None, ".2f")

    head = (
        f"{'robot':<12} {'speed':>5} {'cases':>5} "
        f"{'detail/best: med  worst  >=0.9':>31} {'range/best: med  worst  >=0.9':>30} "
        f"{'plateau s ours/base':>20}"
    )
    out = ["against the better of clip and Pollard", head, "-" * len(head)]
    for (name, speed), rs in sorted(groups.items()):
        ours, base = worst(rs, "compare_plateau_s"), worst(rs, "compare_plateau_best_baseline_s")
        plateau = f"{ours} / {base}"
        out.append(
            f"{name:<12} {speed:>5g} {len(rs):>5} {stats(rs, 'compare_detail_vs_best'):>31} "
            f"{stats(rs, 'compare_range_vs_best'):>30} {plateau:>20}"
        )
    return "\n".join(out)
