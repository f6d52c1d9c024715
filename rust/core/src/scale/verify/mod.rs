//! Exact continuous-time verification of a scaled result.
//!
//! The search checks the limits at check points with a bound on the
//! overshoot between them; that bound is an estimate. This module decides
//! feasibility without sampling. On every elementary interval of the beat
//! parameter `u` (between consecutive knots of the folded output spline and
//! of the reference, blend-zone edges, segment boundaries and integer beats,
//! where the warp changes piece) each joint's output is one polynomial
//! `P(u)` of degree at most 8 (a cubic, or in a blend zone the quintic
//! `alpha` times two cubics), and the warp `u(tau)` is one quintic. Position
//! is `P`, velocity `P_u u'` and acceleration `P_uu u'^2 + P_u u''`.
//!
//! Their maxima are found by branch and bound. On a sub-interval, the
//! Bernstein coefficients of `P^(k)` and of the warp's derivatives enclose
//! their ranges, and interval arithmetic gives an upper bound of the
//! quantity; values at points give lower bounds. A sub-interval is dropped
//! when its upper bound can neither exceed the limit nor beat the largest
//! value found, else split. So every maximum is exact to a relative
//! [`TOL`] (or, where the work cap is hit, replaced by a sound upper bound).

use super::{Baked, LimitKind, Limits, Mix, Model, Violation};
use crate::spline::Grid;

mod poly;
mod search;
mod warp;

use poly::*;
use search::{maximise, Found, Funcs};
use warp::{WarpMemo, WarpPart};

/// Relative precision of the maxima (a few times the round-off of the
/// enclosures, which stops the refinement from closing any further).
const TOL: f64 = 2e-13;
/// Relative slack of the feasibility decision (round-off of the evaluation).
pub const FEASIBLE_TOL: f64 = 1e-12;
/// Sub-intervals examined per (interval, joint, quantity) before the
/// enclosure is taken as the maximum (a sound upper bound).
const WORK_CAP: usize = 2048;
/// Which quantity of a joint is maximised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quantity {
    /// `P` (the upper position limit).
    PosMax,
    /// `-P` (the lower one).
    PosMin,
    Velocity,
    Acceleration,
}

const QUANTITIES: [Quantity; 4] = [
    Quantity::PosMax,
    Quantity::PosMin,
    Quantity::Velocity,
    Quantity::Acceleration,
];

/// One elementary interval `[ua, ub]` of beats, `[ta, tb]` of output time.
struct Interval {
    ua: f64,
    du: f64,
    ta: f64,
    tb: f64,
    /// `(u', u'')` at `ta` and at `tb`.
    rate0: (f64, f64),
    rate1: (f64, f64),
    warp: WarpPart,
    segment: usize,
    in_blend: bool,
}

/// The exact extremes of a result over its segments' range, per joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Verification {
    /// Largest position per joint [rad].
    pub position_max: Vec<f64>,
    /// Smallest position per joint [rad].
    pub position_min: Vec<f64>,
    /// Largest |velocity| per joint [rad/s].
    pub velocity_max: Vec<f64>,
    /// Largest |acceleration| per joint [rad/s^2].
    pub acceleration_max: Vec<f64>,
    /// Per (segment, joint), the worst genuine violation: a value reached by
    /// the output beyond the (untightened) limit, `(segment, joint, violation)`.
    pub violations: Vec<(usize, usize, Violation)>,
    /// Whether every maximum is exact (else some are sound upper bounds).
    pub exact: bool,
}

impl Verification {
    /// Whether the limits hold everywhere (to [`FEASIBLE_TOL`]).
    pub fn feasible(&self) -> bool {
        self.violations.is_empty()
    }
}

