//! Numerical kernels of retempo.
//!
//! Everything here is plain Rust on slices (row-major `(rows, channels)`), with
//! no Python in sight; `retempo-py` wraps it as `retempo._core`. Equation
//! numbers refer to Shiratori et al., "Temporal Scaling of Upper Body Motion for
//! Sound Feedback System of a Dancing Humanoid Robot".

mod banded;
pub mod blend;
pub mod error;
pub mod fit;
pub mod limits;
pub mod mocap;
pub mod par;
pub mod pool;
pub mod scale;
mod simd;
pub mod spline;
pub mod warp;

pub use blend::quintic_alpha;
pub use error::{CoreError, Result};
pub use fit::{fit, fit_hierarchy, fit_values, Samples};
pub use limits::{LimitKind, Limits, Violation};
pub use scale::{scale, Curve, Options, Scaled, Status};
pub use spline::{basis, evaluate, refine, segment_energy, Grid};
pub use warp::TimeWarp;
