//! Symmetric positive definite matrices with half-bandwidth 3, the shape of
//! the normal equations of a cubic B-spline fit (each sample touches 4
//! consecutive coefficients).

/// Lower band of a symmetric `n x n` matrix: `band[4 * i + d] = A[i][i - d]`.
#[derive(Debug, Clone)]
pub struct Band {
    pub n: usize,
    pub band: Vec<f64>,
}

/// Half-bandwidth plus one.
pub const W: usize = 4;

impl Band {
    #[cfg(test)]
    pub fn zeros(n: usize) -> Self {
        Self {
            n,
            band: vec![0.0; n * W],
        }
    }

    #[inline]
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        debug_assert!(j <= i && i - j < W);
        self.band[W * i + (i - j)] += v;
    }

    #[cfg(test)]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        if i - j < W {
            self.band[W * i + (i - j)]
        } else {
            0.0
        }
    }

    pub fn diag(&self, i: usize) -> f64 {
        self.band[W * i]
    }

    /// Adds `eps * (D2' D2 + D1' D1 / 100)`, a smoothness prior whose only
    /// null space is the constants, so any data with positive weight pins it.
    pub fn add_smoothing(&mut self, eps: f64) {
        let n = self.n;
        for j in 0..n.saturating_sub(2) {
            let idx = [j, j + 1, j + 2];
            let d = [1.0, -2.0, 1.0];
            for a in 0..3 {
                for b in 0..=a {
                    self.add(idx[a], idx[b], eps * d[a] * d[b]);
                }
            }
        }
        for j in 0..n.saturating_sub(1) {
            let e = eps * 1e-2;
            self.add(j, j, e);
            self.add(j + 1, j + 1, e);
            self.add(j + 1, j, -e);
        }
    }
}

/// Cholesky factor `L` (lower, same band layout) of a banded SPD matrix.
#[derive(Debug, Clone)]
pub struct Cholesky {
    l: Band,
    /// Smallest pivot relative to its diagonal entry (1 for a diagonal
    /// matrix, tiny when the matrix is nearly singular).
    min_pivot: f64,
}

impl Cholesky {
    /// Factors `a`. Returns `None` when a pivot falls below `rel_tol` times
    /// its original diagonal entry (the matrix is singular to working precision).
    pub fn factor(a: &Band, rel_tol: f64) -> Option<Self> {
        let n = a.n;
        let mut l = a.clone();
        let abs_floor = a.band.iter().step_by(W).fold(0.0f64, |m, &v| m.max(v)) * 1e-300;
        let mut min_pivot = f64::INFINITY;
        for j in 0..n {
            let mut d = l.band[W * j];
            for k in j.saturating_sub(W - 1)..j {
                let v = l.band[W * j + (j - k)];
                d -= v * v;
            }
            if !(d > rel_tol * a.diag(j) && d > abs_floor) {
                return None;
            }
            min_pivot = min_pivot.min(d / a.diag(j));
            let d = d.sqrt();
            l.band[W * j] = d;
            for i in j + 1..(j + W).min(n) {
                let mut v = l.band[W * i + (i - j)];
                for k in i.saturating_sub(W - 1)..j {
                    v -= l.band[W * i + (i - k)] * l.band[W * j + (j - k)];
                }
                l.band[W * i + (i - j)] = v / d;
            }
        }
        Some(Self { l, min_pivot })
    }

    /// Smallest pivot relative to its diagonal entry: a cheap condition
    /// indicator (its inverse bounds how much round-off can be amplified).
    pub fn min_pivot(&self) -> f64 {
        self.min_pivot
    }

    /// `w = L^-1 c` for a column `c` that is zero outside `start..start +
    /// c.len()`. `w` starts at `start` too; it decays geometrically beyond
    /// `c`, so it is cut where `W` entries in a row fall below `1e-20` of its
    /// largest one (far under round-off for any product formed with it).
    pub fn forward_column(&self, start: usize, c: &[f64]) -> Vec<f64> {
        let (n, l) = (self.l.n, &self.l.band);
        let mut w: Vec<f64> = Vec::with_capacity(c.len() + 16);
        let (mut peak, mut quiet) = (0.0f64, 0);
        for i in start..n {
            let r = i - start;
            let mut v = c.get(r).copied().unwrap_or(0.0);
            for k in i.saturating_sub(W - 1).max(start)..i {
                v -= l[W * i + (i - k)] * w[k - start];
            }
            v /= l[W * i];
            w.push(v);
            peak = peak.max(v.abs());
            quiet = if r >= c.len() && v.abs() <= 1e-20 * peak {
                quiet + 1
            } else {
                0
            };
            if quiet == W {
                w.truncate(w.len() - W);
                break;
            }
        }
        w
    }

    /// Solves `A x = b` in place for `b` of shape `(n, m)` row-major.
    pub fn solve_in_place(&self, b: &mut [f64], m: usize) {
        debug_assert_eq!(b.len(), self.l.n * m);
        solve_band(&self.l.band, self.l.n, b, m);
    }
}

