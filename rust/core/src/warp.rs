//! The time warp `u(tau)` from output time `tau` [s] to the beat parameter `u`
//! of the hierarchy (Sec. III-B: the knot parameter is the beat, so any target
//! beat grid, constant or not, is a warp).
//!
//! Beat `i` falls at the target time `T_i`: `u(T_i) = i` exactly. Between two
//! beats the warp is a quintic Hermite piece matching, at both ends,
//!
//! - the value `i`,
//! - a tempo estimate `u'(T_i)` [beat/s]: `2 / (dT_(i-1) + dT_i)` inside,
//!   `1 / dT_0` and `1 / dT_(N-1)` at the ends (`dT_i = T_(i+1) - T_i`),
//! - a tempo change `u''(T_i)` [beat/s^2]: the difference of the neighbouring
//!   interval tempos `1 / dT_i - 1 / dT_(i-1)` over the distance of their
//!   midpoints, and zero at the first and last beat.
//!
//! So the warp is C2, and a constant tempo gives an exactly linear warp (the
//! quintic reproduces a line). Outside `[T_0, T_N]` it continues linearly with
//! the end tempo, which keeps it C2 because `u''` is zero there. The pieces are
//! checked to be strictly increasing on construction.

use crate::error::{check_finite, invalid, Result};

/// A C2, strictly increasing map from output time [s] to beats.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeWarp {
    times: Vec<f64>,
    rates: Vec<f64>,
    /// Per piece, `u = i + sum_k c[k] s^k` with `s = (tau - T_i) / dT_i` (c[0] = 0).
    pieces: Vec<[f64; 6]>,
}

impl TimeWarp {
    /// Warp with beat `i` at `beat_times[i]` [s] (strictly increasing, at least two).
    pub fn new(beat_times: &[f64]) -> Result<Self> {
        let n = beat_times.len();
        if n < 2 {
            return Err(invalid(
                "beat_times",
                format!("need at least 2 beats, got {n}"),
            ));
        }
        check_finite("beat_times", beat_times)?;
        for i in 1..n {
            if beat_times[i] <= beat_times[i - 1] {
                return Err(invalid(
                    "beat_times",
                    format!(
                        "must be strictly increasing: beat {i} at {} s is not after beat {} at {} s",
                        beat_times[i],
                        i - 1,
                        beat_times[i - 1]
                    ),
                ));
            }
        }
        let dt: Vec<f64> = beat_times.windows(2).map(|w| w[1] - w[0]).collect();
        let m = dt.len();
        let mut rates = vec![0.0; n];
        let mut accels = vec![0.0; n];
        rates[0] = 1.0 / dt[0];
        rates[m] = 1.0 / dt[m - 1];
        for i in 1..m {
            let span = dt[i - 1] + dt[i];
            rates[i] = 2.0 / span;
            accels[i] = 2.0 * (1.0 / dt[i] - 1.0 / dt[i - 1]) / span;
        }
        let mut pieces = Vec::with_capacity(m);
        for i in 0..m {
            let h = dt[i];
            let (v0, v1) = (rates[i] * h, rates[i + 1] * h);
            let (a0, a1) = (accels[i] * h * h, accels[i + 1] * h * h);
            let d0 = 1.0 - v0 - 0.5 * a0;
            let d1 = v1 - v0 - a0;
            let d2 = a1 - a0;
            let c = [
                0.0,
                v0,
                0.5 * a0,
                10.0 * d0 - 4.0 * d1 + 0.5 * d2,
                -15.0 * d0 + 7.0 * d1 - d2,
                6.0 * d0 - 3.0 * d1 + 0.5 * d2,
            ];
            if !derivative_positive(&c) {
                return Err(invalid(
                    "beat_times",
                    format!(
                        "the time warp is not increasing between beat {i} ({} s) and beat {} ({} s): \
                         the tempo changes too abruptly there",
                        beat_times[i],
                        i + 1,
                        beat_times[i + 1]
                    ),
                ));
            }
            pieces.push(c);
        }
        Ok(Self {
            times: beat_times.to_vec(),
            rates,
            pieces,
        })
    }

    /// Constant speed `speed` (> 0) of a source beat grid: beat `i` at
    /// `source_times[i] / speed` [s].
    pub fn from_speed(source_times: &[f64], speed: f64) -> Result<Self> {
        if !(speed.is_finite() && speed > 0.0) {
            return Err(invalid("speed", format!("must be > 0, got {speed}")));
        }
        let t: Vec<f64> = source_times.iter().map(|&x| x / speed).collect();
        Self::new(&t)
    }

