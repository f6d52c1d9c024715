//! Uniform cubic B-splines on knots `origin + k * spacing` (Eq. 1-5).
//!
//! A spline with `n` intervals has `n + 3` coefficients `Q_-1 .. Q_n+1`, stored
//! row-major as `(n + 3, channels)`, and is defined on `[origin, origin + n * spacing]`.
//! Coefficient row `j` holds `Q_(j-1)`, whose basis function is supported on the
//! open knot interval `(j - 3, j + 1)` (in units of `spacing` from `origin`).

use crate::error::{check_finite, check_len, invalid, CoreError, Result};
use multiversion::multiversion;
use multiversion::target::target_cfg_f;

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

/// Work (samples x channels) above which the sample loops split over two threads.
pub(crate) const PAR_MIN: usize = 40_000;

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

fn check_coefficients(grid: &Grid, coefficients: &[f64], channels: usize) -> Result<()> {
    if channels == 0 {
        return Err(invalid("coefficients", "must have at least one channel"));
    }
    check_len(
        "coefficients",
        coefficients.len(),
        grid.n_coefficients() * channels,
    )
}

/// Parameters of the hot evaluation loop.
#[derive(Clone, Copy)]
struct EvalPlan {
    origin: f64,
    inv: f64,
    n: usize,
    nu: u32,
    /// Multiplies the basis: `spacing^-nu`, with the 1/6 of `basis6` for nu = 0.
    scale: f64,
    /// Accepted distance (in knot intervals) beyond either end.
    slack: f64,
}

impl EvalPlan {
    fn new(grid: &Grid, nu: u32) -> Self {
        let mut scale = grid.spacing.powi(-(nu as i32));
        if nu == 0 {
            scale /= 6.0;
        }
        Self {
            origin: grid.origin,
            inv: 1.0 / grid.spacing,
            n: grid.n_intervals,
            nu,
            scale,
            slack: DOMAIN_SLACK,
        }
    }
}

/// Samples placed on a grid a chunk at a time: each one's interval (as a
/// float) and basis values, one array per basis function. Every loop has a
/// fixed trip count over plain arrays, so it vectorises over samples; the
/// kernels then walk the runs of samples that share an interval.
pub(crate) struct Chunk {
    pub cells: [f64; CHUNK],
    pub b: [[f64; CHUNK]; 4],
    t: [f64; CHUNK],
}

/// See [`Chunk::runs`].
pub(crate) struct Runs<'a> {
    cells: &'a [f64],
    q: usize,
}

impl Iterator for Runs<'_> {
    type Item = (usize, usize, usize);

    #[inline(always)]
    fn next(&mut self) -> Option<Self::Item> {
        let q = self.q;
        let ci = *self.cells.get(q)?;
        let mut e = q + 1;
        while e < self.cells.len() && self.cells[e] == ci {
            e += 1;
        }
        self.q = e;
        Some((q, e, ci as usize))
    }
}

/// Samples per [`Chunk`], and so the longest run a kernel keeps in registers.
pub(crate) const CHUNK: usize = 32;

impl Chunk {
    pub fn new() -> Self {
        Self {
            cells: [0.0; CHUNK],
            b: [[0.0; CHUNK]; 4],
            t: [0.0; CHUNK],
        }
    }

    /// Places `u` (at most [`CHUNK`] samples) at `x = (u - origin) * inv` on
    /// `n` intervals with the `nu`-th derivative basis times `scale`; entries
    /// past `u.len()` are stale. Returns whether every `x` is in `[lo, hi]`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn place(
        &mut self,
        u: &[f64],
        origin: f64,
        inv: f64,
        n: f64,
        (lo, hi): (f64, f64),
        nu: u32,
        scale: f64,
    ) -> bool {
        let mut inside = true;
        for ((&uk, c), t) in u.iter().zip(&mut self.cells).zip(&mut self.t) {
            let x = (uk - origin) * inv;
            inside &= (x >= lo) & (x <= hi);
            (*c, *t) = cell(x, n);
        }
        match nu {
            0 => self.bases(scale, basis6),
            1 => self.bases(scale, |t| basis(t, 1)),
            2 => self.bases(scale, |t| basis(t, 2)),
            _ => self.bases(scale, |t| basis(t, nu)),
        }
        inside
    }

    #[inline(always)]
    fn bases(&mut self, scale: f64, f: impl Fn(f64) -> [f64; 4]) {
        for q in 0..CHUNK {
            let v = f(self.t[q]);
            for (b, vr) in self.b.iter_mut().zip(v) {
                b[q] = vr * scale;
            }
        }
    }

    /// The runs `(q, e, i)`: samples `q..e` of the first `n` share interval
    /// `i`. An iterator, so that the loop body stays in the (multiversioned)
    /// caller.
    #[inline(always)]
    pub fn runs(&self, n: usize) -> Runs<'_> {
        Runs {
            cells: &self.cells[..n],
            q: 0,
        }
    }

    /// The bases of samples `q..e`.
    #[inline(always)]
    pub fn run(&self, q: usize, e: usize) -> [&[f64]; 4] {
        [
            &self.b[0][q..e],
            &self.b[1][q..e],
            &self.b[2][q..e],
            &self.b[3][q..e],
        ]
    }
}

