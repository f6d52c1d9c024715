//! The output with its levels fixed: one spline per segment on the finest grid.

use super::*;

/// The output with the levels fixed, folded per segment: on segment `s`'s
/// range, blend zones included, `theta = C_s + rho_s r` with
/// `C_s = sum_k w_k f_k` (plus `(1 - w_0) r` when the reference folds, and
/// then `rho_s = 0`) one cubic spline on the finest grid, and
/// `rho_s = 1 - w_0` per joint. A point then costs one curve (two in a blend
/// zone) instead of every layer.
#[derive(Debug, Clone)]
pub(super) struct Baked {
    pub(super) grid: Grid,
    pub(super) fold: bool,
    /// Per segment: first row and last interval on `grid`, block offset in `coef`.
    pub(super) span: Vec<(usize, usize, usize)>,
    pub(super) coef: Vec<f64>,
    /// `1 - w_0`, `(segments, joints)`, when the reference does not fold.
    pub(super) rho: Vec<f64>,
}

impl Baked {
    pub(super) fn new(m: &Model, fine: &Fine, levels: &[f64]) -> Self {
        let g = fine.grid;
        let half = 0.5 * m.blend;
        let s_n = m.n_segments();
        let row = |u: f64| {
            let x = ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
            (x.floor() as usize).min(g.n_intervals - 1)
        };
        let mut span = Vec::with_capacity(s_n);
        let mut off = 0;
        for s in 0..s_n {
            // A row of slack either side absorbs round-off in `mix_at`.
            let first = if s == 0 {
                0
            } else {
                row(m.bounds[s] - half).saturating_sub(1)
            };
            let last = if s + 1 == s_n {
                g.n_intervals - 1
            } else {
                (row(m.bounds[s + 1] + half) + 1).min(g.n_intervals - 1)
            };
            span.push((first, last, off));
            off += (last + 4 - first) * m.joints;
        }
        let jn = m.joints;
        let mut coef = vec![0.0; off];
        let mut rho = vec![0.0; s_n * jn];
        // The blocks are independent: split them up and fold them in parallel.
        let mut blocks: Vec<(usize, &mut [f64], &mut [f64])> = Vec::with_capacity(s_n);
        let (mut rest, mut rest_rho) = (&mut coef[..], &mut rho[..]);
        for (s, &(first, last, _)) in span.iter().enumerate() {
            let (block, tail) = std::mem::take(&mut rest).split_at_mut((last + 4 - first) * jn);
            let (r, tail_rho) = std::mem::take(&mut rest_rho).split_at_mut(jn);
            blocks.push((s, block, r));
            rest = tail;
            rest_rho = tail_rho;
        }
        {
            use rayon::prelude::*;
            crate::par::enter();
            blocks
                .into_par_iter()
                .with_min_len(16)
                .for_each(|(s, block, r)| {
                    let (first, ..) = span[s];
                    fold_block(fine, jn, first, &levels[s * jn..(s + 1) * jn], block, r);
                });
        }
        Self {
            grid: g,
            fold: fine.reference.is_some(),
            span,
            coef,
            rho,
        }
    }

    /// Folds segment `s`'s block at `levels`.
    pub(super) fn bake(&mut self, m: &Model, fine: &Fine, levels: &[f64], s: usize) {
        let jn = m.joints;
        let (first, last, off) = self.span[s];
        fold_block(
            fine,
            jn,
            first,
            &levels[s * jn..(s + 1) * jn],
            &mut self.coef[off..off + (last + 4 - first) * jn],
            &mut self.rho[s * jn..(s + 1) * jn],
        );
    }

    /// The four coefficient rows of segment `s`'s block for interval `i`.
    #[inline(always)]
    pub(super) fn rows(&self, jn: usize, s: usize, i: usize) -> [&[f64]; 4] {
        let (first, last, off) = self.span[s];
        let r = off + (i.clamp(first, last) - first) * jn;
        let c = &self.coef[r..r + 4 * jn];
        [
            &c[..jn],
            &c[jn..2 * jn],
            &c[2 * jn..3 * jn],
            &c[3 * jn..4 * jn],
        ]
    }

