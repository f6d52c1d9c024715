//! The motion model: layers, reference and their cumulative curves on the finest grid.

use super::*;

#[derive(Debug, Clone)]
pub(super) struct OwnedCurve {
    pub(super) grid: Grid,
    pub(super) coef: Vec<f64>,
}

impl OwnedCurve {
    /// `nu`-th u-derivatives for `nu < orders` of every joint into
    /// `out[nu * joints + j]`; `u` must be inside the domain (it is clamped).
    #[inline(always)]
    pub(super) fn eval_into(&self, u: f64, orders: usize, joints: usize, out: &mut [f64]) {
        let g = &self.grid;
        let n = g.n_intervals as f64;
        let x = ((u - g.origin) / g.spacing).clamp(0.0, n);
        let i = (x.floor() as usize).min(g.n_intervals - 1);
        let t = x - i as f64;
        let c = &self.coef[i * joints..(i + 4) * joints];
        let (c0, rest) = c.split_at(joints);
        let (c1, rest) = rest.split_at(joints);
        let (c2, c3) = rest.split_at(joints);
        let mut sc = 1.0;
        for nu in 0..orders {
            let b = basis(t, nu as u32).map(|v| v * sc);
            spline_row(
                b,
                [c0, c1, c2, c3],
                &mut out[nu * joints..(nu + 1) * joints],
            );
            sc /= g.spacing;
        }
    }
}

/// How the weights at a beat are mixed from the segment levels.
#[derive(Debug, Clone, Copy)]
pub(super) enum Mix {
    /// Segment `s`'s constant weights.
    Const(usize),
    /// `w = alpha w^left + (1 - alpha) w^(left+1)`; `alpha[n]` is the n-th u-derivative.
    Blend { left: usize, alpha: [f64; 3] },
}

/// Everything needed to evaluate the result.
#[derive(Debug, Clone)]
pub(super) struct Model {
    pub(super) joints: usize,
    /// Reference first, then the layers coarse to fine.
    pub(super) curves: Vec<OwnedCurve>,
    pub(super) warp: TimeWarp,
    pub(super) bounds: Vec<f64>,
    pub(super) blend: f64,
}

impl Model {
    pub(super) fn n_layers(&self) -> usize {
        self.curves.len() - 1
    }

    pub(super) fn n_segments(&self) -> usize {
        self.bounds.len() - 1
    }

    #[inline(always)]
    pub(super) fn segment_of(&self, u: f64) -> usize {
        let s = self.bounds.partition_point(|&b| b <= u);
        s.saturating_sub(1).min(self.n_segments() - 1)
    }

    /// [`Self::segment_of`] for queries in order: `hint` is the last one's.
    #[inline(always)]
    pub(super) fn segment_near(&self, u: f64, hint: &mut usize) -> usize {
        let b = &self.bounds;
        let last = self.n_segments() - 1;
        let fits = |s: usize| (s == 0 || b[s] <= u) && (s == last || u < b[s + 1]);
        let s = *hint;
        let s = if s <= last && fits(s) {
            s
        } else if s < last && fits(s + 1) {
            s + 1
        } else {
            self.segment_of(u)
        };
        *hint = s;
        s
    }

    #[inline(always)]
    pub(super) fn mix_at(&self, u: f64) -> Mix {
        self.mix_in(self.segment_of(u), u)
    }

    /// How the weights mix at `u` in segment `s`.
    #[inline(always)]
    pub(super) fn mix_in(&self, s: usize, u: f64) -> Mix {
        let half = 0.5 * self.blend;
        let alpha = |b: f64| {
            let x = (u - (b - half)) / self.blend;
            [
                quintic_alpha(x, 0),
                quintic_alpha(x, 1) / self.blend,
                quintic_alpha(x, 2) / (self.blend * self.blend),
            ]
        };
        if s >= 1 && u < self.bounds[s] + half {
            Mix::Blend {
                left: s - 1,
                alpha: alpha(self.bounds[s]),
            }
        } else if s + 1 < self.n_segments() && u > self.bounds[s + 1] - half {
            Mix::Blend {
                left: s,
                alpha: alpha(self.bounds[s + 1]),
            }
        } else {
            Mix::Const(s)
        }
    }

