//! Temporal scaling under joint limits (Sec. III-B, Eq. 13-17).
//!
//! # Model
//!
//! The motion is a hierarchy of `L` layers `f_0 .. f_(L-1)` over `J` joints in
//! the beat parameter `u` (layer `k` on a grid of spacing `h0 / 2^k`, or a
//! dyadic refinement of it that refines layer `k - 1`'s), plus a
//! reference curve `r` (the keypose-interpolating curve, or a constant rest
//! pose). A [`TimeWarp`] maps output time `tau` [s] to `u`. The output is
//!
//! ```text
//! theta_j(tau) = r_j(u) + sum_k w_jk(u) d_jk(u),   d_j0 = f_j0 - r_j,  d_jk = f_jk (k >= 1)
//! ```
//!
//! i.e. `theta = (1 - w_0) r + w_0 f_0 + sum_(k>=1) w_k f_k`: attenuating the
//! coarsest layer draws the motion toward the reference, never toward zero.
//! Each beat segment `s = [b_s, b_(s+1))` and joint has a *detail level*
//! `a in [0, L]` with weights `w_k = clamp(a - k, 0, 1)` (Fig. 6: the layers
//! below the current one at 1, the current one in (0, 1], the finer ones at 0;
//! `a = L` is the full motion, `a = 0` the reference).
//!
//! Across a boundary `b` the weights (not only the trajectories, which is the
//! same thing since `theta` is linear in them) are blended by Eq. 16-17 over
//! `[b - Lb/2, b + Lb/2]`: `w(u) = alpha(x) w^A + (1 - alpha(x)) w^B` with
//! `x = (u - (b - Lb/2)) / Lb`. The blended weights are C2 in `u`, and so is
//! `theta`; the derivative checks include the `dw/du`, `d2w/du2` terms.
//!
//! # Limits and check points
//!
//! Positions must stay in `[lower, upper]` [rad], `|dtheta/dtau| <= v_max`
//! [rad/s] and, when given, `|d2theta/dtau2| <= a_max` [rad/s^2], where
//! `dtheta/dtau = theta_u u'` and `d2theta/dtau2 = theta_uu u'^2 + theta_u u''`.
//! They are checked on a grid in output time with `oversample` points per
//! output sample interval `1 / rate`, plus every segment boundary, blend edge,
//! knot of every curve and integer beat (so for a constant tempo the piecewise
//! linear acceleration is checked at its kinks). Between check points a
//! quantity `g` can overshoot its sampled values by up to `max|g''| h^2 / 8`
//! (`h` the local spacing), so each check is `g +- E <= limit` with `E`
//! twice that bound, `g''` estimated by the second divided difference of the
//! samples of `g`. On top of that the limits are tightened by the relative
//! `margin` (velocity and acceleration by the factor `1 - margin`, positions by
//! `margin * (upper - lower)`), which absorbs round-off.
//!
//! # Search (closed form)
//!
//! For the layer `k` being attenuated, `theta` and its derivatives at every
//! check point are affine in the fraction `x = a - k`, and so is `E`. Each
//! check point therefore gives an interval of feasible `x`; their intersection
//! is computed directly. The search starts at the finest layer with
//! `x in [0, 1]` and takes the largest feasible `x`; when none is feasible it
//! moves to the next coarser layer. If even `a = 0` fails on a segment's own
//! check points, that segment and joint is infeasible and its [`Violation`]
//! (position, velocity or acceleration; time, value and bound of the worst
//! check point) is reported; its level is then 0.
//!
//! A segment is first searched with constant weights over its own check
//! points and those within `Lb / 2` beyond each boundary (the blend zones).
//! Then, iterating (one *sweep* each): every blend zone whose two levels
//! differ, and whose neighbourhood changed, is checked on the final blended
//! trajectory; where it is violated, the segment with the larger level is
//! searched again, with its neighbours fixed and the blend terms included,
//! for the largest level not above its current one over the check points it
//! answers for (its own constant part and the zones toward lower levels).
//! When there is none, its level drops to the neighbour's, which removes the
//! blend, and that range is checked again in the next sweep. Levels only fall
//! and equal levels remove the blend, so this settles; the sweeps are
//! reported. If `max_iterations` runs out first, every check point of the
//! final trajectory is verified against the untightened limits and what fails
//! is reported as infeasible (`in_blend` marks points in a zone). Check points
//! of segments that are themselves infeasible are left out of their
//! neighbours' searches.
//!
//! # Cost
//!
//! The per-point layer values do not depend on the levels: per segment they
//! are evaluated once into `S_c = r + f_0 + .. + f_(c-1)` (in output time)
//! for all joints, from the cumulative curves refined onto the finest grid
//! (`Fine`, one basis for all of them), and the searches then run over all
//! joints at once. Consecutive segments share their overlap in place (a
//! ring over the check points). The first pass runs over segments in
//! parallel (the calling thread and its pool, see `crate::par`), and the hot
//! loops are compiled a second time for AVX2 + FMA, picked at run time.
//! Positions are not evaluated or checked where a joint's coefficient hull
//! keeps clear of the limits near a segment, and a joint whose reference or
//! full motion provably keeps the velocity limit there (hull bounds on its
//! derivatives and the warp's) skips those point checks. With the levels
//! fixed, every segment's output is one spline on the finest grid
//! (`Baked`). A 3-minute, 30-joint, 5-layer dance at 1.5x with 200 Hz
//! output (~100k check points, velocity limits binding) takes ~0.11 s of
//! CPU, ~0.15 s with acceleration limits too (see the ignored
//! `bench_three_minute_dance` test).

use crate::bspline::{basis, quintic_alpha, refine_raw, Grid};
use crate::error::{check_finite, check_len, invalid, CoreError, Result};
use crate::warp::TimeWarp;
use std::sync::atomic::{AtomicBool, Ordering};

mod verify;
pub use verify::{Verification, FEASIBLE_TOL};

/// `self.fast(args)` (the AVX2 + FMA build) when the CPU has those features,
/// else `self.plain(args)`.
macro_rules! fast_or_plain {
    ($self:ident . $fast:ident / $plain:ident ( $($arg:expr),* $(,)? )) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if fast_cpu() {
                // SAFETY: the CPU has the features the fast build is compiled for.
                unsafe { $self.$fast($($arg),*) }
            } else {
                $self.$plain($($arg),*)
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            $self.$plain($($arg),*)
        }
    }};
}

/// Safety factor on the between-check-points overshoot bound.
const TAYLOR: f64 = 2.0;
/// Upper bound on the number of check points (memory guard).
const MAX_POINTS: usize = 50_000_000;
/// Upper bound on the values held for one segment (memory guard, 256 MB).
const MAX_SEGMENT_VALUES: usize = 1 << 25;
/// Tolerance [beats] when assigning check points to segment ranges.
const U_SLACK: f64 = 1e-9;

/// A uniform cubic spline over all joints: coefficients `(n + 3, joints)` row-major.
#[derive(Debug, Clone, Copy)]
pub struct Curve<'a> {
    pub grid: Grid,
    pub coefficients: &'a [f64],
}

/// Per-joint limits. Infinite values mean "unlimited"; NaN is refused.
#[derive(Debug, Clone, Copy)]
pub struct Limits<'a> {
    /// Lower position limit per joint [rad].
    pub lower: &'a [f64],
    /// Upper position limit per joint [rad].
    pub upper: &'a [f64],
    /// Velocity limit `v_max > 0` per joint [rad/s].
    pub velocity: &'a [f64],
    /// Acceleration limit `a_max > 0` per joint [rad/s^2], if any.
    pub acceleration: Option<&'a [f64]>,
}

/// Tuning of [`scale`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Output sample rate [Hz].
    pub rate: f64,
    /// Check points per output sample interval (>= 1).
    pub oversample: usize,
    /// Relative safety margin on the limits, in [0, 0.5).
    pub margin: f64,
    /// Blend length `Lb` [beats] (Eq. 16), > 0 and at most the shortest segment.
    pub blend: f64,
    /// Bound on the blend re-check sweeps.
    pub max_iterations: usize,
    /// Stop at the first infeasible segment and joint: the result then only
    /// says that the run is infeasible (its levels and other statuses are
    /// incomplete). For callers that would discard such a run anyway.
    pub fail_fast: bool,
}

impl Options {
    /// Defaults for output at `rate` [Hz]: 4x oversampling, margin 1e-6,
    /// quarter-beat blends, at most 100 sweeps.
    pub fn new(rate: f64) -> Self {
        Self {
            rate,
            oversample: 4,
            margin: 1e-6,
            blend: 0.25,
            max_iterations: 100,
            fail_fast: false,
        }
    }
}

/// Which limit a check point violates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitKind {
    Position,
    Velocity,
    Acceleration,
}

impl LimitKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            LimitKind::Position => "position",
            LimitKind::Velocity => "velocity",
            LimitKind::Acceleration => "acceleration",
        }
    }
}

const KINDS: [LimitKind; 3] = [
    LimitKind::Position,
    LimitKind::Velocity,
    LimitKind::Acceleration,
];

/// The worst check point of an infeasible segment and joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Violation {
    pub kind: LimitKind,
    /// Output time of the check point [s].
    pub time: f64,
    /// Beat parameter of the check point.
    pub beat: f64,
    /// Position [rad], velocity [rad/s] or acceleration [rad/s^2] there.
    pub value: f64,
    /// `value` plus or minus the bound on its overshoot before the next check
    /// point: the quantity that went beyond `limit` (same unit).
    pub estimate: f64,
    /// The bound exceeded, same unit: the joint limit itself when found by
    /// the final verification, else the limit tightened by the margin.
    pub limit: f64,
    /// Whether the point lies in a blend zone (the violation remained after
    /// the blend iterations rather than at `a = 0` with constant weights).
    pub in_blend: bool,
}

/// Outcome per segment and joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Status {
    Ok,
    Infeasible(Violation),
}

#[derive(Debug, Clone)]
struct OwnedCurve {
    grid: Grid,
    coef: Vec<f64>,
}