/// The limit of quantity `q` of joint `j` (may be infinite) and the absolute
/// tolerance of the decision.
fn limit_of(limits: &Limits, q: Quantity, j: usize) -> (f64, f64) {
    let (lo, hi) = (limits.lower[j], limits.upper[j]);
    let range = if (hi - lo).is_finite() { hi - lo } else { 1.0 };
    match q {
        Quantity::PosMax => (hi, FEASIBLE_TOL * range.max(hi.abs().min(1.0))),
        Quantity::PosMin => (-lo, FEASIBLE_TOL * range.max(lo.abs().min(1.0))),
        Quantity::Velocity => {
            let v = limits.velocity[j];
            (v, FEASIBLE_TOL * v)
        }
        Quantity::Acceleration => {
            let a = limits.acceleration.map_or(f64::INFINITY, |a| a[j]);
            (a, if a.is_finite() { FEASIBLE_TOL * a } else { 0.0 })
        }
    }
}

/// The exact verification of the output of `model` with `baked` over the
/// beats `[u_lo, u_hi]`. With `exact_maxima` false only the verdict is
/// exact: refinement stops once a value can no longer break its limit, and
/// the maxima reported are the enclosures' sound upper bounds (`exact` is
/// then false). The performer needs only the verdict, and most of the cost
/// is in closing the maxima to [`TOL`].
pub(super) fn verify(
    model: &Model,
    baked: &Baked,
    limits: &Limits,
    u_lo: f64,
    u_hi: f64,
    exact_maxima: bool,
) -> Verification {
    use rayon::prelude::*;
    let jn = model.joints;
    let with_acc = limits
        .acceleration
        .is_some_and(|a| a[..jn].iter().any(|v| v.is_finite()));
    let quantities: &[Quantity] = if with_acc {
        &QUANTITIES
    } else {
        &QUANTITIES[..3]
    };
    let job = Job {
        model,
        baked,
        quantities,
        lims: (0..jn)
            .flat_map(|j| quantities.iter().map(move |&q| limit_of(limits, q, j)))
            .collect(),
    };
    let intervals = elementary(model, baked, u_lo, u_hi);
    crate::par::enter();
    let chunk = intervals
        .len()
        .div_ceil(4 * rayon::current_num_threads())
        .max(64);
    let firsts: Vec<([Vec<f64>; 4], Vec<f64>)> = intervals
        .par_chunks(chunk)
        .map(|ivs| job.enclose(ivs))
        .collect();
    let mut floor = job.filled(f64::NEG_INFINITY);
    for (low, _) in &firsts {
        raise(&mut floor, low);
    }
    let nq = quantities.len();
    // Sound upper bounds of the maxima from the enclosures alone.
    let mut ceiling = job.filled(f64::NEG_INFINITY);
    if !exact_maxima {
        for (_, tops) in &firsts {
            for (k, &t) in tops.iter().enumerate() {
                let (j, qi) = ((k / nq) % jn, k % nq);
                ceiling[qi][j] = ceiling[qi][j].max(t);
            }
        }
    }
    // Without exact maxima, pruning compares with the limit only.
    let prune_floor = if exact_maxima {
        floor.clone()
    } else {
        job.filled(f64::INFINITY)
    };
    let parts: Vec<Part> = intervals
        .par_chunks(chunk)
        .zip(&firsts)
        .map(|(ivs, (_, tops))| job.refine(ivs, tops, prune_floor.clone()))
        .collect();
    let mut best = if exact_maxima { floor } else { ceiling };
    let mut worst: Vec<Option<(Violation, f64)>> = vec![None; model.n_segments() * jn];
    let mut exact = exact_maxima;
    for part in parts {
        exact &= part.exact;
        // Without exact maxima `part.best` holds the pruning sentinels.
        if exact_maxima {
            raise(&mut best, &part.best);
        }
        for (k, v, rel) in part.worst {
            let slot = &mut worst[k];
            if slot.is_none_or(|(_, e)| rel > e) {
                *slot = Some((v, rel));
            }
        }
    }
    let violations = worst
        .iter()
        .enumerate()
        .filter_map(|(k, w)| w.map(|(v, _)| (k / jn, k % jn, v)))
        .collect();
    let [pmax, pmin, vmax, amax] = best;
    Verification {
        position_max: pmax,
        position_min: pmin.iter().map(|x| -x).collect(),
        velocity_max: if jn > 0 { vmax } else { Vec::new() },
        acceleration_max: if with_acc { amax } else { vec![0.0; jn] },
        violations,
        exact,
    }
}