    /// Curve derivatives at `u` into `out[(c * orders + nu) * joints + j]`.
    #[inline(always)]
    pub(super) fn eval_curves(&self, u: f64, orders: usize, out: &mut [f64]) {
        let stride = orders * self.joints;
        for (c, curve) in self.curves.iter().enumerate() {
            curve.eval_into(
                u,
                orders,
                self.joints,
                &mut out[c * stride..(c + 1) * stride],
            );
        }
    }

    /// [`Self::eval_curves`] for the joints `cols` only, into
    /// `out[(c * orders + nu) * cols.len() + lane]`.
    pub(super) fn eval_cols(&self, u: f64, orders: usize, cols: &[usize], out: &mut [f64]) {
        let jn = self.joints;
        let w = cols.len();
        for (ci, curve) in self.curves.iter().enumerate() {
            let g = &curve.grid;
            let x = ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
            let i = (x.floor() as usize).min(g.n_intervals - 1);
            let t = x - i as f64;
            let mut sc = 1.0;
            for nu in 0..orders {
                let b = basis(t, nu as u32).map(|v| v * sc);
                let row = &mut out[(ci * orders + nu) * w..(ci * orders + nu + 1) * w];
                for (o, &j) in row.iter_mut().zip(cols) {
                    let c = |r: usize| curve.coef[(i + r) * jn + j];
                    *o = b[0] * c(0) + b[1] * c(1) + b[2] * c(2) + b[3] * c(3);
                }
                sc /= g.spacing;
            }
        }
    }

    pub(super) fn domain(&self) -> (f64, f64) {
        self.curves
            .iter()
            .fold((f64::NEG_INFINITY, f64::INFINITY), |(lo, hi), c| {
                let (a, b) = c.grid.domain();
                let slack = 1e-9 * c.grid.spacing;
                (lo.max(a - slack), hi.min(b + slack))
            })
    }
}

/// The cumulative curves `S_c = f_0 + .. + f_(c-1)` (`c = 1..=L`) and the
/// reference `S_0 = r` when its grid coarsens the finest one, refined exactly
/// onto the finest grid: one basis then serves every curve at a point.
pub(super) struct Fine {
    pub(super) grid: Grid,
    /// `cum[c - 1]` is `S_c`.
    pub(super) cum: Vec<Vec<f64>>,
    pub(super) reference: Option<Vec<f64>>,
}

impl Fine {
    pub(super) fn new(m: &Model) -> Self {
        let l_n = m.n_layers();
        let jn = m.joints;
        let grid = m.curves[l_n].grid;
        // S_(k+1) = refine(S_k onto grid k) + f_k: one refinement per halving.
        let mut cum: Vec<Vec<f64>> = Vec::with_capacity(l_n);
        let mut g = m.curves[1].grid;
        cum.push(m.curves[1].coef.clone());
        for k in 1..l_n {
            while g != m.curves[k + 1].grid {
                use rayon::prelude::*;
                crate::par::enter();
                cum.par_iter_mut().for_each(|c| *c = refine_raw(&g, c, jn));
                g = g.refined();
            }
            let mut next = cum[k - 1].clone();
            for (a, &x) in next.iter_mut().zip(&m.curves[k + 1].coef) {
                *a += x;
            }
            cum.push(next);
        }
        let r = &m.curves[0];
        let (mut g, mut coef) = (r.grid, None);
        while g.spacing > grid.spacing && g != grid {
            coef = Some(refine_raw(&g, coef.as_deref().unwrap_or(&r.coef), jn));
            g = g.refined();
        }
        let reference = (g == grid).then(|| coef.unwrap_or_else(|| r.coef.clone()));
        Self {
            grid,
            cum,
            reference,
        }
    }
}
