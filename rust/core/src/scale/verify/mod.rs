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
use crate::warp::TimeWarp;

mod poly;

use poly::*;

/// Relative precision of the maxima (a few times the round-off of the
/// enclosures, which stops the refinement from closing any further).
const TOL: f64 = 2e-13;
/// Relative slack of the feasibility decision (round-off of the evaluation).
pub const FEASIBLE_TOL: f64 = 1e-12;
/// Sub-intervals examined per (interval, joint, quantity) before the
/// enclosure is taken as the maximum (a sound upper bound).
const WORK_CAP: usize = 2048;
/// The warp over one elementary interval.
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)] // one per interval, copied rarely
enum WarpPart {
    /// Constant tempo [beat/s] (the linear continuation beyond the beats).
    Linear(f64),
    /// `u = i + W(s)`, `s = (tau - t0) / h`: `u' = W'(s) / h`, `u'' = W''(s) / h^2`.
    Piece {
        t0: f64,
        h: f64,
        /// The piece's beat index `i`.
        beat: f64,
        w: Poly,
        w1: Poly,
        w2: Poly,
        w3: Poly,
    },
}

impl WarpPart {
    fn new(warp: &TimeWarp, u_mid: f64) -> Self {
        let n = warp.n_intervals();
        if u_mid < 0.0 {
            return Self::Linear(warp.end_rate(false));
        }
        if u_mid >= n as f64 {
            return Self::Linear(warp.end_rate(true));
        }
        let i = (u_mid.floor() as usize).min(n - 1);
        let t = warp.beat_times();
        let c = warp.piece_coefficients(i);
        // A constant tempo gives a linear piece up to round-off: its u''
        // then stays below 1e-15 of u' / dT, far below the tolerance.
        let curv: f64 = (2..6).map(|k| (k * (k - 1)) as f64 * c[k].abs()).sum();
        if curv <= 1e-15 * c[1].abs() {
            return Self::Linear(c[1] / (t[i + 1] - t[i]));
        }
        let w = Poly::new(c);
        let w1 = w.deriv();
        let w2 = w1.deriv();
        Self::Piece {
            t0: t[i],
            h: t[i + 1] - t[i],
            beat: i as f64,
            w,
            w1,
            w2,
            w3: w2.deriv(),
        }
    }

    /// `(tau, u', u'')` where the warp reaches beat `u`, for `u` in the
    /// interval whose ends are reached at output times `ta`, `tb`: Newton in
    /// the piece's own parameter from the bracket those ends give, which
    /// needs none of the search over pieces of [`TimeWarp::inverse`]. (On
    /// a linear part only the rates are meaningful; callers take the time
    /// from the interval's ends.)
    fn point(&self, u: f64, ta: f64, tb: f64) -> (f64, f64, f64) {
        let (t0, h, beat, w, w1, w2) = match *self {
            Self::Piece {
                t0,
                h,
                beat,
                w,
                w1,
                w2,
                ..
            } => (t0, h, beat, w, w1, w2),
            Self::Linear(r) => return (f64::NAN, r, 0.0),
        };
        let y = u - beat;
        let (mut lo, mut hi) = (((ta - t0) / h).max(0.0), ((tb - t0) / h).min(1.0));
        let (wl, wh) = (w.eval(lo), w.eval(hi));
        let mut s = if wh > wl {
            (lo + (y - wl) / (wh - wl) * (hi - lo)).clamp(lo, hi)
        } else {
            lo
        };
        for _ in 0..60 {
            let f = w.eval(s) - y;
            if f == 0.0 {
                break;
            }
            if f > 0.0 {
                hi = s;
            } else {
                lo = s;
            }
            let mut next = s - f / w1.eval(s);
            if !(next >= lo && next <= hi) {
                next = 0.5 * (lo + hi);
            }
            let step = (next - s).abs();
            s = next;
            if step <= 4.0 * f64::EPSILON || hi - lo <= 4.0 * f64::EPSILON {
                break;
            }
        }
        (t0 + s * h, w1.eval(s) / h, w2.eval(s) / (h * h))
    }