    /// Piece `i`'s coefficients: `u = i + sum_k c[k] s^k`, `s = (tau - T_i) / dT_i`.
    pub(crate) fn piece_coefficients(&self, i: usize) -> &[f64; 6] {
        &self.pieces[i]
    }

    /// The tempo `du/dtau` [beat/s] of the linear continuation before the
    /// first beat (`end = false`) or after the last (`end = true`).
    pub(crate) fn end_rate(&self, end: bool) -> f64 {
        if end {
            self.rates[self.pieces.len()]
        } else {
            self.rates[0]
        }
    }

    /// Target beat times `T_i` [s].
    pub fn beat_times(&self) -> &[f64] {
        &self.times
    }

    /// Number of beat intervals `N` (beats are `0..=N`).
    pub fn n_intervals(&self) -> usize {
        self.pieces.len()
    }

    /// `[u, du/dtau, d2u/dtau2, d3u/dtau3]` at `tau` [s] (finite).
    #[inline]
    pub fn eval(&self, tau: f64) -> [f64; 4] {
        let n = self.pieces.len();
        let t0 = self.times[0];
        let tn = self.times[n];
        if tau < t0 {
            let r = self.rates[0];
            return [(tau - t0) * r, r, 0.0, 0.0];
        }
        if tau >= tn {
            let r = self.rates[n];
            return [n as f64 + (tau - tn) * r, r, 0.0, 0.0];
        }
        let i = (self.times.partition_point(|&t| t <= tau) - 1).min(n - 1);
        self.piece(i, tau)
    }

    /// Upper bounds on the first three derivatives of `u` (by magnitude)
    /// over `[tau_lo, tau_hi]` (linear beyond the beats), from each piece's
    /// polynomial coefficients.
    pub fn rate_bounds(&self, tau_lo: f64, tau_hi: f64) -> [f64; 3] {
        let n = self.pieces.len();
        let t = &self.times;
        let mut b = [0.0f64; 3];
        if tau_lo < t[0] {
            b[0] = b[0].max(self.rates[0].abs());
        }
        if tau_hi >= t[n] {
            b[0] = b[0].max(self.rates[n].abs());
        }
        let first = t
            .partition_point(|&x| x <= tau_lo)
            .saturating_sub(1)
            .min(n - 1);
        for i in first..n {
            if t[i] > tau_hi {
                break;
            }
            let (c, h) = (&self.pieces[i], t[i + 1] - t[i]);
            // |p^(m)(s)| <= sum_k |c_k| k! / (k - m)! for s in [0, 1].
            let mut hm = 1.0;
            for (m, bm) in b.iter_mut().enumerate() {
                let d = m + 1;
                hm *= h;
                let mut sum = 0.0;
                for (k, &ck) in c.iter().enumerate().skip(d) {
                    let falling: f64 = ((k - d + 1)..=k).map(|x| x as f64).product();
                    sum += ck.abs() * falling;
                }
                *bm = bm.max(sum / hm);
            }
        }
        b
    }

    /// [`Self::eval`] for queries in order: `hint` (any value at first) is
    /// the piece of the last one, so the next is found without a search.
    #[inline]
    pub fn eval_near(&self, tau: f64, hint: &mut usize) -> [f64; 4] {
        let n = self.pieces.len();
        let t = &self.times;
        let i = *hint;
        let i = if i < n && t[i] <= tau && tau < t[i + 1] {
            i
        } else if i + 1 < n && t[i + 1] <= tau && tau < t[i + 2] {
            i + 1
        } else if tau >= t[0] && tau < t[n] {
            (t.partition_point(|&x| x <= tau) - 1).min(n - 1)
        } else {
            return self.eval(tau);
        };
        *hint = i;
        self.piece(i, tau)
    }

