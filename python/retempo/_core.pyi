# Hand-written stubs for the Rust extension; checked by `python -m mypy.stubtest retempo._core`.
from typing import final

import numpy as np
from numpy.typing import NDArray

__version__: str

def evaluate(
    coefficients: NDArray[np.float64],
    origin: float,
    spacing: float,
    u: NDArray[np.float64],
    nu: int = 0,
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]: ...
def evaluate_hierarchy(
    layers: list[NDArray[np.float64]],
    origin: float,
    spacing: float,
    u: NDArray[np.float64],
    weights: NDArray[np.float64],
    nu: int = 0,
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]: ...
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
) -> NDArray[np.float64]: ...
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
) -> tuple[list[NDArray[np.float64]], NDArray[np.float64] | None]: ...
def refine(
    coefficients: NDArray[np.float64], origin: float, spacing: float
) -> NDArray[np.float64]: ...
def segment_energy(
    coefficients: NDArray[np.float64],
    origin: float,
    spacing: float,
    boundaries: NDArray[np.float64],
) -> NDArray[np.float64]: ...
def quintic_alpha(x: NDArray[np.float64], nu: int = 0) -> NDArray[np.float64]: ...

# Motion capture readers (retempo.motion): file bytes in, dicts of lists and float64 arrays out.
def read_asf(data: bytes) -> dict[str, object]: ...
def read_amc(data: bytes, skeleton: bytes) -> dict[str, object]: ...
def read_bvh(data: bytes) -> dict[str, object]: ...

# Temporal scaling (retempo.scale): the per-segment weight search of Sec. III-B.
@final
class Scaled:
    def evaluate(self, tau: NDArray[np.float64], nu: int = 0) -> NDArray[np.float64]: ...
    def evaluate_orders(self, tau: NDArray[np.float64], orders: int) -> NDArray[np.float64]: ...
    def extremes(
        self,
        tau: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        velocity: NDArray[np.float64],
        acceleration: NDArray[np.float64] | None = None,
    ) -> tuple[float, float, float | None]: ...
    def extremes_sampling(
        self,
        tau: NDArray[np.float64],
        every: int,
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        velocity: NDArray[np.float64],
        acceleration: NDArray[np.float64] | None = None,
    ) -> tuple[float, float, float | None, NDArray[np.float64]]: ...
    def levels(self) -> NDArray[np.float64]: ...
    def weights(self) -> NDArray[np.float64]: ...
    def problems(self) -> list[tuple[int, int, dict[str, object]]]: ...
    def verification(
        self,
    ) -> (
        tuple[
            NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], bool
        ]
        | None
    ): ...
    @property
    def feasible(self) -> bool: ...
    @property
    def iterations(self) -> int: ...
    @property
    def check_points(self) -> int: ...
    def boundary_times(self) -> NDArray[np.float64]: ...
    def beat_times(self, u: NDArray[np.float64]) -> NDArray[np.float64]: ...

def scale_layers(
    layers: list[NDArray[np.float64]],
    origin: float,
    spacing: float,
    reference: NDArray[np.float64],
    reference_origin: float,
    reference_spacing: float,
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    velocity: NDArray[np.float64],
    acceleration: NDArray[np.float64] | None,
    boundaries: NDArray[np.float64],
    beat_times: NDArray[np.float64],
    rate: float,
    oversample: int = 4,
    margin: float = 1e-6,
    blend: float = 0.25,
    max_iterations: int = 100,
    fail_fast: bool = False,
) -> Scaled: ...
def blend_within(
    t: NDArray[np.float64],
    t0: float,
    d: float,
    a: list[NDArray[np.float64]],
    b: list[NDArray[np.float64]],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    velocity: NDArray[np.float64],
    acceleration: NDArray[np.float64] | None = None,
) -> bool: ...
def warp_evaluate(
    beat_times: NDArray[np.float64], tau: NDArray[np.float64], nu: int = 0
) -> NDArray[np.float64]: ...

@final
class TimeWarp:
    """The C2 time warp through beat times (see :class:`retempo.BeatGrid`)."""

    def __new__(cls, beat_times: NDArray[np.float64]) -> TimeWarp: ...
    def evaluate(self, tau: NDArray[np.float64], nu: int = 0) -> NDArray[np.float64]: ...
    def inverse(self, u: NDArray[np.float64]) -> NDArray[np.float64]: ...
