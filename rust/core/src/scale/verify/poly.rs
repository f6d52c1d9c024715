//! Polynomial pieces in Bernstein form with interval bounds, for the exact extremes.

/// Coefficient slots: degree at most 8.
pub(super) const N: usize = 9;

pub(super) const BINOM: [[f64; N]; N] = binomials();
/// `TO_BERNSTEIN[d][i][k] = C(i, k) / C(d, k)`: power to Bernstein coefficients.
pub(super) const TO_BERNSTEIN: [[[f64; N]; N]; N] = to_bernstein();

pub(super) const fn to_bernstein() -> [[[f64; N]; N]; N] {
    let mut t = [[[0.0; N]; N]; N];
    let mut d = 0;
    while d < N {
        let mut i = 0;
        while i <= d {
            let mut k = 0;
            while k <= i {
                t[d][i][k] = BINOM[i][k] / BINOM[d][k];
                k += 1;
            }
            i += 1;
        }
        d += 1;
    }
    t
}

pub(super) const fn binomials() -> [[f64; N]; N] {
    let mut b = [[0.0; N]; N];
    let mut n = 0;
    while n < N {
        b[n][0] = 1.0;
        let mut k = 1;
        while k <= n {
            b[n][k] = b[n - 1][k - 1] + if k < n { b[n - 1][k] } else { 0.0 };
            k += 1;
        }
        n += 1;
    }
    b
}

/// A polynomial `sum_k c[k] x^k` of degree `d` (at most 8).
#[derive(Debug, Clone, Copy)]
pub(super) struct Poly {
    pub(super) c: [f64; N],
    pub(super) d: usize,
}

impl Poly {
    pub(super) fn new(c: &[f64]) -> Self {
        let mut p = Self { c: [0.0; N], d: 0 };
        p.c[..c.len()].copy_from_slice(c);
        p.d = c.len().saturating_sub(1);
        p
    }

    #[inline]
    pub(super) fn eval(&self, x: f64) -> f64 {
        let mut v = self.c[self.d];
        for k in (0..self.d).rev() {
            v = v * x + self.c[k];
        }
        v
    }

    pub(super) fn deriv(&self) -> Self {
        let mut p = Self {
            c: [0.0; N],
            d: self.d.saturating_sub(1),
        };
        for k in 1..=self.d {
            p.c[k - 1] = k as f64 * self.c[k];
        }
        p
    }

    pub(super) fn mul(&self, o: &Self) -> Self {
        let mut p = Self {
            c: [0.0; N],
            d: self.d + o.d,
        };
        debug_assert!(p.d < N);
        for i in 0..=self.d {
            for j in 0..=o.d {
                p.c[i + j] += self.c[i] * o.c[j];
            }
        }
        p
    }

    pub(super) fn axpy(&mut self, a: f64, o: &Self) {
        self.d = self.d.max(o.d);
        for k in 0..=o.d {
            self.c[k] += a * o.c[k];
        }
    }

    /// `p(a + b x)`.
    pub(super) fn compose_linear(&self, a: f64, b: f64) -> Self {
        // The whole knot interval, to round-off: the value changes by far
        // less than the verification's tolerance.
        if a.abs() <= 1e-15 && (b - 1.0).abs() <= 1e-15 {
            return *self;
        }
        // Horner with the linear factor: r = r (a + b x) + c_k.
        let mut r = Self { c: [0.0; N], d: 0 };
        r.c[0] = self.c[self.d];
        for k in (0..self.d).rev() {
            let mut next = [0.0; N];
            for i in 0..=r.d {
                next[i] += a * r.c[i];
                next[i + 1] += b * r.c[i];
            }
            next[0] += self.c[k];
            r.c = next;
            r.d += 1;
        }
        r.d = self.d;
        r
    }

    /// Enclosure `[min, max]` of the values on `[0, 1]`: the hull of the
    /// Bernstein coefficients.
    pub(super) fn hull(&self) -> (f64, f64) {
        let d = self.d;
        let t = &TO_BERNSTEIN[d];
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (i, row) in t.iter().enumerate().take(d + 1) {
            let b: f64 = row[..=i].iter().zip(&self.c).map(|(w, c)| w * c).sum();
            lo = lo.min(b);
            hi = hi.max(b);
        }
        // The conversion's round-off, relative to the coefficients' size.
        let size: f64 = self.c[..=d].iter().map(|x| x.abs()).sum();
        let e = 1e-15 * size;
        (lo - e, hi + e)
    }

    /// Enclosure of the values on `[x0, x1]`.
    pub(super) fn hull_on(&self, x0: f64, x1: f64) -> (f64, f64) {
        if x0 == 0.0 && x1 == 1.0 {
            self.hull()
        } else {
            self.compose_linear(x0, x1 - x0).hull()
        }
    }
}

/// The uniform cubic B-spline piece over control values `c` as a polynomial
/// in the local knot parameter `t` in [0, 1].
pub(super) fn cubic(c: [f64; 4]) -> Poly {
    let s = 1.0 / 6.0;
    Poly::new(&[
        (c[0] + 4.0 * c[1] + c[2]) * s,
        (-3.0 * c[0] + 3.0 * c[2]) * s,
        (3.0 * c[0] - 6.0 * c[1] + 3.0 * c[2]) * s,
        (-c[0] + 3.0 * c[1] - 3.0 * c[2] + c[3]) * s,
    ])
}

pub(super) fn iadd((a, b): (f64, f64), (c, d): (f64, f64)) -> (f64, f64) {
    (a + c, b + d)
}

pub(super) fn iscale((a, b): (f64, f64), s: f64) -> (f64, f64) {
    if s >= 0.0 {
        (a * s, b * s)
    } else {
        (b * s, a * s)
    }
}

pub(super) fn mag((a, b): (f64, f64)) -> f64 {
    a.abs().max(b.abs())
}

/// The product of two intervals.
pub(super) fn imul((a, b): (f64, f64), (c, d): (f64, f64)) -> (f64, f64) {
    let p = [a * c, a * d, b * c, b * d];
    (
        p.iter().fold(f64::INFINITY, |m, &x| m.min(x)),
        p.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x)),
    )
}