    #[inline(always)]
    fn piece(&self, i: usize, tau: f64) -> [f64; 4] {
        let h = self.times[i + 1] - self.times[i];
        let s = (tau - self.times[i]) / h;
        let c = &self.pieces[i];
        let p = s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))));
        let d1 = c[1] + s * (2.0 * c[2] + s * (3.0 * c[3] + s * (4.0 * c[4] + s * 5.0 * c[5])));
        let d2 = 2.0 * c[2] + s * (6.0 * c[3] + s * (12.0 * c[4] + s * 20.0 * c[5]));
        let d3 = 6.0 * c[3] + s * (24.0 * c[4] + s * 60.0 * c[5]);
        [i as f64 + p, d1 / h, d2 / (h * h), d3 / (h * h * h)]
    }

    /// The `nu`-th derivative (0..=3) of `u` at each `tau`, into `out`.
    pub fn evaluate(&self, tau: &[f64], nu: u32, out: &mut [f64]) -> Result<()> {
        crate::error::check_len("out", out.len(), tau.len())?;
        if nu > 3 {
            return Err(invalid("nu", format!("must be 0, 1, 2 or 3, got {nu}")));
        }
        check_finite("tau", tau)?;
        for (o, &t) in out.iter_mut().zip(tau) {
            *o = self.eval(t)[nu as usize];
        }
        Ok(())
    }

    /// The output time [s] at which the warp reaches beat `u`; exact at
    /// integer beats and to round-off (well below 1e-12 s) elsewhere.
    pub fn inverse(&self, u: f64) -> f64 {
        let n = self.pieces.len();
        if u <= 0.0 {
            return self.times[0] + u / self.rates[0];
        }
        if u >= n as f64 {
            return self.times[n] + (u - n as f64) / self.rates[n];
        }
        let i = (u.floor() as usize).min(n - 1);
        let y = u - i as f64;
        let h = self.times[i + 1] - self.times[i];
        if y == 0.0 {
            return self.times[i];
        }
        let s = solve_piece(&self.pieces[i], y, (0.0, 1.0), y.clamp(0.0, 1.0));
        self.times[i] + s * h
    }

    /// [`TimeWarp::inverse`] of every beat in `u` (finite), into `out`.
    pub fn inverse_many(&self, u: &[f64], out: &mut [f64]) -> Result<()> {
        crate::error::check_len("out", out.len(), u.len())?;
        check_finite("u", u)?;
        for (o, &x) in out.iter_mut().zip(u) {
            *o = self.inverse(x);
        }
        Ok(())
    }
}

/// The `s` in the bracket `[lo, hi]` (within [0, 1]) where the increasing
/// piece `p(s) = sum_k c[k] s^k` (`c[0] = 0`) reaches `y`: Newton from `s`,
/// kept inside the bracket by bisection.
pub(crate) fn solve_piece(c: &[f64; 6], y: f64, (mut lo, mut hi): (f64, f64), mut s: f64) -> f64 {
    for _ in 0..100 {
        let f = s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5])))) - y;
        if f == 0.0 {
            break;
        }
        if f > 0.0 {
            hi = s;
        } else {
            lo = s;
        }
        let d = c[1] + s * (2.0 * c[2] + s * (3.0 * c[3] + s * (4.0 * c[4] + s * 5.0 * c[5])));
        let mut next = s - f / d;
        if !(next >= lo && next <= hi) {
            next = 0.5 * (lo + hi);
        }
        let step = (next - s).abs();
        s = next;
        // Newton converges quadratically: once a step is at round-off
        // (s is in [0, 1]), the next would only oscillate in the last bit.
        if step <= 4.0 * f64::EPSILON || hi - lo <= 4.0 * f64::EPSILON {
            break;
        }
    }
    s
}

/// Whether `p'(s) > 0` on [0, 1] for `p(s) = sum_k c[k] s^k`: the quartic
/// `p'` in Bernstein form is positive where all its coefficients are, and
/// subdividing either settles the sign or finds a non-positive value.
fn derivative_positive(c: &[f64; 6]) -> bool {
    // Power coefficients of p', then Bernstein ones: b_j = sum_k C(j,k)/C(4,k) a_k.
    let a = [c[1], 2.0 * c[2], 3.0 * c[3], 4.0 * c[4], 5.0 * c[5]];
    const BINOM: [[f64; 5]; 5] = [
        [1.0, 0.0, 0.0, 0.0, 0.0],
        [1.0, 1.0, 0.0, 0.0, 0.0],
        [1.0, 2.0, 1.0, 0.0, 0.0],
        [1.0, 3.0, 3.0, 1.0, 0.0],
        [1.0, 4.0, 6.0, 4.0, 1.0],
    ];
    let mut b = [0.0; 5];
    for (j, bj) in b.iter_mut().enumerate() {
        *bj = (0..=j).map(|k| BINOM[j][k] / BINOM[4][k] * a[k]).sum();
    }
    bernstein_positive(b, 0)
}

fn bernstein_positive(b: [f64; 5], depth: u32) -> bool {
    // Scale-aware floor: the rate may not drop below 1e-9 of its size.
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let floor = 1e-9 * scale;
    if b[0] <= floor || b[4] <= floor {
        return false;
    }
    if b.iter().all(|&v| v > floor) {
        return true;
    }
    if depth >= 40 {
        return false;
    }
    // De Casteljau split at 1/2.
    let mut left = [0.0; 5];
    let mut right = [0.0; 5];
    let mut w = b;
    for r in 0..5 {
        left[r] = w[0];
        right[4 - r] = w[4 - r];
        for i in 0..4 - r {
            w[i] = 0.5 * (w[i] + w[i + 1]);
        }
    }
    bernstein_positive(left, depth + 1) && bernstein_positive(right, depth + 1)
}

