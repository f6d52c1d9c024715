//! Normal equations of the least-squares fit, their restriction to coarser grids, and the well-posedness checks.

use super::*;

/// Index of the first NaN or infinity; blocks are screened with a branch-free
/// reduction (vectorised) and only a bad block is searched.
pub(super) fn first_non_finite(v: &[f64]) -> Option<usize> {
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

/// Where the samples sit on a grid and which of them to check.
#[derive(Clone, Copy)]
pub(super) struct Locator {
    pub(super) origin: f64,
    /// `2^level / spacing` of the grid the samples are placed on.
    pub(super) inv: f64,
    pub(super) n: usize,
    /// Accepted range of `x`: the domain of the coarsest grid plus its slack.
    pub(super) lo: f64,
    pub(super) hi: f64,
}

impl Locator {
    /// Samples on `grid` refined `level` times.
    pub(super) fn new(grid: &Grid, level: u32) -> Self {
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
pub(super) fn normal_kernel(
    at: Locator,
    u: &[f64],
    weights: Option<&[f64]>,
    check_all: bool,
    band: &mut [f64],
) -> Option<usize> {
    crate::simd::dispatch(
        #[inline(always)]
        |_| normal_kernel_impl(at, u, weights, check_all, band),
    )
}

#[inline(always)]
fn normal_kernel_impl(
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
pub(super) fn normal_matrix(
    at: Locator,
    s: &Samples,
    check_all: bool,
) -> std::result::Result<Band, usize> {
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
#[allow(clippy::too_many_arguments)]
pub(super) fn accumulate_rhs(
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
    crate::simd::dispatch(
        #[inline(always)]
        |fma| accumulate_rhs_impl(fma, at, u, y, weights, stride, c0, cw, width, rhs),
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn accumulate_rhs_impl(
    fma: bool,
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
pub(super) struct Run<'a> {
    pub(super) wbs: [&'a [f64]; 4],
    pub(super) k: usize,
    pub(super) y: &'a [f64],
    pub(super) stride: usize,
    pub(super) c0: usize,
}

impl Run<'_> {
    /// Adds the run's contribution to lanes `j..j + L` of the four rows `o`.
    #[inline(always)]
    pub(super) fn add<const L: usize>(&self, fma: bool, j: usize, width: usize, o: &mut [f64]) {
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
pub(super) fn residual_rhs(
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
pub(super) fn restrict_rhs(fine: &[f64], n_coarse_intervals: usize, ch: usize, out: &mut [f64]) {
    crate::simd::dispatch(
        #[inline(always)]
        |_| restrict_rhs_impl(fine, n_coarse_intervals, ch, out),
    )
}

#[inline(always)]
fn restrict_rhs_impl(fine: &[f64], n_coarse_intervals: usize, ch: usize, out: &mut [f64]) {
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
pub(super) const TAPS: [f64; 5] = [0.125, 0.5, 0.75, 0.5, 0.125];

/// `S' N S`: the normal matrix of the coarse grid from that of the grid with
/// half the spacing (nested spaces, so this is exact; [`restrict_rhs`] has the
/// same `S`). Far cheaper than another pass over the samples.
///
/// Coarse row `I` needs fine rows `2I-3+t` (`t` in 0..5), which reach fine
/// columns `2I-6 .. 2I+4`: their tap-weighted sum `r` (11 columns), then
/// `N_c[I][I-d] = sum_v TAPS[v] r[3 - 2d + v]`. In fixed-size arrays the
/// compiler unrolls both steps.
pub(super) fn restrict_normal(fine: &Band, n_coarse_intervals: usize) -> Band {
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
pub(super) fn factor_level(normal: Band, determined: bool) -> Result<Cholesky> {
    factor_level_flag(normal, determined).map(|(c, _)| c)
}

/// [`factor_level`], also telling whether the smoothing prior was needed.
pub(super) fn factor_level_flag(mut normal: Band, determined: bool) -> Result<(Cholesky, bool)> {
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
pub(super) fn sorted_sites(grid: &Grid, s: &Samples) -> Vec<f64> {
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
pub(super) fn schoenberg_whitney(sites: &[f64], scale: f64, n_coefficients: usize) -> bool {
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