/// `a = max(a, b)` elementwise.
fn raise(a: &mut [Vec<f64>; 4], b: &[Vec<f64>; 4]) {
    for (x, y) in a.iter_mut().zip(b) {
        for (p, q) in x.iter_mut().zip(y) {
            *p = p.max(*q);
        }
    }
}

/// What both passes of [`verify`] share.
struct Job<'a> {
    model: &'a Model,
    baked: &'a Baked,
    quantities: &'a [Quantity],
    /// `(limit, tolerance)` per `joint * quantities + quantity`.
    lims: Vec<(f64, f64)>,
}

impl Job<'_> {
    /// Per quantity and joint, `x` (velocity and acceleration, whose
    /// magnitudes are maximised, start at 0 when `x` is -inf).
    fn filled(&self, x: f64) -> [Vec<f64>; 4] {
        let jn = self.model.joints;
        let mag = if x == f64::NEG_INFINITY { 0.0 } else { x };
        [vec![x; jn], vec![x; jn], vec![mag; jn], vec![mag; jn]]
    }

    /// Pass 1: every (interval, joint, quantity)'s enclosure on the whole
    /// interval, and the values at the interval's ends and middle: a lower
    /// bound of each maximum that is close to it (the intervals are short),
    /// so that pass 2 refines only where an enclosure reaches it or the
    /// limit. Returns the lower bounds and the enclosures' tops per
    /// `(interval, joint, quantity)`.
    fn enclose(&self, ivs: &[Interval]) -> ([Vec<f64>; 4], Vec<f64>) {
        let (model, jn, nq) = (self.model, self.model.joints, self.quantities.len());
        let mut low = self.filled(f64::NEG_INFINITY);
        let mut tops = Vec::with_capacity(ivs.len() * jn * nq);
        let mut polys = vec![Poly::new(&[0.0]); jn];
        for iv in ivs {
            output_polys(model, self.baked, iv, &mut polys);
            let rates = iv.warp.rates(iv.ta, iv.tb);
            // The midpoint's value gives the mean-value form, which spares
            // pass 2 most intervals.
            let (_, m1, m2) = match iv.warp {
                WarpPart::Linear(r) => (0.0, r, 0.0),
                WarpPart::Piece { .. } => iv.warp.point(iv.ua + 0.5 * iv.du, iv.ta, iv.tb),
            };
            for (j, p) in polys.iter().enumerate() {
                let f = Funcs::new(p, iv.du);
                let (lo, hi) = p.hull();
                for (qi, &q) in self.quantities.iter().enumerate() {
                    let a = f.value(q, 0.0, iv.rate0.0, iv.rate0.1).0;
                    let b = f.value(q, 1.0, iv.rate1.0, iv.rate1.1).0;
                    let (m, signed) = f.value(q, 0.5, m1, m2);
                    low[qi][j] = low[qi][j].max(a).max(b).max(m);
                    tops.push(match q {
                        Quantity::PosMax => hi,
                        Quantity::PosMin => -lo,
                        _ => f.bound(q, 0.0, 1.0, rates, Some(signed)),
                    });
                }
            }
        }
        (low, tops)
    }

    /// Pass 2: branch and bound where an interval's enclosure (`tops`, from
    /// [`Self::enclose`]) reaches the limit or the largest value known,
    /// starting from `best`.
    fn refine(&self, ivs: &[Interval], tops: &[f64], best: [Vec<f64>; 4]) -> Part {
        let (model, jn, nq) = (self.model, self.model.joints, self.quantities.len());
        let lims = &self.lims;
        let mut part = Part {
            best,
            worst: Vec::new(),
            exact: true,
        };
        let mut polys = vec![Poly::new(&[0.0]); jn];
        let mut stack = Vec::new();
        let memo = WarpMemo::new();
        for (n, iv) in ivs.iter().enumerate() {
            let tops = &tops[n * jn * nq..(n + 1) * jn * nq];
            let wanted = |j: usize, qi: usize, best: &[Vec<f64>; 4]| {
                tops[j * nq + qi] > lims[j * nq + qi].0.min(best[qi][j])
            };
            if !(0..jn).any(|j| (0..nq).any(|qi| wanted(j, qi, &part.best))) {
                continue;
            }
            output_polys(model, self.baked, iv, &mut polys);
            memo.next();
            for (j, p) in polys.iter().enumerate() {
                let f = Funcs::new(p, iv.du);
                for (qi, &q) in self.quantities.iter().enumerate() {
                    if !wanted(j, qi, &part.best) {
                        continue;
                    }
                    let (lim, tol) = lims[j * nq + qi];
                    let top = tops[j * nq + qi];
                    let best = &mut part.best[qi][j];
                    let found = maximise(&f, q, iv, &memo, lim, best, top, &mut stack);
                    part.exact &= found.exact;
                    // Beyond the limit (conservatively: by the bound); the
                    // value reported is one the output reaches.
                    if found.bound > lim + tol {
                        part.worst
                            .push(violation(model, iv, j, q, lim, tol, &found));
                    }
                }
            }
        }
        part
    }
}