    /// Output-time derivatives `m < orders` of theta at beat `u` (warp rates
    /// `u1`, `u2`) for every joint into `out[m * joints + j]`; `tmp` holds
    /// `orders * joints` values of scratch. The blend (Leibniz) and the chain
    /// rule go into the basis weights, so that each order is one pass over
    /// the joints.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn theta(
        &self,
        m: &Model,
        mix: Mix,
        u: f64,
        u1: f64,
        u2: f64,
        orders: usize,
        tmp: &mut [f64],
        out: &mut [f64],
    ) {
        let jn = m.joints;
        let g = &self.grid;
        let x = ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
        let i = (x.floor() as usize).min(g.n_intervals - 1);
        let t = x - i as f64;
        let h = g.spacing;
        let b = [
            basis(t, 0),
            basis(t, 1).map(|v| v / h),
            basis(t, 2).map(|v| v / (h * h)),
        ];
        // u-derivative weights -> output time.
        let chain = |w: [[f64; 4]; 3]| {
            let mut o = [[0.0; 4]; 3];
            for r in 0..4 {
                o[0][r] = w[0][r];
                o[1][r] = w[1][r] * u1;
                o[2][r] = w[2][r] * u1 * u1 + w[1][r] * u2;
            }
            o
        };
        let out = &mut out[..orders * jn];
        // The segments mixed and the blend, for the reference term below.
        let (sa, sb, alpha) = match mix {
            Mix::Const(s) => {
                let w = chain(b);
                let c = self.rows(jn, s, i);
                for (nu, o) in out.chunks_exact_mut(jn).enumerate() {
                    spline_row(w[nu], c, o);
                }
                (s, s, [1.0, 0.0, 0.0])
            }
            Mix::Blend { left, alpha } => {
                // theta = alpha theta_A + (1 - alpha) theta_B.
                let mut wa = [[0.0; 4]; 3];
                let mut wb = [[0.0; 4]; 3];
                for r in 0..4 {
                    wa[0][r] = alpha[0] * b[0][r];
                    wa[1][r] = alpha[0] * b[1][r] + alpha[1] * b[0][r];
                    wa[2][r] = alpha[0] * b[2][r] + 2.0 * alpha[1] * b[1][r] + alpha[2] * b[0][r];
                    for n in 0..3 {
                        wb[n][r] = b[n][r] - wa[n][r];
                    }
                }
                let (wa, wb) = (chain(wa), chain(wb));
                let (ca, cb) = (self.rows(jn, left, i), self.rows(jn, left + 1, i));
                for (nu, o) in out.chunks_exact_mut(jn).enumerate() {
                    spline_row2(wa[nu], ca, wb[nu], cb, o);
                }
                (left, left + 1, alpha)
            }
        };
        if self.fold {
            return;
        }
        // (rho_B + alpha (rho_A - rho_B)) r, by Leibniz, then to output time.
        let rv = &mut tmp[..orders * jn];
        m.curves[0].eval_into(u, orders, jn, rv);
        let (ra, rb) = (
            &self.rho[sa * jn..(sa + 1) * jn],
            &self.rho[sb * jn..(sb + 1) * jn],
        );
        let (o0, rest) = out.split_at_mut(jn);
        let (o1, o2) = rest.split_at_mut(jn.min(rest.len()));
        for j in 0..jn {
            let d = ra[j] - rb[j];
            let w = [rb[j] + alpha[0] * d, alpha[1] * d, alpha[2] * d];
            let r = |n: usize| rv[n * jn + j];
            o0[j] += w[0] * r(0);
            if orders > 1 {
                let t1 = w[0] * r(1) + w[1] * r(0);
                if orders > 2 {
                    let t2 = w[0] * r(2) + 2.0 * w[1] * r(1) + w[2] * r(0);
                    o2[j] += t2 * u1 * u1 + t1 * u2;
                }
                o1[j] += t1 * u1;
            }
        }
    }
}

/// [`Baked`]'s block from row `first` on (`rows x joints`) for one segment
/// at levels `lv`, and the reference's weight `rho` when it does not fold.
pub(super) fn fold_block(
    fine: &Fine,
    jn: usize,
    first: usize,
    lv: &[f64],
    block: &mut [f64],
    rho: &mut [f64],
) {
    let base = first * jn;
    let n = block.len();
    let w0: Vec<f64> = lv.iter().map(|&a| weight(a, 0)).collect();
    match &fine.reference {
        Some(r) => {
            for (o, x) in block
                .chunks_exact_mut(jn)
                .zip(r[base..base + n].chunks_exact(jn))
            {
                for j in 0..jn {
                    o[j] = (1.0 - w0[j]) * x[j];
                }
            }
        }
        None => {
            block.fill(0.0);
            for (r, &w) in rho.iter_mut().zip(&w0) {
                *r = 1.0 - w;
            }
        }
    }
    // sum_k w_k f_k = sum_c (w_(c-1) - w_c) S_c with w_L = 0.
    let l_n = fine.cum.len();
    for (c, f) in fine.cum.iter().enumerate() {
        let w: Vec<f64> = lv
            .iter()
            .map(|&a| weight(a, c) - if c + 1 < l_n { weight(a, c + 1) } else { 0.0 })
            .collect();
        if w.iter().all(|&x| x == 0.0) {
            continue;
        }
        for (o, x) in block
            .chunks_exact_mut(jn)
            .zip(f[base..base + n].chunks_exact(jn))
        {
            for j in 0..jn {
                o[j] += w[j] * x[j];
            }
        }
    }
}

#[inline]
pub(super) fn weight(level: f64, k: usize) -> f64 {
    (level - k as f64).clamp(0.0, 1.0)
}
