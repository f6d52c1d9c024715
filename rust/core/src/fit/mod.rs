//! Weighted least-squares fits of uniform cubic B-splines (Eq. 6, 7) with exact
//! zero-velocity constraints (the velocity rows of Eq. 10-12), and the
//! hierarchical decomposition of Sec. II-A.

use crate::banded::{Band, Cholesky, W};
use crate::error::{check_finite, check_len, invalid, CoreError, Result};
use crate::pool;
use crate::spline::{
    basis, domain_error, eval_par, madd, refine_into, refine_op, Chunk, Grid, Mode, Refined, CHUNK,
    DOMAIN_SLACK,
};

mod envelope;
mod hierarchy;
mod normal;
mod projector;

use envelope::*;
use hierarchy::*;
use normal::*;
use projector::*;

/// Pivots this far below their diagonal mean the normal matrix is singular to
/// working precision (knot intervals without enough samples).
const RANK_TOL: f64 = 1e-11;
/// Weight of the smoothness prior that makes such fits well defined, relative
/// to the mean diagonal of the normal matrix; small enough to leave the data
/// term untouched wherever the data determine the curve.
const SMOOTHING: f64 = 1e-6;
/// Relative pivot below which a level is solved from its own residual as in
/// the sequential definition: round-off in the restricted normal equations
/// would be amplified by up to the inverse of this.
const ILL_CONDITIONED: f64 = 1e-4;
/// A Schur-complement pivot this small against its diagonal entry belongs to a
/// constraint that depends on those before it (a sine of the angle to their
/// span of 3e-7), which round-off alone brings down to about 1e-16.
const PIVOT_TOL: f64 = 1e-13;
/// Smallest relative pivot of `C C'` trusted without orthonormalising whole
/// chains of overlapping constraints (a sine of 1e-3 to the span before).
const WELL_POSED: f64 = 1e-6;
/// A velocity row this close (relative) to the span of its neighbours adds no
/// constraint of its own (e.g. a fourth zero in a quadratic piece).
const DEPENDENT_TOL: f64 = 1e-9;

/// Samples of a fit, validated once and shared by every layer.
#[derive(Debug, Clone, Copy)]
pub struct Samples<'a> {
    pub u: &'a [f64],
    pub y: &'a [f64],
    pub channels: usize,
    pub weights: Option<&'a [f64]>,
    pub zero_velocity_at: &'a [f64],
    /// Parameters where layer 0 must pass exactly through `pin_values` and
    /// every finer layer through zero (with [`Samples::with_pins`]), so the
    /// coarsest layer alone carries the keyposes (Insight 2).
    pub pin_at: &'a [f64],
    /// `(pin_at.len(), channels)` row-major postures.
    pub pin_values: &'a [f64],
    /// Per pin, the layer that carries it (empty: all layer 0): the sum of
    /// layers `0..=level` passes through the posture with zero velocity, and
    /// the finer layers vanish there with zero velocity. Layers 0 and 1 can
    /// carry pins two of their knot spacings apart; finer layers, closer
    /// ones (see [`Samples::with_pin_levels`]).
    pub pin_levels: &'a [u32],
    /// Parameters where every layer but layer 0 must vanish (layer 0 free).
    pub vanish_at: &'a [f64],
    /// Whether `y` still has to be proven finite: see [`Samples::deferred`].
    y_unchecked: bool,
}

impl<'a> Samples<'a> {
    pub fn new(
        u: &'a [f64],
        y: &'a [f64],
        channels: usize,
        weights: Option<&'a [f64]>,
        zero_velocity_at: &'a [f64],
    ) -> Result<Self> {
        let s = Self::deferred(u, y, channels, weights, zero_velocity_at)?;
        if let Some(k) = first_non_finite(y) {
            return Err(s.non_finite_y(k));
        }
        Ok(Self {
            y_unchecked: false,
            ..s
        })
    }

