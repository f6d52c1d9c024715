# Hand-written stubs for the Rust extension; checked by `python -m mypy.stubtest retempo._core`.
"""The Rust kernels of retempo (crate ``retempo-core``, bound by ``retempo-py``).

Arrays are C-contiguous float64, ``(rows, channels)``. Every refusal is a
:class:`retempo.RetempoError` whose ``arg``, ``index`` and ``line`` attributes
name what it is about. Heavy work runs with the GIL released.
"""

from typing import final

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Limits",
    "Scaled",
    "TimeWarp",
    "__version__",
    "blend_within",
    "evaluate",
    "evaluate_hierarchy",
    "fit",
    "fit_hierarchy",
    "quintic_alpha",
    "read_amc",
    "read_asf",
    "read_bvh",
    "refine",
    "scale_layers",
    "segment_energy",
    "warp_evaluate",
]

__version__: str

# Splines (retempo_core::spline).
def evaluate(
    coefficients: NDArray[np.float64],
    origin: float,
    spacing: float,
    u: NDArray[np.float64],
    nu: int = 0,
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """d^nu/du^nu of a uniform cubic spline at ``u``: ``(len(u), channels)``."""

def evaluate_hierarchy(
    layers: list[NDArray[np.float64]],
    origin: float,
    spacing: float,
    u: NDArray[np.float64],
    weights: NDArray[np.float64],
    nu: int = 0,
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """The weighted sum of hierarchy layers (each on its predecessor's grid
    halved) at ``u``."""

def refine(coefficients: NDArray[np.float64], origin: float, spacing: float) -> NDArray[np.float64]:
    """The same curve's coefficients on knots of half the spacing."""

def segment_energy(
    coefficients: NDArray[np.float64],
    origin: float,
    spacing: float,
    boundaries: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Per segment between consecutive boundaries, the integral of the
    spline's square: ``(segments, channels)``."""

# Fits (retempo_core::fit).
def fit(
    u: NDArray[np.float64],
    y: NDArray[np.float64],
    origin: float,
    spacing: float,
    n_intervals: int,
    weights: NDArray[np.float64] | None = None,
    zero_velocity_at: NDArray[np.float64] | None = None,
    pin_at: NDArray[np.float64] | None = None,
    pin_values: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Weighted least-squares fit (Eq. 6) with exact zero-velocity
    constraints and pinned values."""

def fit_hierarchy(
    u: NDArray[np.float64],
    y: NDArray[np.float64],
    origin: float,
    spacing: float,
    n_intervals: int,
    levels: int,
    weights: NDArray[np.float64] | None = None,
    zero_velocity_at: NDArray[np.float64] | None = None,
    pin_at: NDArray[np.float64] | None = None,
    pin_values: NDArray[np.float64] | None = None,
    vanish_at: NDArray[np.float64] | None = None,
    residual: bool = True,
    pin_levels: list[int] | None = None,
) -> tuple[list[NDArray[np.float64]], NDArray[np.float64] | None]:
    """The hierarchical decomposition of Sec. II-A: the layers' coefficients
    and, with ``residual``, what the finest layer leaves."""

# Blends (retempo_core::blend).
def quintic_alpha(x: NDArray[np.float64], nu: int = 0) -> NDArray[np.float64]:
    """The quintic blend of Eq. 17 (or its nu-th derivative) at every x."""

def blend_within(
    t: NDArray[np.float64],
    t0: float,
    d: float,
    a: list[NDArray[np.float64]],
    b: list[NDArray[np.float64]],
    limits: Limits,
) -> bool:
    """Whether the quintic transition from piece ``a`` to piece ``b`` over
    ``[t0, t0 + d]`` keeps ``limits`` in continuous time."""

# Limits (retempo_core::limits).
@final
class Limits:
    """Per-joint limits, validated once: positions [rad], velocities [rad/s],
    optionally accelerations [rad/s²]."""

    def __new__(
        cls,
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        velocity: NDArray[np.float64],
        acceleration: NDArray[np.float64] | None = None,
    ) -> Limits: ...
    @property
    def joints_count(self) -> int:
        """The number of joints."""

    @property
    def lower(self) -> NDArray[np.float64]:
        """Lower position limits [rad]."""

    @property
    def upper(self) -> NDArray[np.float64]:
        """Upper position limits [rad]."""

    @property
    def velocity(self) -> NDArray[np.float64]:
        """Velocity limits [rad/s]."""

    @property
    def acceleration(self) -> NDArray[np.float64] | None:
        """Acceleration limits [rad/s²], or None."""

    def scaled_rates(self, factor: float) -> Limits:
        """The same limits with velocities and accelerations times ``factor``."""

# Motion capture readers (retempo.motion): file bytes in, dicts of lists and float64 arrays out.
def read_asf(data: bytes) -> dict[str, object]:
    """Parses an ``.asf`` skeleton."""

def read_amc(data: bytes, skeleton: bytes) -> dict[str, object]:
    """Parses an ``.amc`` motion against the ``.asf`` bytes of its skeleton."""

def read_bvh(data: bytes) -> dict[str, object]:
    """Parses a ``.bvh`` file: hierarchy and motion."""

# Temporal scaling (retempo_core::scale): the per-segment weight search of Sec. III-B.
@final
class Scaled:
    """The continuous result of a scaling run."""

    def evaluate(self, tau: NDArray[np.float64], nu: int = 0) -> NDArray[np.float64]:
        """d^nu/dtau^nu of the output at times ``tau`` [s]."""

    def evaluate_orders(self, tau: NDArray[np.float64], orders: int) -> NDArray[np.float64]:
        """The first ``orders`` derivatives at ``tau``: ``(orders, len(tau), joints)``."""

    def levels(self) -> NDArray[np.float64]:
        """The detail level per segment and joint."""

    def weights(self) -> NDArray[np.float64]:
        """The layer weights per segment and joint."""

    def problems(self) -> list[tuple[int, int, dict[str, object]]]:
        """``(segment, joint, violation)`` of every infeasible pair."""

    def verification(
        self,
    ) -> (
        tuple[
            NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], bool
        ]
        | None
    ):
        """The exact continuous-time extremes per joint, or None for a
        fail-fast run."""

    @property
    def feasible(self) -> bool:
        """Whether every segment and joint keeps the limits."""

    @property
    def iterations(self) -> int:
        """The blend sweeps run."""

    @property
    def check_points(self) -> int:
        """The check points the search used."""

    def boundary_times(self) -> NDArray[np.float64]:
        """The segment boundaries in output time [s]."""

    def beat_times(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Output times [s] of the beats ``u``."""

def scale_layers(
    layers: list[NDArray[np.float64]],
    origin: float,
    spacing: float,
    reference: NDArray[np.float64],
    reference_origin: float,
    reference_spacing: float,
    limits: Limits,
    boundaries: NDArray[np.float64],
    beat_times: NDArray[np.float64],
    *,
    rate: float,
    oversample: int | None = None,
    margin: float | None = None,
    blend: float | None = None,
    max_iterations: int | None = None,
    fail_fast: bool = False,
    exact_maxima: bool = True,
) -> Scaled:
    """The weight search of Sec. III-B. Options left out take the core's
    defaults (4x oversampling, margin 1e-6, quarter-beat blends, 100 sweeps).
    With ``exact_maxima=False`` the verdict is still exact, but the reported
    maxima are sound upper bounds rather than closed to 2e-13."""

# The time warp (retempo_core::warp).
def warp_evaluate(
    beat_times: NDArray[np.float64], tau: NDArray[np.float64], nu: int = 0
) -> NDArray[np.float64]:
    """d^nu u/dtau^nu of the C2 time warp through ``beat_times`` at ``tau``."""

@final
class TimeWarp:
    """The C2 time warp through beat times (see :class:`retempo.BeatGrid`)."""

    def __new__(cls, beat_times: NDArray[np.float64]) -> TimeWarp: ...
    def evaluate(self, tau: NDArray[np.float64], nu: int = 0) -> NDArray[np.float64]:
        """d^nu u/dtau^nu at ``tau`` [s]."""

    def inverse(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Output times [s] of the beats ``u``."""
