//! Uniform cubic B-splines on knots `origin + k * spacing` (Eq. 1-5).
//!
//! A spline with `n` intervals has `n + 3` coefficients `Q_-1 .. Q_n+1`, stored
//! row-major as `(n + 3, channels)`, and is defined on `[origin, origin + n * spacing]`.
//! Coefficient row `j` holds `Q_(j-1)`, whose basis function is supported on the
//! open knot interval `(j - 3, j + 1)` (in units of `spacing` from `origin`).

use crate::error::{check_finite, check_len, invalid, CoreError, Result};

mod eval;
mod refine;

pub use eval::*;
pub use refine::*;

/// Knot grid of a uniform spline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    /// Parameter of the first knot of the domain.
    pub origin: f64,
    /// Distance between knots (> 0).
    pub spacing: f64,
    /// Number of knot intervals in the domain (>= 1).
    pub n_intervals: usize,
}

impl Grid {
    pub fn new(origin: f64, spacing: f64, n_intervals: usize) -> Result<Self> {
        if !origin.is_finite() {
            return Err(invalid("origin", format!("must be finite, got {origin}")));
        }
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(invalid("spacing", format!("must be > 0, got {spacing}")));
        }
        if n_intervals == 0 {
            return Err(invalid("n_intervals", "must be >= 1"));
        }
        let hi = origin + n_intervals as f64 * spacing;
        if !hi.is_finite() {
            return Err(invalid("n_intervals", "domain end overflows"));
        }
        Ok(Self {
            origin,
            spacing,
            n_intervals,
        })
    }

    /// Number of coefficients, `n + 3`.
    pub fn n_coefficients(&self) -> usize {
        self.n_intervals + 3
    }

    pub fn domain(&self) -> (f64, f64) {
        (
            self.origin,
            self.origin + self.n_intervals as f64 * self.spacing,
        )
    }

    /// The grid with half the spacing over the same domain.
    pub fn refined(&self) -> Self {
        Self {
            origin: self.origin,
            spacing: self.spacing * 0.5,
            n_intervals: self.n_intervals * 2,
        }
    }

    /// How many halvings of `self` give `fine` (`Some(0)` for `self` itself),
    /// or `None` when `fine` is not a dyadic refinement of it.
    pub fn refinements_to(&self, fine: &Grid) -> Option<u32> {
        let mut g = *self;
        for m in 0..=52 {
            if g == *fine {
                return Some(m);
            }
            if g.spacing <= fine.spacing {
                return None;
            }
            g = g.refined();
        }
        None
    }

    /// Knot interval index and local parameter `t` in [0, 1] of `u`, or an
    /// error naming `arg[index]` when `u` is outside the domain. A sliver of
    /// round-off beyond either end is accepted as the end itself.
    #[inline]
    pub fn locate(&self, arg: &'static str, index: usize, u: f64) -> Result<(usize, f64)> {
        let x = (u - self.origin) / self.spacing;
        let n = self.n_intervals as f64;
        // NaN fails both comparisons and lands here too.
        if !(x >= -DOMAIN_SLACK && x <= n + DOMAIN_SLACK) {
            let (lo, hi) = self.domain();
            if !u.is_finite() {
                return Err(CoreError::NotFinite {
                    arg,
                    index,
                    value: u,
                });
            }
            return Err(CoreError::OutOfDomain {
                arg,
                index,
                value: u,
                lo,
                hi,
            });
        }
        let x = x.clamp(0.0, n);
        let i = (x.floor() as usize).min(self.n_intervals - 1);
        Ok((i, x - i as f64))
    }
}

/// Relative slack (in knot intervals) accepted at the domain ends.
pub(crate) const DOMAIN_SLACK: f64 = 1e-9;

/// The four basis functions `B_0..B_3` of Eq. 2-5 at local parameter `t`, or
/// their `nu`-th derivative with respect to `t` (nu in 0..=3; higher is zero).
#[inline]
pub fn basis(t: f64, nu: u32) -> [f64; 4] {
    let s = 1.0 - t;
    match nu {
        0 => basis6(t).map(|v| v * (1.0 / 6.0)),
        1 => [
            -0.5 * s * s,
            1.5 * t * t - 2.0 * t,
            -1.5 * t * t + t + 0.5,
            0.5 * t * t,
        ],
        2 => [s, 3.0 * t - 2.0, -3.0 * t + 1.0, t],
        3 => [-1.0, 3.0, -3.0, 1.0],
        _ => [0.0; 4],
    }
}

/// Six times the basis values: small integer coefficients, so the hot loops
/// fold the 1/6 into a weight they multiply by anyway.
#[inline(always)]
pub(crate) fn basis6(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    let t2 = t * t;
    let t3 = t2 * t;
    [
        s * s * s,
        3.0 * t3 - 6.0 * t2 + 4.0,
        -3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0,
        t3,
    ]
}

/// `a * b + c`, fused where the running clone has FMA (`mul_add` without the
/// instruction would be a slow libm call).
#[inline(always)]
pub(crate) fn madd(fma: bool, a: f64, b: f64, c: f64) -> f64 {
    if fma {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// Interval and local parameter of `x` (in knot units, within the slack of
/// `[0, n]`; the slack clamps onto the ends, the last interval is closed).
/// The interval is returned as a float so that loops placing many samples
/// vectorise.
#[inline(always)]
pub(crate) fn cell(x: f64, n: f64) -> (f64, f64) {
    let x = x.max(0.0).min(n);
    let i = x.floor().min(n - 1.0);
    (i, x - i)
}

/// The error for `u[index]` outside the domain of `grid`.
pub(crate) fn domain_error(grid: &Grid, arg: &'static str, index: usize, u: f64) -> CoreError {
    match grid.locate(arg, index, u) {
        Err(e) => e,
        // Only reachable when x sits on the slack boundary and the two ways of
        // scaling round differently.
        Ok(_) => {
            let (lo, hi) = grid.domain();
            CoreError::OutOfDomain {
                arg,
                index,
                value: u,
                lo,
                hi,
            }
        }
    }
}

#[cfg(test)]
mod tests;