    /// [`Samples::new`] without the pass over `y` that proves it finite: the
    /// fits check their results instead (a NaN or infinity in `y` reaches
    /// every coefficient after it, since each sample adds `b y` with `b`
    /// finite, even a zero weight) and only then look for the culprit.
    pub fn deferred(
        u: &'a [f64],
        y: &'a [f64],
        channels: usize,
        weights: Option<&'a [f64]>,
        zero_velocity_at: &'a [f64],
    ) -> Result<Self> {
        if u.is_empty() {
            return Err(invalid("u", "must contain at least one sample"));
        }
        if channels == 0 {
            return Err(invalid("y", "must have at least one channel"));
        }
        check_finite("u", u)?;
        check_len("y", y.len(), u.len() * channels)?;
        if let Some(w) = weights {
            check_len("weights", w.len(), u.len())?;
            check_finite("weights", w)?;
            if let Some(index) = w.iter().position(|&v| v < 0.0) {
                return Err(CoreError::Negative {
                    arg: "weights",
                    index,
                    value: w[index],
                });
            }
            if !w.iter().any(|&v| v > 0.0) {
                return Err(invalid("weights", "all weights are zero"));
            }
        }
        check_finite("zero_velocity_at", zero_velocity_at)?;
        Ok(Self {
            u,
            y,
            channels,
            weights,
            zero_velocity_at,
            pin_at: &[],
            pin_values: &[],
            pin_levels: &[],
            vanish_at: &[],
            y_unchecked: true,
        })
    }

    fn non_finite_y(&self, k: usize) -> CoreError {
        CoreError::NotFiniteAt {
            arg: "y",
            row: k / self.channels,
            col: k % self.channels,
            value: self.y[k],
        }
    }

    /// For deferred samples, the error of a fit of `values` (`s.y` or a
    /// residual of it) whose result `fitted` is not finite.
    fn check_fitted(&self, values: &[f64], fitted: &[f64]) -> Result<()> {
        self.check_finite_fit(values, || first_non_finite(fitted).is_none())
    }

    /// [`Samples::check_fitted`] with the finiteness of the fit told by `finite`.
    fn check_finite_fit(&self, values: &[f64], finite: impl FnOnce() -> bool) -> Result<()> {
        if !self.y_unchecked || finite() {
            return Ok(());
        }
        match first_non_finite(values) {
            Some(k) => Err(self.non_finite_y(k)),
            None => Err(invalid(
                "y",
                "values too large: the fit overflows to infinity",
            )),
        }
    }

    /// The same samples with exact value constraints: layer 0 equals
    /// `pin_values` (`(pin_at.len(), channels)`) at `pin_at`, finer layers 0.
    pub fn with_pins(mut self, pin_at: &'a [f64], pin_values: &'a [f64]) -> Result<Self> {
        check_finite("pin_at", pin_at)?;
        check_len("pin_values", pin_values.len(), pin_at.len() * self.channels)?;
        if let Some(k) = first_non_finite(pin_values) {
            return Err(CoreError::NotFinite {
                arg: "pin_values",
                index: k / self.channels,
                value: pin_values[k],
            });
        }
        self.pin_at = pin_at;
        self.pin_values = pin_values;
        Ok(self)
    }

    /// The same pins carried by the given layers (one per pin): a keypose too
    /// close to the pins of the coarser layers is pinned in a finer one.
    pub fn with_pin_levels(mut self, pin_levels: &'a [u32]) -> Result<Self> {
        check_len("pin_levels", pin_levels.len(), self.pin_at.len())?;
        self.pin_levels = pin_levels;
        Ok(self)
    }

    /// The layer that carries pin `k`.
    fn pin_level(&self, k: usize) -> usize {
        self.pin_levels.get(k).map_or(0, |&l| l as usize)
    }

    /// The value targets of level `level`'s constraints, `(2 n_pins, channels)`:
    /// the pins' value rows first, then their velocity rows. A pin carried
    /// by this level takes the posture less `coarser` (the sum of the coarser
    /// layers on this level's grid, when `level > 0`) and the opposite of its
    /// velocity; every other target is zero.
    fn level_targets(&self, grid: &Grid, level: usize, coarser: &[f64]) -> Result<Vec<f64>> {
        let (n, ch) = (self.pin_at.len(), self.channels);
        let mut out = vec![0.0; 2 * n * ch];
        let mine: Vec<usize> = (0..n).filter(|&k| self.pin_level(k) == level).collect();
        if mine.is_empty() {
            return Ok(out);
        }
        let at: Vec<f64> = mine.iter().map(|&k| self.pin_at[k]).collect();
        let (mut q, mut v) = (vec![0.0; at.len() * ch], vec![0.0; at.len() * ch]);
        if level > 0 {
            crate::spline::evaluate(grid, coarser, ch, &at, 0, &mut q)?;
            crate::spline::evaluate(grid, coarser, ch, &at, 1, &mut v)?;
        }
        for (r, &k) in mine.iter().enumerate() {
            for c in 0..ch {
                out[k * ch + c] = self.pin_values[k * ch + c] - q[r * ch + c];
                out[(n + k) * ch + c] = -v[r * ch + c];
            }
        }
        Ok(out)
    }

