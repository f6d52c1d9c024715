//! Branch and bound of one quantity of one joint on one elementary interval.

use super::poly::*;
use super::warp::{Rates, WarpMemo, WarpPart, NO_RATES};
use super::{Interval, Quantity, TOL, WORK_CAP};

/// A joint's output on one interval in the local `x` in [0, 1]: `P`, `P'`,
/// `P''` (derivatives in `x`; `inv = dx/du`).
pub(super) struct Funcs {
    p: Poly,
    d1: Poly,
    d2: Poly,
    d3: Poly,
    inv: f64,
}

impl Funcs {
    pub(super) fn new(p: &Poly, du: f64) -> Self {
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
    pub(super) fn bound(&self, q: Quantity, x0: f64, x1: f64, r: Rates, mid: Option<f64>) -> f64 {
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
    pub(super) fn value(&self, q: Quantity, x: f64, u1: f64, u2: f64) -> (f64, f64) {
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
pub(super) struct Found {
    pub(super) x: f64,
    pub(super) value: f64,
    pub(super) signed: f64,
    pub(super) bound: f64,
    pub(super) exact: bool,
}

/// Branch and bound of quantity `q` on one interval; raises `best` to the
/// interval's maximum when larger. Sub-intervals whose bound is below both
/// the limit and `best` are dropped.
#[allow(clippy::too_many_arguments)]
pub(super) fn maximise(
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
