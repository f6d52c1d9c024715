"""Rows: their typed columns, and reading and writing them as CSV and JSON
(atomically, resumable)."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import RetempoError

WRITE_INTERVAL_S = 1.0
"""Rows are rewritten at most this often [s] while a batch runs (and at its end)."""


KEY_COLUMNS = (
    "take",
    "robot",
    "speed",
    "beat_source",
    "policy",
    "simulate",
    "perform",
    "compare",
)
"""A case's identity: rows with the same values are the same case (for resume)."""


# Column name -> type, in output order.
_TYPES: dict[str, type] = {
    "take": str,
    "robot": str,
    "speed": float,
    "beat_source": str,
    "policy": str,
    "simulate": bool,
    "perform": bool,
    "compare": bool,
    "take_name": str,
    "robot_name": str,
    "skeleton": str,
    "fps": float,
    "ok": bool,
    "feasible": bool,
    "stage": str,
    "error_type": str,
    "error": str,
    "duration_s": float,
    "output_duration_s": float,
    "source_bpm": float,
    "n_joints_scaled": int,
    "max_velocity_ratio": float,
    "max_acceleration_ratio": float,
    "max_position_violation_rad": float,
    "report_max_velocity_ratio": float,
    "report_max_acceleration_ratio": float,
    "report_max_position_violation_rad": float,
    "n_keyposes": int,
    "n_pinned": int,
    "n_kept": int,
    "kept_fraction": float,
    "keypose_error_median_deg": float,
    "keypose_error_max_deg": float,
    "keypose_timing_error_max_ms": float,
    "keypose_velocity_ratio_max": float,
    "n_keyposes_reported": int,
    "keyposes_missed": str,
    "retained_energy": str,
    "retained_energy_min": float,
    "detail_kept_fraction": float,
    "adjustments": str,
    "sim_fell": bool,
    "sim_fall_time_s": float,
    "sim_max_tracking_error_rad": float,
    "perform_stop": str,
    "perform_rms_velocity_ratio": float,
    "perform_hold_beats": float,
    "perform_hold_offline_beats": float,
    "perform_max_velocity_ratio": float,
    "perform_max_position_violation_rad": float,
    "compare_detail": float,
    "compare_detail_best_baseline": float,
    "compare_detail_vs_best": float,
    "compare_range_kept": float,
    "compare_range_kept_best_baseline": float,
    "compare_range_vs_best": float,
    "compare_plateau_s": float,
    "compare_plateau_best_baseline_s": float,
    "warnings": str,
    "seconds": float,
}


COLUMNS = tuple(_TYPES)
"""Every row has exactly these keys (``None`` where a value does not apply)."""


def row_key(row: Mapping[str, Any]) -> tuple:
    # Rows written before the performer and compare columns have none: they
    # did neither.
    flags = ("perform", "compare")
    return key(*(row.get(c) or False if c in flags else row.get(c) for c in KEY_COLUMNS))


def _typed(column: str, value: Any) -> Any:
    if value is None or value == "":
        return None
    kind = _TYPES.get(column)
    try:
        if kind is bool:
            return as_bool(value)
        if kind is int:
            return int(float(value))
        if kind is float:
            return float(value)
    except (TypeError, ValueError):
        return value
    return value if kind is None or kind is str else value


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Rows of a batch ``.json`` or ``.csv`` file (typed as :data:`COLUMNS`)."""
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    if p.suffix.lower() == ".json":
        data = json.loads(text) if text.strip() else []
        rows = data["rows"] if isinstance(data, dict) else data
        if not isinstance(rows, list):
            raise RetempoError(f"{p}: expected a list of rows")
        return [dict(r) for r in rows if isinstance(r, dict)]
    reader = csv.DictReader(io.StringIO(text))
    return [{k: _typed(k, v) for k, v in r.items() if k is not None} for r in reader]


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.generic):
        return _json_value(v.item())
    return v


class Writer:
    """Keeps every row and rewrites the output files atomically."""

    def __init__(self, csv_path: Path | None, json_path: Path | None, old: list[dict]) -> None:
        self.csv_path, self.json_path = csv_path, json_path
        self.old = old
        self.new: dict[int, dict[str, Any]] = {}
        self.last = 0.0
        self.dirty = False

    def add(self, index: int, row: dict[str, Any]) -> None:
        self.new[index] = row
        self.dirty = True
        if time.monotonic() - self.last >= WRITE_INTERVAL_S:
            self.flush()

    def rows(self) -> list[dict[str, Any]]:
        return self.old + [self.new[i] for i in sorted(self.new)]

    def flush(self, force: bool = False) -> None:
        if not (self.dirty or force):
            return
        from ..trajectory import atomic_write_text

        rows = self.rows()
        columns = list(COLUMNS) + sorted({k for r in rows for k in r} - set(COLUMNS))
        if self.json_path is not None:
            plain = [{k: _json_value(r.get(k)) for k in columns} for r in rows]
            atomic_write_text(self.json_path, json.dumps(plain, indent=1, allow_nan=False) + "\n")
        if self.csv_path is not None:
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
            w.writeheader()
            for r in rows:
                w.writerow({k: _csv_value(r.get(k)) for k in columns})
            atomic_write_text(self.csv_path, buf.getvalue())
        self.last = time.monotonic()
        self.dirty = False


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return v


def existing(paths: Iterable[Path | None]) -> list[dict[str, Any]]:
    """Rows already written (JSON first, then CSV rows the JSON lacks), one per key."""
    rows: dict[tuple, dict[str, Any]] = {}
    for p in paths:
        if p is None or not p.exists():
            continue
        try:
            found = read_rows(p)
        except (OSError, ValueError, KeyError) as exc:
            raise RetempoError(f"{p}: cannot resume from it ({exc}); use resume=False") from None
        for r in found:
            try:
                k = row_key(r)
            except (KeyError, TypeError, ValueError):
                continue
            rows.setdefault(k, r)
    return list(rows.values())


def key(
    take: Any,
    robot: Any,
    speed: Any,
    beats: Any,
    policy: Any,
    sim: Any,
    perform: Any = False,
    compare: Any = False,
) -> tuple:
    return (
        str(take),
        str(robot),
        float(speed),
        str(beats),
        str(policy),
        as_bool(sim),
        as_bool(perform),
        as_bool(compare),
    )


def as_bool(v: Any) -> bool:
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "yes")
    return bool(v)


def robot_label(spec: str) -> str:
    s = str(spec)
    return Path(s).stem if ("/" in s or os.sep in s or "." in Path(s).name) else s


def one_line(text: str) -> str:
    return " ".join(str(text).split())