/// Forward and back substitution with the band factor `l` (n rows). Each
/// row is updated four lanes at a time in registers: updating it in memory
/// tap by tap chains every step through store-to-load forwarding.
fn solve_band(l: &[f64], n: usize, b: &mut [f64], m: usize) {
    crate::simd::dispatch(
        #[inline(always)]
        |fma| solve_band_impl(fma, l, n, b, m),
    )
}

#[inline(always)]
fn solve_band_impl(fma: bool, l: &[f64], n: usize, b: &mut [f64], m: usize) {
    for i in 0..n {
        let inv = 1.0 / l[W * i];
        let (head, tail) = b.split_at_mut(i * m);
        // Oldest row first, so the one just computed is needed last.
        let tap = |k: usize| (l[W * i + (i - k)], &head[k * m..(k + 1) * m]);
        let row = &mut tail[..m];
        match i {
            0 => update_row::<0>(fma, row, [], inv),
            1 => update_row::<1>(fma, row, [tap(0)], inv),
            2 => update_row::<2>(fma, row, [tap(0), tap(1)], inv),
            _ => update_row::<3>(fma, row, [tap(i - 3), tap(i - 2), tap(i - 1)], inv),
        }
    }
    for i in (0..n).rev() {
        let inv = 1.0 / l[W * i];
        let (head, tail) = b.split_at_mut((i + 1) * m);
        let tap = |k: usize| (l[W * k + (k - i)], &tail[(k - i - 1) * m..(k - i) * m]);
        let row = &mut head[i * m..];
        match n - 1 - i {
            0 => update_row::<0>(fma, row, [], inv),
            1 => update_row::<1>(fma, row, [tap(i + 1)], inv),
            2 => update_row::<2>(fma, row, [tap(i + 2), tap(i + 1)], inv),
            _ => update_row::<3>(fma, row, [tap(i + 3), tap(i + 2), tap(i + 1)], inv),
        }
    }
}

/// `row = (row - sum_t c_t * src_t) * scale`, sixteen lanes at a time (four
/// AVX2 registers of independent accumulators per tap), then eight, four,
/// two and one; `T` taps, so their loop unrolls.
#[inline(always)]
fn update_row<const T: usize>(fma: bool, row: &mut [f64], taps: [(f64, &[f64]); T], scale: f64) {
    let m = row.len();
    let mut j = 0;
    while j + 16 <= m {
        update_lanes::<16, T>(fma, row, j, &taps, scale);
        j += 16;
    }
    if j + 8 <= m {
        update_lanes::<8, T>(fma, row, j, &taps, scale);
        j += 8;
    }
    if j + 4 <= m {
        update_lanes::<4, T>(fma, row, j, &taps, scale);
        j += 4;
    }
    if j + 2 <= m {
        update_lanes::<2, T>(fma, row, j, &taps, scale);
        j += 2;
    }
    if j < m {
        update_lanes::<1, T>(fma, row, j, &taps, scale);
    }
}

#[inline(always)]
fn update_lanes<const L: usize, const T: usize>(
    fma: bool,
    row: &mut [f64],
    j: usize,
    taps: &[(f64, &[f64]); T],
    scale: f64,
) {
    let o: &mut [f64; L] = (&mut row[j..j + L]).try_into().expect("L lanes");
    let mut acc = *o;
    for &(c, src) in taps {
        let x: &[f64; L] = src[j..j + L].try_into().expect("L lanes");
        for q in 0..L {
            acc[q] = if fma {
                (-c).mul_add(x[q], acc[q])
            } else {
                acc[q] - c * x[q]
            };
        }
    }
    for a in &mut acc {
        *a *= scale;
    }
    *o = acc;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_random_banded_system() {
        let n = 12;
        let mut a = Band::zeros(n);
        for i in 0..n {
            a.add(i, i, 10.0 + i as f64);
            for d in 1..W {
                if i >= d {
                    a.add(i, i - d, ((i * 31 + d * 7) % 5) as f64 * 0.3 - 0.6);
                }
            }
        }
        let x: Vec<f64> = (0..2 * n).map(|k| (k as f64).cos()).collect();
        let mut b = vec![0.0; 2 * n];
        for i in 0..n {
            for j in 0..n {
                for c in 0..2 {
                    b[i * 2 + c] += a.get(i, j) * x[j * 2 + c];
                }
            }
        }
        let ch = Cholesky::factor(&a, 1e-12).unwrap();
        ch.solve_in_place(&mut b, 2);
        for (p, q) in b.iter().zip(&x) {
            assert!((p - q).abs() < 1e-12);
        }
    }

    #[test]
    fn detects_singular() {
        let mut a = Band::zeros(3);
        a.add(0, 0, 1.0);
        a.add(2, 2, 1.0);
        assert!(Cholesky::factor(&a, 1e-12).is_none());
    }
}
