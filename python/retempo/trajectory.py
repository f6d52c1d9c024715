"""Joint trajectories: joint positions over time, saved as ``.npz`` or ``.csv``.

CSV layout: a header ``time,JOINT1,JOINT2,...`` then one row per frame, time
in [s] and positions in [rad]. NPZ layout: arrays ``times`` (frames,),
``positions`` (frames, joints), ``joint_names`` (joints,) and, for regular
sampling, ``rate`` (scalar, Hz). Loading checks every member's ``.npy`` header
(shape, dtype) and uncompressed size against the data stored and against a cap
(:data:`NPZ_MAX_BYTES`, or ``max_bytes=``) before reading it.

Files are written atomically (:func:`atomic_write`, see :mod:`retempo._io`): a
failed or interrupted save leaves the old file and no temporary file behind.
"""

from __future__ import annotations

import csv
import io
import math
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from ._io import atomic_write, atomic_write_text
from ._validate import FloatArray, as_float_array, check_finite, positive_scalar
from .errors import RetempoError

__all__ = ["NPZ_MAX_BYTES", "JointTrajectory", "atomic_write", "atomic_write_text"]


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
    def load(cls, path: str | Path, *, max_bytes: int | None = None) -> JointTrajectory:
        """Read a trajectory written by :meth:`save` (or any CSV with a
        ``time,JOINT...`` header). A CSV whose times are evenly spaced gets a ``rate``.

        ``max_bytes`` caps the uncompressed size of the ``.npz`` arrays read
        (default :data:`NPZ_MAX_BYTES`); every member's size and ``.npy``
        header are checked against it, and against the data actually stored,
        before anything is read, so a lying header or a zip bomb is a
        :class:`RetempoError` naming the file and member, not a ``MemoryError``."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            limit = NPZ_MAX_BYTES if max_bytes is None else max_bytes
            if isinstance(limit, bool) or not isinstance(limit, int) or limit <= 0:
                raise RetempoError(f"max_bytes: expected a positive integer, got {max_bytes!r}")
            return cls._load_npz(path, limit)
        if suffix == ".csv":
            return cls._load_csv(path)
        raise RetempoError(f"{path}: trajectories are read from .npz or .csv")

    @classmethod
    def _load_npz(cls, path: Path, max_bytes: int) -> JointTrajectory:
        try:
            arrays = _read_npz(path, max_bytes)
        except RetempoError:
            raise
        except FileNotFoundError:
            raise RetempoError(f"{path}: file not found") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise RetempoError(f"{path}: not a readable .npz trajectory ({exc})") from None
        positions = arrays["positions"]
        names = [str(n) for n in arrays["joint_names"]]
        rate = float(arrays["rate"].reshape(())) if "rate" in arrays else None
        times = arrays.get("times")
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


NPZ_MAX_BYTES = 1 << 30
"""Default cap [bytes] on the uncompressed size of the arrays that
:meth:`JointTrajectory.load` reads from one ``.npz`` file, all members together
(1 GiB: about 134 million joint positions). Pass ``max_bytes=`` to change it."""

# Arrays read from a trajectory .npz: allowed dimensions and dtype kinds.
_NPZ_ARRAYS: dict[str, tuple[int | None, str]] = {
    "positions": (2, "fiu"),
    "times": (1, "fiu"),
    "rate": (None, "fiu"),  # one value, any shape
    "joint_names": (1, "U"),
}
_KIND_NAMES = {"fiu": "numbers", "U": "strings"}


def _npy_header(fh: IO[bytes]) -> tuple[tuple[int, ...], np.dtype, int]:
    """Shape, dtype and data offset of the .npy file open in ``fh``."""
    fmt = np.lib.format
    version = fmt.read_magic(fh)
    if version == (1, 0):
        shape, _, dtype = fmt.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, _, dtype = fmt.read_array_header_2_0(fh)
    else:
        raise ValueError(f"unsupported .npy format version {version[0]}.{version[1]}")
    return tuple(shape), np.dtype(dtype), fh.tell()


def _read_npz(path: Path, max_bytes: int) -> dict[str, np.ndarray]:
    """The trajectory arrays of ``path``, each checked before it is read."""
    with zipfile.ZipFile(path) as zf:
        members: dict[str, zipfile.ZipInfo] = {}
        for info in zf.infolist():
            key = info.filename.removesuffix(".npy")
            if key in _NPZ_ARRAYS and not info.is_dir():
                members.setdefault(key, info)
        missing = {"positions", "joint_names"} - set(members)
        if missing:
            raise RetempoError(f"{path}: missing arrays {sorted(missing)}")
        total = 0
        for key, info in members.items():
            where = f"{path}: member {info.filename!r}"
            total += info.file_size
            if total > max_bytes:
                raise RetempoError(
                    f"{where}: {info.file_size} bytes uncompressed take the arrays over"
                    f" the limit of {max_bytes} bytes (JointTrajectory.load max_bytes=)"
                )
            try:
                with zf.open(info) as fh:
                    shape, dtype, offset = _npy_header(fh)
            except (ValueError, EOFError) as exc:
                raise RetempoError(f"{where}: not a readable .npy array ({exc})") from None
            ndim, kinds = _NPZ_ARRAYS[key]
            if dtype.hasobject or dtype.kind not in kinds or dtype.fields is not None:
                raise RetempoError(f"{where}: expected {_KIND_NAMES[kinds]}, got dtype {dtype}")
            if ndim is not None and len(shape) != ndim:
                raise RetempoError(f"{where}: expected a {ndim}-D array, got shape {shape}")
            if ndim is None and math.prod(shape) != 1:
                raise RetempoError(f"{where}: expected a single value, got shape {shape}")
            claimed = math.prod(shape) * dtype.itemsize
            stored = info.file_size - offset
            if claimed > stored:
                raise RetempoError(
                    f"{where}: header claims shape {shape} of {dtype} ({claimed} bytes)"
                    f" but the member holds {max(stored, 0)} bytes of data"
                )
        arrays: dict[str, np.ndarray] = {}
        for key, info in members.items():
            try:
                with zf.open(info) as fh:
                    arrays[key] = np.lib.format.read_array(fh, allow_pickle=False)
            except (ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise RetempoError(f"{path}: member {info.filename!r}: {exc}") from None
        return arrays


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