/// One piece of work's maxima and violations `(segment * joints + joint,
/// violation, relative excess)`.
struct Part {
    best: [Vec<f64>; 4],
    worst: Vec<(usize, Violation, f64)>,
    exact: bool,
}

fn violation(
    model: &Model,
    iv: &Interval,
    j: usize,
    q: Quantity,
    lim: f64,
    tol: f64,
    found: &Found,
) -> (usize, Violation, f64) {
    let u = iv.ua + found.x * iv.du;
    let kind = match q {
        Quantity::PosMax | Quantity::PosMin => LimitKind::Position,
        Quantity::Velocity => LimitKind::Velocity,
        Quantity::Acceleration => LimitKind::Acceleration,
    };
    let sign = match q {
        Quantity::PosMax => 1.0,
        Quantity::PosMin => -1.0,
        _ => found.signed.signum(),
    };
    let rel = (found.value - lim) / lim.abs().max(tol / FEASIBLE_TOL);
    let v = Violation {
        kind,
        time: model.warp.inverse(u),
        beat: u,
        value: found.signed,
        estimate: found.signed,
        limit: sign * lim,
        in_blend: iv.in_blend,
    };
    (iv.segment * model.joints + j, v, rel)
}

/// The elementary intervals of `[u_lo, u_hi]`.
fn elementary(model: &Model, baked: &Baked, u_lo: f64, u_hi: f64) -> Vec<Interval> {
    let mut cuts = vec![u_lo, u_hi];
    let mut knots = |g: &Grid| {
        let k0 = ((u_lo - g.origin) / g.spacing).ceil().max(0.0) as usize;
        let k1 = (((u_hi - g.origin) / g.spacing).floor().max(0.0) as usize).min(g.n_intervals);
        for k in k0..=k1 {
            cuts.push(g.origin + k as f64 * g.spacing);
        }
    };
    knots(&baked.grid);
    if !baked.fold {
        knots(&model.curves[0].grid);
    }
    let b = &model.bounds;
    let half = 0.5 * model.blend;
    for (s, &x) in b.iter().enumerate() {
        cuts.push(x);
        if s > 0 && s + 1 < b.len() {
            cuts.push(x - half);
            cuts.push(x + half);
        }
    }
    let (i0, i1) = (u_lo.ceil() as i64, u_hi.floor() as i64);
    for i in i0..=i1 {
        cuts.push(i as f64);
    }
    cuts.retain(|&x| x >= u_lo && x <= u_hi);
    cuts.sort_by(f64::total_cmp);
    cuts.dedup_by(|a, b| *a - *b <= 1e-12 * b.abs().max(1.0));
    let mut out = Vec::with_capacity(cuts.len());
    let rate = |t: f64| {
        let [_, u1, u2, _] = model.warp.eval(t);
        (u1, u2)
    };
    let mut prev_tau = model.warp.inverse(cuts[0]);
    let mut prev_rate = rate(prev_tau);
    for w in cuts.windows(2) {
        let (ua, ub) = (w[0], w[1]);
        let mid = 0.5 * (ua + ub);
        let segment = model.segment_of(mid);
        let tb = model.warp.inverse(ub);
        let rb = rate(tb);
        out.push(Interval {
            ua,
            du: ub - ua,
            ta: prev_tau,
            tb,
            rate0: prev_rate,
            rate1: rb,
            warp: WarpPart::new(&model.warp, mid),
            segment,
            in_blend: matches!(model.mix_in(segment, mid), Mix::Blend { .. }),
        });
        prev_tau = tb;
        prev_rate = rb;
    }
    out
}

