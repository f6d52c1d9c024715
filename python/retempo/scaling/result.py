"""What :func:`retempo.scale` returns: the scaled motion and its report."""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._io import plain
from .._validate import FloatArray, as_float_array, check_finite
from ..beats import BeatGrid
from ..errors import Problem, RetempoError
from ..trajectory import JointTrajectory, atomic_write_text
from .plan import Plan

__all__ = ["ScaleReport", "ScaleResult", "apply_affine"]


@dataclass
class ScaleReport:
    """What :func:`scale` achieved. The maxima are exact in continuous time
    (the kernel verifies every polynomial piece through its extrema)."""

    feasible: bool
    max_position_violation: float
    """Largest excursion beyond a position limit [rad] (0 when inside)."""
    max_velocity_ratio: float
    """max |v| / v_max over joints and time."""
    max_acceleration_ratio: float | None
    """max |a| / a_max, or None when acceleration is not limited."""
    iterations: int
    """Blend re-check sweeps of the weight search (plus stretch rounds)."""
    keypose_error: FloatArray
    """Per keypose, the largest joint-angle error against the original [rad]."""
    retained_energy: FloatArray
    """Per layer, the layer's weights averaged over segments and joints, each
    weighted by the layer's energy there (1 = all of the layer kept): how much
    of the detail that is really there survives."""
    adjustments: list[dict[str, Any]] = field(default_factory=list)
    """Clamps, stretches and attenuations made by the policy."""
    problems: list[Problem] = field(default_factory=list)
    """(segment, joint) pairs no weighting could make feasible: where the
    weight search's result breaks a limit, verified exactly (value reached
    and limit). With ``"degrade"`` these were then attenuated (see
    ``adjustments``)."""
    speed: float | None = None
    """Mean tempo ratio target / source."""
    degraded: bool = False
    """Whether joints were attenuated beyond the weight search to meet the limits."""
    keyposes_missed: list[dict[str, Any]] = field(default_factory=list)
    """Keyposes not kept (posture error over 0.5 deg or |v| over 1 % of v_max at
    the target beat), with the achieved error and the reason."""
    exact: bool = True
    """Whether the maxima are exact (else some are sound upper bounds)."""

    def to_dict(self) -> dict[str, Any]:
        out = {k: plain(v) for k, v in self.__dict__.items()}
        # Keys carry their units.
        out["max_position_violation_rad"] = out.pop("max_position_violation")
        kp = out.pop("keypose_error")
        out["keypose_error_rad"] = kp
        out["keypose_error_deg"] = [math.degrees(x) for x in kp]
        return out

    def save(self, path: Any) -> None:
        """Write :meth:`to_dict` as JSON, atomically."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    def summary(self) -> str:
        acc = "-" if self.max_acceleration_ratio is None else f"{self.max_acceleration_ratio:.3f}"
        kp = self.keypose_error
        kp_text = (
            f"{np.degrees(np.median(kp)):.3f} deg median, {np.degrees(np.max(kp)):.3f} deg worst"
            if kp.size
            else "none"
        )
        kept = ", ".join(f"{e:.2f}" for e in self.retained_energy)
        lines = [
            f"feasible: {self.feasible}",
            f"max position violation: {self.max_position_violation:.3g} rad",
            f"max velocity / limit: {self.max_velocity_ratio:.3f}",
            f"max acceleration / limit: {acc}",
            f"keypose error: {kp_text} over {kp.size} keyposes",
            f"detail kept per layer (coarse to fine): {kept}",
            f"weight-search sweeps: {self.iterations}",
        ]
        for a in self.adjustments:
            lines.append(f"adjustment: {a['kind']} {a.get('detail', '')}".rstrip())
        label = "not kept" if self.feasible else "infeasible"
        for p in self.problems[:10]:
            lines.append(
                f"{label}: segment {p['segment']} (beats {p['beats'][0]:g}-{p['beats'][1]:g})"
                f" joint {p['joint']}: {p['kind']} {p['value']:.4g} beyond {p['limit']:.4g}"
            )
        if len(self.problems) > 10:
            lines.append(f"... and {len(self.problems) - 10} more")
        for k in self.keyposes_missed[:10]:
            lines.append(
                f"keypose at beat {k['beat']:g} missed: {k['error_deg']:.2f} deg, "
                f"|v|/v_max {k['speed_ratio']:.3f} ({k['reason']})"
            )
        if len(self.keyposes_missed) > 10:
            lines.append(f"... and {len(self.keyposes_missed) - 10} more keyposes missed")
        return "\n".join(lines)


class ScaleResult:
    """The scaled motion: a trajectory at the output rate, the continuous
    result behind it, and how it was obtained."""

    def __init__(
        self,
        plan: Plan,
        scaled: Any,
        keypose_beats: FloatArray,
        boundaries: FloatArray,
        report: ScaleReport,
        samples: FloatArray,
        affine: tuple[FloatArray, FloatArray] | None = None,
    ) -> None:
        self._plan = plan
        self._scaled = scaled
        self._cols = plan.scaled_columns
        # (centre, beta) per scaled joint: theta' = c + beta (theta - c).
        self._affine = affine
        ends = scaled.boundary_times()
        self._span = (float(plan.times[0]), max(float(plan.times[-1]), float(ends[-1])))
        # `samples`: the scaled joints at the output times (from the report's pass).
        self.trajectory: JointTrajectory = plan.assemble(samples)
        self.weights: FloatArray = scaled.weights()
        """Layer weights, (segments, levels, joints) over the scaled joints, in [0, 1]."""
        self.detail_levels: FloatArray = scaled.levels()
        """Detail level per segment and joint, (segments, joints), in [0, levels]:
        ``a`` keeps the layers below ``floor(a)`` whole and layer ``floor(a)``
        at weight ``a - floor(a)`` (Fig. 6)."""
        self.segments: FloatArray = np.stack([boundaries[:-1], boundaries[1:]], axis=1)
        """Beat range [start, end) of each segment, (segments, 2)."""
        self.keypose_beats: FloatArray = keypose_beats
        self.keyposes: FloatArray = scaled.beat_times(keypose_beats)
        """Output times [s] of the keyposes (they sit on the target beats)."""
        self.pin_levels: np.ndarray = np.full(keypose_beats.size, -1, dtype=np.int64)
        """Per keypose, the layer that carries its posture and zero velocity
        (-1: none). Layer 0 carries keyposes two beats apart, a closer one
        the coarsest layer with room for it. Every pinned keypose survives
        any weighting of the detail (the layers the kernel weighs are
        corrected to pass through it, see
        :func:`retempo.scaling.decomposition.keypose_layers`), and any attenuation
        of the coarsest layer where the reference reaches it too."""
        self.report = report
        self.joint_names: tuple[str, ...] = plan.output_names
        self.scaled_joints: tuple[str, ...] = plan.scaled
        self.target_beats: BeatGrid = plan.target

    @property
    def levels(self) -> FloatArray:
        """Deprecated name of :attr:`detail_levels` (it is not the number of
        layers, which ``scale(levels=)`` sets)."""
        warnings.warn(
            "ScaleResult.levels is deprecated; use ScaleResult.detail_levels",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.detail_levels

    @property
    def pinned(self) -> np.ndarray:
        """Which keyposes some layer carries exactly (``pin_levels >= 0``)."""
        return self.pin_levels >= 0

    def evaluate(self, times: Any, nu: int = 0) -> FloatArray:
        """The continuous result at output times [s] (from the first sample to
        the last beat played): positions [rad] (nu=0), velocities [rad/s] (1)
        or accelerations [rad/s^2] (2), shape ``(len(times),
        len(joint_names))``; joints that are not scaled are held."""
        if isinstance(nu, bool) or nu not in (0, 1, 2):
            raise RetempoError(f"nu: must be 0, 1 or 2, got {nu!r}")
        t = as_float_array("times", times, (0, 1)).reshape(-1)
        check_finite("times", t)
        # The continuous result spans the segments, up to the last beat
        # played, which may fall a fraction of a sample after the last sample.
        lo, hi = self._span
        bad = np.flatnonzero((t < lo - 1e-9) | (t > hi + 1e-9))
        if bad.size:
            raise RetempoError(
                f"times[{bad[0]}] = {t[bad[0]]:g} s is outside the result [{lo:g}, {hi:g}] s"
            )
        out = np.zeros((t.size, len(self.joint_names)))
        if nu == 0:
            out[:] = self._plan.held
        out[:, self._cols] = apply_affine(
            self._affine, self._scaled.evaluate(np.clip(t, lo, hi), nu), nu
        )
        return out

    def __repr__(self) -> str:
        return (
            f"ScaleResult({self.trajectory!r}, feasible={self.report.feasible}, "
            f"{len(self.segments)} segments, {len(self.keyposes)} keyposes)"
        )


def apply_affine(
    affine: tuple[FloatArray, FloatArray] | None, x: FloatArray, nu: int
) -> FloatArray:
    """``c + beta (x - c)`` for positions, ``beta x`` for their derivatives."""
    if affine is None:
        return x
    c, beta = affine
    return c + beta * (x - c) if nu == 0 else beta * x
