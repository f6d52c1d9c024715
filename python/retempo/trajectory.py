"""Joint trajectories: joint positions over time, saved as ``.npz`` or ``.csv``.

CSV layout: a header ``time,JOINT1,JOINT2,...`` then one row per frame, time
in [s] and positions in [rad]. NPZ layout: arrays ``times`` (frames,),
``positions`` (frames, joints), ``joint_names`` (joints,) and, for regular
sampling, ``rate`` (scalar, Hz).
"""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from ._validate import FloatArray, as_float_array, check_finite, positive_scalar
from .errors import RetempoError

__all__ = ["JointTrajectory", "atomic_write", "atomic_write_text"]


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> None:
    """Call ``write(file)`` on a temporary file next to ``path``, then rename it
    over ``path``, so readers never see a half-written file."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    def write(fh: IO[bytes]) -> None:
        fh.write(text.encode("utf-8"))

    atomic_write(path, write)


class JointTrajectory:
    """Joint positions sampled over time.

    Args:
        positions: (frames, joints) joint positions [rad].
        joint_names: One name per column.
        rate: Sampling rate [Hz]; frame ``i`` is at ``i / rate`` s.
        times: (frames,) strictly increasing sample times [s] (instead of ``rate``).

    Exactly one of ``rate`` and ``times`` is given. ``rate`` is ``None`` for
    irregular sampling.
    """

    __slots__ = ("_positions", "_times", "_names", "_rate")

    def __init__(
        self,
        positions: Any,
        joint_names: Sequence[str],
        *,
        rate: float | None = None,
        times: Any = None,
    ) -> None:
        self._setup(positions, joint_names, rate, times, copy=True)

    def _setup(
        self, positions: Any, joint_names: Sequence[str], rate: Any, times: Any, *, copy: bool
    ) -> None:
        q = as_float_array("positions", positions, 2)
        check_finite("positions", q)
        if isinstance(joint_names, str):
            raise RetempoError("joint_names: expected a sequence of names, got a single string")
        names = tuple(joint_names)
        if q.shape[1] != len(names):
            raise RetempoError(
                f"positions: has {q.shape[1]} columns but {len(names)} joint_names were given"
            )
        seen: set[str] = set()
        for i, n in enumerate(names):
            if not isinstance(n, str) or not n:
                raise RetempoError(f"joint_names[{i}]: must be a non-empty string, got {n!r}")
            if n in seen:
                raise RetempoError(f"joint_names: joint {n!r} appears twice")
            seen.add(n)
        if q.shape[0] < 1:
            raise RetempoError("positions: needs at least one frame")
        if (rate is None) == (times is None):
            raise RetempoError("give exactly one of rate= [Hz] and times= [s]")
        if rate is not None:
            r = positive_scalar("rate", rate)
            t = np.arange(q.shape[0], dtype=np.float64) / r
            self._rate: float | None = r
        else:
            t = as_float_array("times", times, 1).copy()
            if t.shape[0] != q.shape[0]:
                raise RetempoError(f"times: has {t.shape[0]} values for {q.shape[0]} frames")
            check_finite("times", t)
            steps = np.diff(t)
            if (steps <= 0).any():
                i = int(np.flatnonzero(steps <= 0)[0])
                raise RetempoError(
                    f"times: must increase strictly; times[{i + 1}] = {t[i + 1]}"
                    f" <= times[{i}] = {t[i]}"
                )
            self._rate = None
        if copy:
            q = q.copy()
        q.flags.writeable = False
        t.flags.writeable = False
        self._positions: FloatArray = q
        self._times: FloatArray = t
        self._names = names

    @classmethod
    def _adopt(
        cls,
        positions: FloatArray,
        joint_names: Sequence[str],
        *,
        rate: float | None = None,
        times: Any = None,
    ) -> JointTrajectory:
        """The constructor for a fresh C-contiguous float64 array that nothing
        else holds: it is taken over (made read-only) instead of copied."""
        self = cls.__new__(cls)
        self._setup(positions, joint_names, rate, times, copy=False)
        return self

    # -- properties ---------------------------------------------------------------
    @property
    def positions(self) -> FloatArray:
        """(frames, joints) joint positions [rad] (read-only)."""
        return self._positions

    @property
    def times(self) -> FloatArray:
        """(frames,) sample times [s] (read-only)."""
        return self._times

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def rate(self) -> float | None:
        """Sampling rate [Hz], or ``None`` when sampled at irregular ``times``."""
        return self._rate

    @property
    def n_frames(self) -> int:
        return int(self._positions.shape[0])

    @property
    def n_joints(self) -> int:
        return int(self._positions.shape[1])

    @property
    def duration(self) -> float:
        """Time from the first to the last frame [s]."""
        return float(self._times[-1] - self._times[0])

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        when = f"{self._rate:g} Hz" if self._rate is not None else "irregular times"
        return (
            f"JointTrajectory({self.n_frames} frames x {self.n_joints} joints, {when},"
            f" {self.duration:.3f} s)"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, JointTrajectory):
            return NotImplemented
        return (
            self._names == other._names
            and self._rate == other._rate
            and np.array_equal(self._times, other._times)
            and np.array_equal(self._positions, other._positions)
        )

    __hash__ = None  # type: ignore[assignment]

    # -- derived --------------------------------------------------------------------
    def _spacing(self) -> Any:
        return 1.0 / self._rate if self._rate is not None else self._times

    def velocities(self) -> FloatArray:
        """(frames, joints) joint velocities [rad/s] by second-order finite
        differences (:func:`numpy.gradient`; one-sided at the ends). Zero for a
        single frame."""
        if self.n_frames < 2:
            return np.zeros_like(self._positions)
        return np.gradient(self._positions, self._spacing(), axis=0)

    def accelerations(self) -> FloatArray:
        """(frames, joints) joint accelerations [rad/s²]: :func:`numpy.gradient`
        applied to :meth:`velocities`."""
        if self.n_frames < 2:
            return np.zeros_like(self._positions)
        return np.gradient(self.velocities(), self._spacing(), axis=0)

    def index(self, name: str) -> int:
        try:
            return self._names.index(name)
        except ValueError:
            raise RetempoError(f"trajectory has no joint {name!r}") from None

    def subset(self, names: Sequence[str]) -> JointTrajectory:
        """The columns of ``names`` only, in that order."""
        if isinstance(names, str):
            names = [names]
        idx = [self.index(n) for n in names]
        return self._with(self._positions[:, idx], names)

    def column(self, name: str) -> FloatArray:
        """Positions of one joint over time [rad]."""
        return self._positions[:, self.index(name)]

    def _with(self, positions: FloatArray, names: Sequence[str]) -> JointTrajectory:
        if self._rate is not None:
            return JointTrajectory(positions, names, rate=self._rate)
        return JointTrajectory(positions, names, times=self._times)

    # -- files ------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write to ``.npz`` or ``.csv`` (by suffix), atomically."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            arrays: dict[str, Any] = {
                "times": self._times,
                "positions": self._positions,
                "joint_names": np.array(self._names, dtype=np.str_),
            }
            if self._rate is not None:
                arrays["rate"] = np.float64(self._rate)
            atomic_write(path, lambda fh: np.savez(fh, **arrays))
        elif suffix == ".csv":
            buf = io.StringIO()
            writer = csv.writer(buf, lineterminator="\n")
            writer.writerow(["time", *self._names])
            for t, row in zip(self._times, self._positions, strict=True):
                writer.writerow([repr(float(t)), *(repr(float(v)) for v in row)])
            atomic_write_text(path, buf.getvalue())
        else:
            raise RetempoError(f"{path}: trajectories are saved as .npz or .csv")

    @classmethod
    def load(cls, path: str | Path) -> JointTrajectory:
        """Read a trajectory written by :meth:`save` (or any CSV with a
        ``time,JOINT...`` header). A CSV whose times are evenly spaced gets a ``rate``."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            return cls._load_npz(path)
        if suffix == ".csv":
            return cls._load_csv(path)
        raise RetempoError(f"{path}: trajectories are read from .npz or .csv")

    @classmethod
    def _load_npz(cls, path: Path) -> JointTrajectory:
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = {"positions", "joint_names"} - set(z.files)
                if missing:
                    raise RetempoError(f"{path}: missing arrays {sorted(missing)}")
                positions = z["positions"]
                names = [str(n) for n in z["joint_names"]]
                rate = float(z["rate"]) if "rate" in z.files else None
                times = z["times"] if "times" in z.files else None
        except RetempoError:
            raise
        except FileNotFoundError:
            raise RetempoError(f"{path}: file not found") from None
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise RetempoError(f"{path}: not a readable .npz trajectory ({exc})") from None
        try:
            if rate is not None:
                traj = cls(positions, names, rate=rate)
                if times is not None and not np.allclose(times, traj.times, rtol=0, atol=1e-9):
                    traj = cls(positions, names, times=times)
                return traj
            if times is None:
                raise RetempoError("has neither 'times' nor 'rate'")
            return cls(positions, names, times=times)
        except RetempoError as exc:
            raise RetempoError(f"{path}: {exc}") from None

    @classmethod
    def _load_csv(cls, path: Path) -> JointTrajectory:
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise RetempoError(f"{path}: file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise RetempoError(f"{path}: cannot read ({exc})") from None
        rows = list(csv.reader(io.StringIO(text)))
        while rows and not any(c.strip() for c in rows[-1]):
            rows.pop()
        if not rows:
            raise RetempoError(f"{path}: empty file")
        header = [c.strip() for c in rows[0]]
        if not header or header[0].lower() != "time":
            raise RetempoError(f"{path}:1: header must start with 'time', got {rows[0][:1]}")
        names = header[1:]
        if not names:
            raise RetempoError(f"{path}:1: header has no joint columns")
        data = np.empty((len(rows) - 1, len(header)))
        for i, row in enumerate(rows[1:]):
            line = i + 2
            if len(row) != len(header):
                raise RetempoError(f"{path}:{line}: expected {len(header)} values, got {len(row)}")
            for k, cell in enumerate(row):
                try:
                    v = float(cell)
                except ValueError:
                    raise RetempoError(
                        f"{path}:{line}: column {header[k]!r}: {cell!r} is not a number"
                    ) from None
                if not math.isfinite(v):
                    raise RetempoError(f"{path}:{line}: column {header[k]!r} is not finite")
                data[i, k] = v
        if data.shape[0] == 0:
            raise RetempoError(f"{path}: no data rows")
        times, positions = data[:, 0], data[:, 1:]
        try:
            rate = _regular_rate(times)
            if rate is not None:
                return cls(positions, names, rate=rate)
            return cls(positions, names, times=times)
        except RetempoError as exc:
            raise RetempoError(f"{path}: {exc}") from None


def _regular_rate(times: FloatArray) -> float | None:
    """The rate [Hz] if ``times`` is ``i / rate`` from 0 (to 1 µs), else None."""
    if times.shape[0] < 2 or times[0] != 0.0:
        return None
    step = (times[-1] - times[0]) / (times.shape[0] - 1)
    if step <= 0:
        return None
    # Rates are usually round numbers; prefer the rounded one when it fits.
    rate = 1.0 / step
    for candidate in (round(rate, 6), rate):
        if np.allclose(times, np.arange(times.shape[0]) / candidate, rtol=0, atol=1e-6):
            return float(candidate)
    return None