/// Each joint's output on interval `iv` as a polynomial in the local `x`.
fn output_polys(model: &Model, baked: &Baked, iv: &Interval, out: &mut [Poly]) {
    let jn = model.joints;
    let mid = iv.ua + 0.5 * iv.du;
    let mix = model.mix_in(iv.segment, mid);
    // The piece of a uniform curve on `g` that holds the interval, in x.
    let local = |g: &Grid| {
        let x = ((mid - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
        let i = (x.floor() as usize).min(g.n_intervals - 1);
        let t0 = (iv.ua - (g.origin + i as f64 * g.spacing)) / g.spacing;
        (i, t0, iv.du / g.spacing)
    };
    let (i, t0, scale) = local(&baked.grid);
    let piece = |s: usize, j: usize| {
        let r = baked.rows(jn, s, i);
        cubic([r[0][j], r[1][j], r[2][j], r[3][j]]).compose_linear(t0, scale)
    };
    // alpha (Eq. 17) over the interval, and the segments it mixes.
    let (sa, sb, alpha) = match mix {
        Mix::Const(s) => (s, s, None),
        Mix::Blend { left, .. } => {
            let b = model.bounds[left + 1];
            let x0 = (iv.ua - (b - 0.5 * model.blend)) / model.blend;
            let a = Poly::new(&[1.0, 0.0, 0.0, -10.0, 15.0, -6.0]);
            (
                left,
                left + 1,
                Some(a.compose_linear(x0, iv.du / model.blend)),
            )
        }
    };
    for (j, o) in out.iter_mut().enumerate() {
        *o = match &alpha {
            None => piece(sa, j),
            Some(a) => {
                // alpha A + (1 - alpha) B = B + alpha (A - B).
                let (pa, pb) = (piece(sa, j), piece(sb, j));
                let mut diff = pa;
                diff.axpy(-1.0, &pb);
                let mut p = pb;
                p.axpy(1.0, &a.mul(&diff));
                p
            }
        };
    }
    if baked.fold {
        return;
    }
    // (rho_B + alpha (rho_A - rho_B)) r.
    let rc = &model.curves[0];
    let (ir, r0, rscale) = local(&rc.grid);
    for (j, o) in out.iter_mut().enumerate() {
        let (ra, rb) = (baked.rho[sa * jn + j], baked.rho[sb * jn + j]);
        if ra == 0.0 && rb == 0.0 {
            continue;
        }
        let c = |k: usize| rc.coef[(ir + k) * jn + j];
        let r = cubic([c(0), c(1), c(2), c(3)]).compose_linear(r0, rscale);
        let w = match &alpha {
            None => Poly::new(&[rb]),
            Some(a) => {
                let mut w = Poly::new(&[rb]);
                w.axpy(ra - rb, a);
                w
            }
        };
        o.axpy(1.0, &w.mul(&r));
    }
}

/// `[P, P_u, P_uu]` per joint at beat `u` from the interval polynomials (tests).
#[cfg(test)]
pub(super) fn u_derivatives_at(model: &Model, baked: &Baked, u: f64) -> Vec<[f64; 3]> {
    let b = &model.bounds;
    let ivs = elementary(model, baked, b[0], b[b.len() - 1]);
    let iv = ivs
        .iter()
        .find(|iv| u >= iv.ua && u <= iv.ua + iv.du)
        .expect("u inside the segments");
    let mut polys = vec![Poly::new(&[0.0]); model.joints];
    output_polys(model, baked, iv, &mut polys);
    let x = (u - iv.ua) / iv.du;
    polys
        .iter()
        .map(|p| {
            let (d1, d2) = (p.deriv(), p.deriv().deriv());
            [p.eval(x), d1.eval(x) / iv.du, d2.eval(x) / (iv.du * iv.du)]
        })
        .collect()
}

#[cfg(test)]
mod tests;