    /// The same samples where every layer but layer 0 vanishes at `vanish_at`.
    pub fn with_vanishing(mut self, vanish_at: &'a [f64]) -> Result<Self> {
        check_finite("vanish_at", vanish_at)?;
        self.vanish_at = vanish_at;
        Ok(self)
    }

    fn constrained(&self) -> bool {
        !(self.zero_velocity_at.is_empty() && self.pin_at.is_empty() && self.vanish_at.is_empty())
    }
}

/// Fits one spline on `grid` to `values` (shape `(m, channels)`, usually `s.y`
/// or a residual of it). Returns coefficients `(n + 3, channels)`.
pub fn fit_values(grid: &Grid, s: &Samples, values: &[f64]) -> Result<Vec<f64>> {
    let ch = s.channels;
    check_len("values", values.len(), s.u.len() * ch)?;
    let at = Locator::new(grid, 0);
    let normal = normal_matrix(at, s, false).map_err(|k| domain_error(grid, "u", k, s.u[k]))?;
    let mut rhs = vec![0.0; grid.n_coefficients() * ch];
    accumulate_rhs(at, s.u, values, s.weights, ch, 0, ch, ch, &mut rhs);
    let sites = sorted_sites(grid, s);
    let determined = schoenberg_whitney(&sites, 1.0, grid.n_coefficients());
    let chol = factor_level(normal, determined)?;
    chol.solve_in_place(&mut rhs, ch);
    if let Some(pj) = Projector::new(grid, &chol, s, 0)? {
        let values = s.level_targets(grid, 0, &[])?;
        pj.apply(&mut rhs, ch, Some(Targets::all(s, &values)));
    }
    s.check_fitted(values, &rhs)?;
    Ok(rhs)
}

/// Weighted least-squares fit of one spline on `grid` (Eq. 6), with the
/// velocity exactly zero at every parameter in `s.zero_velocity_at`.
pub fn fit(grid: &Grid, s: &Samples) -> Result<Vec<f64>> {
    fit_values(grid, s, s.y)
}

/// The hierarchical decomposition of Sec. II-A: layer `k` lives on the grid
/// with spacing `grid.spacing / 2^k` and is fitted to the residual of layers
/// `0..k`. Returns the coefficients of each layer and leaves the final
/// residual `y - sum_k f_k(u)` in `residual` when given.
pub fn fit_hierarchy(
    grid: &Grid,
    levels: usize,
    s: &Samples,
    residual: Option<&mut Vec<f64>>,
) -> Result<Vec<Vec<f64>>> {
    match residual {
        Some(r) => {
            r.clear();
            r.resize(s.u.len() * s.channels, 0.0);
            fit_hierarchy_into(grid, levels, s, Some(r))
        }
        None => fit_hierarchy_into(grid, levels, s, None),
    }
}

/// [`fit_hierarchy`] writing the residual into a caller-supplied `(m, channels)`
/// buffer (every element is overwritten).
///
/// The spline spaces are nested (shared origin, halving spacing), so the
/// right-hand side of level `k`, `B_k' W (y - f_<k(u))`, equals `P_k - N_k F_k`
/// with `F_k` the coarser layers refined exactly onto grid `k`, `P_k = S' P_k+1`
/// and `N_k = S' N_k+1 S`. One pass over the samples builds `N` and `P` on the
/// finest grid and one more computes the residual, whatever the level count.
pub fn fit_hierarchy_into(
    grid: &Grid,
    levels: usize,
    s: &Samples,
    residual: Option<&mut [f64]>,
) -> Result<Vec<Vec<f64>>> {
    crate::par::enter();
    rayon::scope(|_| hierarchy_on_worker(grid, levels, s, residual))
}

#[cfg(test)]
mod tests;