impl OwnedCurve {
    /// `nu`-th u-derivatives for `nu < orders` of every joint into
    /// `out[nu * joints + j]`; `u` must be inside the domain (it is clamped).
    #[inline(always)]
    fn eval_into(&self, u: f64, orders: usize, joints: usize, out: &mut [f64]) {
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
enum Mix {
    /// Segment `s`'s constant weights.
    Const(usize),
    /// `w = alpha w^left + (1 - alpha) w^(left+1)`; `alpha[n]` is the n-th u-derivative.
    Blend { left: usize, alpha: [f64; 3] },
}

/// Everything needed to evaluate the result.
#[derive(Debug, Clone)]
struct Model {
    joints: usize,
    /// Reference first, then the layers coarse to fine.
    curves: Vec<OwnedCurve>,
    warp: TimeWarp,
    bounds: Vec<f64>,
    blend: f64,
}

impl Model {
    fn n_layers(&self) -> usize {
        self.curves.len() - 1
    }

    fn n_segments(&self) -> usize {
        self.bounds.len() - 1
    }

    #[inline(always)]
    fn segment_of(&self, u: f64) -> usize {
        let s = self.bounds.partition_point(|&b| b <= u);
        s.saturating_sub(1).min(self.n_segments() - 1)
    }

    /// [`Self::segment_of`] for queries in order: `hint` is the last one's.
    #[inline(always)]
    fn segment_near(&self, u: f64, hint: &mut usize) -> usize {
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
    fn mix_at(&self, u: f64) -> Mix {
        self.mix_in(self.segment_of(u), u)
    }

    /// How the weights mix at `u` in segment `s`.
    #[inline(always)]
    fn mix_in(&self, s: usize, u: f64) -> Mix {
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
    fn eval_curves(&self, u: f64, orders: usize, out: &mut [f64]) {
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
    fn eval_cols(&self, u: f64, orders: usize, cols: &[usize], out: &mut [f64]) {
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

    fn domain(&self) -> (f64, f64) {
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
struct Fine {
    grid: Grid,
    /// `cum[c - 1]` is `S_c`.
    cum: Vec<Vec<f64>>,
    reference: Option<Vec<f64>>,
}

impl Fine {
    fn new(m: &Model) -> Self {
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

/// The output with the levels fixed, folded per segment: on segment `s`'s
/// range, blend zones included, `theta = C_s + rho_s r` with
/// `C_s = sum_k w_k f_k` (plus `(1 - w_0) r` when the reference folds, and
/// then `rho_s = 0`) one cubic spline on the finest grid, and
/// `rho_s = 1 - w_0` per joint. A point then costs one curve (two in a blend
/// zone) instead of every layer.
#[derive(Debug, Clone)]
struct Baked {
    grid: Grid,
    fold: bool,
    /// Per segment: first row and last interval on `grid`, block offset in `coef`.
    span: Vec<(usize, usize, usize)>,
    coef: Vec<f64>,
    /// `1 - w_0`, `(segments, joints)`, when the reference does not fold.
    rho: Vec<f64>,
}

impl Baked {
    fn new(m: &Model, fine: &Fine, levels: &[f64]) -> Self {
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
    fn bake(&mut self, m: &Model, fine: &Fine, levels: &[f64], s: usize) {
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
    fn rows(&self, jn: usize, s: usize, i: usize) -> [&[f64]; 4] {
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
    fn theta(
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
fn fold_block(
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
fn weight(level: f64, k: usize) -> f64 {
    (level - k as f64).clamp(0.0, 1.0)
}

/// The result of [`scale`]: levels, weights, statuses and the continuous
/// output trajectory.
#[derive(Debug, Clone)]
pub struct Scaled {
    model: Model,
    baked: Baked,
    levels: Vec<f64>,
    status: Vec<Status>,
    iterations: usize,
    check_points: usize,
    verification: Option<Verification>,
}

impl Scaled {
    /// The exact continuous-time extremes of the output over the segments'
    /// range (see `verify`), computed before [`scale`] returns; `None` only
    /// for a `fail_fast` run that stopped early.
    pub fn verification(&self) -> Option<&Verification> {
        self.verification.as_ref()
    }

    /// Verifies the output exactly over the segments' range under `limits`.
    pub fn verify(&self, limits: &Limits) -> Result<Verification> {
        validate_limits(limits, self.model.joints)?;
        let b = &self.model.bounds;
        Ok(verify::verify(
            &self.model,
            &self.baked,
            limits,
            b[0],
            b[b.len() - 1],
        ))
    }

    /// Takes the exact verification's verdict: a segment and joint is
    /// infeasible exactly where the output breaks a limit.
    fn adopt(&mut self, v: Verification) {
        let jn = self.model.joints;
        self.status.iter_mut().for_each(|s| *s = Status::Ok);
        for &(s, j, viol) in &v.violations {
            self.status[s * jn + j] = Status::Infeasible(viol);
        }
        self.verification = Some(v);
    }

    pub fn n_segments(&self) -> usize {
        self.model.n_segments()
    }

    pub fn n_joints(&self) -> usize {
        self.model.joints
    }

    pub fn n_layers(&self) -> usize {
        self.model.n_layers()
    }

    /// Detail level `a` per segment and joint, `(segments, joints)`, in [0, L].
    pub fn levels(&self) -> &[f64] {
        &self.levels
    }

    /// Layer weights `w_k = clamp(a - k, 0, 1)`, `(segments, layers, joints)`.
    pub fn weights(&self) -> Vec<f64> {
        let (s_n, l_n, j_n) = (self.n_segments(), self.n_layers(), self.n_joints());
        let mut w = vec![0.0; s_n * l_n * j_n];
        for s in 0..s_n {
            for k in 0..l_n {
                for j in 0..j_n {
                    w[(s * l_n + k) * j_n + j] = weight(self.levels[s * j_n + j], k);
                }
            }
        }
        w
    }

    /// Status per segment and joint, `(segments, joints)`.
    pub fn status(&self) -> &[Status] {
        &self.status
    }

    /// Whether every segment and joint met the limits.
    pub fn feasible(&self) -> bool {
        self.status.iter().all(|s| matches!(s, Status::Ok))
    }

    /// Blend re-check sweeps made.
    pub fn iterations(&self) -> usize {
        self.iterations
    }

    /// Number of check points in output time.
    pub fn check_points(&self) -> usize {
        self.check_points
    }

    /// The time warp of the result.
    pub fn warp(&self) -> &TimeWarp {
        &self.model.warp
    }

    /// Output times [s] of the segment boundaries (beats `b_s`).
    pub fn boundary_times(&self) -> Vec<f64> {
        self.model
            .bounds
            .iter()
            .map(|&b| self.model.warp.inverse(b))
            .collect()
    }

    /// The `nu`-th derivative (0, 1, 2) with respect to output time of the
    /// final continuous trajectory (blends included) at each `tau` [s],
    /// written `(tau.len(), joints)` row-major into `out` ([rad], [rad/s],
    /// [rad/s^2]). Outside the boundaries the end segments' weights hold; `tau`
    /// must map inside every curve's domain.
    pub fn evaluate(&self, tau: &[f64], nu: u32, out: &mut [f64]) -> Result<()> {
        let jn = self.model.joints;
        check_len("out", out.len(), tau.len() * jn)?;
        if nu > 2 {
            return Err(invalid("nu", format!("must be 0, 1 or 2, got {nu}")));
        }
        check_finite("tau", tau)?;
        let nu = nu as usize;
        let chunks = split(tau.len());
        let write = |t: &[f64], first: usize, o: &mut [f64]| {
            self.each(
                t,
                first,
                nu + 1,
                #[inline(always)]
                |i, th| {
                    o[i * jn..(i + 1) * jn].copy_from_slice(&th[nu * jn..(nu + 1) * jn]);
                },
            )
        };
        if chunks >= tau.len() {
            // Short calls (the performer's) stay on the caller's thread.
            return write(tau, 0, out);
        }
        use rayon::prelude::*;
        tau.par_chunks(chunks)
            .zip(out.par_chunks_mut(chunks * jn))
            .enumerate()
            .try_for_each(|(c, (t, o))| write(t, c * chunks, o))
    }

    /// Derivatives `0..orders` (at most 3) of the output at each `tau` [s],
    /// written `(orders, tau.len(), joints)` row-major into `out`: one pass
    /// for all of them.
    pub fn evaluate_orders(&self, tau: &[f64], orders: usize, out: &mut [f64]) -> Result<()> {
        let jn = self.model.joints;
        if !(1..=3).contains(&orders) {
            return Err(invalid(
                "orders",
                format!("must be 1, 2 or 3, got {orders}"),
            ));
        }
        let n = tau.len();
        check_len("out", out.len(), orders * n * jn)?;
        check_finite("tau", tau)?;
        let mut planes: Vec<&mut [f64]> = out.chunks_mut(n * jn).collect();
        self.each(
            tau,
            0,
            orders,
            #[inline(always)]
            |i, th| {
                for (m, plane) in planes.iter_mut().enumerate() {
                    plane[i * jn..(i + 1) * jn].copy_from_slice(&th[m * jn..(m + 1) * jn]);
                }
            },
        )
    }

    /// The largest position excursion beyond `limits` [rad] (0 inside),
    /// max |v| / v_max and, when `limits` has accelerations, max |a| / a_max
    /// over the output times `tau` [s], without storing the trajectory.
    pub fn extremes(&self, tau: &[f64], limits: &Limits) -> Result<(f64, f64, Option<f64>)> {
        self.extremes_sampling(tau, limits, 1, &mut [])
    }

    /// [`Self::extremes`], also writing the positions at `tau[0]`,
    /// `tau[every]`, `tau[2 every]`, ... into `out` (`ceil(len / every)`
    /// rows of joints) when `out` is not empty: a dense check and the
    /// samples on the coarser grid inside it in one pass.
    pub fn extremes_sampling(
        &self,
        tau: &[f64],
        limits: &Limits,
        every: usize,
        out: &mut [f64],
    ) -> Result<(f64, f64, Option<f64>)> {
        let jn = self.model.joints;
        validate_limits(limits, jn)?;
        check_finite("tau", tau)?;
        if every == 0 {
            return Err(invalid("every", "must be >= 1"));
        }
        let keep = !out.is_empty();
        if keep {
            check_len("out", out.len(), tau.len().div_ceil(every) * jn)?;
        }
        let orders = if limits.acceleration.is_some() { 3 } else { 2 };
        // Pieces start on a kept sample, so each writes rows of its own.
        let chunks = split(tau.len()).div_ceil(every) * every;
        let inv_v: Vec<f64> = limits.velocity[..jn].iter().map(|v| 1.0 / v).collect();
        let inv_a: Option<Vec<f64>> = limits
            .acceleration
            .map(|a| a[..jn].iter().map(|v| 1.0 / v).collect());
        let measure = |t: &[f64], first: usize, o: &mut [f64]| {
            // Per-joint maxima in lanes of their own, so that the updates
            // vectorise; folded at the end.
            let (mut ep, mut ev, mut ea) = (vec![0.0f64; jn], vec![0.0f64; jn], vec![0.0f64; jn]);
            let (lower, upper) = (&limits.lower[..jn], &limits.upper[..jn]);
            self.each(
                t,
                first,
                orders,
                #[inline(always)]
                |i, th| {
                    let (q, v) = (&th[..jn], &th[jn..2 * jn]);
                    if keep && i % every == 0 {
                        o[i / every * jn..(i / every + 1) * jn].copy_from_slice(q);
                    }
                    for j in 0..jn {
                        let x = (q[j] - upper[j]).max(lower[j] - q[j]);
                        ep[j] = if x > ep[j] { x } else { ep[j] };
                        let r = v[j].abs() * inv_v[j];
                        ev[j] = if r > ev[j] { r } else { ev[j] };
                    }
                    if let Some(ia) = &inv_a {
                        let a = &th[2 * jn..3 * jn];
                        for j in 0..jn {
                            let r = a[j].abs() * ia[j];
                            ea[j] = if r > ea[j] { r } else { ea[j] };
                        }
                    }
                },
            )
            .map(|()| {
                let top = |e: &[f64]| e.iter().fold(0.0f64, |a, &b| a.max(b));
                [top(&ep), top(&ev), top(&ea)]
            })
        };
        let rows = chunks / every * jn;
        let parts = if chunks >= tau.len() {
            vec![measure(tau, 0, out)?]
        } else if keep {
            use rayon::prelude::*;
            tau.par_chunks(chunks)
                .zip(out.par_chunks_mut(rows))
                .enumerate()
                .map(|(c, (t, o))| measure(t, c * chunks, o))
                .collect::<Result<Vec<[f64; 3]>>>()?
        } else {
            use rayon::prelude::*;
            tau.par_chunks(chunks)
                .enumerate()
                .map(|(c, t)| measure(t, c * chunks, &mut []))
                .collect::<Result<Vec<[f64; 3]>>>()?
        };
        let e = parts.iter().fold([0.0f64; 3], |a, b| {
            [a[0].max(b[0]), a[1].max(b[1]), a[2].max(b[2])]
        });
        Ok((e[0], e[1], limits.acceleration.map(|_| e[2])))
    }

    /// Calls `f(i, theta)` for each `tau[i]` with the first `orders`
    /// derivatives of the output, `(orders, joints)`; `first` is the index of
    /// `tau[0]` in the caller's array (for error messages).
    fn each(
        &self,
        tau: &[f64],
        first: usize,
        orders: usize,
        f: impl FnMut(usize, &[f64]),
    ) -> Result<()> {
        fast_or_plain!(self.each_fast / each_impl(tau, first, orders, f))
    }

    /// [`Self::each`] compiled for AVX2 + FMA: the per-joint loops of the
    /// inlined evaluation vectorise 4-wide (no contraction, so the results
    /// are those of the plain build).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn each_fast(
        &self,
        tau: &[f64],
        first: usize,
        orders: usize,
        f: impl FnMut(usize, &[f64]),
    ) -> Result<()> {
        self.each_impl(tau, first, orders, f)
    }

    #[inline(always)]
    fn each_impl(
        &self,
        tau: &[f64],
        first: usize,
        orders: usize,
        mut f: impl FnMut(usize, &[f64]),
    ) -> Result<()> {
        let m = &self.model;
        let jn = m.joints;
        let (lo, hi) = m.domain();
        let mut tmp = vec![0.0; orders * jn];
        let mut th = vec![0.0; orders * jn];
        let (mut piece, mut seg) = (0, 0);
        for (i, &t) in tau.iter().enumerate() {
            let [u, u1, u2, _] = m.warp.eval_near(t, &mut piece);
            if !(u >= lo && u <= hi) {
                return Err(invalid(
                    "tau",
                    format!(
                        "tau[{}] = {t} s maps to beat {u}, outside the motion [{lo}, {hi}]",
                        first + i
                    ),
                ));
            }
            let mix = m.mix_in(m.segment_near(u, &mut seg), u);
            self.baked
                .theta(m, mix, u, u1, u2, orders, &mut tmp, &mut th);
            f(i, &th);
        }
        Ok(())
    }
}

/// Chunk length that spreads `n` evaluations over the calling thread's pool
/// ([`crate::par`]), a few chunks per thread so that a helper that wakes late
/// still takes a share (one chunk when `n` is too small to pay for a thread).
fn split(n: usize) -> usize {
    if n < 2048 {
        n.max(1)
    } else {
        crate::par::enter();
        n.div_ceil(4 * rayon::current_num_threads()).max(512)
    }
}

/// Check points in output time, sorted.
struct Points {
    tau: Vec<f64>,
    u: Vec<f64>,
    d1: Vec<f64>,
    d2: Vec<f64>,
    owner: Vec<u32>,
    /// Weights of `E = c0 g[p-1] + c1 g[p] + c2 g[p+1]` centred at `p`.
    stencil: Vec<[f64; 3]>,
    /// The stencil centres used at each point: itself, or where the point is
    /// a knot, beat, boundary or blend edge (where the checked quantities may
    /// kink) the neighbours on either side, so that no stencil straddles a kink.
    cent: Vec<[u32; 2]>,
}

fn build_points(m: &Model, opts: &Options) -> Result<Points> {
    let b = &m.bounds;
    let s_n = m.n_segments();
    let (u0, u1) = (b[0], b[s_n]);
    let tau0 = m.warp.inverse(u0);
    let tau1 = m.warp.inverse(u1);
    let delta = 1.0 / (opts.rate * opts.oversample as f64);
    let span = tau1 - tau0;
    // The uniform points lie on one lattice from the time of beat 0, so a
    // run over a window of beats checks the same points as a run over the
    // whole piece (and finds the same weights there).
    let anchor = m.warp.beat_times()[0];
    let k_lo = ((tau0 - anchor) / delta).ceil();
    let k_hi = ((tau1 - anchor) / delta).floor();
    let n_uni = (k_hi - k_lo + 1.0).max(0.0);
    if n_uni.is_nan() || n_uni > MAX_POINTS as f64 {
        return Err(invalid(
            "rate",
            format!(
                "{n_uni} check points over {span} s at {} Hz x {} are too many",
                opts.rate, opts.oversample
            ),
        ));
    }
    let n_uni = n_uni as usize;
    let k_lo = k_lo as i64;
    // Extra points in beats; `true` marks segment boundaries, which win ties.
    let mut extras: Vec<(f64, bool)> = b.iter().map(|&x| (x, true)).collect();
    let half = 0.5 * m.blend;
    for &x in &b[1..s_n] {
        extras.push((x - half, false));
        extras.push((x + half, false));
    }
    // Every layer's knots are among the finest layer's (the grids halve).
    for c in [&m.curves[0], &m.curves[m.n_layers()]] {
        let g = &c.grid;
        let k0 = ((u0 - g.origin) / g.spacing).ceil();
        let k1 = ((u1 - g.origin) / g.spacing).floor();
        if k1 - k0 > MAX_POINTS as f64 {
            return Err(invalid(
                "layers",
                "knot spacing is too fine for the check grid",
            ));
        }
        let mut k = k0;
        while k <= k1 {
            extras.push((g.origin + k * g.spacing, false));
            k += 1.0;
        }
    }
    let (mut k, k1) = (u0.ceil(), u1.floor());
    while k <= k1 {
        extras.push((k, false));
        k += 1.0;
    }
    extras.retain(|&(x, _)| x >= u0 && x <= u1);
    extras.sort_by(|a, b| a.0.total_cmp(&b.0));
    let min_gap = 0.25 * delta;
    // Kinks are kept however close: merging two would leave one inside a
    // stencil that assumes smoothness. Only coinciding ones (up to round-off)
    // are one point.
    let same = 1e-9 * delta;
    let mut kept: Vec<(f64, f64, bool)> = Vec::with_capacity(extras.len());
    for (x, prio) in extras {
        let t = m.warp.inverse(x);
        match kept.last_mut() {
            Some(last) if t - last.0 < same => {
                if prio && !last.2 {
                    *last = (t, x, prio);
                }
            }
            _ => kept.push((t, x, prio)),
        }
    }
    let total = n_uni + kept.len();
    let mut tau = Vec::with_capacity(total);
    let mut u = Vec::with_capacity(total);
    let mut d1 = Vec::with_capacity(total);
    let mut d2 = Vec::with_capacity(total);
    let mut brk = Vec::with_capacity(total);
    let mut owner = Vec::with_capacity(total);
    let (mut piece, mut seg) = (0, 0);
    // A kept point's beat is exact; a uniform one's is the warp's.
    let mut push = |t: f64, x: Option<f64>| {
        let w = m.warp.eval_near(t, &mut piece);
        brk.push(x.is_some());
        let x = x.unwrap_or(w[0]);
        tau.push(t);
        u.push(x);
        d1.push(w[1]);
        d2.push(w[2]);
        owner.push(m.segment_near(x, &mut seg) as u32);
    };
    let mut e = 0;
    for i in 0..n_uni {
        let t = anchor + (k_lo + i as i64) as f64 * delta;
        while e < kept.len() && kept[e].0 <= t {
            push(kept[e].0, Some(kept[e].1));
            e += 1;
        }
        let near_prev = e > 0 && t - kept[e - 1].0 < min_gap;
        let near_next = e < kept.len() && kept[e].0 - t < min_gap;
        if !(near_prev || near_next) {
            push(t, None);
        }
    }
    while e < kept.len() {
        push(kept[e].0, Some(kept[e].1));
        e += 1;
    }
    let n = tau.len();
    let mut stencil = vec![[0.0; 3]; n];
    for p in 1..n.saturating_sub(1) {
        let hm = tau[p] - tau[p - 1];
        let hp = tau[p + 1] - tau[p];
        let h = hm.max(hp);
        let c = TAYLOR * h * h / 8.0;
        let wp = 2.0 / (hp * (hm + hp));
        let wm = 2.0 / (hm * (hm + hp));
        stencil[p] = [c * wm, -c * (wm + wp), c * wp];
    }
    let smooth = |c: usize| c >= 1 && c + 1 < n && !brk[c];
    let cent = (0..n)
        .map(|p| {
            let l = p.checked_sub(1).filter(|&c| smooth(c));
            let r = Some(p + 1).filter(|&c| smooth(c));
            let [a, b] = match (smooth(p), l, r) {
                (true, _, _) => [p, p],
                (false, Some(a), Some(b)) => [a, b],
                (false, Some(a), None) | (false, None, Some(a)) => [a, a],
                (false, None, None) => [p, p],
            };
            [a as u32, b as u32]
        })
        .collect();
    Ok(Points {
        tau,
        u,
        d1,
        d2,
        owner,
        stencil,
        cent,
    })
}

/// Bounds of the checked quantities (position, velocity, acceleration) of one joint.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    lo: [f64; 3],
    hi: [f64; 3],
}

impl Bounds {
    fn new(lower: f64, upper: f64, v: f64, a: f64, shrink: f64) -> Self {
        let range = upper - lower;
        let d = if range.is_finite() {
            shrink * range
        } else {
            shrink
        };
        let v = v * (1.0 - shrink);
        let a = a * (1.0 - shrink);
        Self {
            lo: [lower + d, -v, -a],
            hi: [upper - d, v, a],
        }
    }

    #[inline]
    fn active(&self, m: usize) -> bool {
        self.lo[m] > f64::NEG_INFINITY || self.hi[m] < f64::INFINITY
    }
}

/// Per-segment data: with `Q` the part fixed by the reference and the
/// neighbours, and `P_k` layer k's term under this segment's own weight, so
/// that `theta^(m) = Q^(m) + sum_k w_k(a) P_k^(m)`, curve `c` holds the
/// output-time derivatives `m` of `S_c = Q + sum_(i<c) P_i` at every check
/// point of the segment's extended range (attenuating layer `k` moves theta
/// from `S_k` to `S_(k+1)`). Layout `[point][curve][m][joint]`, so that the
/// searches run over all joints at once.
struct SegData {
    p0: usize,
    n: usize,
    /// The joints held, one lane each.
    cols: Vec<usize>,
    /// Their search bounds, `[m * lanes + lane]`.
    bounds: LaneBounds,
    curves: usize,
    orders: usize,
    /// No lane's positions can reach the bounds here (see [`Engine::positions_clear`]).
    pos_skip: bool,
    /// Per lane: its positions cannot reach the bounds here.
    pos_clear: Vec<bool>,
    /// Built for all joints without neighbours' levels (reusable by the next).
    plain: bool,
    /// Rows of `v` (a power of two, at least `n`).
    slots: usize,
    /// Whether `v` holds the positions (`m = 0`): a plain build leaves them
    /// out where no lane's positions can reach the bounds.
    has_pos: bool,
    v: Vec<f64>,
    /// Per point: 0 own constant weights, 1 left blend zone, 2 right blend
    /// zone, 3 a neighbour's constant weights.
    side: Vec<u8>,
}

impl SegData {
    fn new() -> Self {
        Self {
            p0: 0,
            n: 0,
            cols: Vec::new(),
            bounds: LaneBounds {
                lo: Vec::new(),
                hi: Vec::new(),
            },
            curves: 0,
            orders: 0,
            pos_skip: false,
            pos_clear: Vec::new(),
            plain: false,
            slots: 1,
            has_pos: true,
            v: Vec::new(),
            side: Vec::new(),
        }
    }

    /// Offset of `S_c^(m)` for all lanes at local point `q`.
    #[inline(always)]
    fn at(&self, q: usize, c: usize, m: usize) -> usize {
        ((self.slot(q) * self.curves + c) * self.orders + m) * self.cols.len()
    }

    /// Row of local point `q` in `v`, a ring over the global point index:
    /// consecutive ranges share their overlap without moving it.
    #[inline(always)]
    fn slot(&self, q: usize) -> usize {
        (self.p0 + q) & (self.slots - 1)
    }
}

/// Bounds of all joints for one tolerance, `[m * joints + j]`.
struct LaneBounds {
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl LaneBounds {
    fn new(b: &[Bounds]) -> Self {
        let jn = b.len();
        let mut lo = vec![0.0; 3 * jn];
        let mut hi = vec![0.0; 3 * jn];
        for (j, x) in b.iter().enumerate() {
            for m in 0..3 {
                lo[m * jn + j] = x.lo[m];
                hi[m * jn + j] = x.hi[m];
            }
        }
        Self { lo, hi }
    }
}

/// Per-lane inputs and results of a search in the blend iterations.
struct Lanes {
    /// `[q * lanes + lane]`: whether the point counts for the lane.
    mask: Vec<bool>,
    want: Vec<bool>,
    caps: Vec<f64>,
    found: Vec<Option<f64>>,
}

/// Sets the [`Lanes`] inputs from the segment data.
type WantFn<'a> = dyn FnMut(&Engine, &SegData, &mut Lanes) + 'a;

/// Per joint, a bound on the overshoot term `E` of positions at every
/// level, blend and beat: `|E| <= TAYLOR h^2 / 8 max|theta''|`, with
/// `|theta''|` bounded through the differenced coefficients (the convex hull
/// of a B-spline's derivative), the blend weights' derivatives and the warp.
fn position_overshoot(m: &Model, pts: &Points) -> Vec<f64> {
    let jn = m.joints;
    // Per curve and joint: max|.|, max|'|, max|''| (in u), rows outer so that
    // the joints of a row are read together.
    let stats = |c: &OwnedCurve| {
        let rows = c.grid.n_coefficients();
        let h = c.grid.spacing;
        let (mut d0, mut d1, mut d2) = (vec![0.0f64; jn], vec![0.0f64; jn], vec![0.0f64; jn]);
        for r in 0..rows {
            let v0 = &c.coef[r * jn..(r + 1) * jn];
            for j in 0..jn {
                d0[j] = d0[j].max(v0[j].abs());
            }
            if r + 1 < rows {
                let v1 = &c.coef[(r + 1) * jn..(r + 2) * jn];
                for j in 0..jn {
                    d1[j] = d1[j].max((v1[j] - v0[j]).abs() / h);
                }
            }
            if r + 2 < rows {
                let (v1, v2) = (
                    &c.coef[(r + 1) * jn..(r + 2) * jn],
                    &c.coef[(r + 2) * jn..(r + 3) * jn],
                );
                for j in 0..jn {
                    d2[j] = d2[j].max((v2[j] - 2.0 * v1[j] + v0[j]).abs() / (h * h));
                }
            }
        }
        (d0, d1, d2)
    };
    let u1 = pts.d1.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
    let u2 = pts.d2.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
    let h = pts.tau.windows(2).fold(0.0f64, |a, w| a.max(w[1] - w[0]));
    // max|alpha'| = 15/8 and max|alpha''| = 10/sqrt(3) on [0, 1].
    let (w1, w2) = (1.875 / m.blend, 5.774 / (m.blend * m.blend));
    let r = stats(&m.curves[0]);
    let layers: Vec<_> = m.curves[1..].iter().map(stats).collect();
    (0..jn)
        .map(|j| {
            let (mut b1, mut b2) = (r.1[j], r.2[j]);
            for (k, f) in layers.iter().enumerate() {
                // d_0 = f_0 - r.
                let [d0, d1, d2] = if k == 0 {
                    [f.0[j] + r.0[j], f.1[j] + r.1[j], f.2[j] + r.2[j]]
                } else {
                    [f.0[j], f.1[j], f.2[j]]
                };
                b1 += d1 + w1 * d0;
                b2 += d2 + 2.0 * w1 * d1 + w2 * d0;
            }
            TAYLOR * h * h / 8.0 * (b2 * u1 * u1 + b1 * u2)
        })
        .collect()
}

/// Runs of 4-joint chunks holding at least one `true` lane, as `[j0, j1)`:
/// the vector loops skip the chunks with nothing to do.
fn spans(lanes: &[bool]) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for j0 in (0..lanes.len()).step_by(4) {
        let j1 = (j0 + 4).min(lanes.len());
        if lanes[j0..j1].iter().any(|&x| x) {
            match out.last_mut() {
                Some(last) if last.1 == j0 => last.1 = j1,
                _ => out.push((j0, j1)),
            }
        }
    }
    out
}

/// Whether the CPU runs the AVX2 + FMA builds of the hot loops.
#[cfg(target_arch = "x86_64")]
#[inline]
fn fast_cpu() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// One check point's rows for every joint (see [`narrow`]).
struct Rows<'a> {
    /// `S_k` and `S_(k+1)` at the point.
    aq: &'a [f64],
    bq: &'a [f64],
    /// The same at the three stencil points.
    a: [&'a [f64]; 3],
    b: [&'a [f64]; 3],
    lo: &'a [f64],
    hi: &'a [f64],
    mask: &'a [bool],
}

/// Narrows each joint's `[xlo, xhi]` to the `x` with `lo <= g +- E <= hi`
/// at one check point, `g = S_k + x (S_(k+1) - S_k)`. Branch-free.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn narrow(r: &Rows, w: [f64; 3], xlo: &mut [f64], xhi: &mut [f64]) {
    const INF: f64 = f64::INFINITY;
    let n = xlo.len();
    let (xhi, aq, bq) = (&mut xhi[..n], &r.aq[..n], &r.bq[..n]);
    let (a0, a1, a2) = (&r.a[0][..n], &r.a[1][..n], &r.a[2][..n]);
    let (b0, b1, b2) = (&r.b[0][..n], &r.b[1][..n], &r.b[2][..n]);
    let (lo, hi, mask) = (&r.lo[..n], &r.hi[..n], &r.mask[..n]);
    // The constraints are affine in x: where they hold at both ends of a
    // lane's interval they hold on all of it. A pass without divisions finds
    // whether any lane must narrow at all (at most points none binds).
    let mut need = false;
    for j in 0..n {
        let a = aq[j];
        let s = bq[j] - a;
        let ea = w[0] * a0[j] + w[1] * a1[j] + w[2] * a2[j];
        let eb = w[0] * (b0[j] - a0[j]) + w[1] * (b1[j] - a1[j]) + w[2] * (b2[j] - a2[j]);
        let (x0, x1) = (xlo[j], xhi[j]);
        let (l, h) = (lo[j], hi[j]);
        let mut inside = true;
        for (aa, bb) in [(a + ea, s + eb), (a - ea, s - eb)] {
            let (g0, g1) = (aa + x0 * bb, aa + x1 * bb);
            inside &= g0 >= l && g0 <= h && g1 >= l && g1 <= h;
        }
        need |= mask[j] && x0 <= x1 && !inside;
    }
    if !need {
        return;
    }
    for j in 0..n {
        let a = aq[j];
        let s = bq[j] - a;
        let ea = w[0] * a0[j] + w[1] * a1[j] + w[2] * a2[j];
        let eb = w[0] * (b0[j] - a0[j]) + w[1] * (b1[j] - a1[j]) + w[2] * (b2[j] - a2[j]);
        let pen = if mask[j] { 0.0 } else { INF };
        let (l, h) = (lo[j] - pen, hi[j] + pen);
        let (mut x0, mut x1) = (xlo[j], xhi[j]);
        for (aa, bb) in [(a + ea, s + eb), (a - ea, s - eb)] {
            let rcp = 1.0 / bb;
            let (u, v) = ((l - aa) * rcp, (h - aa) * rcp);
            let (umin, umax) = if u < v { (u, v) } else { (v, u) };
            // A flat constraint holds for every x or for none.
            let inside = aa >= l && aa <= h;
            let zero = bb == 0.0;
            let t0 = if zero {
                if inside {
                    -INF
                } else {
                    INF
                }
            } else {
                umin
            };
            let t1 = if zero {
                if inside {
                    INF
                } else {
                    -INF
                }
            } else {
                umax
            };
            x0 = if t0 > x0 { t0 } else { x0 };
            x1 = if t1 < x1 { t1 } else { x1 };
        }
        xlo[j] = x0;
        xhi[j] = x1;
    }
}

/// Clears `ok[j]` where `g +- E` at fraction `x[j]` leaves the bounds.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn test_row(r: &Rows, w: [f64; 3], x: &[f64], ok: &mut [bool]) {
    let n = ok.len();
    let (x, aq, bq) = (&x[..n], &r.aq[..n], &r.bq[..n]);
    let (a0, a1, a2) = (&r.a[0][..n], &r.a[1][..n], &r.a[2][..n]);
    let (b0, b1, b2) = (&r.b[0][..n], &r.b[1][..n], &r.b[2][..n]);
    let (lo, hi, mask) = (&r.lo[..n], &r.hi[..n], &r.mask[..n]);
    for j in 0..n {
        let g = |a: f64, b: f64| a + x[j] * (b - a);
        let f = g(aq[j], bq[j]);
        let e = (w[0] * g(a0[j], b0[j]) + w[1] * g(a1[j], b1[j]) + w[2] * g(a2[j], b2[j])).abs();
        let inside = f + e <= hi[j] && f - e >= lo[j];
        ok[j] &= !mask[j] | inside;
    }
}

/// Sets `out[j]` where `f +- E` (E from the stencil rows) leaves the bounds.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn bind_row(
    f: &[f64],
    a: [&[f64]; 3],
    w: [f64; 3],
    lo: &[f64],
    hi: &[f64],
    mask: &[bool],
    out: &mut [bool],
) {
    let n = out.len();
    let (f, a0, a1, a2) = (&f[..n], &a[0][..n], &a[1][..n], &a[2][..n]);
    let (lo, hi, mask) = (&lo[..n], &hi[..n], &mask[..n]);
    for j in 0..n {
        let e = (w[0] * a0[j] + w[1] * a1[j] + w[2] * a2[j]).abs();
        let inside = f[j] + e <= hi[j] && f[j] - e >= lo[j];
        out[j] |= mask[j] & !inside;
    }
}

/// The interval of `u` on `g` and the basis weights that give a curve's
/// output-time derivatives there (`u1`, `u2`: the warp's rates), so that
/// the chain rule costs nothing per lane.
#[inline(always)]
fn chain_weights(g: &Grid, u: f64, u1: f64, u2: f64) -> (usize, [[f64; 4]; 3]) {
    let x = ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
    let i = (x.floor() as usize).min(g.n_intervals - 1);
    let t = x - i as f64;
    let h = g.spacing;
    let (b0, b1) = (basis(t, 0), basis(t, 1).map(|v| v / h));
    let b2 = basis(t, 2).map(|v| v / (h * h));
    let mut b = [[0.0; 4]; 3];
    for r in 0..4 {
        b[0][r] = b0[r];
        b[1][r] = b1[r] * u1;
        b[2][r] = b2[r] * u1 * u1 + b1[r] * u2;
    }
    (i, b)
}

/// Where [`Engine::cumulative`] writes: the lanes `cols` of `jn` joints.
struct CurveRows<'a> {
    jn: usize,
    orders: usize,
    /// The lowest order written (1: positions are not needed).
    m0: usize,
    cols: &'a [usize],
    all: bool,
}

impl CurveRows<'_> {
    /// Curve `c` (coefficients `coef`, interval `i`, weights `b`) into `out`.
    #[inline(always)]
    fn put(&self, i: usize, b: &[[f64; 4]; 3], coef: &[f64], c: usize, out: &mut [f64]) {
        let (jn, orders, w) = (self.jn, self.orders, self.cols.len());
        let rows = &coef[i * jn..(i + 4) * jn];
        let (c0, rest) = rows.split_at(jn);
        let (c1, rest) = rest.split_at(jn);
        let (c2, c3) = rest.split_at(jn);
        for (mm, bm) in b.iter().enumerate().take(orders).skip(self.m0) {
            let o = &mut out[(c * orders + mm) * w..(c * orders + mm + 1) * w];
            if self.all {
                spline_row(*bm, [c0, c1, c2, c3], o);
            } else {
                for (o, &j) in o.iter_mut().zip(self.cols) {
                    *o = bm[0] * c0[j] + bm[1] * c1[j] + bm[2] * c2[j] + bm[3] * c3[j];
                }
            }
        }
    }
}

/// `row[j] = sum_r (a[r] p_r[j] + b[r] q_r[j])` over two blocks of four rows.
#[inline(always)]
fn spline_row2(a: [f64; 4], p: [&[f64]; 4], b: [f64; 4], q: [&[f64]; 4], row: &mut [f64]) {
    let n = row.len();
    let (p0, p1, p2, p3) = (&p[0][..n], &p[1][..n], &p[2][..n], &p[3][..n]);
    let (q0, q1, q2, q3) = (&q[0][..n], &q[1][..n], &q[2][..n], &q[3][..n]);
    for j in 0..n {
        row[j] = a[0] * p0[j]
            + a[1] * p1[j]
            + a[2] * p2[j]
            + a[3] * p3[j]
            + (b[0] * q0[j] + b[1] * q1[j] + b[2] * q2[j] + b[3] * q3[j]);
    }
}

/// `row[j] = sum_r b[r] c_r[j]` over the four coefficient rows.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn spline_row(b: [f64; 4], c: [&[f64]; 4], row: &mut [f64]) {
    let n = row.len();
    let (c0, c1, c2, c3) = (&c[0][..n], &c[1][..n], &c[2][..n], &c[3][..n]);
    for j in 0..n {
        row[j] = b[0] * c0[j] + b[1] * c1[j] + b[2] * c2[j] + b[3] * c3[j];
    }
}

/// Where [`Engine::build`] writes the curves of one check point, and the
/// warp rates that take their u-derivatives to output time. A method rather
/// than a closure, so that it is inlined into the AVX2 builds.
struct Chain {
    row0: usize,
    stride: usize,
    jn: usize,
    orders: usize,
    u1: f64,
    u2: f64,
}

impl Chain {
    /// Writes chain(acc) as curve `c`.
    #[inline(always)]
    fn write(&self, v: &mut [f64], acc: &[f64], c: usize) {
        let (jn, u1, u2) = (self.jn, self.u1, self.u2);
        let o = self.row0 + c * self.stride;
        let (a0, a1) = acc.split_at(jn);
        let out = &mut v[o..o + self.stride];
        let (o0, rest) = out.split_at_mut(jn);
        let (o1, o2) = rest.split_at_mut(jn);
        o0.copy_from_slice(a0);
        if self.orders > 2 {
            let (a1, a2) = a1.split_at(jn);
            for j in 0..jn {
                o1[j] = a1[j] * u1;
                o2[j] = a2[j] * u1 * u1 + a1[j] * u2;
            }
        } else {
            for j in 0..jn {
                o1[j] = a1[j] * u1;
            }
        }
    }
}

struct Engine<'a> {
    model: &'a Model,
    fine: &'a Fine,
    fail_fast: bool,
    pts: &'a Points,
    orders: usize,
    search: Vec<Bounds>,
    search_lanes: LaneBounds,
    detect: Vec<Bounds>,
    detect_lanes: LaneBounds,
    raw_lanes: LaneBounds,
    /// Per joint, a bound on the positions' overshoot term (see [`position_overshoot`]).
    pos_e: Vec<f64>,
}

struct Scratch {
    vals: Vec<f64>,
    acc: Vec<f64>,
    xlo: Vec<f64>,
    xhi: Vec<f64>,
}

impl Scratch {
    fn new(eng: &Engine) -> Self {
        let jn = eng.model.joints;
        Self {
            vals: vec![0.0; eng.model.curves.len() * eng.orders * jn],
            acc: vec![0.0; 3 * jn],
            xlo: vec![0.0; jn],
            xhi: vec![0.0; jn],
        }
    }
}

impl Engine<'_> {
    #[inline(always)]
    fn range(&self, s: usize) -> (usize, usize) {
        let b = &self.model.bounds;
        let half = 0.5 * self.model.blend;
        let lo = (b[s] - half).max(b[0]) - U_SLACK;
        let hi = (b[s + 1] + half).min(b[b.len() - 1]) + U_SLACK;
        let p0 = self.pts.u.partition_point(|&x| x < lo);
        let p1 = self.pts.u.partition_point(|&x| x <= hi);
        (p0, p1)
    }

    /// Fills `d` for segment `s`; with `levels`, the neighbours' weights are
    /// blended in (Eq. 16), else the segment's weights hold on its whole range.
    #[inline(always)]
    fn build(
        &self,
        s: usize,
        levels: Option<&[f64]>,
        cols: &[usize],
        d: &mut SegData,
        sc: &mut Scratch,
    ) {
        let m = self.model;
        let (jn, l_n, orders) = (cols.len(), m.n_layers(), self.orders);
        let all = jn == m.joints;
        let (p0, p1) = self.range(s);
        let n = p1 - p0;
        let stride = orders * jn;
        let row = (l_n + 1) * stride;
        // Without neighbours' levels the values at a point do not depend on
        // the segment: pass 0 reuses the overlap of consecutive ranges.
        let plain = levels.is_none() && all;
        let pos_clear = if n > 0 {
            let (ulo, uhi) = (self.pts.u[p0], self.pts.u[p1 - 1]);
            let mut c = std::mem::take(&mut d.pos_clear);
            self.positions_clear(ulo, uhi, cols, &mut c);
            c
        } else {
            let mut c = std::mem::take(&mut d.pos_clear);
            c.clear();
            c.resize(cols.len(), true);
            c
        };
        let pos_skip = pos_clear.iter().all(|&x| x);
        let has_pos = !(plain && pos_skip);
        let kept = if plain
            && d.plain
            && (d.has_pos || !has_pos)
            && n <= d.slots
            && p0 >= d.p0
            && p0 < d.p0 + d.n
        {
            (d.p0 + d.n).min(p1) - p0
        } else {
            d.slots = n.next_power_of_two().max(d.slots);
            0
        };
        d.pos_clear = pos_clear;
        d.pos_skip = pos_skip;
        // Kept rows have positions only if the ones before did too.
        d.has_pos = has_pos && (kept == 0 || d.has_pos);
        d.plain = plain;
        d.p0 = p0;
        d.n = n;
        d.cols.clear();
        d.cols.extend_from_slice(cols);
        d.curves = l_n + 1;
        d.orders = orders;
        d.bounds.lo.clear();
        d.bounds.hi.clear();
        for mm in 0..3 {
            for &j in cols {
                d.bounds.lo.push(self.search_lanes.lo[mm * m.joints + j]);
                d.bounds.hi.push(self.search_lanes.hi[mm * m.joints + j]);
            }
        }
        // Every value is written below, so stale contents need no zeroing.
        d.v.resize(d.slots * row, 0.0);
        d.side.clear();
        let mut seg = s;
        for (q, p) in (p0..p1).enumerate() {
            let u = self.pts.u[p];
            let (u1, u2) = (self.pts.d1[p], self.pts.d2[p]);
            // Own weight factor beta (and its u-derivatives) and the other segment.
            let mix = m.mix_in(m.segment_near(u, &mut seg), u);
            let (side, beta, other) = match mix {
                Mix::Const(t) if t == s => (0, [1.0, 0.0, 0.0], None),
                Mix::Const(t) => (3, [0.0, 0.0, 0.0], Some(t)),
                Mix::Blend { left, alpha } if left + 1 == s => {
                    (1, [1.0 - alpha[0], -alpha[1], -alpha[2]], Some(left))
                }
                Mix::Blend { left, alpha } if left == s => (2, alpha, Some(s + 1)),
                // A point of a farther zone (only with blends longer than a
                // segment, which `scale` refuses): the neighbour's weights.
                Mix::Blend { left, .. } => (3, [0.0, 0.0, 0.0], Some(left)),
            };
            d.side.push(side);
            if q < kept {
                continue;
            }
            let row0 = d.slot(q) * row;
            let (lv, t) = match (levels, other) {
                (Some(lv), Some(t)) => (lv, t),
                _ => {
                    self.cumulative(u, u1, u2, cols, all, d.has_pos, &mut d.v[row0..row0 + row]);
                    continue;
                }
            };
            if all {
                m.eval_curves(u, orders, &mut sc.vals);
            } else {
                m.eval_cols(u, orders, cols, &mut sc.vals);
            }
            let acc = &mut sc.acc[..stride];
            let vals = &sc.vals;
            let chain = Chain {
                row0,
                stride,
                jn,
                orders,
                u1,
                u2,
            };
            // Neighbours' levels blended in.
            let gamma = [1.0 - beta[0], -beta[1], -beta[2]];
            let r = &vals[..stride];
            // d_k^(n) for joint j.
            let dk = |k: usize, nn: usize, j: usize| {
                let x = vals[(k + 1) * stride + nn * jn + j];
                if k == 0 {
                    x - r[nn * jn + j]
                } else {
                    x
                }
            };
            // Leibniz: (c * d)^(n) for a weight factor c(u).
            let mixed = |c: &[f64; 3], k: usize, nn: usize, j: usize| match nn {
                0 => c[0] * dk(k, 0, j),
                1 => c[0] * dk(k, 1, j) + c[1] * dk(k, 0, j),
                _ => c[0] * dk(k, 2, j) + 2.0 * c[1] * dk(k, 1, j) + c[2] * dk(k, 0, j),
            };
            for j in 0..jn {
                for nn in 0..orders {
                    let mut x = r[nn * jn + j];
                    for k in 0..l_n {
                        let wo = weight(lv[t * m.joints + cols[j]], k);
                        if wo != 0.0 {
                            x += wo * mixed(&gamma, k, nn, j);
                        }
                    }
                    acc[nn * jn + j] = x;
                }
            }
            chain.write(&mut d.v, acc, 0);
            for k in 0..l_n {
                for j in 0..jn {
                    for nn in 0..orders {
                        acc[nn * jn + j] += mixed(&beta, k, nn, j);
                    }
                }
                chain.write(&mut d.v, acc, k + 1);
            }
        }
    }

    /// `S_c` (`c = 0..=L`, [`Fine`]) of the lanes `cols` at beat `u` (warp
    /// rates `u1`, `u2`) into `out[(c * orders + m) * lanes + lane]`, in
    /// output time: the chain rule is folded into the basis weights.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn cumulative(
        &self,
        u: f64,
        u1: f64,
        u2: f64,
        cols: &[usize],
        all: bool,
        positions: bool,
        out: &mut [f64],
    ) {
        let (jn, orders) = (self.model.joints, self.orders);
        let lanes = CurveRows {
            jn,
            orders,
            m0: usize::from(!positions),
            cols,
            all,
        };
        let fine = self.fine;
        let (i, b) = chain_weights(&fine.grid, u, u1, u2);
        match &fine.reference {
            Some(r) => lanes.put(i, &b, r, 0, out),
            None => {
                let r = &self.model.curves[0];
                let (ri, rb) = chain_weights(&r.grid, u, u1, u2);
                lanes.put(ri, &rb, &r.coef, 0, out);
            }
        }
        for (c, coef) in fine.cum.iter().enumerate() {
            lanes.put(i, &b, coef, c + 1, out);
        }
    }

    /// Whether joint `j`'s positions stay clear of its search bounds on
    /// `[ulo, uhi]` at every level and blend: theta is pointwise a convex
    /// combination of the cumulative curves `S_0 = r`,
    /// `S_c = f_0 + .. + f_(c-1)` (a blend mixes two such), each inside the
    /// hull of its coefficients there on the finest grid, and the overshoot
    /// term is bounded.
    #[inline(always)]
    fn positions_clear(&self, ulo: f64, uhi: f64, cols: &[usize], out: &mut Vec<bool>) {
        let jn = self.model.joints;
        let (mut lo, mut hi) = (vec![f64::INFINITY; jn], vec![f64::NEG_INFINITY; jn]);
        let hull = |g: &Grid, coef: &[f64], lo: &mut [f64], hi: &mut [f64]| {
            let row = |u: f64| {
                let x = ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
                (x.floor() as usize).min(g.n_intervals - 1)
            };
            for r in row(ulo)..=row(uhi) + 3 {
                let v = &coef[r * jn..(r + 1) * jn];
                for j in 0..jn {
                    lo[j] = lo[j].min(v[j]);
                    hi[j] = hi[j].max(v[j]);
                }
            }
        };
        let fine = self.fine;
        let g = &fine.grid;
        match &fine.reference {
            Some(r) => hull(g, r, &mut lo, &mut hi),
            None => {
                let r = &self.model.curves[0];
                hull(&r.grid, &r.coef, &mut lo, &mut hi);
            }
        }
        let x = |u: f64| ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
        let r0 = (x(ulo).floor() as usize).min(g.n_intervals - 1);
        let r1 = (x(uhi).floor() as usize).min(g.n_intervals - 1) + 3;
        for r in r0..=r1 {
            for f in &fine.cum {
                let v = &f[r * jn..(r + 1) * jn];
                for j in 0..jn {
                    lo[j] = lo[j].min(v[j]);
                    hi[j] = hi[j].max(v[j]);
                }
            }
        }
        out.clear();
        out.extend(cols.iter().map(|&j| {
            let (b, e) = (&self.search[j], self.pos_e[j]);
            lo[j] - e > b.lo[0] && hi[j] + e < b.hi[0]
        }));
    }

    /// The one or two stencils (local centre, weights) for local point `q`
    /// of a range `p0..p0 + n`; zero weights on ranges too short for any.
    #[inline(always)]
    fn stencils(&self, p0: usize, n: usize, q: usize) -> ([(usize, [f64; 3]); 2], usize) {
        if n < 3 {
            return ([(q, [0.0; 3]); 2], 1);
        }
        let cen = self.pts.cent[p0 + q];
        let (ca, cb) = (
            (cen[0] as usize).saturating_sub(p0).clamp(1, n - 2),
            (cen[1] as usize).saturating_sub(p0).clamp(1, n - 2),
        );
        let (a, b) = (
            (ca, self.pts.stencil[p0 + ca]),
            (cb, self.pts.stencil[p0 + cb]),
        );
        if a.0 == b.0 {
            ([a, a], 1)
        } else {
            ([a, b], 2)
        }
    }

    /// Per lane of a plain build `d`, whether curve `S_c` keeps the velocity
    /// search bound at every check point of the range, overshoot term
    /// included: by the hulls of its differenced coefficients (which bound its
    /// derivatives) and bounds on the warp's derivatives. The point checks of
    /// that curve then need not run. Only without acceleration limits (else
    /// every lane is `false`).
    #[inline(always)]
    fn quiet(&self, d: &SegData, c: usize, out: &mut Vec<bool>) {
        let jn = d.cols.len();
        out.clear();
        out.resize(jn, false);
        if self.orders > 2 || d.n < 3 || jn != self.model.joints {
            return;
        }
        let (p0, p1) = (d.p0, d.p0 + d.n);
        let tau = &self.pts.tau[p0..p1];
        let [u1, u2, u3] = self.model.warp.rate_bounds(tau[0], tau[d.n - 1]);
        let h = tau.windows(2).fold(0.0f64, |a, w| a.max(w[1] - w[0]));
        let (grid, coef) = match (c, &self.fine.reference) {
            (0, Some(r)) => (&self.fine.grid, &r[..]),
            (0, None) => (&self.model.curves[0].grid, &self.model.curves[0].coef[..]),
            _ => (&self.fine.grid, &self.fine.cum[c - 1][..]),
        };
        let row = |u: f64| {
            let x = ((u - grid.origin) / grid.spacing).clamp(0.0, grid.n_intervals as f64);
            (x.floor() as usize).min(grid.n_intervals - 1)
        };
        let (r0, r1) = (row(self.pts.u[p0]), row(self.pts.u[p1 - 1]) + 3);
        // Largest first, second and third differences per joint.
        let mut dd = vec![[0.0f64; 3]; jn];
        for r in r0..=r1 {
            let at = |k: usize| &coef[(r + k) * jn..(r + k + 1) * jn];
            let c0 = at(0);
            if r < r1 {
                let c1 = at(1);
                for j in 0..jn {
                    dd[j][0] = dd[j][0].max((c1[j] - c0[j]).abs());
                }
            }
            if r + 1 < r1 {
                let (c1, c2) = (at(1), at(2));
                for j in 0..jn {
                    dd[j][1] = dd[j][1].max((c2[j] - 2.0 * c1[j] + c0[j]).abs());
                }
            }
            if r + 2 < r1 {
                let (c1, c2, c3) = (at(1), at(2), at(3));
                for j in 0..jn {
                    let x = c3[j] - 3.0 * c2[j] + 3.0 * c1[j] - c0[j];
                    dd[j][2] = dd[j][2].max(x.abs());
                }
            }
        }
        let s = grid.spacing;
        for (j, o) in out.iter_mut().enumerate() {
            let (d1, d2, d3) = (dd[j][0] / s, dd[j][1] / (s * s), dd[j][2] / (s * s * s));
            // |v| <= d1 u1 and |v''| <= d3 u1^3 + 3 d2 u1 u2 + d1 u3 between kinks.
            let e = TAYLOR * h * h / 8.0 * (d3 * u1 * u1 * u1 + 3.0 * d2 * u1 * u2 + d1 * u3);
            *o = d1 * u1 + e <= d.bounds.hi[jn + j] * (1.0 - 1e-9);
        }
    }

    /// Per point and joint (`out[q * joints + j]`), whether the reference
    /// (`S_0`) meets the search bounds.
    #[inline(always)]
    fn ref_ok(&self, d: &SegData, skip: &[bool], out: &mut Vec<bool>) {
        let jn = d.cols.len();
        let b = &d.bounds;
        out.clear();
        out.resize(d.n * jn, true);
        if skip.iter().all(|&x| x) {
            return;
        }
        let m0 = usize::from(d.pos_skip);
        for q in 0..d.n {
            let (sts, ns) = self.stencils(d.p0, d.n, q);
            let o = &mut out[q * jn..(q + 1) * jn];
            for &(c, w) in &sts[..ns] {
                let (cm, cp) = (c.saturating_sub(1), (c + 1).min(d.n - 1));
                for m in m0..self.orders {
                    let f = &d.v[d.at(q, 0, m)..][..jn];
                    let (lo, hi) = (&b.lo[m * jn..][..jn], &b.hi[m * jn..][..jn]);
                    let g0 = &d.v[d.at(cm, 0, m)..][..jn];
                    let g1 = &d.v[d.at(c, 0, m)..][..jn];
                    let g2 = &d.v[d.at(cp, 0, m)..][..jn];
                    for j in 0..jn {
                        let e = (w[0] * g0[j] + w[1] * g1[j] + w[2] * g2[j]).abs();
                        o[j] &= skip[j] | (f[j] + e <= hi[j] && f[j] - e >= lo[j]);
                    }
                }
            }
        }
    }

    /// Calls `f(rows, w, j0, j1)` for every point and stencil of `d`, every
    /// checked order `m` with `on(m)` and every run `j0..j1` of `lanes`, with
    /// `S_k`, `S_(k+1)`, the bounds and the mask of those lanes: the traversal
    /// the searches of layer `k` share.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn for_rows(
        &self,
        d: &SegData,
        k: usize,
        mask: &[bool],
        lanes: &[bool],
        on: impl Fn(usize) -> bool,
        mut f: impl FnMut(&Rows, [f64; 3], usize, usize),
    ) {
        let jn = d.cols.len();
        let b = &d.bounds;
        let spans = spans(lanes);
        for q in 0..d.n {
            let (sts, ns) = self.stencils(d.p0, d.n, q);
            for &(c, w) in &sts[..ns] {
                let (cm, cp) = (c.saturating_sub(1), (c + 1).min(d.n - 1));
                let mrow = &mask[q * jn..(q + 1) * jn];
                for m in (0..self.orders).filter(|&m| on(m)) {
                    let sl = |qq: usize| &d.v[d.at(qq, k, m)..][..jn];
                    let sh = |qq: usize| &d.v[d.at(qq, k + 1, m)..][..jn];
                    let (aq, bq) = (sl(q), sh(q));
                    let (a0, a1, a2) = (sl(cm), sl(c), sl(cp));
                    let (b0, b1, b2) = (sh(cm), sh(c), sh(cp));
                    let (lo, hi) = (&b.lo[m * jn..][..jn], &b.hi[m * jn..][..jn]);
                    for &(j0, j1) in &spans {
                        let rows = Rows {
                            aq: &aq[j0..j1],
                            bq: &bq[j0..j1],
                            a: [&a0[j0..j1], &a1[j0..j1], &a2[j0..j1]],
                            b: [&b0[j0..j1], &b1[j0..j1], &b2[j0..j1]],
                            lo: &lo[j0..j1],
                            hi: &hi[j0..j1],
                            mask: &mrow[j0..j1],
                        };
                        f(&rows, w, j0, j1);
                    }
                }
            }
        }
    }

    /// Narrows `[xlo_j, xhi_j]` of every joint to the fractions `x` of layer
    /// `k` that meet the search bounds on the points where `mask[q * joints + j]`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn interval_lanes(
        &self,
        d: &SegData,
        k: usize,
        mask: &[bool],
        orders: &[bool; 3],
        lanes: &[bool],
        xlo: &mut [f64],
        xhi: &mut [f64],
    ) {
        let jn = d.cols.len();
        let xlo = &mut xlo[..jn];
        let xhi = &mut xhi[..jn];
        self.for_rows(
            d,
            k,
            mask,
            lanes,
            #[inline(always)]
            |m| orders[m],
            #[inline(always)]
            |rows, w, j0, j1| {
                narrow(rows, w, &mut xlo[j0..j1], &mut xhi[j0..j1]);
            },
        );
    }

    /// Per joint in `lanes`, whether the level `k + x[j]` meets the search
    /// bounds on the masked points (cheap: no divisions), into `ok`.
    #[inline(always)]
    fn test_lanes(
        &self,
        d: &SegData,
        k: usize,
        x: &[f64],
        mask: &[bool],
        lanes: &[bool],
        ok: &mut [bool],
    ) {
        let jn = d.cols.len();
        let x = &x[..jn];
        let ok = &mut ok[..jn];
        ok.fill(true);
        let m0 = usize::from(d.pos_skip);
        self.for_rows(
            d,
            k,
            mask,
            lanes,
            #[inline(always)]
            |m| m >= m0,
            #[inline(always)]
            |rows, w, j0, j1| {
                test_row(rows, w, &x[j0..j1], &mut ok[j0..j1]);
            },
        );
    }

    /// Whether the position bounds can bind for joint `j` on the masked
    /// points at any level: theta and its overshoot term are convex
    /// combinations of those of `S_k` and `S_(k+1)`, so if every `S_c` keeps
    /// clear of the bounds, so does every level.
    #[inline(always)]
    fn positions_bind(&self, d: &SegData, mask: &[bool], lanes: &[bool], out: &mut [bool]) {
        let jn = d.cols.len();
        let l_n = self.model.n_layers();
        let b = &d.bounds;
        let out = &mut out[..jn];
        out.fill(false);
        if d.pos_skip {
            return;
        }
        let lanes: Vec<bool> = (0..jn).map(|j| lanes[j] && !d.pos_clear[j]).collect();
        let spans = spans(&lanes);
        if spans.is_empty() {
            return;
        }
        let (lo, hi) = (&b.lo[..jn], &b.hi[..jn]);
        for q in 0..d.n {
            let (sts, ns) = self.stencils(d.p0, d.n, q);
            for &(c, w) in &sts[..ns] {
                let (cm, cp) = (c.saturating_sub(1), (c + 1).min(d.n - 1));
                let mrow = &mask[q * jn..(q + 1) * jn];
                for cc in 0..=l_n {
                    let sv = |qq: usize| &d.v[d.at(qq, cc, 0)..][..jn];
                    let (f, a0, a1, a2) = (sv(q), sv(cm), sv(c), sv(cp));
                    for &(j0, j1) in &spans {
                        let r = j0..j1;
                        bind_row(
                            &f[r.clone()],
                            [&a0[r.clone()], &a1[r.clone()], &a2[r.clone()]],
                            w,
                            &lo[r.clone()],
                            &hi[r.clone()],
                            &mrow[r.clone()],
                            &mut out[r],
                        );
                    }
                }
            }
        }
    }

    /// For each joint with `want[j]`, the largest level `<= caps[j]` meeting
    /// the search bounds on its masked points (None: not even level 0).
    #[inline(always)]
    fn search_joints(
        &self,
        d: &SegData,
        caps: &[f64],
        want: &[bool],
        mask: &[bool],
        out: &mut [Option<f64>],
        sc: &mut Scratch,
    ) {
        let jn = d.cols.len();
        let l_n = self.model.n_layers();
        let mut layer = vec![0usize; jn];
        let mut xcap = vec![0.0; jn];
        let mut pending = want.to_vec();
        let mut fresh = want.to_vec();
        let mut ok = vec![false; jn];
        let mut pos = vec![false; jn];
        let mut pos_known = false;
        for j in 0..jn {
            if want[j] {
                let cap = caps[j].clamp(0.0, l_n as f64);
                let k = (cap.floor() as usize).min(l_n - 1);
                layer[j] = k;
                xcap[j] = (cap - k as f64).min(1.0);
            }
        }
        while let Some(k) = (0..jn).filter(|&j| pending[j]).map(|j| layer[j]).max() {
            // Most joints meet the limits at their cap already.
            if (0..jn).any(|j| pending[j] && layer[j] == k && fresh[j]) {
                let lanes: Vec<bool> = (0..jn)
                    .map(|j| pending[j] && layer[j] == k && fresh[j])
                    .collect();
                self.test_lanes(d, k, &xcap, mask, &lanes, &mut ok);
                for j in 0..jn {
                    if pending[j] && layer[j] == k && fresh[j] {
                        fresh[j] = false;
                        if ok[j] {
                            out[j] = Some(k as f64 + xcap[j]);
                            pending[j] = false;
                        }
                    }
                }
                if !(0..jn).any(|j| pending[j] && layer[j] == k) {
                    continue;
                }
            }
            if !pos_known {
                // Only for the joints that missed their cap (the first time here).
                self.positions_bind(d, mask, &pending, &mut pos);
                pos_known = true;
            }
            let here_pos = (0..jn).any(|j| pending[j] && layer[j] == k && pos[j]);
            let orders = [here_pos, true, true];
            for j in 0..jn {
                let here = pending[j] && layer[j] == k;
                sc.xlo[j] = if here { 0.0 } else { f64::INFINITY };
                sc.xhi[j] = if here { xcap[j] } else { f64::NEG_INFINITY };
            }
            let (mut xlo, mut xhi) = (std::mem::take(&mut sc.xlo), std::mem::take(&mut sc.xhi));
            let lanes: Vec<bool> = (0..jn).map(|j| pending[j] && layer[j] == k).collect();
            self.interval_lanes(d, k, mask, &orders, &lanes, &mut xlo, &mut xhi);
            for j in 0..jn {
                if !(pending[j] && layer[j] == k) {
                    continue;
                }
                if xlo[j] <= xhi[j] {
                    out[j] = Some(k as f64 + xhi[j]);
                    pending[j] = false;
                } else if k == 0 {
                    out[j] = None;
                    pending[j] = false;
                } else {
                    layer[j] = k - 1;
                    xcap[j] = 1.0;
                }
            }
            sc.xlo = xlo;
            sc.xhi = xhi;
        }
    }

    #[inline(always)]
    fn layer_of(&self, level: f64) -> (usize, f64) {
        let l_n = self.model.n_layers();
        let k = (level.floor().max(0.0) as usize).min(l_n - 1);
        (k, (level - k as f64).clamp(0.0, 1.0))
    }

    /// The worst violated check point of joint `j` at `level` over the points
    /// where `mask[q * joints + j]`; positions first, then velocities.
    fn worst(
        &self,
        d: &SegData,
        j: usize,
        level: f64,
        bnd: &Bounds,
        mask: &[bool],
    ) -> Option<Violation> {
        let jn = d.cols.len();
        let (k, x) = self.layer_of(level);
        let mut best: Option<(usize, f64, usize, f64, f64)> = None;
        // Without positions held, none can reach the bounds (`pos_skip`).
        for m in usize::from(!d.has_pos)..self.orders {
            if !bnd.active(m) {
                continue;
            }
            let g = |q: usize| {
                let a = d.v[d.at(q, k, m) + j];
                a + x * (d.v[d.at(q, k + 1, m) + j] - a)
            };
            for q in 0..d.n {
                if !mask[q * jn + j] {
                    continue;
                }
                let f = g(q);
                let (sts, ns) = self.stencils(d.p0, d.n, q);
                let e = sts[..ns].iter().fold(0.0f64, |e, &(c, w)| {
                    let (cm, cp) = (c.saturating_sub(1), (c + 1).min(d.n - 1));
                    e.max((w[0] * g(cm) + w[1] * g(c) + w[2] * g(cp)).abs())
                });
                let up = f + e - bnd.hi[m];
                let down = bnd.lo[m] - (f - e);
                let (excess, limit) = if up >= down {
                    (up, bnd.hi[m])
                } else {
                    (down, bnd.lo[m])
                };
                if excess > 0.0 && best.is_none_or(|b| excess > b.1) {
                    best = Some((m, excess, q, f, limit));
                }
            }
            if best.is_some() {
                break;
            }
        }
        best.map(|(m, excess, q, f, limit)| {
            let p = d.p0 + q;
            let u = self.pts.u[p];
            Violation {
                kind: KINDS[m],
                time: self.pts.tau[p],
                beat: u,
                value: f,
                estimate: if limit == bnd.hi[m] {
                    limit + excess
                } else {
                    limit - excess
                },
                limit,
                in_blend: matches!(self.model.mix_at(u), Mix::Blend { .. }),
            }
        })
    }

    /// Pass 0 for the segments from `s0` on (as many as `levels` has rows):
    /// the largest constant level over each extended range. Points of other
    /// segments where the reference itself fails are left to those segments.
    fn pass0(&self, s0: usize, levels: &mut [f64], status: &mut [Status], stop: &AtomicBool) {
        fast_or_plain!(self.pass0_fast / pass0_impl(s0, levels, status, stop))
    }

    /// [`Self::pass0`] compiled for AVX2 + FMA: the per-joint loops of the
    /// inlined kernels vectorise 4-wide.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pass0_fast(
        &self,
        s0: usize,
        levels: &mut [f64],
        status: &mut [Status],
        stop: &AtomicBool,
    ) {
        self.pass0_impl(s0, levels, status, stop);
    }

    /// [`Self::build`] of the joints `cols` of segment `s` with the
    /// neighbours' levels blended in, then [`Self::search_joints`] with the
    /// mask, wishes and caps that `prepare` sets from the data (the blend
    /// iterations; lanes are positions in `cols`).
    #[allow(clippy::too_many_arguments)]
    fn rebuild_search(
        &self,
        s: usize,
        levels: &[f64],
        cols: &[usize],
        d: &mut SegData,
        sc: &mut Scratch,
        prepare: &mut WantFn,
        lanes: &mut Lanes,
    ) {
        #[cfg(target_arch = "x86_64")]
        if fast_cpu() {
            // SAFETY: the CPU has the features `build_fast` is compiled for.
            unsafe { self.build_fast(s, levels, cols, d, sc) };
        } else {
            self.build(s, Some(levels), cols, d, sc);
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.build(s, Some(levels), cols, d, sc);
        prepare(self, d, lanes);
        if !lanes.want.iter().any(|&x| x) {
            return;
        }
        let Lanes {
            mask,
            want,
            caps,
            found,
        } = lanes;
        fast_or_plain!(self.search_fast / search_joints(d, caps, want, mask, found, sc))
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn build_fast(
        &self,
        s: usize,
        levels: &[f64],
        cols: &[usize],
        d: &mut SegData,
        sc: &mut Scratch,
    ) {
        self.build(s, Some(levels), cols, d, sc);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn search_fast(
        &self,
        d: &SegData,
        caps: &[f64],
        want: &[bool],
        mask: &[bool],
        out: &mut [Option<f64>],
        sc: &mut Scratch,
    ) {
        self.search_joints(d, caps, want, mask, out, sc);
    }

    #[inline(always)]
    /// With `fail_fast`, `stop` is raised at the first infeasible segment
    /// and joint, and every piece then stops.
    fn pass0_impl(&self, s0: usize, levels: &mut [f64], status: &mut [Status], stop: &AtomicBool) {
        let jn = self.model.joints;
        let l_n = self.model.n_layers();
        let mut d = SegData::new();
        let mut sc = Scratch::new(self);
        let mut ok = Vec::new();
        let mut mask = Vec::new();
        let caps = vec![l_n as f64; jn];
        let mut want = vec![true; jn];
        let mut out = vec![None; jn];
        let cols: Vec<usize> = (0..jn).collect();
        let (mut calm, mut calm_ref) = (Vec::new(), Vec::new());
        for (r, (lv, st)) in levels.chunks_mut(jn).zip(status.chunks_mut(jn)).enumerate() {
            if self.fail_fast && stop.load(Ordering::Relaxed) {
                return;
            }
            let s = s0 + r;
            self.build(s, None, &cols, &mut d, &mut sc);
            // Joints whose reference or full motion keeps clear of the limits
            // on the whole range skip those point checks.
            self.quiet(&d, 0, &mut calm_ref);
            self.quiet(&d, l_n, &mut calm);
            for j in 0..jn {
                calm_ref[j] &= d.pos_clear[j];
                want[j] = !(calm[j] && d.pos_clear[j]);
                out[j] = (!want[j]).then_some(l_n as f64);
            }
            self.ref_ok(&d, &calm_ref, &mut ok);
            mask.clear();
            for q in 0..d.n {
                let own = self.pts.owner[d.p0 + q] as usize == s;
                mask.extend(ok[q * jn..(q + 1) * jn].iter().map(|&x| x || own));
            }
            self.search_joints(&d, &caps, &want, &mask, &mut out, &mut sc);
            for j in 0..jn {
                match out[j] {
                    Some(a) => lv[j] = a,
                    None => {
                        lv[j] = 0.0;
                        for q in 0..d.n {
                            let own = self.pts.owner[d.p0 + q] as usize == s;
                            for jj in 0..jn {
                                mask[q * jn + jj] = own;
                            }
                        }
                        let v =
                            self.worst(&d, j, 0.0, &self.search[j], &mask)
                                .unwrap_or(Violation {
                                    kind: LimitKind::Position,
                                    time: self.pts.tau[d.p0],
                                    beat: self.pts.u[d.p0],
                                    value: f64::NAN,
                                    estimate: f64::NAN,
                                    limit: f64::NAN,
                                    in_blend: false,
                                });
                        st[j] = Status::Infeasible(v);
                        stop.store(true, Ordering::Relaxed);
                    }
                }
            }
        }
    }

    /// Check point range of the blend zone around boundary `i`.
    fn zone(&self, i: usize) -> (usize, usize) {
        let b = self.model.bounds[i];
        let half = 0.5 * self.model.blend;
        let p0 = self.pts.u.partition_point(|&x| x < b - half - U_SLACK);
        let p1 = self.pts.u.partition_point(|&x| x <= b + half + U_SLACK);
        (p0, p1)
    }

    /// The trajectory at `levels` on check points `p0..p1`, into
    /// `g[(q * orders + m) * joints + j]`.
    fn direct(&self, baked: &Baked, p0: usize, p1: usize, sc: &mut Scratch, g: &mut Vec<f64>) {
        fast_or_plain!(self.direct_fast / direct_impl(baked, p0, p1, sc, g))
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn direct_fast(
        &self,
        baked: &Baked,
        p0: usize,
        p1: usize,
        sc: &mut Scratch,
        g: &mut Vec<f64>,
    ) {
        self.direct_impl(baked, p0, p1, sc, g);
    }

    #[inline(always)]
    fn direct_impl(&self, baked: &Baked, p0: usize, p1: usize, sc: &mut Scratch, g: &mut Vec<f64>) {
        let jn = self.model.joints;
        let w = self.orders * jn;
        g.clear();
        g.resize((p1 - p0) * w, 0.0);
        let mut seg = 0;
        for (p, out) in (p0..p1).zip(g.chunks_exact_mut(w)) {
            let u = self.pts.u[p];
            baked.theta(
                self.model,
                self.model.mix_in(self.model.segment_near(u, &mut seg), u),
                u,
                self.pts.d1[p],
                self.pts.d2[p],
                self.orders,
                &mut sc.vals,
                out,
            );
        }
    }

    /// Calls `found(p, j, m, value, bound, excess)` for every check point
    /// `p`, order `m` and joint `j` (not `skip(p, j)`) where `g` from
    /// [`Self::direct`] breaks `bounds`.
    fn violations(
        &self,
        g: &[f64],
        p0: usize,
        p1: usize,
        bounds: &LaneBounds,
        skip: impl Fn(usize, usize) -> bool,
        found: impl FnMut(usize, usize, usize, f64, f64, f64),
    ) {
        fast_or_plain!(self.violations_fast / violations_impl(g, p0, p1, bounds, skip, found))
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn violations_fast(
        &self,
        g: &[f64],
        p0: usize,
        p1: usize,
        bounds: &LaneBounds,
        skip: impl Fn(usize, usize) -> bool,
        found: impl FnMut(usize, usize, usize, f64, f64, f64),
    ) {
        self.violations_impl(g, p0, p1, bounds, skip, found);
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn violations_impl(
        &self,
        g: &[f64],
        p0: usize,
        p1: usize,
        bounds: &LaneBounds,
        skip: impl Fn(usize, usize) -> bool,
        mut found: impl FnMut(usize, usize, usize, f64, f64, f64),
    ) {
        let jn = self.model.joints;
        let orders = self.orders;
        let n = p1 - p0;
        let mut e = vec![0.0f64; jn];
        for q in 0..n {
            let p = p0 + q;
            let (sts, ns) = self.stencils(p0, n, q);
            for m in 0..orders {
                let row = |qq: usize| &g[(qq * orders + m) * jn..][..jn];
                let f = row(q);
                let (lo, hi) = (&bounds.lo[m * jn..][..jn], &bounds.hi[m * jn..][..jn]);
                e.fill(0.0);
                for &(c, w) in &sts[..ns] {
                    let (cm, cp) = (c.saturating_sub(1), (c + 1).min(n - 1));
                    let (a0, a1, a2) = (row(cm), row(c), row(cp));
                    for j in 0..jn {
                        e[j] = e[j].max((w[0] * a0[j] + w[1] * a1[j] + w[2] * a2[j]).abs());
                    }
                }
                // Vectorised detection first: violations are rare.
                let mut any = false;
                for j in 0..jn {
                    any |= (f[j] + e[j] > hi[j]) | (f[j] - e[j] < lo[j]);
                }
                if !any {
                    continue;
                }
                for j in 0..jn {
                    let up = f[j] + e[j] - hi[j];
                    let down = lo[j] - (f[j] - e[j]);
                    if (up > 0.0 || down > 0.0) && !skip(p, j) {
                        let (excess, limit) = if up >= down {
                            (up, hi[j])
                        } else {
                            (down, lo[j])
                        };
                        found(p, j, m, f[j], limit, excess);
                    }
                }
            }
        }
    }
}

fn validate_curve(
    arg: &'static str,
    index: Option<usize>,
    c: &Curve,
    joints: usize,
) -> Result<OwnedCurve> {
    let what = match index {
        Some(k) => format!("layer {k}"),
        None => "reference".to_string(),
    };
    let expected = c.grid.n_coefficients() * joints;
    if c.coefficients.len() != expected {
        return Err(invalid(
            arg,
            format!(
                "{what} has {} coefficients, expected {} ({} rows x {joints} joints)",
                c.coefficients.len(),
                expected,
                c.grid.n_coefficients()
            ),
        ));
    }
    if let Some(i) = c.coefficients.iter().position(|v| !v.is_finite()) {
        return Err(invalid(
            arg,
            format!(
                "{what}: coefficient row {} joint {} is not finite",
                i / joints,
                i % joints
            ),
        ));
    }
    Ok(OwnedCurve {
        grid: c.grid,
        coef: c.coefficients.to_vec(),
    })
}

fn validate_limits(l: &Limits, joints: usize) -> Result<()> {
    check_len("lower", l.lower.len(), joints)?;
    check_len("upper", l.upper.len(), joints)?;
    check_len("velocity", l.velocity.len(), joints)?;
    for j in 0..joints {
        let (lo, hi) = (l.lower[j], l.upper[j]);
        if lo.is_nan() || hi.is_nan() {
            return Err(invalid(
                "limits",
                format!("joint {j}: position limit is NaN"),
            ));
        }
        if lo > hi {
            return Err(invalid(
                "limits",
                format!("joint {j}: lower limit {lo} rad is above upper limit {hi} rad"),
            ));
        }
        if lo == f64::INFINITY || hi == f64::NEG_INFINITY {
            return Err(invalid(
                "limits",
                format!("joint {j}: position range [{lo}, {hi}] rad is empty"),
            ));
        }
        let v = l.velocity[j];
        if v.is_nan() || v <= 0.0 {
            return Err(invalid(
                "velocity",
                format!("joint {j}: velocity limit must be > 0 rad/s, got {v}"),
            ));
        }
    }
    if let Some(a) = l.acceleration {
        check_len("acceleration", a.len(), joints)?;
        for (j, &v) in a.iter().enumerate() {
            if v.is_nan() || v <= 0.0 {
                return Err(invalid(
                    "acceleration",
                    format!("joint {j}: acceleration limit must be > 0 rad/s^2, got {v}"),
                ));
            }
        }
    }
    Ok(())
}

fn validate_options(o: &Options, bounds: &[f64]) -> Result<()> {
    if !(o.rate.is_finite() && o.rate > 0.0) {
        return Err(invalid("rate", format!("must be > 0 Hz, got {}", o.rate)));
    }
    if o.oversample == 0 {
        return Err(invalid("oversample", "must be >= 1"));
    }
    if !(o.margin >= 0.0 && o.margin < 0.5) {
        return Err(invalid(
            "margin",
            format!("must be in [0, 0.5), got {}", o.margin),
        ));
    }
    if !(o.blend.is_finite() && o.blend > 0.0) {
        return Err(invalid(
            "blend",
            format!("must be > 0 beats, got {}", o.blend),
        ));
    }
    for s in 0..bounds.len() - 1 {
        let len = bounds[s + 1] - bounds[s];
        // A segment a rounding error shorter than the blend is as long.
        if o.blend > len * (1.0 + 1e-9) {
            return Err(invalid(
                "blend",
                format!(
                    "{} beats is longer than segment {s} ({len} beats); blends may not overlap",
                    o.blend
                ),
            ));
        }
    }
    Ok(())
}

/// Scales the hierarchy `layers` (coarse to fine) onto the output time of
/// `warp` under `limits`, per segment between consecutive `boundaries`
/// [beats] (strictly increasing, at least two) and joint; see the module
/// documentation for the model. `reference` is what attenuating the coarsest
/// layer draws toward. Infeasible segments are reported in
/// [`Scaled::status`], not as an error; errors are for bad input only.
///
/// Before it returns, the result is verified exactly in continuous time
/// (every polynomial piece of position, velocity and acceleration, blends
/// included, through its extrema; see `verify`), and the statuses are that
/// verdict: a segment and joint is infeasible exactly where the output
/// breaks a limit (beyond a relative [`FEASIBLE_TOL`]). Where the search's
/// point checks passed a plan that the exact check rejects, the search runs
/// again on denser check points (4x, then 16x) and then with a larger margin.
pub fn scale(
    layers: &[Curve],
    reference: &Curve,
    joints: usize,
    limits: &Limits,
    boundaries: &[f64],
    warp: &TimeWarp,
    options: &Options,
) -> Result<Scaled> {
    let mut opts = *options;
    let mut res = search(layers, reference, joints, limits, boundaries, warp, &opts)?;
    if opts.fail_fast && !res.feasible() {
        return Ok(res);
    }
    for retry in 0..4 {
        let v = res.verify(limits)?;
        if v.feasible() || !res.feasible() || retry == 3 {
            res.adopt(v);
            return Ok(res);
        }
        if retry < 2 {
            opts.oversample = opts.oversample.saturating_mul(4);
        } else {
            opts.margin = (opts.margin * 100.0).clamp(1e-4, 0.1);
        }
        match search(layers, reference, joints, limits, boundaries, warp, &opts) {
            Ok(r) => res = r,
            // Denser checks would exceed the memory guard: keep the verdict.
            Err(_) => {
                res.adopt(v);
                return Ok(res);
            }
        }
    }
    Ok(res)
}

/// The weight search behind [`scale`], without the exact verification.
fn search(
    layers: &[Curve],
    reference: &Curve,
    joints: usize,
    limits: &Limits,
    boundaries: &[f64],
    warp: &TimeWarp,
    options: &Options,
) -> Result<Scaled> {
    if joints == 0 {
        return Err(invalid("joints", "must be >= 1"));
    }
    if layers.is_empty() || layers.len() > 24 {
        return Err(invalid(
            "layers",
            format!("need 1 to 24 layers, got {}", layers.len()),
        ));
    }
    let mut curves = vec![validate_curve("reference", None, reference, joints)?];
    for (k, c) in layers.iter().enumerate() {
        curves.push(validate_curve("layers", Some(k), c, joints)?);
        // A layer may sit on a finer grid than its own spacing needs (e.g.
        // with keypose corrections): any dyadic refinement of the last one.
        if k > 0 && layers[k - 1].grid.refinements_to(&c.grid).is_none() {
            return Err(invalid(
                "layers",
                format!(
                    "layer {k}'s grid {:?} is neither layer {}'s ({:?}) nor a halving of it",
                    c.grid,
                    k - 1,
                    layers[k - 1].grid
                ),
            ));
        }
    }
    validate_limits(limits, joints)?;
    if boundaries.len() < 2 {
        return Err(invalid("boundaries", "need at least 2 (one segment)"));
    }
    check_finite("boundaries", boundaries)?;
    for i in 1..boundaries.len() {
        if boundaries[i] <= boundaries[i - 1] {
            return Err(invalid(
                "boundaries",
                format!(
                    "must be strictly increasing: boundaries[{i}] = {} <= boundaries[{}] = {}",
                    boundaries[i],
                    i - 1,
                    boundaries[i - 1]
                ),
            ));
        }
    }
    validate_options(options, boundaries)?;
    let model = Model {
        joints,
        curves,
        warp: warp.clone(),
        bounds: boundaries.to_vec(),
        // Never longer than a segment (validated up to round-off).
        blend: boundaries
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(options.blend, f64::min),
    };
    let (lo, hi) = model.domain();
    let (b0, bn) = (boundaries[0], boundaries[boundaries.len() - 1]);
    if b0 < lo || bn > hi {
        return Err(CoreError::OutOfDomain {
            arg: "boundaries",
            index: if b0 < lo { 0 } else { boundaries.len() - 1 },
            value: if b0 < lo { b0 } else { bn },
            lo,
            hi,
        });
    }
    let pts = build_points(&model, options)?;
    let per_point = (model.n_layers() + 1) * 3 * joints;
    for s in 0..model.n_segments() {
        let b = &model.bounds;
        let half = 0.5 * model.blend;
        let lo = (b[s] - half).max(b[0]);
        let hi = (b[s + 1] + half).min(b[b.len() - 1]);
        let n = pts.u.partition_point(|&x| x <= hi) - pts.u.partition_point(|&x| x < lo);
        if n.saturating_mul(per_point) > MAX_SEGMENT_VALUES {
            return Err(invalid(
                "boundaries",
                format!(
                    "segment {s} spans {n} check points, too many for {joints} joints; \
                     use shorter segments or a lower rate or oversampling"
                ),
            ));
        }
    }
    let acc = limits.acceleration;
    let orders = if acc.is_some_and(|a| a.iter().any(|v| v.is_finite())) {
        3
    } else {
        2
    };
    let bounds_at = |shrink: f64| -> Vec<Bounds> {
        (0..joints)
            .map(|j| {
                Bounds::new(
                    limits.lower[j],
                    limits.upper[j],
                    limits.velocity[j],
                    acc.map_or(f64::INFINITY, |a| a[j]),
                    shrink,
                )
            })
            .collect()
    };
    let fine = Fine::new(&model);
    let eng = Engine {
        model: &model,
        fine: &fine,
        fail_fast: options.fail_fast,
        pts: &pts,
        orders,
        search: bounds_at(options.margin),
        search_lanes: LaneBounds::new(&bounds_at(options.margin)),
        detect: bounds_at(0.5 * options.margin),
        detect_lanes: LaneBounds::new(&bounds_at(0.5 * options.margin)),
        raw_lanes: LaneBounds::new(&bounds_at(0.0)),
        pos_e: position_overshoot(&model, &pts),
    };
    let s_n = model.n_segments();
    let mut levels = vec![0.0; s_n * joints];
    let mut status = vec![Status::Ok; s_n * joints];
    let mut d = SegData::new();
    let mut lanes = Lanes {
        mask: Vec::new(),
        want: Vec::new(),
        caps: Vec::new(),
        found: Vec::new(),
    };
    let mut sc = Scratch::new(&eng);
    let mut worst_found: Vec<Option<(Violation, f64)>> = vec![None; s_n * joints];

    // Pass 0: constant weights over each extended range, segments in parallel
    // in the calling thread's pool ([`crate::par`]): it starts at once, and a
    // helper that wakes late (the performer's short windows find them
    // asleep) takes whatever pieces are left.
    crate::par::enter();
    let piece = s_n.div_ceil(4 * rayon::current_num_threads()).max(4);
    let stop = AtomicBool::new(false);
    {
        use rayon::prelude::*;
        levels
            .par_chunks_mut(piece * joints)
            .zip(status.par_chunks_mut(piece * joints))
            .enumerate()
            .for_each(|(c, (lv, st))| eng.pass0(c * piece, lv, st, &stop));
    }
    if options.fail_fast && stop.load(Ordering::Relaxed) {
        let baked = Baked::new(&model, &fine, &levels);
        drop(eng);
        return Ok(Scaled {
            model,
            baked,
            levels,
            status,
            iterations: 0,
            check_points: pts.tau.len(),
            verification: None,
        });
    }

    // Blend iterations: check every blend zone whose levels differ on the
    // final trajectory; the larger level owns a violation and is searched
    // again with its neighbours fixed.
    let mut baked = Baked::new(&model, &fine, &levels);
    let infeasible =
        |st: &[Status], s: usize, j: usize| matches!(st[s * joints + j], Status::Infeasible(_));
    let mut dirty: Vec<bool> = (0..=s_n)
        .map(|i| {
            i > 0
                && i < s_n
                && (0..joints).any(|j| levels[(i - 1) * joints + j] != levels[i * joints + j])
        })
        .collect();
    // (segment, joint) whose level was set without a search of its whole range.
    let mut unverified = vec![false; s_n * joints];
    let mut todo = vec![false; s_n * joints];
    let mut g = Vec::new();
    let mut iterations = 0;
    let mut converged = false;
    let mut stuck = false;
    while iterations < options.max_iterations {
        if !dirty.iter().any(|&x| x) && !unverified.iter().any(|&x| x) {
            converged = true;
            break;
        }
        iterations += 1;
        todo.copy_from_slice(&unverified);
        let zones: Vec<usize> = (1..s_n).filter(|&i| dirty[i]).collect();
        zones.iter().for_each(|&i| dirty[i] = false);
        // The zones only read the levels, so they are checked in parallel
        // (the first sweep checks nearly all of them); each marks the
        // (segment, joint) pairs that own a violation.
        let check = |i: usize, sc: &mut Scratch, g: &mut Vec<f64>, marks: &mut Vec<usize>| {
            let (p0, p1) = eng.zone(i);
            eng.direct(&baked, p0, p1, sc, g);
            eng.violations(
                g,
                p0,
                p1,
                &eng.detect_lanes,
                #[inline(always)]
                |p, j| infeasible(&status, pts.owner[p] as usize, j),
                #[inline(always)]
                |p, j, _, _, _, _| {
                    let (la, lb) = (levels[(i - 1) * joints + j], levels[i * joints + j]);
                    let h = if la > lb {
                        i - 1
                    } else if lb > la {
                        i
                    } else {
                        pts.owner[p] as usize
                    };
                    marks.push(h * joints + j);
                },
            );
        };
        let marks: Vec<usize> = if zones.len() >= 32 {
            use rayon::prelude::*;
            zones
                .par_iter()
                .map_init(
                    || (Scratch::new(&eng), Vec::new()),
                    |(sc, g), &i| {
                        let mut m = Vec::new();
                        check(i, sc, g, &mut m);
                        m
                    },
                )
                .flatten_iter()
                .collect()
        } else {
            let mut m = Vec::new();
            for &i in &zones {
                check(i, &mut sc, &mut g, &mut m);
            }
            m
        };
        marks.into_iter().for_each(|k| todo[k] = true);
        for s in 0..s_n {
            if !(0..joints).any(|j| todo[s * joints + j] && !infeasible(&status, s, j)) {
                continue;
            }
            let cols: Vec<usize> = (0..joints)
                .filter(|&j| todo[s * joints + j] && !infeasible(&status, s, j))
                .collect();
            let lv = &levels;
            let st = &status;
            let mut prepare = |e: &Engine, d: &SegData, ln: &mut Lanes| {
                let w = cols.len();
                ln.mask.clear();
                for q in 0..d.n {
                    let own = pts.owner[d.p0 + q] as usize;
                    for &j in &cols {
                        let a = lv[s * joints + j];
                        let responsible = match d.side[q] {
                            0 => true,
                            1 => s == 0 || lv[(s - 1) * joints + j] <= a,
                            2 => s + 1 == s_n || lv[(s + 1) * joints + j] <= a,
                            _ => false,
                        };
                        ln.mask.push(responsible && !infeasible(st, own, j));
                    }
                }
                ln.want.clear();
                ln.caps.clear();
                ln.found.clear();
                ln.found.resize(w, None);
                for (l, &j) in cols.iter().enumerate() {
                    let a = lv[s * joints + j];
                    let bad = e.worst(d, l, a, &e.detect[j], &ln.mask).is_some();
                    ln.want.push(bad);
                    ln.caps.push(a);
                }
            };
            eng.rebuild_search(s, lv, &cols, &mut d, &mut sc, &mut prepare, &mut lanes);
            for &j in &cols {
                unverified[s * joints + j] = false;
            }
            if !lanes.want.iter().any(|&x| x) {
                continue;
            }
            let mut changed = false;
            for (l, &j) in cols.iter().enumerate() {
                if !lanes.want[l] {
                    continue;
                }
                let a = levels[s * joints + j];
                let next = match lanes.found[l] {
                    Some(x) => x,
                    None => {
                        // Equal levels remove the blend; check that next round.
                        let left = (s > 0).then(|| levels[(s - 1) * joints + j]);
                        let right = (s + 1 < s_n).then(|| levels[(s + 1) * joints + j]);
                        let mut lower = [left, right]
                            .into_iter()
                            .flatten()
                            .filter(|&x| x <= a)
                            .fold(a, f64::min);
                        if lower >= a {
                            // Already at the lowest neighbour: fall back to the
                            // reference, which pass 0 found feasible here, and
                            // leave the zones to the (now larger) neighbours.
                            lower = 0.0;
                        }
                        unverified[s * joints + j] = lower < a;
                        // Nothing left to lower: the final check reports it.
                        stuck |= lower >= a;
                        lower
                    }
                };
                if next < a {
                    levels[s * joints + j] = next;
                    changed = true;
                }
            }
            if changed {
                baked.bake(&model, &fine, &levels, s);
                if s > 0 {
                    dirty[s] = true;
                }
                if s + 1 < s_n {
                    dirty[s + 1] = true;
                }
            }
        }
    }

    // Unless the iterations settled (every zone and range then passed its
    // last check), verify the final trajectory at every check point.
    if !converged || stuck {
        let n = pts.tau.len();
        let step = 4096;
        let mut p0 = 0;
        while p0 < n {
            let p1 = (p0 + step).min(n);
            eng.direct(&baked, p0, p1, &mut sc, &mut g);
            eng.violations(
                &g,
                p0,
                p1,
                &eng.raw_lanes,
                #[inline(always)]
                |p, j| infeasible(&status, pts.owner[p] as usize, j),
                |p, j, m, value, limit, excess| {
                    let s = pts.owner[p] as usize;
                    let v = Violation {
                        kind: KINDS[m],
                        time: pts.tau[p],
                        beat: pts.u[p],
                        value,
                        estimate: if limit == eng.raw_lanes.hi[m * joints + j] {
                            limit + excess
                        } else {
                            limit - excess
                        },
                        limit,
                        in_blend: matches!(model.mix_at(pts.u[p]), Mix::Blend { .. }),
                    };
                    worst_found[s * joints + j] = match worst_found[s * joints + j] {
                        Some((w, e)) if (w.kind as usize, -e) <= (m, -excess) => Some((w, e)),
                        _ => Some((v, excess)),
                    };
                },
            );
            p0 = p1;
        }
        for (st, w) in status.iter_mut().zip(&worst_found) {
            if let (Status::Ok, Some((v, _))) = (*st, w) {
                *st = Status::Infeasible(*v);
            }
        }
    }

    drop(eng);
    Ok(Scaled {
        model,
        baked,
        levels,
        status,
        iterations,
        check_points: pts.tau.len(),
        verification: None,
    })
}

#[cfg(test)]
mod tests;
