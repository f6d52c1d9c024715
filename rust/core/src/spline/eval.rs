//! Evaluation of splines and of sums of layers (Eq. 1-5), in parallel chunks.

use super::*;

/// Work (samples x channels) above which the sample loops split over two threads.
pub(crate) const PAR_MIN: usize = 40_000;

pub(super) fn check_coefficients(grid: &Grid, coefficients: &[f64], channels: usize) -> Result<()> {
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
pub(super) struct EvalPlan {
    pub(super) origin: f64,
    pub(super) inv: f64,
    pub(super) n: usize,
    pub(super) nu: u32,
    /// Multiplies the basis: `spacing^-nu`, with the 1/6 of `basis6` for nu = 0.
    pub(super) scale: f64,
    /// Accepted distance (in knot intervals) beyond either end.
    pub(super) slack: f64,
}

impl EvalPlan {
    pub(super) fn new(grid: &Grid, nu: u32) -> Self {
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

/// Samples per [`Chunk`], and so the longest run a kernel keeps in registers.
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
    pub(super) fn bases(&mut self, scale: f64, f: impl Fn(f64) -> [f64; 4]) {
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
pub(super) fn eval_kernel(
    plan: EvalPlan,
    c: &[f64],
    ch: usize,
    u: &[f64],
    mode: Mode,
    out: &mut [f64],
) -> Option<usize> {
    crate::simd::dispatch(
        #[inline(always)]
        |fma| eval_kernel_impl(fma, plan, c, ch, u, mode, out),
    )
}

#[inline(always)]
fn eval_kernel_impl(
    fma: bool,
    plan: EvalPlan,
    c: &[f64],
    ch: usize,
    u: &[f64],
    mode: Mode,
    out: &mut [f64],
) -> Option<usize> {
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
pub(super) fn run_block<const L: usize>(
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