#[cfg(test)]
mod tests {

    #[test]
    fn rate_bounds_hold() {
        let w = TimeWarp::new(&[0.0, 0.5, 0.9, 1.5, 2.0, 2.3]).unwrap();
        for (lo, hi) in [(0.1, 0.4), (0.3, 1.6), (-1.0, 3.0), (2.1, 2.2)] {
            let b = w.rate_bounds(lo, hi);
            for k in 0..=2000 {
                let t = lo + (hi - lo) * k as f64 / 2000.0;
                let e = w.eval(t);
                for m in 0..3 {
                    assert!(
                        e[m + 1].abs() <= b[m] * (1.0 + 1e-12),
                        "{lo} {hi} {t} {m}: {e:?} {b:?}"
                    );
                }
            }
        }
    }
    use super::*;

    #[test]
    fn constant_tempo_is_linear_and_inverse_exact() {
        let t: Vec<f64> = (0..=12).map(|i| 0.3 + 0.5 * i as f64).collect();
        let w = TimeWarp::new(&t).unwrap();
        for k in 0..=600 {
            let tau = 0.2 + k as f64 * 0.011;
            let [u, d1, d2, d3] = w.eval(tau);
            let expect = (tau - 0.3) / 0.5;
            assert!((u - expect).abs() < 1e-13, "tau {tau}: {u} vs {expect}");
            assert!((d1 - 2.0).abs() < 1e-12);
            assert!(d2.abs() < 1e-10 && d3.abs() < 1e-9);
            assert!((w.inverse(u) - tau).abs() < 1e-12);
        }
        for (i, &ti) in t.iter().enumerate() {
            assert_eq!(w.eval(ti)[0], i as f64);
            assert_eq!(w.inverse(i as f64), ti);
        }
    }

    #[test]
    fn speed_is_a_scaled_grid() {
        let src: Vec<f64> = (0..8).map(|i| i as f64 * 0.5).collect();
        let w = TimeWarp::from_speed(&src, 1.5).unwrap();
        assert!((w.eval(1.0)[0] - 3.0).abs() < 1e-12);
        assert!((w.eval(1.0)[1] - 3.0).abs() < 1e-12);
    }

    fn accelerando() -> Vec<f64> {
        // Beat lengths shrink from 0.6 s to 0.35 s with some rubato on top.
        let mut t = vec![0.0];
        for i in 0..20 {
            let d = 0.6 - 0.0125 * i as f64 + 0.03 * (1.7 * i as f64).sin();
            t.push(t[i] + d);
        }
        t
    }

    #[test]
    fn varying_tempo_is_c2_monotone_and_exact_at_beats() {
        let t = accelerando();
        let w = TimeWarp::new(&t).unwrap();
        let h = 1e-7;
        for (i, &ti) in t.iter().enumerate() {
            assert_eq!(w.eval(ti)[0], i as f64);
            let (l, r) = (w.eval(ti - h), w.eval(ti + h));
            for nu in 0..3 {
                let tol = [1e-6, 1e-5, 1e-4][nu];
                assert!(
                    (l[nu] - r[nu]).abs() < tol,
                    "beat {i} nu {nu}: {} vs {}",
                    l[nu],
                    r[nu]
                );
            }
        }
        // Derivatives agree with finite differences and the rate stays positive.
        let mut tau = -0.5;
        while tau < t[20] + 0.5 {
            let [u, d1, d2, _] = w.eval(tau);
            let (p, m) = (w.eval(tau + h), w.eval(tau - h));
            assert!(((p[0] - m[0]) / (2.0 * h) - d1).abs() < 1e-6);
            assert!(((p[1] - m[1]) / (2.0 * h) - d2).abs() < 1e-4);
            assert!(d1 > 0.0);
            assert!((w.inverse(u) - tau).abs() < 1e-12, "tau {tau}");
            tau += 0.00731;
        }
    }

    #[test]
    fn bad_beats_are_named() {
        let err = TimeWarp::new(&[0.0, 1.0, 1.0, 2.0])
            .unwrap_err()
            .to_string();
        assert!(err.contains("beat 2"), "{err}");
        assert!(TimeWarp::new(&[0.0]).is_err());
        assert!(TimeWarp::new(&[0.0, f64::NAN]).is_err());
        assert!(TimeWarp::from_speed(&[0.0, 1.0], 0.0).is_err());
        // A beat 40x longer than its neighbours forces the warp to turn back.
        let err = TimeWarp::new(&[0.0, 0.01, 0.02, 0.4, 0.41, 0.42])
            .unwrap_err()
            .to_string();
        assert!(err.contains("not increasing"), "{err}");
    }
}