/// What [`eval_kernel`] does with the spline value `v` of each output.
#[derive(Clone, Copy)]
pub(crate) enum Mode<'a> {
    /// `out = v`.
    Set,
    /// `out += w[channel] * v`.
    Add(&'a [f64]),
    /// `out = y - v` for `y` of the same shape as `out`.
    SubFrom(&'a [f64]),
}

/// Sets (`weight` None) or adds `weight *` the spline at every `u` into `out`;
/// returns the index of the first parameter outside the domain.
///
/// Consecutive samples in the same knot interval (the usual case: sorted
/// parameters, several per interval) form a run: their bases are computed
/// first, then each block of channels keeps its four coefficient rows in
/// registers across the whole run.
#[multiversion(targets("x86_64+avx2+fma"))]
fn eval_kernel(
    plan: EvalPlan,
    c: &[f64],
    ch: usize,
    u: &[f64],
    mode: Mode,
    out: &mut [f64],
) -> Option<usize> {
    let fma = target_cfg_f!(target_feature = "fma");
    let nf = plan.n as f64;
    let range = (-plan.slack, nf + plan.slack);
    let mut chunk = Chunk::new();
    for (n_chunk, us) in u.chunks(CHUNK).enumerate() {
        let k0 = n_chunk * CHUNK;
        if !chunk.place(us, plan.origin, plan.inv, nf, range, plan.nu, plan.scale) {
            let bad = us.iter().position(|&uk| {
                let x = (uk - plan.origin) * plan.inv;
                !(x >= range.0 && x <= range.1)
            });
            return bad.map(|q| k0 + q);
        }
        for (q, e, i) in chunk.runs(us.len()) {
            let (k, len) = (k0 + q, e - q);
            let rows = &c[i * ch..(i + 4) * ch];
            let dst = &mut out[k * ch..(k + len) * ch];
            let mode = match mode {
                Mode::SubFrom(y) => Mode::SubFrom(&y[k * ch..(k + len) * ch]),
                m => m,
            };
            let run = chunk.run(q, e);
            let mut j = 0;
            while j + 8 <= ch {
                run_block::<8>(fma, run, rows, ch, j, mode, dst);
                j += 8;
            }
            while j + 4 <= ch {
                run_block::<4>(fma, run, rows, ch, j, mode, dst);
                j += 4;
            }
            while j + 2 <= ch {
                run_block::<2>(fma, run, rows, ch, j, mode, dst);
                j += 2;
            }
            if j < ch {
                run_block::<1>(fma, run, rows, ch, j, mode, dst);
            }
        }
    }
    None
}

/// Channels `j..j + L` of a run of samples sharing coefficient rows `rows`.
#[inline(always)]
fn run_block<const L: usize>(
    fma: bool,
    run: [&[f64]; 4],
    rows: &[f64],
    ch: usize,
    j: usize,
    mode: Mode,
    dst: &mut [f64],
) {
    let load = |r: usize| -> [f64; L] {
        rows[r * ch + j..r * ch + j + L]
            .try_into()
            .expect("L lanes")
    };
    let (c0, c1, c2, c3) = (load(0), load(1), load(2), load(3));
    let w: Option<[f64; L]> = match mode {
        Mode::Add(w) => Some(w[j..j + L].try_into().expect("L lanes")),
        _ => None,
    };
    for s in 0..run[0].len() {
        let b = [run[0][s], run[1][s], run[2][s], run[3][s]];
        let o: &mut [f64; L] = (&mut dst[s * ch + j..s * ch + j + L])
            .try_into()
            .expect("L lanes");
        let mut v = [0.0; L];
        for l in 0..L {
            v[l] = madd(
                fma,
                b[3],
                c3[l],
                madd(fma, b[2], c2[l], madd(fma, b[1], c1[l], b[0] * c0[l])),
            );
        }
        match (&w, mode) {
            (Some(w), _) => {
                for l in 0..L {
                    o[l] = madd(fma, w[l], v[l], o[l]);
                }
            }
            (None, Mode::SubFrom(y)) => {
                let y: &[f64; L] = y[s * ch + j..s * ch + j + L].try_into().expect("L lanes");
                for l in 0..L {
                    o[l] = y[l] - v[l];
                }
            }
            _ => *o = v,
        }
    }
}

/// [`eval_kernel`] over the pool's threads for large inputs, with the error
/// of the first bad parameter, in `per_thread` pieces per thread: more than
/// one costs a little when every thread is free (measured), and lets a thread
/// busy with other work of the caller's take its share when it is done.
#[allow(clippy::too_many_arguments)]
pub(crate) fn eval_par(
    grid: &Grid,
    nu: u32,
    c: &[f64],
    ch: usize,
    u: &[f64],
    mode: Mode,
    slack: f64,
    out: &mut [f64],
    per_thread: usize,
) -> Result<()> {
    let plan = EvalPlan {
        slack,
        ..EvalPlan::new(grid, nu)
    };
    crate::par::enter();
    let threads = rayon::current_num_threads();
    let bad = if u.len() * ch >= PAR_MIN && u.len() >= 2 && threads >= 2 {
        let pieces = (u.len() * ch / (PAR_MIN / 2)).clamp(2, per_thread * threads);
        let len = u.len().div_ceil(pieces);
        use rayon::prelude::*;
        u.par_chunks(len)
            .zip(out.par_chunks_mut(len * ch))
            .enumerate()
            .filter_map(|(i, (u, o))| {
                let m = match mode {
                    Mode::SubFrom(y) => Mode::SubFrom(&y[i * len * ch..i * len * ch + o.len()]),
                    m => m,
                };
                eval_kernel(plan, c, ch, u, m, o).map(|k| k + i * len)
            })
            .min()
    } else {
        eval_kernel(plan, c, ch, u, mode, out)
    };
    match bad {
        Some(k) => Err(domain_error(grid, "u", k, u[k])),
        None => Ok(()),
    }
}

/// Evaluates the `nu`-th derivative (with respect to `u`) of a spline at every
/// parameter in `u`, writing `(u.len(), channels)` row-major into `out`.
pub fn evaluate(
    grid: &Grid,
    coefficients: &[f64],
    channels: usize,
    u: &[f64],
    nu: u32,
    out: &mut [f64],
) -> Result<()> {
    check_coefficients(grid, coefficients, channels)?;
    check_len("out", out.len(), u.len() * channels)?;
    if nu > 3 {
        return Err(invalid("nu", format!("must be 0, 1, 2 or 3, got {nu}")));
    }
    eval_par(
        grid,
        nu,
        coefficients,
        channels,
        u,
        Mode::Set,
        DOMAIN_SLACK,
        out,
        1,
    )
}

/// Like [`evaluate`] but adds `weight *` the result into `out`.
pub fn evaluate_add(
    grid: &Grid,
    coefficients: &[f64],
    channels: usize,
    u: &[f64],
    nu: u32,
    weight: &[f64],
    out: &mut [f64],
) -> Result<()> {
    check_coefficients(grid, coefficients, channels)?;
    check_len("out", out.len(), u.len() * channels)?;
    check_len("weights", weight.len(), channels)?;
    if nu > 3 {
        return Err(invalid("nu", format!("must be 0, 1, 2 or 3, got {nu}")));
    }
    eval_par(
        grid,
        nu,
        coefficients,
        channels,
        u,
        Mode::Add(weight),
        DOMAIN_SLACK,
        out,
        1,
    )
}

/// Evaluates `sum_k weights[k] * f_k^(nu)(u)` for hierarchy layers, layer `k`
/// on `grid` refined `k` times, into `out` `(u.len(), channels)`. `weights` is
/// `(layers.len(), channels)`. With many parameters per coefficient the layers
/// are first summed exactly on the finest grid, so `out` is written once.
pub fn evaluate_layers(
    grid: &Grid,
    layers: &[&[f64]],
    channels: usize,
    u: &[f64],
    nu: u32,
    weights: &[f64],
    out: &mut [f64],
) -> Result<()> {
    if layers.is_empty() {
        return Err(invalid("layers", "must not be empty"));
    }
    check_len("weights", weights.len(), layers.len() * channels)?;
    check_len("out", out.len(), u.len() * channels)?;
    if nu > 3 {
        return Err(invalid("nu", format!("must be 0, 1, 2 or 3, got {nu}")));
    }
    let mut grids = vec![*grid];
    for k in 1..layers.len() {
        let g = grids[k - 1].refined();
        grids.push(g);
    }
    for (g, c) in grids.iter().zip(layers) {
        check_coefficients(g, c, channels)?;
    }
    let fine = grids[layers.len() - 1];
    if u.len() < fine.n_coefficients() {
        out.fill(0.0);
        for (k, (g, c)) in grids.iter().zip(layers).enumerate() {
            let w = &weights[k * channels..(k + 1) * channels];
            eval_par(g, nu, c, channels, u, Mode::Add(w), DOMAIN_SLACK, out, 1)?;
        }
        return Ok(());
    }
    let mut total: Vec<f64> = Vec::new();
    for (k, c) in layers.iter().enumerate() {
        if k > 0 {
            total = refine_raw(&grids[k - 1], &total, channels);
        }
        let w = &weights[k * channels..(k + 1) * channels];
        if k == 0 {
            total = c
                .chunks_exact(channels)
                .flat_map(|row| row.iter().zip(w).map(|(a, b)| a * b))
                .collect();
        } else {
            for (trow, crow) in total
                .chunks_exact_mut(channels)
                .zip(c.chunks_exact(channels))
            {
                for ((t, &cv), &wv) in trow.iter_mut().zip(crow).zip(w) {
                    *t += wv * cv;
                }
            }
        }
    }
    eval_par(
        &fine,
        nu,
        &total,
        channels,
        u,
        Mode::Set,
        DOMAIN_SLACK,
        out,
        1,
    )
}

/// Per segment `[b_s, b_(s+1)]` and channel, the integral of the spline's
/// square, `(boundaries.len() - 1, channels)` row-major into `out`: exact, by
/// 4-point Gauss-Legendre on every piece between knots and boundaries, where
/// the square is a polynomial of degree 6. `boundaries` must increase and lie
/// in the domain.
pub fn segment_energy(
    grid: &Grid,
    coefficients: &[f64],
    channels: usize,
    boundaries: &[f64],
    out: &mut [f64],
) -> Result<()> {
    const X: [f64; 4] = [
        -0.861_136_311_594_052_6,
        -0.339_981_043_584_856_3,
        0.339_981_043_584_856_3,
        0.861_136_311_594_052_6,
    ];
    const W: [f64; 4] = [
        0.347_854_845_137_453_8,
        0.652_145_154_862_546_1,
        0.652_145_154_862_546_1,
        0.347_854_845_137_453_8,
    ];
    check_coefficients(grid, coefficients, channels)?;
    if boundaries.len() < 2 {
        return Err(invalid("boundaries", "need at least 2 (one segment)"));
    }
    check_len("out", out.len(), (boundaries.len() - 1) * channels)?;
    for (i, &b) in boundaries.iter().enumerate() {
        grid.locate("boundaries", i, b)?;
        if i > 0 && b <= boundaries[i - 1] {
            return Err(invalid(
                "boundaries",
                format!(
                    "must increase: boundaries[{i}] = {b} <= boundaries[{}]",
                    i - 1
                ),
            ));
        }
    }
    let (o, h, n) = (grid.origin, grid.spacing, grid.n_intervals);
    let cell = |u: f64| (((u - o) / h).floor().max(0.0) as usize).min(n - 1);
    let ch = channels;
    for (s, e) in out.chunks_exact_mut(ch).enumerate() {
        let (a, b) = (boundaries[s], boundaries[s + 1]);
        e.fill(0.0);
        for i in cell(a)..=cell(b) {
            let x0 = a.max(o + i as f64 * h);
            let x1 = b.min(o + (i + 1) as f64 * h);
            if x1 <= x0 {
                continue;
            }
            let (mid, half) = (0.5 * (x0 + x1), 0.5 * (x1 - x0));
            let c = &coefficients[i * ch..(i + 4) * ch];
            for (&x, &w) in X.iter().zip(&W) {
                let t = ((mid + half * x - o) / h - i as f64).clamp(0.0, 1.0);
                let bs = basis(t, 0);
                for (j, ej) in e.iter_mut().enumerate() {
                    let f = bs[0] * c[j]
                        + bs[1] * c[ch + j]
                        + bs[2] * c[2 * ch + j]
                        + bs[3] * c[3 * ch + j];
                    *ej += w * half * f * f;
                }
            }
        }
    }
    Ok(())
}

/// Exact dyadic refinement: coefficients of the same curve on the grid with
/// half the spacing (`2n + 3` rows). From the two-scale relation of the cubic
/// B-spline, `M(x) = sum_k a_k M(2x - k)` with `a = (1, 4, 6, 4, 1) / 8`.
pub fn refine(grid: &Grid, coefficients: &[f64], channels: usize) -> Result<Vec<f64>> {
    check_coefficients(grid, coefficients, channels)?;
    check_finite("coefficients", coefficients)?;
    Ok(refine_raw(grid, coefficients, channels))
}

/// [`refine`] without the checks.
pub(crate) fn refine_raw(grid: &Grid, coefficients: &[f64], channels: usize) -> Vec<f64> {
    let mut out = vec![0.0; (2 * grid.n_intervals + 3) * channels];
    refine_into(grid, coefficients, channels, &mut out);
    out
}

/// [`refine`] into `out` of `(2n + 3, channels)`.
pub(crate) fn refine_into(grid: &Grid, coefficients: &[f64], channels: usize, out: &mut [f64]) {
    refine_op(grid, coefficients, channels, Refined::Set, out);
}

/// What [`refine_op`] writes to an output row `o` of the refined curve `r`.
#[derive(Clone, Copy)]
pub(crate) enum Refined<'a> {
    /// `o = r`.
    Set,
    /// `o -= r`.
    SubInPlace,
    /// `o = x - r` with `x` of the output's shape.
    SubFrom(&'a [f64]),
}

/// The refined curve of [`refine`] combined into `out` of `(2n + 3, channels)`
/// as `op` says: a layer of a hierarchy is the difference of two levels' fits,
/// taken in one pass. Returns whether every value written is finite.
#[multiversion(targets("x86_64+avx2+fma"))]
pub(crate) fn refine_op(
    grid: &Grid,
    coefficients: &[f64],
    channels: usize,
    op: Refined,
    out: &mut [f64],
) -> bool {
    let n = grid.n_intervals;
    let ch = channels;
    let out = &mut out[..(2 * n + 3) * ch];
    let mut bad = false;
    // Refined row r holds R_(r-1); R_2i = (Q_i-1 + 6 Q_i + Q_i+1) / 8 and
    // R_2i+1 = (Q_i + Q_i+1) / 2, with Q_i stored at row i + 1.
    for (i, pair) in out.chunks_mut(2 * ch).enumerate() {
        let (even, odd) = pair.split_at_mut(ch.min(pair.len()));
        let a = &coefficients[i * ch..(i + 1) * ch];
        let b = &coefficients[(i + 1) * ch..(i + 2) * ch];
        bad |= combine::<false>(op, 2 * i * ch, even, a, b, b);
        if !odd.is_empty() {
            let c = &coefficients[(i + 2) * ch..(i + 3) * ch];
            bad |= combine::<true>(op, (2 * i + 1) * ch, odd, a, b, c);
        }
    }
    !bad
}

/// One refined row (`(a + 6b + c) / 8` if `ODD`, else `(a + b) / 2`) into
/// `out`, which starts at element `at` of the refined array. Returns whether
/// some value written is not finite.
#[inline(always)]
fn combine<const ODD: bool>(
    op: Refined,
    at: usize,
    out: &mut [f64],
    a: &[f64],
    b: &[f64],
    c: &[f64],
) -> bool {
    let rows = a.iter().zip(b).zip(c).map(|((&a, &b), &c)| {
        if ODD {
            (a + 6.0 * b + c) * 0.125
        } else {
            (a + b) * 0.5
        }
    });
    let put = |o: &mut f64, v: f64| {
        *o = v;
        !v.is_finite()
    };
    match op {
        Refined::Set => out
            .iter_mut()
            .zip(rows)
            .fold(false, |bad, (o, r)| bad | put(o, r)),
        Refined::SubInPlace => out
            .iter_mut()
            .zip(rows)
            .fold(false, |bad, (o, r)| bad | put(o, *o - r)),
        Refined::SubFrom(x) => {
            let x = &x[at..at + out.len()];
            (out.iter_mut().zip(x).zip(rows)).fold(false, |bad, ((o, &x), r)| bad | put(o, x - r))
        }
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn segment_energy_integrates_the_square() {
        // A cubic over three intervals; segments cut inside them.
        let g = Grid::new(-1.0, 0.5, 6).unwrap();
        let c: Vec<f64> = (0..9).flat_map(|r| [(r as f64 * 0.7).sin(), 1.0]).collect();
        let b = [-1.0, -0.8, 0.1, 0.25, 2.0];
        let mut e = vec![0.0; 8];
        segment_energy(&g, &c, 2, &b, &mut e).unwrap();
        // A fine midpoint rule on the evaluated curve.
        for s in 0..4 {
            let m = 20000;
            let du = (b[s + 1] - b[s]) / m as f64;
            let u: Vec<f64> = (0..m).map(|k| b[s] + (k as f64 + 0.5) * du).collect();
            let mut f = vec![0.0; 2 * m];
            evaluate(&g, &c, 2, &u, 0, &mut f).unwrap();
            for j in 0..2 {
                let want: f64 = (0..m).map(|k| f[2 * k + j].powi(2) * du).sum();
                assert!(
                    (e[2 * s + j] - want).abs() < 1e-8,
                    "{s} {j}: {} vs {want}",
                    e[2 * s + j]
                );
            }
        }
        // A constant channel of 1 integrates to the segment length.
        assert!((e[3] - 0.9).abs() < 1e-12);
        assert!(segment_energy(&g, &c, 2, &[0.0, 0.0], &mut e[..2]).is_err());
        assert!(segment_energy(&g, &c, 2, &[0.0, 9.0], &mut e[..2]).is_err());
    }
    use super::*;

    #[test]
    fn basis_is_partition_of_unity_and_derivatives_sum_to_zero() {
        for k in 0..=20 {
            let t = k as f64 / 20.0;
            let s: f64 = basis(t, 0).iter().sum();
            assert!((s - 1.0).abs() < 1e-15);
            for nu in 1..=3 {
                let d: f64 = basis(t, nu).iter().sum();
                assert!(d.abs() < 1e-14, "nu={nu} t={t} sum={d}");
            }
        }
    }

    #[test]
    fn basis_derivatives_match_finite_differences() {
        let h = 1e-6;
        for k in 1..20 {
            let t = k as f64 / 20.0;
            for nu in 0..3 {
                let (p, m, d) = (basis(t + h, nu), basis(t - h, nu), basis(t, nu + 1));
                for r in 0..4 {
                    assert!(((p[r] - m[r]) / (2.0 * h) - d[r]).abs() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn c2_at_knots() {
        let grid = Grid::new(-0.5, 0.7, 5).unwrap();
        let coef: Vec<f64> = (0..8).map(|i| ((i * 7919) % 13) as f64 - 6.0).collect();
        for knot in 1..5 {
            let u0 = grid.origin + knot as f64 * grid.spacing;
            for nu in 0..3 {
                let (mut l, mut r) = ([0.0], [0.0]);
                evaluate(&grid, &coef, 1, &[u0 - 1e-9], nu, &mut l).unwrap();
                evaluate(&grid, &coef, 1, &[u0 + 1e-9], nu, &mut r).unwrap();
                assert!((l[0] - r[0]).abs() < 1e-6, "knot {knot} nu {nu}");
            }
        }
    }

    #[test]
    fn refine_is_exact() {
        let grid = Grid::new(1.0, 0.5, 4).unwrap();
        let coef: Vec<f64> = (0..14).map(|i| (i as f64 * 1.3).sin()).collect();
        let fine = refine(&grid, &coef, 2).unwrap();
        let u: Vec<f64> = (0..=100).map(|k| 1.0 + 2.0 * k as f64 / 100.0).collect();
        for nu in 0..3 {
            let mut a = vec![0.0; 202];
            let mut b = vec![0.0; 202];
            evaluate(&grid, &coef, 2, &u, nu, &mut a).unwrap();
            evaluate(&grid.refined(), &fine, 2, &u, nu, &mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn out_of_domain_names_index() {
        let grid = Grid::new(0.0, 1.0, 2).unwrap();
        let mut out = vec![0.0; 3];
        let err = evaluate(&grid, &[0.0; 5], 1, &[0.0, 1.0, 2.5], 0, &mut out).unwrap_err();
        assert!(matches!(err, CoreError::OutOfDomain { index: 2, .. }));
        let err = evaluate(&grid, &[0.0; 5], 1, &[f64::NAN, 1.0, 2.0], 0, &mut out).unwrap_err();
        assert!(matches!(err, CoreError::NotFinite { index: 0, .. }));
    }
}