    /// Enclosures of `u'`, `u''` and `u'''` for output times in `[tau0, tau1]`.
    fn rates(&self, tau0: f64, tau1: f64) -> Rates {
        match *self {
            Self::Linear(r) => Rates {
                u1: (r, r),
                u2: (0.0, 0.0),
                u3: (0.0, 0.0),
            },
            Self::Piece {
                t0, h, w1, w2, w3, ..
            } => {
                // A little slack absorbs the inverse's round-off.
                let s0 = ((tau0 - t0) / h - 1e-15).max(0.0);
                let s1 = ((tau1 - t0) / h + 1e-15).min(1.0).max(s0);
                let over = |p: &Poly, k: i32| {
                    let (a, b) = p.hull_on(s0, s1);
                    let hk = h.powi(k);
                    (a / hk, b / hk)
                };
                let u1 = over(&w1, 1);
                Rates {
                    // The warp increases strictly: u' > 0 even where the
                    // enclosure's round-off says otherwise.
                    u1: (u1.0.max(f64::MIN_POSITIVE), u1.1.max(f64::MIN_POSITIVE)),
                    u2: over(&w2, 2),
                    u3: over(&w3, 3),
                }
            }
        }
    }
}

/// Enclosures of the warp's derivatives over an interval.
#[derive(Debug, Clone, Copy)]
struct Rates {
    u1: (f64, f64),
    u2: (f64, f64),
    u3: (f64, f64),
}

const NO_RATES: Rates = Rates {
    u1: (0.0, 0.0),
    u2: (0.0, 0.0),
    u3: (0.0, 0.0),
};

/// Dyadic points `k / 2^MEMO_BITS` whose warp values are kept per interval.
const MEMO_BITS: i32 = 10;

/// The warp at the points branch and bound visits on one interval: the same
/// dyadic points recur for every joint and quantity, and each costs a
/// Newton solve.
struct WarpMemo {
    stamp: std::cell::Cell<u32>,
    slots: std::cell::RefCell<Vec<(u32, f64, f64, f64)>>,
}

impl WarpMemo {
    fn new() -> Self {
        Self {
            stamp: std::cell::Cell::new(0),
            slots: std::cell::RefCell::new(vec![(0, 0.0, 0.0, 0.0); (1 << MEMO_BITS) + 1]),
        }
    }

    /// Forget the previous interval's points.
    fn next(&self) {
        self.stamp.set(self.stamp.get().wrapping_add(1).max(1));
    }

