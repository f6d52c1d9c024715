"""Resolving the arguments shared by :func:`retempo.scale` and the baselines:
which joints are scaled under which limits, the source and target beat grids,
and the output sample times."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validate import FloatArray, positive_scalar
from ..beats import BeatGrid
from ..errors import RetempoError, RetempoWarning
from ..limits import JointLimits
from ..trajectory import JointTrajectory

__all__ = ["MAX_SAMPLES", "Plan", "resolve"]

MAX_SAMPLES = 50_000_000
"""Upper bound on the output samples of one call (a memory guard)."""


@dataclass(frozen=True)
class Plan:
    """Everything a temporal-scaling method needs, validated once."""

    trajectory: JointTrajectory
    source: BeatGrid
    target: BeatGrid
    limits: JointLimits
    """Limits of the scaled joints, in :attr:`scaled` order."""
    scaled: tuple[str, ...]
    """Joints the method drives, present in the trajectory."""
    output_names: tuple[str, ...]
    """Columns of the output trajectory."""
    held: FloatArray
    """Value of every output column (used for the columns not in :attr:`scaled`)."""
    u_range: tuple[float, float]
    """Beat parameters covered by both the motion and both grids."""
    times: FloatArray
    """Output sample times [s] at :attr:`rate`."""
    rate: float

    @property
    def scaled_columns(self) -> np.ndarray:
        """Index of each scaled joint among :attr:`output_names`."""
        idx = {n: i for i, n in enumerate(self.output_names)}
        return np.array([idx[n] for n in self.scaled], dtype=int)

    def source_columns(self) -> FloatArray:
        """The trajectory's positions of the scaled joints (read-only)."""
        idx = [self.trajectory.index(n) for n in self.scaled]
        if idx == list(range(len(self.trajectory.joint_names))):
            return self.trajectory.positions  # already read-only: no copy needed
        out = self.trajectory.positions[:, idx]
        out.flags.writeable = False
        return out

    def source_time(self, tau: Any) -> FloatArray:
        """Source-motion time [s] that plays at output time ``tau`` [s]."""
        return np.asarray(self.source.to_time(self.target.to_beats(tau)), dtype=float)

    def assemble(self, scaled_positions: FloatArray) -> JointTrajectory:
        """A :class:`JointTrajectory` at :attr:`times` over :attr:`output_names`,
        with the scaled joints from ``scaled_positions`` and the rest held.
        ``scaled_positions`` must be the caller's own fresh array: when it
        already covers every column it is taken over, not copied."""
        cols = self.scaled_columns
        if np.array_equal(cols, np.arange(len(self.output_names))):
            out = np.ascontiguousarray(scaled_positions, dtype=np.float64)
        else:
            out = np.repeat(self.held[None, :], self.times.shape[0], axis=0)
            out[:, cols] = scaled_positions
        if self.times[0] == 0.0:
            return JointTrajectory._adopt(out, self.output_names, rate=self.rate)
        return JointTrajectory._adopt(out, self.output_names, times=self.times)


def resolve(
    trajectory: Any,
    beats: Any,
    *,
    speed: float | None = None,
    target_beats: Any = None,
    robot: Any = None,
    limits: JointLimits | None = None,
    rate: float | None = None,
    limit_policy: str | None = None,
) -> Plan:
    if not isinstance(trajectory, JointTrajectory):
        raise RetempoError(
            f"trajectory: expected a retempo.JointTrajectory, got {type(trajectory).__name__}"
        )
    source = beats if isinstance(beats, BeatGrid) else BeatGrid(beats)
    if (speed is None) == (target_beats is None):
        raise RetempoError("give exactly one of speed= and target_beats=")
    if speed is not None:
        target = source.scaled(positive_scalar("speed", speed))
    else:
        target = target_beats if isinstance(target_beats, BeatGrid) else BeatGrid(target_beats)
    if (robot is None) == (limits is None):
        raise RetempoError("give exactly one of robot= and limits=")
    if limit_policy is not None and robot is None:
        raise RetempoError("limit_policy: applies to robot= limits; not with limits=")
    names = set(trajectory.joint_names)
    if robot is not None:
        from ..limits import limits_for

        all_limits = limits_for(robot, limit_policy)
        scaled = tuple(n for n in robot.upper_body if n in names)
        if not scaled:
            raise RetempoError(
                f"trajectory: has none of robot {robot.name!r}'s upper-body joints "
                f"({', '.join(robot.upper_body)})"
            )
        output_names = tuple(robot.joint_names)
        held = np.asarray(robot.rest_pose, dtype=float).copy()
        lim = all_limits.subset(scaled)
        default_rate = float(robot.control_rate)
    else:
        if not isinstance(limits, JointLimits):
            raise RetempoError(f"limits: expected retempo.JointLimits, got {type(limits).__name__}")
        missing = [n for n in limits.names if n not in names]
        if missing:
            raise RetempoError(f"trajectory: has no joint {missing[0]!r} named in limits")
        scaled = tuple(limits.names)
        output_names = scaled
        held = np.zeros(len(scaled))
        lim = limits
        default_rate = trajectory.rate
        if default_rate is None and rate is None:
            raise RetempoError("rate: the trajectory is irregularly sampled; give rate= [Hz]")
    out_rate = positive_scalar("rate", rate if rate is not None else default_rate)

    t = trajectory.times
    lo = max(0.0, float(source.to_beats(t[0])))
    hi = min(float(source.n_beats - 1), float(target.n_beats - 1), float(source.to_beats(t[-1])))
    if not hi - lo >= 1.0 - 1e-9:
        raise RetempoError(
            f"beats: the motion ({t[0]:g}..{t[-1]:g} s) and the beat grids share only "
            f"{max(hi - lo, 0.0):.3g} beats; at least one whole beat is needed"
        )
    covered = float(source.to_beats(t[-1])) - hi
    if covered > 1.0 + 1e-9:
        # Documented: the output covers the beats that both grids and the
        # motion share; a grid that ends well before the motion says so.
        warnings.warn(
            f"beats: the beat grids end {covered:.3g} beats before the motion "
            f"(at {float(source.to_time(hi)):g} s of {t[-1]:g} s); only beats "
            f"{lo:g}..{hi:g} are played",
            RetempoWarning,
            stacklevel=3,
        )
    tau0, tau1 = float(target.to_time(lo)), float(target.to_time(hi))
    span = (tau1 - tau0) * out_rate
    if not span <= MAX_SAMPLES:
        raise RetempoError(
            f"speed: the output would last {tau1 - tau0:.4g} s, {span:.4g} samples at "
            f"{out_rate:g} Hz (at most {MAX_SAMPLES:.0e}); use a larger speed or a lower rate"
        )
    n = int(math.floor(span + 1e-9)) + 1
    if n < 2:
        raise RetempoError(
            f"speed: the output would last {tau1 - tau0:.3g} s, less than one sample "
            f"interval at {out_rate:g} Hz; use a smaller speed or a higher rate"
        )
    times = tau0 + np.arange(n) / out_rate
    return Plan(
        trajectory=trajectory,
        source=source,
        target=target,
        limits=lim,
        scaled=scaled,
        output_names=output_names,
        held=held,
        u_range=(lo, hi),
        times=times,
        rate=out_rate,
    )
