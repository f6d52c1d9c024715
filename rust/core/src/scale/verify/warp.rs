//! The time warp on one elementary interval: its derivatives' enclosures and
//! its values at the points the branch and bound visits.

use super::poly::Poly;
use super::Interval;
use crate::warp::TimeWarp;

/// The warp over one elementary interval.
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)] // one per interval, copied rarely
pub(super) enum WarpPart {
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
    pub(super) fn new(warp: &TimeWarp, u_mid: f64) -> Self {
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
    pub(super) fn point(&self, u: f64, ta: f64, tb: f64) -> (f64, f64, f64) {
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
        let (lo, hi) = (((ta - t0) / h).max(0.0), ((tb - t0) / h).min(1.0));
        let (wl, wh) = (w.eval(lo), w.eval(hi));
        let start = if wh > wl {
            (lo + (y - wl) / (wh - wl) * (hi - lo)).clamp(lo, hi)
        } else {
            lo
        };
        let c: &[f64; 6] = w.c[..6].try_into().expect("a quintic");
        let s = crate::warp::solve_piece(c, y, (lo, hi), start);
        (t0 + s * h, w1.eval(s) / h, w2.eval(s) / (h * h))
    }

    /// Enclosures of `u'`, `u''` and `u'''` for output times in `[tau0, tau1]`.
    pub(super) fn rates(&self, tau0: f64, tau1: f64) -> Rates {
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
pub(super) struct Rates {
    pub(super) u1: (f64, f64),
    pub(super) u2: (f64, f64),
    pub(super) u3: (f64, f64),
}

pub(super) const NO_RATES: Rates = Rates {
    u1: (0.0, 0.0),
    u2: (0.0, 0.0),
    u3: (0.0, 0.0),
};

/// Dyadic points `k / 2^MEMO_BITS` whose warp values are kept per interval.
const MEMO_BITS: i32 = 10;

/// The warp at the points branch and bound visits on one interval: the same
/// dyadic points recur for every joint and quantity, and each costs a
/// Newton solve.
pub(super) struct WarpMemo {
    stamp: std::cell::Cell<u32>,
    slots: std::cell::RefCell<Vec<(u32, f64, f64, f64)>>,
}

impl WarpMemo {
    pub(super) fn new() -> Self {
        Self {
            stamp: std::cell::Cell::new(0),
            slots: std::cell::RefCell::new(vec![(0, 0.0, 0.0, 0.0); (1 << MEMO_BITS) + 1]),
        }
    }

    /// Forget the previous interval's points.
    pub(super) fn next(&self) {
        self.stamp.set(self.stamp.get().wrapping_add(1).max(1));
    }

    /// `(tau, u', u'')` at `x` in [0, 1] of interval `iv` (a warp piece).
    pub(super) fn at(&self, iv: &Interval, x: f64) -> (f64, f64, f64) {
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
