//! Weighted least-squares fits of uniform cubic B-splines (Eq. 6, 7) with exact
//! zero-velocity constraints (the velocity rows of Eq. 10-12), and the
//! hierarchical decomposition of Sec. II-A.

use crate::banded::{Band, Cholesky, W};
use crate::bspline::{
    basis, domain_error, eval_par, madd, refine_into, refine_op, Chunk, Grid, Mode, Refined, CHUNK,
    DOMAIN_SLACK,
};
use crate::error::{check_finite, check_len, invalid, CoreError, Result};
use crate::pool;
use multiversion::multiversion;
use multiversion::target::target_cfg_f;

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
            crate::bspline::evaluate(grid, coarser, ch, &at, 0, &mut q)?;
            crate::bspline::evaluate(grid, coarser, ch, &at, 1, &mut v)?;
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

/// Index of the first NaN or infinity; blocks are screened with a branch-free
/// reduction (vectorised) and only a bad block is searched.
fn first_non_finite(v: &[f64]) -> Option<usize> {
    const BLOCK: usize = 512;
    for (b, chunk) in v.chunks(BLOCK).enumerate() {
        if chunk.iter().fold(false, |bad, x| bad | !x.is_finite()) {
            return chunk
                .iter()
                .position(|x| !x.is_finite())
                .map(|p| b * BLOCK + p);
        }
    }
    None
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

/// Where the samples sit on a grid and which of them to check.
#[derive(Clone, Copy)]
struct Locator {
    origin: f64,
    /// `2^level / spacing` of the grid the samples are placed on.
    inv: f64,
    n: usize,
    /// Accepted range of `x`: the domain of the coarsest grid plus its slack.
    lo: f64,
    hi: f64,
}

impl Locator {
    /// Samples on `grid` refined `level` times.
    fn new(grid: &Grid, level: u32) -> Self {
        let scale = (1u64 << level) as f64;
        let n = grid.n_intervals << level;
        Self {
            origin: grid.origin,
            inv: scale / grid.spacing,
            n,
            lo: -DOMAIN_SLACK * scale,
            hi: n as f64 + DOMAIN_SLACK * scale,
        }
    }
}

/// Adds `sum_i w_i b6(x_i) b6(x_i)'` (36 N) to `band`. Returns the index of
/// the first sample outside the domain; zero-weight samples are exempt from
/// the check unless `check_all` (they add exact zeros).
///
/// As in [`accumulate_rhs`], a chunk of samples is placed in one vectorised
/// loop, and each run of samples in one knot interval sums its ten products
/// in registers before they are added to the band.
#[multiversion(targets("x86_64+avx2+fma"))]
fn normal_kernel(
    at: Locator,
    u: &[f64],
    weights: Option<&[f64]>,
    check_all: bool,
    band: &mut [f64],
) -> Option<usize> {
    let nf = at.n as f64;
    let outside = |k: usize| {
        let w = weights.map_or(1.0, |w| w[k]);
        let x = (u[k] - at.origin) * at.inv;
        !(x >= at.lo && x <= at.hi) && (check_all || w != 0.0)
    };
    let mut chunk = Chunk::new();
    let mut ws = [1.0; CHUNK];
    for (n_chunk, us) in u.chunks(CHUNK).enumerate() {
        let k0 = n_chunk * CHUNK;
        if let Some(w) = weights {
            ws[..us.len()].copy_from_slice(&w[k0..k0 + us.len()]);
        }
        if !chunk.place(us, at.origin, at.inv, nf, (at.lo, at.hi), 0, 1.0) {
            if let Some(k) = (k0..k0 + us.len()).find(|&k| outside(k)) {
                return Some(k);
            }
        }
        for (q, e, i) in chunk.runs(us.len()) {
            let mut acc = [0.0; 10];
            for (t, &w) in ws.iter().enumerate().take(e).skip(q) {
                let b = [chunk.b[0][t], chunk.b[1][t], chunk.b[2][t], chunk.b[3][t]];
                let wb = b.map(|v| v * w);
                acc[0] += wb[0] * b[0];
                acc[1] += wb[1] * b[1];
                acc[2] += wb[1] * b[0];
                acc[3] += wb[2] * b[2];
                acc[4] += wb[2] * b[1];
                acc[5] += wb[2] * b[0];
                acc[6] += wb[3] * b[3];
                acc[7] += wb[3] * b[2];
                acc[8] += wb[3] * b[1];
                acc[9] += wb[3] * b[0];
            }
            // band[W * row + (row - col)] for rows i..i+4, columns i..=row.
            let nb = &mut band[W * i..W * i + 16];
            for (slot, a) in [0, 4, 5, 8, 9, 10, 12, 13, 14, 15].into_iter().zip(acc) {
                nb[slot] += a;
            }
        }
    }
    None
}

/// Normal matrix `B' W B` of the grid of `at` in one pass over `u`, or the
/// index of the first sample outside the domain.
fn normal_matrix(at: Locator, s: &Samples, check_all: bool) -> std::result::Result<Band, usize> {
    let n = at.n + 3;
    let mut band = vec![0.0; n * W];
    if let Some(k) = normal_kernel(at, s.u, s.weights, check_all, &mut band) {
        return Err(k);
    }
    band.iter_mut().for_each(|v| *v *= 1.0 / 36.0);
    Ok(Band { n, band })
}

/// Adds `B' W y` to `rhs` for columns `c0..c0 + cw` of `y` (row stride
/// `stride`), with `rhs` of row width `width >= cw`. Parameters must have
/// been checked by [`normal_kernel`].
#[multiversion(targets("x86_64+avx2+fma"))]
#[allow(clippy::too_many_arguments)]
fn accumulate_rhs(
    at: Locator,
    u: &[f64],
    y: &[f64],
    weights: Option<&[f64]>,
    stride: usize,
    c0: usize,
    cw: usize,
    width: usize,
    rhs: &mut [f64],
) {
    let fma = target_cfg_f!(target_feature = "fma");
    // Per chunk of samples their cells and weighted bases (one array per basis
    // function, so the loop vectorises over samples), then per run of samples
    // in one knot interval and block of channels the four rhs rows stay in
    // registers (same summation order as sample by sample). A zero-weight
    // sample adds exact zeros, or NaN for a non-finite y, which the deferred
    // finiteness check relies on.
    let nf = at.n as f64;
    let mut chunk = Chunk::new();
    for (n_chunk, us) in u.chunks(CHUNK).enumerate() {
        let k0 = n_chunk * CHUNK;
        // `normal_kernel` rejects parameters outside the domain; here they
        // are clamped onto it, so this pass may run before or beside that.
        chunk.place(us, at.origin, at.inv, nf, (0.0, nf), 0, 1.0 / 6.0);
        if let Some(w) = weights {
            for (q, &wk) in w[k0..k0 + us.len()].iter().enumerate() {
                for r in 0..4 {
                    chunk.b[r][q] *= wk;
                }
            }
        }
        for (q, e, i) in chunk.runs(us.len()) {
            let run = Run {
                wbs: chunk.run(q, e),
                k: k0 + q,
                y,
                stride,
                c0,
            };
            let o = &mut rhs[i * width..(i + 4) * width];
            let mut j = 0;
            while j + 8 <= cw {
                run.add::<8>(fma, j, width, o);
                j += 8;
            }
            while j + 4 <= cw {
                run.add::<4>(fma, j, width, o);
                j += 4;
            }
            while j + 2 <= cw {
                run.add::<2>(fma, j, width, o);
                j += 2;
            }
            if j < cw {
                run.add::<1>(fma, j, width, o);
            }
        }
    }
}

/// Consecutive samples `k..k + len` sharing a knot interval, with their
/// weighted bases.
struct Run<'a> {
    wbs: [&'a [f64]; 4],
    k: usize,
    y: &'a [f64],
    stride: usize,
    c0: usize,
}

impl Run<'_> {
    /// Adds the run's contribution to lanes `j..j + L` of the four rows `o`.
    #[inline(always)]
    fn add<const L: usize>(&self, fma: bool, j: usize, width: usize, o: &mut [f64]) {
        let get = |o: &[f64], r: usize| -> [f64; L] {
            o[r * width + j..r * width + j + L]
                .try_into()
                .expect("L lanes")
        };
        let mut acc = [get(o, 0), get(o, 1), get(o, 2), get(o, 3)];
        for s in 0..self.wbs[0].len() {
            let wb = [
                self.wbs[0][s],
                self.wbs[1][s],
                self.wbs[2][s],
                self.wbs[3][s],
            ];
            let base = (self.k + s) * self.stride + self.c0 + j;
            let yv: &[f64; L] = self.y[base..base + L].try_into().expect("L lanes");
            for r in 0..4 {
                for l in 0..L {
                    acc[r][l] = madd(fma, wb[r], yv[l], acc[r][l]);
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            o[r * width + j..r * width + j + L].copy_from_slice(a);
        }
    }
}

/// Adds `B' W (y - f_0(u) - f_1(u) - ...)` to `rhs` for columns `c0..c0 + cw`
/// (row width `width`), `f_j` the layers so far (same width, layer `j` on
/// `grids[j]`). The rare path for levels the samples do not determine: the
/// residual is formed layer by layer and summed like a single fit to it, as
/// in the sequential definition.
#[allow(clippy::too_many_arguments)]
fn residual_rhs(
    at: Locator,
    s: &Samples,
    grids: &[Grid],
    layers: &[Vec<f64>],
    c0: usize,
    cw: usize,
    width: usize,
    rhs: &mut [f64],
) -> Result<()> {
    let m = s.u.len();
    let mut r = vec![0.0; m * width];
    for (row, y) in r.chunks_exact_mut(width).zip(s.y.chunks_exact(s.channels)) {
        row[..cw].copy_from_slice(&y[c0..c0 + cw]);
    }
    let mut v = vec![0.0; m * width];
    for (g, c) in grids.iter().zip(layers) {
        let slack = DOMAIN_SLACK * (g.n_intervals / grids[0].n_intervals) as f64;
        eval_par(g, 0, c, width, s.u, Mode::Set, slack, &mut v, 1)?;
        r.iter_mut().zip(&v).for_each(|(a, b)| *a -= b);
    }
    accumulate_rhs(at, s.u, &r, s.weights, width, 0, cw, width, rhs);
    Ok(())
}

/// `S' fine`: the right-hand side of the coarse grid from that of the grid
/// with half the spacing (`S` is the refinement matrix of [`refine_raw`]).
#[multiversion(targets("x86_64+avx2+fma"))]
fn restrict_rhs(fine: &[f64], n_coarse_intervals: usize, ch: usize, out: &mut [f64]) {
    let nc = n_coarse_intervals + 3;
    let nf = 2 * n_coarse_intervals + 3;
    for (i, row) in out[..nc * ch].chunks_exact_mut(ch).enumerate() {
        // coarse i = 1/8 f(2i-3) + 1/2 f(2i-2) + 3/4 f(2i-1) + 1/2 f(2i) + 1/8 f(2i+1)
        if (2..nc - 2).contains(&i) {
            // All five taps inside: one pass, one store per value.
            let f = &fine[(2 * i - 3) * ch..(2 * i + 2) * ch];
            for (j, o) in row.iter_mut().enumerate() {
                let tap = |t: usize| f[t * ch + j];
                *o = 0.125 * (tap(0) + tap(4)) + 0.5 * (tap(1) + tap(3)) + 0.75 * tap(2);
            }
            continue;
        }
        row.fill(0.0);
        for (d, &w) in TAPS.iter().enumerate() {
            let r = 2 * i + d;
            if r < 3 || r - 3 >= nf {
                continue;
            }
            let src = &fine[(r - 3) * ch..(r - 2) * ch];
            for (o, &v) in row.iter_mut().zip(src) {
                *o += w * v;
            }
        }
    }
}

/// Taps of the refinement matrix `S` ([`restrict_rhs`]).
const TAPS: [f64; 5] = [0.125, 0.5, 0.75, 0.5, 0.125];

/// `S' N S`: the normal matrix of the coarse grid from that of the grid with
/// half the spacing (nested spaces, so this is exact; [`restrict_rhs`] has the
/// same `S`). Far cheaper than another pass over the samples.
///
/// Coarse row `I` needs fine rows `2I-3+t` (`t` in 0..5), which reach fine
/// columns `2I-6 .. 2I+4`: their tap-weighted sum `r` (11 columns), then
/// `N_c[I][I-d] = sum_v TAPS[v] r[3 - 2d + v]`. In fixed-size arrays the
/// compiler unrolls both steps.
fn restrict_normal(fine: &Band, n_coarse_intervals: usize) -> Band {
    let nc = n_coarse_intervals + 3;
    let nf = fine.n;
    debug_assert_eq!(nf, 2 * n_coarse_intervals + 3);
    let f = &fine.band;
    // N[a][c], zero outside the matrix and the band.
    let at = |a: isize, c: isize| -> f64 {
        let (r, g) = (a.max(c), (a - c).unsigned_abs());
        if a < 0 || c < 0 || r >= nf as isize || g >= W {
            0.0
        } else {
            f[W * r as usize + g]
        }
    };
    let mut band = vec![0.0; nc * W];
    for (i, out) in band.chunks_exact_mut(W).enumerate() {
        let base = 2 * i as isize - 3;
        let mut r = [0.0; 11];
        if base >= 3 && base + 7 < nf as isize {
            // Row a of N as its seven band entries, columns a-3 ..= a+3.
            let b = base as usize;
            for (t, &w) in TAPS.iter().enumerate() {
                let a = b + t;
                let lower: &[f64; W] = f[W * a..W * a + W].try_into().expect("W");
                for e in 0..W {
                    r[t + e] += w * lower[W - 1 - e];
                }
                for e in 1..W {
                    r[t + 3 + e] += w * f[W * (a + e) + e];
                }
            }
        } else {
            for (t, &w) in TAPS.iter().enumerate() {
                for (e, re) in r[t..t + 7].iter_mut().enumerate() {
                    *re += w * at(base + t as isize, base + (t + e) as isize - 3);
                }
            }
        }
        for (d, o) in out.iter_mut().enumerate().take(i + 1) {
            *o = TAPS
                .iter()
                .enumerate()
                .filter(|&(v, _)| v + 3 >= 2 * d)
                .map(|(v, &w)| w * r[v + 3 - 2 * d])
                .sum();
        }
    }
    Band { n: nc, band }
}

/// Factors one level's normal matrix, adding the smoothing prior when the
/// data leave coefficients undetermined (or the factorisation finds them so).
fn factor_level(normal: Band, determined: bool) -> Result<Cholesky> {
    factor_level_flag(normal, determined).map(|(c, _)| c)
}

/// [`factor_level`], also telling whether the smoothing prior was needed.
fn factor_level_flag(mut normal: Band, determined: bool) -> Result<(Cholesky, bool)> {
    let n = normal.n;
    match Cholesky::factor(&normal, if determined { RANK_TOL } else { f64::INFINITY }) {
        Some(c) => Ok((c, false)),
        None => {
            let mean_diag = (0..n).map(|j| normal.diag(j)).sum::<f64>() / n as f64;
            normal.add_smoothing(SMOOTHING * mean_diag);
            Cholesky::factor(&normal, 0.0)
                .map(|c| (c, true))
                .ok_or_else(|| invalid("u", "normal equations are singular"))
        }
    }
}

/// Knot-unit sites `(u - origin) / spacing` of the samples with positive
/// weight, sorted (the check below needs order; sorting happens once).
fn sorted_sites(grid: &Grid, s: &Samples) -> Vec<f64> {
    let mut x: Vec<f64> = match s.weights {
        None => {
            s.u.iter()
                .map(|&u| (u - grid.origin) / grid.spacing)
                .collect()
        }
        Some(w) => {
            s.u.iter()
                .zip(w)
                .filter(|&(_, &w)| w > 0.0)
                .map(|(&u, _)| (u - grid.origin) / grid.spacing)
                .collect()
        }
    };
    if !x.windows(2).all(|p| p[0] <= p[1]) {
        x.sort_by(f64::total_cmp);
    }
    x
}

/// Whether the samples determine every coefficient: by the Schoenberg-Whitney
/// theorem, iff distinct sites `x_0 < x_1 < ...` can be matched in order to the
/// coefficients with each site inside its basis function's open support
/// `(j - 3, j + 1)` (in knot units). Sites closer than round-off count once.
///
/// `sites` are sorted knot-unit sites of the coarsest grid; the grid checked
/// has `scale` times finer knots (a power of two, so scaling is exact).
fn schoenberg_whitney(sites: &[f64], scale: f64, n_coefficients: usize) -> bool {
    let x = sites;
    let mut p = 0;
    let mut last = f64::NEG_INFINITY;
    for j in 0..n_coefficients {
        let (lo, hi) = (j as f64 - 3.0, j as f64 + 1.0);
        while p < x.len() && (x[p] * scale <= lo || x[p] * scale - last < 1e-9) {
            p += 1;
        }
        if p == x.len() || x[p] * scale >= hi {
            return false;
        }
        last = x[p] * scale;
        p += 1;
    }
    true
}

/// Targets of the value constraints for a block of channels.
#[derive(Clone, Copy)]
struct Targets<'a> {
    values: &'a [f64],
    channels: usize,
    c0: usize,
    cw: usize,
}

impl<'a> Targets<'a> {
    fn all(s: &Samples<'_>, values: &'a [f64]) -> Self {
        Self {
            values,
            channels: s.channels,
            c0: 0,
            cw: s.channels,
        }
    }
}

/// How an orthonormal constraint row mixes the value constraints: (index, coefficient).
type Mix = Vec<(usize, f64)>;

/// A constraint: (parameter, first column, row, value-constraint index, priority).
type RawRow = (f64, usize, [f64; 4], Option<usize>, u8);

/// The equality constraints of one level (velocity rows of Eq. 11 at
/// `zero_velocity_at`, value rows at `pin_at`), prepared once and applied to
/// any block of channels: the exact equality-constrained least-squares
/// solution is the projection of `x = N^-1 b` onto `C x = d` in the metric of
/// `N`, through the Schur complement `S = C N^-1 C'`.
///
/// Rows closer than half a knot spacing are first replaced by an orthonormal
/// basis of their span (nearly coincident constraints would make `S`
/// ill-conditioned); `combine` records how each basis row mixes the value
/// constraints, to transform their targets the same way. `S` is formed as
/// `W' W` with `W = L^-1 C'` from the band factor `N = L L'`, whose columns
/// decay fast, so `S` and its factor keep the envelope of overlapping rows
/// and the work grows with the constraint count, not its cube.
struct Projector {
    rows: Vec<(usize, Vec<f64>)>,
    combine: Vec<Mix>,
    /// Per row: 0 posture (or vanishing), 1 pinned zero velocity, 2 other.
    priority: Vec<u8>,
    chol: Cholesky,
    /// `C N^-1 C'` and `C C'`, factored.
    factor: Envelope,
    euclid: Envelope,
}

impl Projector {
    fn new(grid: &Grid, chol: &Cholesky, s: &Samples, level: usize) -> Result<Option<Self>> {
        let vanish = if level > 0 { s.vanish_at } else { &[] };
        if s.zero_velocity_at.is_empty() && s.pin_at.is_empty() && vanish.is_empty() {
            return Ok(None);
        }
        // (parameter, first column, row, value-constraint index, priority).
        // Where the constraints outnumber the coefficients the later ones
        // give way: postures first, then the zero velocity of pinned keyposes.
        let mut raw: Vec<RawRow> = Vec::new();
        let n_pins = s.pin_at.len();
        for (k, &v) in s.pin_at.iter().enumerate() {
            let (i, t) = grid.locate("pin_at", k, v)?;
            if s.pin_level(k) <= level {
                raw.push((v, i, basis(t, 0), Some(k), 0));
            }
        }
        for (k, &v) in vanish.iter().enumerate() {
            let (i, t) = grid.locate("vanish_at", k, v)?;
            raw.push((v, i, basis(t, 0), None, 0));
        }
        // The pins by parameter: the zero velocity of one this level carries
        // or inherits targets the velocity row of the level's constraints.
        // One a finer layer carries gets no row here: that layer meets what
        // the coarser ones leave of its velocity, and a coarse layer asked
        // for the zero velocities of keyposes closer than it can carry can
        // only meet them with wild coefficients.
        let mut pins: Vec<(f64, usize)> = (0..n_pins).map(|k| (s.pin_at[k], k)).collect();
        pins.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (k, &v) in s.zero_velocity_at.iter().enumerate() {
            let (i, t) = grid.locate("zero_velocity_at", k, v)?;
            let pin = pins
                .binary_search_by(|p| p.0.total_cmp(&v))
                .ok()
                .map(|j| pins[j].1);
            if pin.is_some_and(|p| s.pin_level(p) > level) {
                continue;
            }
            raw.push((
                v,
                i,
                basis(t, 1).map(|b| b / grid.spacing),
                pin.map(|p| n_pins + p),
                if pin.is_some() { 1 } else { 2 },
            ));
        }
        raw.sort_by(|a, b| a.0.total_cmp(&b.0));
        // In order of position the factors stay banded. Which row of a
        // dependent set gives way matters only when that row is a posture or
        // a pinned keypose's zero velocity; then order by priority.
        let local = Self::build(grid, chol, &raw, false, false);
        if local.well_posed() && local.dropped_are(|p| p == 2) {
            return Ok(Some(local));
        }
        let ranked = Self::build(grid, chol, &raw, false, true);
        if ranked.well_posed() {
            return Ok(Some(ranked));
        }
        Ok(Some(Self::build(grid, chol, &raw, true, true)))
    }

    /// Whether the Euclidean factor is well conditioned and every row it
    /// dropped is implied by the others.
    fn well_posed(&self) -> bool {
        self.euclid.min_pivot > WELL_POSED && self.dropped_are_implied()
    }

    /// Whether every dropped row has a priority for which `ok` holds.
    fn dropped_are(&self, ok: impl Fn(u8) -> bool) -> bool {
        self.euclid
            .keep
            .iter()
            .zip(&self.priority)
            .all(|(&k, &p)| k || ok(p))
    }

    /// Rows closer than half a knot spacing can be nearly dependent (and
    /// make the Schur complement ill-conditioned), so they are
    /// orthonormalised together, in groups that stay local. Rows that still
    /// depend on each other through a chain of overlaps are only recognised
    /// reliably when every chain of overlapping rows is orthonormalised as
    /// one cluster (`chained`), which costs more.
    fn build(grid: &Grid, chol: &Cholesky, raw: &[RawRow], chained: bool, ranked: bool) -> Self {
        // (priority, first column, row) and the value mix of each row.
        let mut basis_rows: Vec<(u8, usize, Vec<f64>, Mix)> = Vec::with_capacity(raw.len());
        let near = 0.5 * grid.spacing;
        let mut k = 0;
        while k < raw.len() {
            let mut stop = k + 1;
            let mut end = raw[k].1 + 4;
            while stop < raw.len()
                && if chained {
                    raw[stop].1 < end
                } else {
                    raw[stop].0 - raw[stop - 1].0 < near
                }
            {
                end = end.max(raw[stop].1 + 4);
                stop += 1;
            }
            let group = &raw[k..stop];
            let start = group.iter().map(|r| r.1).min().expect("non-empty");
            let width = group.iter().map(|r| r.1 + 4).max().expect("non-empty") - start;
            // (row, mix, original norm, priority), orthogonalised against the
            // basis as it grows (modified Gram-Schmidt).
            let mut left: Vec<(Vec<f64>, Mix, f64, u8)> = group
                .iter()
                .map(|&(_, i, b, pin, priority)| {
                    let mut v = vec![0.0; width];
                    v[i - start..i - start + 4].copy_from_slice(&b);
                    let norm0 = v.iter().map(|a| a * a).sum::<f64>().sqrt();
                    (
                        v,
                        pin.map(|j| vec![(j, 1.0)]).unwrap_or_default(),
                        norm0,
                        priority,
                    )
                })
                .collect();
            let mut basis: Vec<(Vec<f64>, Mix)> = Vec::new();
            // Highest priority first and, within it, the row with most left
            // (column pivoting): a near-duplicate comes last and is then
            // recognised as dependent rather than amplifying round-off.
            while let Some((pick, _)) = left
                .iter()
                .enumerate()
                .map(|(n, r)| (n, (r.3, -norm(&r.0) / r.2)))
                .min_by(|a, b| a.1 .0.cmp(&b.1 .0).then(a.1 .1.total_cmp(&b.1 .1)))
            {
                let (mut v, mut mix, norm0, priority) = left.swap_remove(pick);
                // Twice is enough (Kahan-Parlett) for orthogonality to round-off.
                for (q, qmix) in &basis {
                    orthogonalise(&mut v, &mut mix, q, qmix);
                }
                let nv = norm(&v);
                if nv > DEPENDENT_TOL * norm0 {
                    v.iter_mut().for_each(|a| *a /= nv);
                    mix.iter_mut().for_each(|e| e.1 /= nv);
                    for r in &mut left {
                        orthogonalise(&mut r.0, &mut r.1, &v, &mix);
                    }
                    basis_rows.push((priority, start, v.clone(), mix.clone()));
                    basis.push((v, mix));
                }
            }
            k = stop;
        }
        // Rows close together are now orthonormal; rows further apart are
        // well conditioned, and the Schur factor drops whichever of them depend
        // on rows before them: `ranked` puts them in order of priority.
        if ranked {
            basis_rows.sort_by_key(|r| (r.0, r.1));
        } else {
            basis_rows.sort_by_key(|r| (r.1, r.0));
        }
        let priority: Vec<u8> = basis_rows.iter().map(|r| r.0).collect();
        let (rows, combine): (Vec<_>, Vec<_>) = basis_rows
            .into_iter()
            .map(|(_, start, v, mix)| ((start, v), mix))
            .unzip();
        // S = W' W with W = L^-1 C' (N = L L'); each column of W is local.
        let w: Vec<Vec<f64>> = rows
            .iter()
            .map(|(start, row)| chol.forward_column(*start, row))
            .collect();
        let spans: Vec<(usize, usize)> = rows
            .iter()
            .zip(&w)
            .map(|((start, _), col)| (*start, start + col.len()))
            .collect();
        // Which rows depend on earlier ones is decided in the Euclidean
        // metric; N^-1 would scale it by the data density.
        let own: Vec<Vec<f64>> = rows.iter().map(|r| r.1.clone()).collect();
        let own_spans: Vec<(usize, usize)> =
            rows.iter().map(|(st, r)| (*st, st + r.len())).collect();
        let euclid = Envelope::schur(&own, &own_spans, PIVOT_TOL, None);
        let factor = Envelope::schur(&w, &spans, 0.0, Some(&euclid.keep));
        Self {
            rows,
            combine,
            priority,
            chol: chol.clone(),
            factor,
            euclid,
        }
    }

    /// Whether every row the Euclidean factor dropped lies in the span of
    /// the kept rows (to 1e-10, after one refinement), so that enforcing
    /// the kept rows enforces it too.
    fn dropped_are_implied(&self) -> bool {
        let rows = &self.rows;
        let n = rows.iter().map(|(st, r)| st + r.len()).max().unwrap_or(0);
        let overlap = |a: &(usize, Vec<f64>), e: &[f64]| -> f64 {
            a.1.iter()
                .zip(&e[a.0..a.0 + a.1.len()])
                .map(|(x, y)| x * y)
                .sum()
        };
        let mut e = vec![0.0; n];
        let mut alpha = vec![0.0; rows.len()];
        self.euclid
            .keep
            .iter()
            .enumerate()
            .filter(|(_, &k)| !k)
            .all(|(d, _)| {
                e.fill(0.0);
                let (st, r) = &rows[d];
                e[*st..st + r.len()].copy_from_slice(r);
                let norm0 = norm(r);
                for _ in 0..2 {
                    for (a, row) in alpha.iter_mut().zip(rows) {
                        *a = overlap(row, &e);
                    }
                    self.euclid.solve_in_place(&mut alpha, 1);
                    for (&a, (st, row)) in alpha.iter().zip(rows) {
                        for (ev, &b) in e[*st..st + row.len()].iter_mut().zip(row) {
                            *ev -= a * b;
                        }
                    }
                }
                norm(&e) <= 1e-10 * norm0
            })
    }

    /// `C x - d` for the basis rows, `(p, width)`; `d` is zero without targets.
    fn residual(&self, x: &[f64], width: usize, targets: Option<Targets>, g: &mut [f64]) {
        apply_rows(&self.rows, x, width, g);
        if let Some(t) = targets {
            for (j, mix) in self.combine.iter().enumerate() {
                let gj = &mut g[j * width..j * width + t.cw];
                for &(raw, c) in mix {
                    let src = &t.values[raw * t.channels + t.c0..raw * t.channels + t.c0 + t.cw];
                    for (gv, &tv) in gj.iter_mut().zip(src) {
                        *gv -= c * tv;
                    }
                }
            }
        }
    }

    /// Enforces the constraints on `x` (`(n, width)`), exactly.
    fn apply(&self, x: &mut [f64], width: usize, targets: Option<Targets>) {
        let p = self.rows.len();
        let mut g = vec![0.0; p * width];
        let mut step = pool::take(x.len());
        // A second pass removes most of what round-off left of C x - d.
        for pass in 0..2 {
            self.residual(x, width, targets, &mut g);
            self.factor.solve_in_place(&mut g, width);
            // x -= N^-1 C' g, through the band factor.
            if pass > 0 {
                step.fill(0.0);
            }
            for ((start, row), gj) in self.rows.iter().zip(g.chunks_exact(width)) {
                for (r, &b) in row.iter().enumerate() {
                    let sr = &mut step[(start + r) * width..(start + r + 1) * width];
                    for (sv, &gv) in sr.iter_mut().zip(gj) {
                        *sv += b * gv;
                    }
                }
            }
            self.chol.solve_in_place(&mut step, width);
            for (xv, &sv) in x.iter_mut().zip(&step) {
                *xv -= sv;
            }
        }
        pool::give(step);
        // What is left comes from an ill-conditioned N (sparse data); the
        // Euclidean projection onto C x = d removes it exactly and, being as
        // small as that residual, leaves the least-squares optimum intact.
        // Rows close together make C C' ill-conditioned: refine once.
        for _ in 0..2 {
            self.residual(x, width, targets, &mut g);
            self.euclid.solve_in_place(&mut g, width);
            for ((start, row), gj) in self.rows.iter().zip(g.chunks_exact(width)) {
                for (r, &b) in row.iter().enumerate() {
                    let xr = &mut x[(start + r) * width..(start + r + 1) * width];
                    for (xv, &gv) in xr.iter_mut().zip(gj) {
                        *xv -= b * gv;
                    }
                }
            }
        }
    }
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

/// Removes from `v` (and its value mix) its component along the unit row `q`.
fn orthogonalise(v: &mut [f64], mix: &mut Mix, q: &[f64], qmix: &Mix) {
    let d: f64 = q.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
    for (vv, qq) in v.iter_mut().zip(q) {
        *vv -= d * qq;
    }
    for &(j, c) in qmix {
        match mix.iter_mut().find(|e| e.0 == j) {
            Some(e) => e.1 -= d * c,
            None => mix.push((j, -d * c)),
        }
    }
}

/// `out[j] = rows[j] . m` for row-major `m` of `width` columns.
fn apply_rows(rows: &[(usize, Vec<f64>)], m: &[f64], width: usize, out: &mut [f64]) {
    for (j, (start, row)) in rows.iter().enumerate() {
        let o = &mut out[j * width..(j + 1) * width];
        o.fill(0.0);
        for (r, &b) in row.iter().enumerate() {
            let src = &m[(start + r) * width..(start + r + 1) * width];
            for (ov, &sv) in o.iter_mut().zip(src) {
                *ov += b * sv;
            }
        }
    }
}

/// Cholesky factor of the Schur complement `S = W' W`, stored by rows
/// from each row's first nonzero (its envelope, which the factor keeps):
/// constraints far apart do not interact, so the work grows with the
/// constraint count rather than its cube. Pivots of dependent rows
/// (redundant constraints) are dropped, which is exact for the consistent
/// systems the zero-velocity constraints give.
struct Envelope {
    /// Row `i` holds columns `first[i]..=i` at `start[i]..start[i + 1]`.
    l: Vec<f64>,
    first: Vec<usize>,
    start: Vec<usize>,
    keep: Vec<bool>,
    /// Smallest kept pivot relative to its diagonal entry.
    min_pivot: f64,
}

impl Envelope {
    /// Factors `W' W` for columns `w[i]` covering rows `spans[i]` of `W`
    /// (spans sorted by their start).
    /// Pivots below `tol` times their diagonal entry are dropped, and so
    /// are the rows `keep` rules out.
    fn schur(w: &[Vec<f64>], spans: &[(usize, usize)], tol: f64, keep: Option<&[bool]>) -> Self {
        let p = w.len();
        let mut first = Vec::with_capacity(p);
        let mut start = vec![0];
        // Runs of ascending starts (one per priority), with their longest span.
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        for (i, sp) in spans.iter().enumerate() {
            match runs.last_mut() {
                Some(r) if spans[r.1 - 1].0 <= sp.0 => {
                    r.1 = i + 1;
                    r.2 = r.2.max(sp.1 - sp.0);
                }
                _ => runs.push((i, i + 1, sp.1 - sp.0)),
            }
        }
        let overlaps = |i: usize, j: usize| spans[j].0 < spans[i].1 && spans[i].0 < spans[j].1;
        for i in 0..p {
            let mut f = i;
            for &(a, b, len) in &runs {
                if a >= i {
                    break;
                }
                let from = a + spans[a..b].partition_point(|sp| sp.0 + len <= spans[i].0);
                if let Some(j) = (from..b.min(i))
                    .take_while(|&j| spans[j].0 < spans[i].1)
                    .find(|&j| overlaps(i, j))
                {
                    f = j;
                    break;
                }
            }
            first.push(f);
            start.push(start[i] + i - f + 1);
        }
        let mut l = vec![0.0; start[p]];
        for i in 0..p {
            for j in first[i]..=i {
                let (lo, hi) = (spans[i].0.max(spans[j].0), spans[i].1.min(spans[j].1));
                let mut d = 0.0;
                for r in lo..hi.max(lo) {
                    d += w[i][r - spans[i].0] * w[j][r - spans[j].0];
                }
                l[start[i] + j - first[i]] = d;
            }
        }
        let mut keep = keep.map_or_else(|| vec![true; p], <[bool]>::to_vec);
        let mut min_pivot = f64::INFINITY;
        for i in 0..p {
            let row = start[i];
            let diag0 = l[row + i - first[i]];
            for j in first[i]..i {
                let mut v = l[row + j - first[i]];
                if keep[j] {
                    for k in first[i].max(first[j])..j {
                        v -= l[row + k - first[i]] * l[start[j] + k - first[j]];
                    }
                    v /= l[start[j] + j - first[j]];
                } else {
                    v = 0.0;
                }
                l[row + j - first[i]] = v;
            }
            let mut d = diag0;
            for k in first[i]..i {
                d -= l[row + k - first[i]] * l[row + k - first[i]];
            }
            if !keep[i] || d.is_nan() || d <= f64::MIN_POSITIVE.max(tol * diag0) {
                keep[i] = false;
                l[row..start[i + 1]].fill(0.0);
            } else {
                min_pivot = min_pivot.min(d / diag0);
                l[row + i - first[i]] = d.sqrt();
            }
        }
        Self {
            l,
            first,
            start,
            keep,
            min_pivot,
        }
    }

    /// Solves `S x = b` in place for `b` of shape `(p, m)` row-major
    /// (dropped rows get zero).
    fn solve_in_place(&self, b: &mut [f64], m: usize) {
        let p = self.first.len();
        let at = |i: usize, j: usize| self.l[self.start[i] + j - self.first[i]];
        for i in 0..p {
            let (head, tail) = b.split_at_mut(i * m);
            let bi = &mut tail[..m];
            if !self.keep[i] {
                bi.fill(0.0);
                continue;
            }
            for k in self.first[i]..i {
                let lik = at(i, k);
                if lik != 0.0 {
                    for (v, &bk) in bi.iter_mut().zip(&head[k * m..(k + 1) * m]) {
                        *v -= lik * bk;
                    }
                }
            }
            let inv = 1.0 / at(i, i);
            bi.iter_mut().for_each(|v| *v *= inv);
        }
        for i in (0..p).rev() {
            if !self.keep[i] {
                continue;
            }
            let (head, tail) = b.split_at_mut(i * m);
            let bi = &mut tail[..m];
            let inv = 1.0 / at(i, i);
            bi.iter_mut().for_each(|v| *v *= inv);
            for k in self.first[i]..i {
                let lik = at(i, k);
                if lik != 0.0 {
                    for (v, &x) in head[k * m..(k + 1) * m].iter_mut().zip(bi.iter()) {
                        *v -= lik * x;
                    }
                }
            }
        }
    }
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

fn hierarchy_on_worker(
    grid: &Grid,
    levels: usize,
    s: &Samples,
    residual: Option<&mut [f64]>,
) -> Result<Vec<Vec<f64>>> {
    if levels == 0 {
        return Err(invalid("levels", "must be >= 1"));
    }
    if levels > 24 {
        return Err(invalid("levels", format!("must be <= 24, got {levels}")));
    }
    let ch = s.channels;
    let m = s.u.len();
    if let Some(r) = &residual {
        check_len("residual", r.len(), m * ch)?;
    }
    let mut grids = vec![*grid];
    for k in 1..levels {
        let g = grids[k - 1].refined();
        grids.push(g);
    }
    let top = levels - 1;
    let at = Locator::new(grid, top as u32);
    let sites = sorted_sites(grid, s);
    // Samples that determine the finest level determine every coarser one
    // (its splines are among the finest level's), so one check usually does.
    let all_determined =
        schoenberg_whitney(&sites, (1u64 << top) as f64, grids[top].n_coefficients());
    // The finest level's normal matrix is assembled from the samples, the
    // coarser ones by exact restriction (a pass over the samples each cost
    // several times more). Levels the samples do not determine get the
    // smoothing prior, which leaves them ill-conditioned, as are some they
    // barely determine: there the normal matrix and the right-hand side are
    // assembled from the samples, as in the sequential definition, since the
    // round-off of restricted ones would be amplified. The matrices and the right-hand sides do not depend
    // on each other (the domain check is the normals'; the rhs pass clamps),
    // so they are built side by side.
    let (mats, rhss) = rayon::join(
        || -> Result<_> {
            let mut direct = Vec::with_capacity(levels);
            let mut factors = Vec::with_capacity(levels);
            let mut normals = vec![normal_matrix(Locator::new(grid, top as u32), s, true)
                .map_err(|i| domain_error(grid, "u", i, s.u[i]))?];
            for k in (0..top).rev() {
                let coarse = restrict_normal(normals.last().expect("finest"), grids[k].n_intervals);
                normals.push(coarse);
            }
            for ((k, g), nk) in grids.iter().enumerate().zip(normals.into_iter().rev()) {
                let determined = all_determined
                    || schoenberg_whitney(&sites, (1u64 << k) as f64, g.n_coefficients());
                let (mut factor, mut smoothed) = factor_level_flag(nk, determined)?;
                let mut ill = smoothed || factor.min_pivot() < ILL_CONDITIONED;
                if ill && k < top {
                    // Such a level amplifies round-off: it is solved as the
                    // sequential definition does, from its own assembled
                    // normal matrix (whose round-off the restricted one does
                    // not share).
                    let own = normal_matrix(Locator::new(grid, k as u32), s, true)
                        .map_err(|i| domain_error(grid, "u", i, s.u[i]))?;
                    (factor, smoothed) = factor_level_flag(own, determined)?;
                    ill = smoothed || factor.min_pivot() < ILL_CONDITIONED;
                }
                direct.push(ill);
                factors.push(factor);
            }
            // The levels' constraint factors are independent: a helper done
            // with the right-hand sides takes some of them.
            let projectors = {
                use rayon::prelude::*;
                grids
                    .par_iter()
                    .zip(factors.par_iter())
                    .enumerate()
                    .map(|(k, (g, f))| Projector::new(g, f, s, k))
                    .collect::<Result<Vec<_>>>()?
            };
            Ok((direct, factors, projectors))
        },
        || level_rhs(at, s, &grids),
    );
    let (direct, factors, projectors) = mats?;
    let level = Level {
        grids: &grids,
        factors: &factors,
        projectors: &projectors,
        direct: &direct,
        s,
    };
    // All channels in one block: splitting them over two threads (then
    // interleaving the blocks) was measured slower on the 2-core development
    // machine at 21,600 and at 216,000 samples.
    // `total`, the sum of all layers on the finest grid, gives the residual.
    // It may run beside the layers' differences, hence in pieces: the thread
    // computing those takes its share when done.
    let residual_of = |total: &[f64]| -> Result<()> {
        s.check_fitted(s.y, total)?;
        if let Some(r) = residual {
            // Slack of the coarsest grid, which every parameter was checked against.
            let slack = DOMAIN_SLACK * (1u64 << top) as f64;
            eval_par(
                &grids[top],
                0,
                total,
                ch,
                s.u,
                Mode::SubFrom(s.y),
                slack,
                r,
                4,
            )
            .map_err(|_| invalid("u", "outside the domain"))?;
        }
        Ok(())
    };
    level.solve(rhss, residual_of)
}

/// `P_k = B_k' W y` of every level, finest first: one pass over the samples
/// on the finest grid, then exact restriction (the spline spaces are nested).
fn level_rhs(at: Locator, s: &Samples, grids: &[Grid]) -> Vec<Vec<f64>> {
    let width = s.channels;
    let top = grids.len() - 1;
    let rows = |k: usize| grids[k].n_coefficients() * width;
    let mut p = pool::take(rows(top));
    accumulate_rhs(at, s.u, s.y, s.weights, width, 0, width, width, &mut p);
    let mut rhss = vec![p];
    for k in (0..top).rev() {
        let mut coarse = pool::take_any(rows(k));
        restrict_rhs(
            rhss.last().expect("finest level"),
            grids[k].n_intervals,
            width,
            &mut coarse,
        );
        rhss.push(coarse);
    }
    rhss
}

/// What the levels of a hierarchy fit share.
struct Level<'a> {
    grids: &'a [Grid],
    factors: &'a [Cholesky],
    /// Equality constraints per level.
    projectors: &'a [Option<Projector>],
    /// Levels whose right-hand side comes from the samples directly.
    direct: &'a [bool],
    s: &'a Samples<'a>,
}

impl Level<'_> {
    /// Layers from their [`level_rhs`] (finest first), after which `tail` is
    /// called with the refined sum of all layers on the finest grid.
    fn solve(
        &self,
        mut rhss: Vec<Vec<f64>>,
        tail: impl FnOnce(&[f64]) -> Result<()> + Send,
    ) -> Result<Vec<Vec<f64>>> {
        rhss.reverse();
        self.fit_determined(&mut rhss);
        let (layers, total) = if self.s.constrained() || self.direct.iter().any(|&d| d) {
            let (layers, total) = self.combine(rhss)?;
            // Every layer is refined into `total`, so it is finite iff they all are.
            tail(&total)?;
            (layers, total)
        } else {
            let total = rhss.pop().expect("levels >= 1");
            let (layers, done) = rayon::join(|| self.differences(rhss, &total), || tail(&total));
            done?;
            (layers?, total)
        };
        pool::give(total);
        Ok(layers)
    }

    /// `x_k = N_k^-1 P_k`, the fit of the data on grid `k`, in place of `P_k`
    /// for every level the samples determine. The levels do not depend on
    /// each other, and the finest is about half the work.
    fn fit_determined(&self, xs: &mut [Vec<f64>]) {
        let width = self.s.channels;
        let solve = |k: usize, x: &mut Vec<f64>| {
            if !self.direct[k] {
                self.factors[k].solve_in_place(x, width);
            }
        };
        let (finest, coarser) = xs.split_last_mut().expect("levels >= 1");
        let top = coarser.len();
        rayon::join(
            || solve(top, finest),
            || {
                for (k, x) in coarser.iter_mut().enumerate() {
                    solve(k, x);
                }
            },
        );
    }

    /// Unconstrained layers from the fits `x_k` when the samples determine
    /// every level: the fit of the coarser layers' residual is `x_k` minus
    /// those layers (nested spaces), so layer `k` is `x_k` minus `x_(k-1)`
    /// refined, and `x_top` is the sum of all layers.
    fn differences(&self, mut xs: Vec<Vec<f64>>, total: &[f64]) -> Result<Vec<Vec<f64>>> {
        let width = self.s.channels;
        let mut finest = pool::take_any(total.len());
        // Differences of finite fits can still overflow, so each is checked
        // as it is written.
        let mut finite = match xs.last() {
            Some(below) => refine_op(
                &self.grids[xs.len() - 1],
                below,
                width,
                Refined::SubFrom(total),
                &mut finest,
            ),
            None => {
                finest.copy_from_slice(total);
                true
            }
        };
        for k in (1..xs.len()).rev() {
            let (coarse, fine) = xs.split_at_mut(k);
            let grid = &self.grids[k - 1];
            finite &= refine_op(
                grid,
                &coarse[k - 1],
                width,
                Refined::SubInPlace,
                &mut fine[0],
            );
        }
        let coarsest = xs.first().unwrap_or(&finest);
        self.s
            .check_finite_fit(self.s.y, || finite && first_non_finite(coarsest).is_none())?;
        xs.push(finest);
        Ok(xs)
    }

    /// Layers and their refined sum in order, coarsest first, when some
    /// level is constrained or not determined by the samples: the layers
    /// depend on the ones before them. `xs` holds `x_k` of the determined
    /// levels ([`Level::fit_determined`]) and `P_k` of the others.
    fn combine(&self, xs: Vec<Vec<f64>>) -> Result<(Vec<Vec<f64>>, Vec<f64>)> {
        let s = self.s;
        let (c0, cw, width) = (0, s.channels, s.channels);
        let levels = self.grids.len();
        let top = levels - 1;
        let rows = |k: usize| self.grids[k].n_coefficients() * width;
        let mut layers = Vec::with_capacity(levels);
        let mut total = pool::take_any(rows(top));
        let mut spare = pool::take_any(rows(top));
        for (k, mut x) in xs.into_iter().enumerate() {
            let len = rows(k);
            if k > 0 {
                refine_into(&self.grids[k - 1], &total, width, &mut spare);
                std::mem::swap(&mut total, &mut spare);
            }
            // The layer carrying a pin meets what the coarser ones leave of
            // its posture and velocity there; the finer layers vanish there.
            let values = if s.pin_at.is_empty() {
                Vec::new()
            } else {
                s.level_targets(&self.grids[k], k, &total[..len])?
            };
            let targets = (!values.is_empty()).then_some(Targets {
                values: &values,
                channels: s.channels,
                c0,
                cw,
            });
            let projector = self.projectors[k].as_ref();
            if self.direct[k] {
                // Smoothed level: the prior makes the fit of the residual
                // differ from fit-minus-coarser, so solve for the layer.
                x.fill(0.0);
                residual_rhs(
                    Locator::new(&self.grids[0], k as u32),
                    s,
                    &self.grids[..k],
                    &layers,
                    c0,
                    cw,
                    width,
                    &mut x,
                )?;
                self.factors[k].solve_in_place(&mut x, width);
                if let Some(pj) = projector {
                    pj.apply(&mut x, width, targets);
                }
                if k == 0 {
                    total[..len].copy_from_slice(&x);
                } else {
                    add_into(&mut total[..len], &x);
                }
            } else {
                // Nested spaces: the fit of the residual is x_k - F_k (before
                // the constraints, which act on the layer alone).
                if k == 0 {
                    total[..len].fill(0.0);
                }
                layer_from_fit(&mut x, &mut total[..len], projector.is_none());
                if let Some(pj) = projector {
                    pj.apply(&mut x, width, targets);
                    add_into(&mut total[..len], &x);
                }
            }
            layers.push(x);
        }
        pool::give(spare);
        Ok((layers, total))
    }
}

/// `x - f` into `x` (the layer), and `x` into `f` when `take` (the new sum).
#[multiversion(targets("x86_64+avx2+fma"))]
fn layer_from_fit(x: &mut [f64], f: &mut [f64], take: bool) {
    if take {
        for (xv, fv) in x.iter_mut().zip(f.iter_mut()) {
            let fit = *xv;
            *xv = fit - *fv;
            *fv = fit;
        }
    } else {
        for (xv, &fv) in x.iter_mut().zip(f.iter()) {
            *xv -= fv;
        }
    }
}

#[multiversion(targets("x86_64+avx2+fma"))]
fn add_into(a: &mut [f64], b: &[f64]) {
    for (x, &y) in a.iter_mut().zip(b) {
        *x += y;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bspline::evaluate;

    #[test]
    fn envelope_factor_solves_like_dense() {
        // Local rows in two runs of ascending starts, as priorities give.
        let starts = [0usize, 0, 2, 3, 5, 1, 4, 6, 6];
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let w: Vec<Vec<f64>> = starts
            .iter()
            .map(|_| (0..4).map(|_| rnd()).collect())
            .collect();
        let spans: Vec<(usize, usize)> = starts.iter().map(|&s| (s, s + 4)).collect();
        let p = w.len();
        let n = 10;
        let mut c = vec![0.0; p * n];
        for (i, (&s, row)) in starts.iter().zip(&w).enumerate() {
            c[i * n + s..i * n + s + 4].copy_from_slice(row);
        }
        let mut g = vec![0.0; p * p];
        for i in 0..p {
            for j in 0..p {
                g[i * p + j] = (0..n).map(|r| c[i * n + r] * c[j * n + r]).sum();
            }
        }
        let f = Envelope::schur(&w, &spans, 1e-13, None);
        assert!(f.keep.iter().all(|&k| k));
        let b: Vec<f64> = (0..p).map(|_| rnd()).collect();
        let mut x = b.clone();
        f.solve_in_place(&mut x, 1);
        for i in 0..p {
            let gx: f64 = (0..p).map(|j| g[i * p + j] * x[j]).sum();
            assert!((gx - b[i]).abs() < 1e-9, "row {i}: {gx} vs {}", b[i]);
        }
    }

    fn sample_grid() -> (Grid, Vec<f64>) {
        let grid = Grid::new(0.0, 1.0, 6).unwrap();
        let u: Vec<f64> = (0..=240).map(|k| k as f64 / 40.0).collect();
        (grid, u)
    }

    #[test]
    fn reproduces_cubics() {
        let (grid, u) = sample_grid();
        let y: Vec<f64> = u
            .iter()
            .map(|&x| 0.3 - 1.2 * x + 0.5 * x * x - 0.07 * x * x * x)
            .collect();
        let s = Samples::new(&u, &y, 1, None, &[]).unwrap();
        let c = fit(&grid, &s).unwrap();
        let mut out = vec![0.0; u.len()];
        evaluate(&grid, &c, 1, &u, 0, &mut out).unwrap();
        for (a, b) in out.iter().zip(&y) {
            assert!((a - b).abs() < 1e-10);
        }
    }

    #[test]
    fn zero_velocity_holds_and_duplicates_are_harmless() {
        let (grid, u) = sample_grid();
        let y: Vec<f64> = u.iter().map(|&x| (2.0 * x).sin()).collect();
        let at = [1.3, 2.0, 2.0, 4.7];
        let s = Samples::new(&u, &y, 1, None, &at).unwrap();
        let c = fit(&grid, &s).unwrap();
        let mut v = vec![0.0; at.len()];
        evaluate(&grid, &c, 1, &at, 1, &mut v).unwrap();
        assert!(v.iter().all(|x| x.abs() < 1e-12), "{v:?}");
    }

    #[test]
    fn postures_win_over_zero_velocity_when_constraints_outnumber_coefficients() {
        // Zero velocity at every beat and postures at every other beat give
        // more constraints than a spline with knots on the beats can meet:
        // the postures and the pinned velocities hold, the others give way.
        let grid = Grid::new(0.0, 1.0, 12).unwrap();
        let u: Vec<f64> = (0..=480).map(|k| k as f64 / 40.0).collect();
        let y: Vec<f64> = u.iter().map(|&x| (1.7 * x).sin() + 0.3 * x).collect();
        let zv: Vec<f64> = (1..12).map(f64::from).collect();
        let pin_at = [2.0, 4.0, 6.0, 8.0, 10.0];
        let pin_values = [0.5, -0.4, 0.9, -0.2, 0.1];
        let s = Samples::new(&u, &y, 1, None, &zv)
            .unwrap()
            .with_pins(&pin_at, &pin_values)
            .unwrap();
        let c = fit(&grid, &s).unwrap();
        assert!(c.iter().all(|x| x.is_finite()));
        let (mut q, mut v) = (vec![0.0; 5], vec![0.0; 5]);
        evaluate(&grid, &c, 1, &pin_at, 0, &mut q).unwrap();
        evaluate(&grid, &c, 1, &pin_at, 1, &mut v).unwrap();
        for k in 0..5 {
            assert!((q[k] - pin_values[k]).abs() < 1e-10, "posture {k}: {q:?}");
            assert!(v[k].abs() < 1e-10, "velocity at pin {k}: {v:?}");
        }
    }

    #[test]
    fn a_pin_too_close_for_layer_0_is_carried_by_a_finer_layer() {
        // Pins a beat apart: layer 0 (knots on the beats) carries every other
        // one, layer 1 the rest. Sums of layers 0..=k meet every pin of
        // level <= k with zero velocity.
        let grid = Grid::new(0.0, 1.0, 10).unwrap();
        let u: Vec<f64> = (0..=800).map(|k| k as f64 / 80.0).collect();
        let y: Vec<f64> = u
            .iter()
            .map(|&x| (2.3 * x).sin() + 0.4 * (7.0 * x).cos())
            .collect();
        let pin_at = [2.0, 3.0, 4.0, 5.0, 6.5, 6.75];
        let pin_values = [0.3, -0.6, 0.8, 0.1, -0.2, 0.4];
        let levels = [0, 1, 0, 1, 0, 3];
        let s = Samples::new(&u, &y, 1, None, &pin_at)
            .unwrap()
            .with_pins(&pin_at, &pin_values)
            .unwrap()
            .with_pin_levels(&levels)
            .unwrap();
        let layers = fit_hierarchy(&grid, 4, &s, None).unwrap();
        let mut g = grid;
        let (mut q, mut v) = (vec![0.0; 6], vec![0.0; 6]);
        for (k, c) in layers.iter().enumerate() {
            if k > 0 {
                g = g.refined();
            }
            let (mut qk, mut vk) = (vec![0.0; 6], vec![0.0; 6]);
            evaluate(&g, c, 1, &pin_at, 0, &mut qk).unwrap();
            evaluate(&g, c, 1, &pin_at, 1, &mut vk).unwrap();
            for p in 0..6 {
                q[p] += qk[p];
                v[p] += vk[p];
                if levels[p] <= k as u32 {
                    assert!(
                        (q[p] - pin_values[p]).abs() < 1e-9,
                        "layer {k} pin {p}: {q:?}"
                    );
                    assert!(v[p].abs() < 1e-9, "layer {k} pin {p} velocity: {v:?}");
                }
            }
        }
        assert!(Samples::new(&u, &y, 1, None, &[])
            .unwrap()
            .with_pins(&pin_at, &pin_values)
            .unwrap()
            .with_pin_levels(&levels[..2])
            .is_err());
    }

    #[test]
    fn empty_intervals_give_finite_smooth_fit() {
        let grid = Grid::new(0.0, 1.0, 8).unwrap();
        let u = [0.1, 0.5, 0.9, 7.5];
        let y = [1.0, 2.0, 1.5, -1.0];
        let s = Samples::new(&u, &y, 1, None, &[]).unwrap();
        let c = fit(&grid, &s).unwrap();
        assert!(c.iter().all(|v| v.is_finite()));
        let one = Samples::new(&[3.0], &[2.5], 1, None, &[]).unwrap();
        let c = fit(&grid, &one).unwrap();
        assert!(c.iter().all(|v| (v - 2.5).abs() < 1e-6), "{c:?}");
    }

    #[test]
    fn restricted_normals_equal_assembled_ones() {
        // Uneven weights and samples up to both ends of the domain.
        for n in [1, 2, 3, 7, 12] {
            let grid = Grid::new(-1.0, 0.5, n).unwrap();
            let u: Vec<f64> = (0..=97)
                .map(|k| -1.0 + 0.5 * n as f64 * k as f64 / 97.0)
                .collect();
            let w: Vec<f64> = (0..u.len()).map(|k| 0.5 + (k % 5) as f64).collect();
            let y = vec![0.0; u.len()];
            let s = Samples::new(&u, &y, 1, Some(&w), &[]).unwrap();
            let fine = normal_matrix(Locator::new(&grid, 1), &s, true).unwrap();
            let direct = normal_matrix(Locator::new(&grid, 0), &s, true).unwrap();
            let restricted = restrict_normal(&fine, n);
            assert_eq!(restricted.n, direct.n);
            for i in 0..direct.n {
                for d in 0..W.min(i + 1) {
                    let (a, b) = (restricted.band[W * i + d], direct.band[W * i + d]);
                    assert!(
                        (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                        "n={n} ({i},{d}): {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn hierarchy_residual_does_not_grow() {
        let (grid, u) = sample_grid();
        let y: Vec<f64> = u
            .iter()
            .map(|&x| (x).sin() + 0.2 * (9.0 * x).sin() + 0.05 * (31.0 * x).cos())
            .collect();
        let s = Samples::new(&u, &y, 1, None, &[]).unwrap();
        let mut last = f64::INFINITY;
        for levels in 1..=5 {
            let mut r = Vec::new();
            fit_hierarchy(&grid, levels, &s, Some(&mut r)).unwrap();
            let e: f64 = r.iter().map(|v| v * v).sum();
            assert!(e <= last * (1.0 + 1e-12));
            last = e;
        }
    }

    #[test]
    fn bad_input_is_named() {
        let err = Samples::new(&[0.0, 1.0], &[0.0, f64::NAN], 1, None, &[]).unwrap_err();
        assert!(matches!(
            err,
            CoreError::NotFiniteAt {
                arg: "y",
                row: 1,
                col: 0,
                ..
            }
        ));
        let err = Samples::new(&[0.0, 1.0], &[0.0, 1.0], 1, Some(&[1.0, -1.0]), &[]).unwrap_err();
        assert!(matches!(err, CoreError::Negative { index: 1, .. }));
    }
}