    /// `(tau, u', u'')` at `x` in [0, 1] of interval `iv` (a warp piece).
    fn at(&self, iv: &Interval, x: f64) -> (f64, f64, f64) {
        if x <= 0.0 {
            return (iv.ta, iv.rate0.0, iv.rate0.1);
        }
        if x >= 1.0 {
            return (iv.tb, iv.rate1.0, iv.rate1.1);
        }
        let y = x * f64::from(1u32 << MEMO_BITS);
        let slot = (y == y.floor()).then_some(y as usize);
        let stamp = self.stamp.get();
        if let Some(k) = slot {
            let (st, tau, u1, u2) = self.slots.borrow()[k];
            if st == stamp {
                return (tau, u1, u2);
            }
        }
        let v = iv.warp.point(iv.ua + x * iv.du, iv.ta, iv.tb);
        if let Some(k) = slot {
            self.slots.borrow_mut()[k] = (stamp, v.0, v.1, v.2);
        }
        v
    }
}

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
    let intervals = elementary(model, baked, u_lo, u_hi);
    crate::par::enter();
    let chunk = intervals
        .len()
        .div_ceil(4 * rayon::current_num_threads())
        .max(64);
    let nq = quantities.len();
    let empty = || {
        [
            vec![f64::NEG_INFINITY; jn],
            vec![f64::NEG_INFINITY; jn],
            vec![0.0; jn],
            vec![0.0; jn],
        ]
    };
    // Pass 1: every (interval, joint, quantity)'s enclosure on the whole
    // interval, and the values at the interval's ends: a lower bound of each
    // maximum that is close to it (the intervals are short), so that pass 2
    // refines only where an enclosure reaches it or the limit.
    let firsts: Vec<([Vec<f64>; 4], Vec<f64>)> = intervals
        .par_chunks(chunk)
        .map(|ivs| {
            let mut low = empty();
            let mut tops = Vec::with_capacity(ivs.len() * jn * nq);
            let mut polys = vec![Poly::new(&[0.0]); jn];
            for iv in ivs {
                output_polys(model, baked, iv, &mut polys);
                let rates = iv.warp.rates(iv.ta, iv.tb);
                // The midpoint's value gives the mean-value form, which
                // spares pass 2 most intervals.
                let (_, m1, m2) = match iv.warp {
                    WarpPart::Linear(r) => (0.0, r, 0.0),
                    WarpPart::Piece { .. } => iv.warp.point(iv.ua + 0.5 * iv.du, iv.ta, iv.tb),
                };
                for (j, p) in polys.iter().enumerate() {
                    let f = Funcs::new(p, iv.du);
                    let (lo, hi) = p.hull();
                    for (qi, &q) in quantities.iter().enumerate() {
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
        })
        .collect();
    let mut floor = empty();
    for (low, _) in &firsts {
        for (x, y) in floor.iter_mut().zip(low) {
            for (p, q) in x.iter_mut().zip(y) {
                *p = p.max(*q);
            }
        }
    }
    // Sound upper bounds of the maxima from the enclosures alone.
    let mut ceiling = empty();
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
        [
            vec![f64::INFINITY; jn],
            vec![f64::INFINITY; jn],
            vec![f64::INFINITY; jn],
            vec![f64::INFINITY; jn],
        ]
    };
    let lims: Vec<(f64, f64)> = (0..jn)
        .flat_map(|j| quantities.iter().map(move |&q| limit_of(limits, q, j)))
        .collect();
    // Pass 2: branch and bound where an interval's enclosure reaches the
    // limit or the largest value known.
    let parts: Vec<Part> = intervals
        .par_chunks(chunk)
        .zip(&firsts)
        .map(|(ivs, (_, tops))| {
            let mut part = Part {
                best: prune_floor.clone(),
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
                output_polys(model, baked, iv, &mut polys);
                memo.next();
                for (j, p) in polys.iter().enumerate() {
                    let f = Funcs::new(p, iv.du);
                    for (qi, &q) in quantities.iter().enumerate() {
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
        })
        .collect();
    let mut best = if exact_maxima { floor } else { ceiling };
    let mut worst: Vec<Option<(Violation, f64)>> = vec![None; model.n_segments() * jn];
    let mut exact = true;
    for part in parts {
        exact &= part.exact && exact_maxima;
        if !exact_maxima {
            // `part.best` holds the pruning sentinels, not values.
            for (k, v, rel) in part.worst {
                let slot = &mut worst[k];
                if slot.is_none_or(|(_, e)| rel > e) {
                    *slot = Some((v, rel));
                }
            }
            continue;
        }
        for (x, y) in best.iter_mut().zip(&part.best) {
            for (p, q) in x.iter_mut().zip(y) {
                *p = p.max(*q);
            }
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

/// A joint's output on one interval in the local `x` in [0, 1]: `P`, `P'`,
/// `P''` (derivatives in `x`; `inv = dx/du`).
struct Funcs {
    p: Poly,
    d1: Poly,
    d2: Poly,
    d3: Poly,
    inv: f64,
}

impl Funcs {
    fn new(p: &Poly, du: f64) -> Self {
        let d1 = p.deriv();
        let d2 = d1.deriv();
        Self {
            p: *p,
            d1,
            d2,
            d3: d2.deriv(),
            inv: 1.0 / du,
        }
    }

    /// Upper bound of quantity `q` on `[x0, x1]` given the warp's
    /// enclosures there, and with `mid` (the signed value at the midpoint)
    /// also the mean-value form. Interval arithmetic on the signed terms
    /// closes in on the value linearly as the interval shrinks, the
    /// mean-value form quadratically, which a maximum inside an interval
    /// needs when the tempo changes.
    fn bound(&self, q: Quantity, x0: f64, x1: f64, r: Rates, mid: Option<f64>) -> f64 {
        let i = self.inv;
        let half = 0.5 * (x1 - x0) / i;
        let inv_u1 = (1.0 / r.u1.1, 1.0 / r.u1.0);
        match q {
            Quantity::PosMax => self.p.hull_on(x0, x1).1,
            Quantity::PosMin => -self.p.hull_on(x0, x1).0,
            Quantity::Velocity => {
                let p1 = iscale(self.d1.hull_on(x0, x1), i);
                let natural = mag(imul(p1, r.u1));
                let Some(fm) = mid else { return natural };
                // dv/du = P_uu u' + P_u u'' / u'.
                let p2 = iscale(self.d2.hull_on(x0, x1), i * i);
                let d = iadd(imul(p2, r.u1), imul(p1, imul(r.u2, inv_u1)));
                natural.min(fm.abs() + mag(d) * half)
            }
            Quantity::Acceleration => {
                let p1 = iscale(self.d1.hull_on(x0, x1), i);
                let p2 = iscale(self.d2.hull_on(x0, x1), i * i);
                let natural = mag(iadd(imul(p2, imul(r.u1, r.u1)), imul(p1, r.u2)));
                let Some(fm) = mid else { return natural };
                // da/du = P_uuu u'^2 + 3 P_uu u'' + P_u u''' / u'.
                let p3 = iscale(self.d3.hull_on(x0, x1), i * i * i);
                let d = iadd(
                    iadd(imul(p3, imul(r.u1, r.u1)), iscale(imul(p2, r.u2), 3.0)),
                    imul(p1, imul(r.u3, inv_u1)),
                );
                natural.min(fm.abs() + mag(d) * half)
            }
        }
    }

    /// `(value of q, signed value)` at `x` with warp rates `u1`, `u2`.
    fn value(&self, q: Quantity, x: f64, u1: f64, u2: f64) -> (f64, f64) {
        let i = self.inv;
        let s = match q {
            Quantity::PosMax => return (self.p.eval(x), self.p.eval(x)),
            Quantity::PosMin => return (-self.p.eval(x), self.p.eval(x)),
            Quantity::Velocity => self.d1.eval(x) * i * u1,
            Quantity::Acceleration => self.d2.eval(x) * i * i * u1 * u1 + self.d1.eval(x) * i * u2,
        };
        (s.abs(), s)
    }
}

/// What [`maximise`] found on one interval: the largest value attained
/// (at `x`; `signed` before taking the magnitude) and a sound upper bound
/// of the maximum, both meaningful only where the maximum can reach the
/// limit or the best value found before.
struct Found {
    x: f64,
    value: f64,
    signed: f64,
    bound: f64,
    exact: bool,
}

/// Branch and bound of quantity `q` on one interval; raises `best` to the
/// interval's maximum when larger. Sub-intervals whose bound is below both
/// the limit and `best` are dropped.
#[allow(clippy::too_many_arguments)]
fn maximise(
    f: &Funcs,
    q: Quantity,
    iv: &Interval,
    warp: &WarpMemo,
    lim: f64,
    best: &mut f64,
    top: f64,
    stack: &mut Vec<(f64, f64, f64)>,
) -> Found {
    let tau_of = |x: f64| {
        if x <= 0.0 {
            iv.ta
        } else if x >= 1.0 {
            iv.tb
        } else if let WarpPart::Linear(_) = iv.warp {
            iv.ta + x * (iv.tb - iv.ta)
        } else {
            warp.at(iv, x).0
        }
    };
    let at = |x: f64| -> (f64, f64) {
        match (q, iv.warp) {
            (Quantity::PosMax | Quantity::PosMin, _) => f.value(q, x, 0.0, 0.0),
            (_, WarpPart::Linear(r)) => f.value(q, x, r, 0.0),
            _ => {
                let (_, u1, u2) = warp.at(iv, x);
                f.value(q, x, u1, u2)
            }
        }
    };
    // This interval's own maximum so far: (value, x, signed value).
    let mut local = (f64::NEG_INFINITY, 0.0, 0.0);
    let note = |x: f64, (v, s): (f64, f64), local: &mut (f64, f64, f64)| {
        if v > local.0 {
            *local = (v, x, s);
        }
    };
    for x in [0.0, 0.5, 1.0] {
        note(x, at(x), &mut local);
    }
    let scale = if lim.is_finite() { lim.abs() } else { 0.0 };
    let tol = |v: f64| TOL * v.abs().max(scale).max(1e-300);
    stack.clear();
    stack.push((0.0f64, 1.0f64, top));
    // A sound upper bound of the interval's maximum beyond what was attained.
    let mut cert = f64::NEG_INFINITY;
    let mut work = 0;
    let mut exact = true;
    while let Some((x0, x1, ub)) = stack.pop() {
        if ub <= lim.min(best.max(local.0)) {
            continue;
        }
        if ub <= local.0 + tol(local.0) {
            cert = cert.max(ub);
            continue;
        }
        work += 1;
        if work > WORK_CAP || x1 - x0 <= 1e-14 {
            // The enclosure stands in for the value: a sound upper bound.
            exact = false;
            cert = cert.max(ub);
            continue;
        }
        let xm = 0.5 * (x0 + x1);
        note(xm, at(xm), &mut local);
        for (a, b) in [(x0, xm), (xm, x1)] {
            let (r, mid) = match q {
                Quantity::PosMax | Quantity::PosMin => (NO_RATES, None),
                _ => {
                    let c = 0.5 * (a + b);
                    let m = at(c);
                    note(c, m, &mut local);
                    (iv.warp.rates(tau_of(a), tau_of(b)), Some(m.1))
                }
            };
            let ub = f.bound(q, a, b, r, mid);
            if ub > lim.min(best.max(local.0)) {
                stack.push((a, b, ub));
            }
        }
    }
    *best = best.max(local.0);
    Found {
        x: local.1,
        value: local.0,
        signed: local.2,
        bound: cert.max(local.0),
        exact,
    }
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
