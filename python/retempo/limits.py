"""Joint limits and the limit policies that choose them.

:class:`JointLimits` holds, per joint, the position range [rad], the velocity
limit [rad/s] and optionally the acceleration limit [rad/s²]. A *limit policy*
turns a robot into the limits the scaler must respect; policies are plugins
(hook ``register_limit_policies``). This module is a built-in plugin that
provides:

``"model"``
    The robot's own limits (``robot.limits``).
``"margin"``
    The robot's limits shrunk by ``fraction`` (see :meth:`JointLimits.with_margin`).
``"override"``
    The robot's limits with per-joint values replaced from a TOML or JSON file
    (``path=``); see :meth:`JointLimits.from_file` for the format.

Limit files (TOML or JSON) look like::

    unit = "rad"            # or "deg": positions in deg, velocity deg/s, acceleration deg/s²
    [joints.RARM_JOINT0]
    lower = -3.14
    upper = 1.05
    velocity = 3.0
    acceleration = 20.0     # optional
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ._validate import FloatArray, as_float_array
from .errors import RetempoError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

if TYPE_CHECKING:
    from .robot import Robot

__all__ = ["JointLimits", "limits_for", "read_limits_file"]

_FIELDS = ("lower", "upper", "velocity", "acceleration")


def _readonly(arr: FloatArray) -> FloatArray:
    arr = np.array(arr, dtype=np.float64, copy=True)
    arr.flags.writeable = False
    return arr


class JointLimits:
    """Per-joint limits, in the order of ``names``.

    Args:
        names: Joint names (unique).
        lower: Lower position limits [rad]; ``-inf`` allowed (continuous joints).
        upper: Upper position limits [rad]; ``+inf`` allowed. ``lower <= upper``.
        velocity: Velocity limits [rad/s], finite and > 0.
        acceleration: Acceleration limits [rad/s²], finite and > 0, or ``None``
            when the robot does not publish them.

    Raises:
        RetempoError: naming the first offending joint.
    """

    __slots__ = ("_names", "_index", "lower", "upper", "velocity", "acceleration")

    lower: FloatArray
    upper: FloatArray
    velocity: FloatArray
    acceleration: FloatArray | None

    def __init__(
        self,
        names: Sequence[str],
        lower: Any,
        upper: Any,
        velocity: Any,
        acceleration: Any = None,
    ) -> None:
        if isinstance(names, str):
            raise RetempoError("names: expected a sequence of joint names, got a single string")
        names = tuple(names)
        for i, n in enumerate(names):
            if not isinstance(n, str) or not n:
                raise RetempoError(f"names[{i}]: joint names must be non-empty strings, got {n!r}")
        index: dict[str, int] = {}
        for i, n in enumerate(names):
            if n in index:
                raise RetempoError(f"names: joint {n!r} appears twice (at {index[n]} and {i})")
            index[n] = i
        k = len(names)

        def column(label: str, value: Any) -> FloatArray:
            if np.ndim(value) == 0:
                value = np.full(k, value, dtype=object)
            arr = as_float_array(label, value, 1)
            if arr.shape != (k,):
                raise RetempoError(
                    f"{label}: expected {k} values (one per joint), got {arr.shape[0]}"
                )
            bad = np.flatnonzero(np.isnan(arr))
            if bad.size:
                raise RetempoError(f"{label}: joint {names[bad[0]]!r} has NaN")
            return arr

        lo = column("lower", lower)
        hi = column("upper", upper)
        vel = column("velocity", velocity)
        for j in range(k):
            if lo[j] == math.inf or hi[j] == -math.inf:
                raise RetempoError(
                    f"joint {names[j]!r}: position limits [{lo[j]}, {hi[j]}] are not a range"
                )
            if lo[j] > hi[j]:
                raise RetempoError(
                    f"joint {names[j]!r}: lower limit {lo[j]} rad > upper limit {hi[j]} rad"
                )
            if not (math.isfinite(vel[j]) and vel[j] > 0):
                raise RetempoError(
                    f"joint {names[j]!r}: velocity limit must be finite and > 0, got {vel[j]} rad/s"
                )
        acc = None
        if acceleration is not None:
            acc = column("acceleration", acceleration)
            for j in range(k):
                if not (math.isfinite(acc[j]) and acc[j] > 0):
                    raise RetempoError(
                        f"joint {names[j]!r}: acceleration limit must be finite and > 0,"
                        f" got {acc[j]} rad/s²"
                    )
        self._names = names
        self._index = index
        self.lower = _readonly(lo)
        self.upper = _readonly(hi)
        self.velocity = _readonly(vel)
        self.acceleration = None if acc is None else _readonly(acc)

    @property
    def names(self) -> tuple[str, ...]:
        """Joint names, in the order of the arrays."""
        return self._names

    def __len__(self) -> int:
        return len(self._names)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, JointLimits):
            return NotImplemented
        if self._names != other._names:
            return False
        if (self.acceleration is None) != (other.acceleration is None):
            return False
        pairs = [(self.lower, other.lower), (self.upper, other.upper)]
        pairs.append((self.velocity, other.velocity))
        if self.acceleration is not None and other.acceleration is not None:
            pairs.append((self.acceleration, other.acceleration))
        return all(np.array_equal(a, b) for a, b in pairs)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        acc = "" if self.acceleration is None else ", with acceleration"
        return f"JointLimits({len(self)} joints{acc})"

    def index(self, name: str) -> int:
        """Position of joint ``name`` in the arrays."""
        try:
            return self._index[name]
        except KeyError:
            known = ", ".join(self._names)
            raise RetempoError(f"joint {name!r} has no limits (known: {known})") from None

    def indices(self, names: Sequence[str]) -> np.ndarray:
        """Positions of ``names`` in the arrays, as an integer array."""
        return np.array([self.index(n) for n in names], dtype=np.intp)

    @property
    def continuous(self) -> np.ndarray:
        """Boolean mask of joints without position limits (continuous joints)."""
        return ~(np.isfinite(self.lower) & np.isfinite(self.upper))

    def subset(self, names: Sequence[str]) -> JointLimits:
        """The limits of ``names`` only, in that order."""
        if isinstance(names, str):
            names = [names]
        idx = self.indices(names)
        acc = None if self.acceleration is None else self.acceleration[idx]
        return JointLimits(names, self.lower[idx], self.upper[idx], self.velocity[idx], acc)

    def kernel(self) -> Any:
        """These limits as the Rust kernels take them (``retempo._core.Limits``,
        validated there once)."""
        from . import _core

        acc = None if self.acceleration is None else np.ascontiguousarray(self.acceleration)
        return _core.Limits(
            np.ascontiguousarray(self.lower),
            np.ascontiguousarray(self.upper),
            np.ascontiguousarray(self.velocity),
            acc,
        )

    def with_margin(self, fraction: float) -> JointLimits:
        """Limits shrunk by ``fraction`` (0 <= fraction < 1).

        Each position range keeps its centre and its half-width is multiplied by
        ``1 - fraction`` (so ``fraction=0.1`` takes 5 % of the width off each
        end); infinite ranges stay infinite. Velocity and acceleration limits
        are multiplied by ``1 - fraction``.
        """
        try:
            f = float(fraction)
        except (TypeError, ValueError):
            raise RetempoError(f"fraction: must be a number, got {fraction!r}") from None
        if not (0.0 <= f < 1.0):
            raise RetempoError(f"fraction: must be in [0, 1), got {fraction!r}")
        finite = ~self.continuous
        lo = self.lower.copy()
        hi = self.upper.copy()
        centre = 0.5 * (lo[finite] + hi[finite])
        half = 0.5 * (hi[finite] - lo[finite]) * (1.0 - f)
        lo[finite] = centre - half
        hi[finite] = centre + half
        scale = 1.0 - f
        acc = None if self.acceleration is None else self.acceleration * scale
        return JointLimits(self._names, lo, hi, self.velocity * scale, acc)

    def clip(self, positions: Any) -> FloatArray:
        """``positions`` (..., joints) [rad] clipped into the position ranges."""
        q = as_float_array("positions", positions, (1, 2))
        if q.shape[-1] != len(self):
            raise RetempoError(f"positions: expected {len(self)} joints, got {q.shape[-1]}")
        return np.clip(q, self.lower, self.upper)

    def to_dict(self) -> dict[str, Any]:
        """``{"unit": "rad", "joints": {name: {"lower", "upper", "velocity"[, "acceleration"]}}}``,
        the format :meth:`from_file` reads (infinite limits are ``±inf`` floats)."""
        joints: dict[str, dict[str, float]] = {}
        for j, n in enumerate(self._names):
            entry = {
                "lower": float(self.lower[j]),
                "upper": float(self.upper[j]),
                "velocity": float(self.velocity[j]),
            }
            if self.acceleration is not None:
                entry["acceleration"] = float(self.acceleration[j])
            joints[n] = entry
        return {"unit": "rad", "joints": joints}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "limits") -> JointLimits:
        """Limits from the :meth:`to_dict` layout; every joint needs lower, upper, velocity."""
        entries = _parse_entries(data, source)
        names = list(entries)
        cols: dict[str, list[float]] = {f: [] for f in _FIELDS}
        for n in names:
            for f in ("lower", "upper", "velocity"):
                if f not in entries[n]:
                    raise RetempoError(f"{source}: joint {n!r} has no {f!r}")
                cols[f].append(entries[n][f])
        has_acc = [("acceleration" in entries[n]) for n in names]
        if any(has_acc) and not all(has_acc):
            missing = names[has_acc.index(False)]
            raise RetempoError(
                f"{source}: joint {missing!r} has no 'acceleration' while others do"
                " (give it for all joints or none)"
            )
        acc = [entries[n]["acceleration"] for n in names] if names and all(has_acc) else None
        try:
            return cls(names, cols["lower"], cols["upper"], cols["velocity"], acc)
        except RetempoError as exc:
            raise RetempoError(f"{source}: {exc}") from None

    @classmethod
    def from_file(cls, path: str | Path) -> JointLimits:
        """Read limits from a ``.toml`` or ``.json`` file (layout in the module docstring)."""
        return cls.from_dict(read_limits_file(path), source=str(path))

    def save(self, path: str | Path) -> None:
        """Write the limits as JSON or TOML (by suffix), atomically."""
        from .trajectory import atomic_write_text

        path = Path(path)
        data = self.to_dict()
        if path.suffix.lower() == ".json":
            text = json.dumps(data, indent=2, allow_nan=True) + "\n"
        elif path.suffix.lower() == ".toml":
            text = _to_toml(data)
        else:
            raise RetempoError(f"{path}: limits files must end in .toml or .json")
        atomic_write_text(path, text)


def _toml_float(v: float) -> str:
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(float(v))


def _to_toml(data: Mapping[str, Any]) -> str:
    lines = [f'unit = "{data["unit"]}"', ""]
    for name, entry in data["joints"].items():
        lines.append(f"[joints.{json.dumps(name)}]")
        lines += [f"{k} = {_toml_float(v)}" for k, v in entry.items()]
        lines.append("")
    return "\n".join(lines)


def read_limits_file(path: str | Path) -> dict[str, Any]:
    """The raw contents of a TOML/JSON limits file, as a dict."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise RetempoError(f"{path}: limits files must end in .toml or .json")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RetempoError(f"{path}: cannot read limits file ({exc.strerror or exc})") from None
    try:
        if suffix == ".toml":
            data = tomllib.loads(raw.decode("utf-8"))
        else:
            data = json.loads(raw.decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise RetempoError(f"{path}: not valid TOML ({exc})") from None
    except json.JSONDecodeError as exc:
        raise RetempoError(f"{path}:{exc.lineno}: not valid JSON ({exc.msg})") from None
    except UnicodeDecodeError as exc:
        raise RetempoError(f"{path}: not UTF-8 text ({exc})") from None
    if not isinstance(data, dict):
        raise RetempoError(f"{path}: expected a table/object at the top level")
    return data


def _parse_entries(data: Mapping[str, Any], source: str) -> dict[str, dict[str, float]]:
    """``{joint: {field: value in rad units}}`` from the file layout, checking types."""
    unknown = set(data) - {"unit", "joints"}
    if unknown:
        raise RetempoError(f"{source}: unknown top-level keys {sorted(unknown)} (use unit, joints)")
    unit = data.get("unit", "rad")
    if unit not in ("rad", "deg"):
        raise RetempoError(f"{source}: unit must be 'rad' or 'deg', got {unit!r}")
    scale = math.pi / 180.0 if unit == "deg" else 1.0
    joints = data.get("joints")
    if not isinstance(joints, Mapping):
        raise RetempoError(f"{source}: expected a 'joints' table mapping joint names to limits")
    out: dict[str, dict[str, float]] = {}
    for name, entry in joints.items():
        if not isinstance(entry, Mapping):
            raise RetempoError(f"{source}: joint {name!r}: expected a table of limits")
        bad = set(entry) - set(_FIELDS)
        if bad:
            raise RetempoError(
                f"{source}: joint {name!r}: unknown keys {sorted(bad)} (use {', '.join(_FIELDS)})"
            )
        parsed: dict[str, float] = {}
        for key, value in entry.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise RetempoError(
                    f"{source}: joint {name!r}: {key} must be a number, got {value!r}"
                )
            parsed[key] = float(value) * scale
        out[str(name)] = parsed
    return out


def limits_for(robot: Robot, policy: str | None = None, **options: Any) -> JointLimits:
    """The limits of ``robot`` under a limit policy.

    Args:
        robot: A :class:`retempo.Robot`.
        policy: Name of a registered limit policy (``"model"``, ``"margin"``,
            ``"override"`` or one from a plugin); ``None`` uses
            ``robot.default_limit_policy`` (``"model"`` unless the robot says otherwise).
        **options: Passed to the policy (e.g. ``fraction=0.1``, ``path="limits.toml"``).

    Returns:
        :class:`JointLimits` over ``robot.joint_names``.
    """
    from . import plugins

    name = robot.default_limit_policy if policy is None else policy
    func = plugins.lookup("limit_policies", name)
    try:
        result = func(robot, **options)
    except TypeError as exc:
        raise RetempoError(
            f"limit policy {name!r}: bad options {sorted(options)} ({exc})"
        ) from None
    if not isinstance(result, JointLimits):
        raise RetempoError(
            f"limit policy {name!r} returned {type(result).__name__}, not JointLimits"
        )
    if result.names != tuple(robot.joint_names):
        try:
            result = result.subset(robot.joint_names)
        except RetempoError as exc:
            raise RetempoError(f"limit policy {name!r} for robot {robot.name!r}: {exc}") from None
    return result


def model_policy(robot: Robot) -> JointLimits:
    """The robot's own limits."""
    return robot.limits


def margin_policy(robot: Robot, fraction: float = 0.05) -> JointLimits:
    """The robot's limits shrunk by ``fraction`` (default 0.05); see
    :meth:`JointLimits.with_margin`."""
    return robot.limits.with_margin(fraction)


def override_policy(
    robot: Robot, path: str | Path | None = None, *, margin: float = 0.0
) -> JointLimits:
    """The robot's limits with the joints listed in ``path`` (TOML/JSON) replaced.

    Joints may give any of lower/upper/velocity/acceleration; the rest keep the
    robot's values. If a file gives accelerations but the robot has none, joints
    the file omits get no acceleration limit (``inf`` is not allowed), so the
    file must then list every joint's acceleration. ``margin`` is then applied
    as in ``"margin"``.
    """
    if path is None:
        raise RetempoError("limit policy 'override' needs path= (a .toml or .json limits file)")
    source = str(path)
    entries = _parse_entries(read_limits_file(path), source)
    base = robot.limits
    unknown = [n for n in entries if n not in base]
    if unknown:
        raise RetempoError(f"{source}: robot {robot.name!r} has no joint {unknown[0]!r}")
    cols = {
        "lower": base.lower.copy(),
        "upper": base.upper.copy(),
        "velocity": base.velocity.copy(),
    }
    want_acc = base.acceleration is not None or any("acceleration" in e for e in entries.values())
    acc = base.acceleration.copy() if base.acceleration is not None else np.full(len(base), np.nan)
    for name, entry in entries.items():
        j = base.index(name)
        for key, value in entry.items():
            if key == "acceleration":
                acc[j] = value
            else:
                cols[key][j] = value
    if want_acc and np.isnan(acc).any():
        missing = base.names[int(np.flatnonzero(np.isnan(acc))[0])]
        raise RetempoError(
            f"{source}: gives accelerations, but robot {robot.name!r} has none for joint"
            f" {missing!r}; list the acceleration of every joint"
        )
    try:
        out = JointLimits(
            base.names, cols["lower"], cols["upper"], cols["velocity"], acc if want_acc else None
        )
    except RetempoError as exc:
        raise RetempoError(f"{source}: {exc}") from None
    return out.with_margin(margin) if margin else out
