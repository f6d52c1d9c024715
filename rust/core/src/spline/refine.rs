//! Knot insertion onto the halved grid (dyadic refinement), and segment energies.

use super::*;

/// Per segment `[b_s, b_(s+1)]` and channel, the integral of the spline's
/// square, `(boundaries.len() - 1, channels)` row-major into `out`: exact, by
/// 4-point Gauss-Legendre on every piece between knots and boundaries, where
/// the square is a polynomial of degree 6. `boundaries` must increase and lie
/// in the domain.
pub fn segment_energy(
    grid: &Grid,
    coefficients: &[f64],
    channels: usize,
    boundaries: &[f64],
    out: &mut [f64],
) -> Result<()> {
    const X: [f64; 4] = [
        -0.861_136_311_594_052_6,
        -0.339_981_043_584_856_3,
        0.339_981_043_584_856_3,
        0.861_136_311_594_052_6,
    ];
    const W: [f64; 4] = [
        0.347_854_845_137_453_8,
        0.652_145_154_862_546_1,
        0.652_145_154_862_546_1,
        0.347_854_845_137_453_8,
    ];
    check_coefficients(grid, coefficients, channels)?;
    if boundaries.len() < 2 {
        return Err(invalid("boundaries", "need at least 2 (one segment)"));
    }
    check_len("out", out.len(), (boundaries.len() - 1) * channels)?;
    for (i, &b) in boundaries.iter().enumerate() {
        grid.locate("boundaries", i, b)?;
        if i > 0 && b <= boundaries[i - 1] {
            return Err(invalid(
                "boundaries",
                format!(
                    "must increase: boundaries[{i}] = {b} <= boundaries[{}]",
                    i - 1
                ),
            ));
        }
    }
    let (o, h, n) = (grid.origin, grid.spacing, grid.n_intervals);
    let cell = |u: f64| (((u - o) / h).floor().max(0.0) as usize).min(n - 1);
    let ch = channels;
    for (s, e) in out.chunks_exact_mut(ch).enumerate() {
        let (a, b) = (boundaries[s], boundaries[s + 1]);
        e.fill(0.0);
        for i in cell(a)..=cell(b) {
            let x0 = a.max(o + i as f64 * h);
            let x1 = b.min(o + (i + 1) as f64 * h);
            if x1 <= x0 {
                continue;
            }
            let (mid, half) = (0.5 * (x0 + x1), 0.5 * (x1 - x0));
            let c = &coefficients[i * ch..(i + 4) * ch];
            for (&x, &w) in X.iter().zip(&W) {
                let t = ((mid + half * x - o) / h - i as f64).clamp(0.0, 1.0);
                let bs = basis(t, 0);
                for (j, ej) in e.iter_mut().enumerate() {
                    let f = bs[0] * c[j]
                        + bs[1] * c[ch + j]
                        + bs[2] * c[2 * ch + j]
                        + bs[3] * c[3 * ch + j];
                    *ej += w * half * f * f;
                }
            }
        }
    }
    Ok(())
}

/// Exact dyadic refinement: coefficients of the same curve on the grid with
/// half the spacing (`2n + 3` rows). From the two-scale relation of the cubic
/// B-spline, `M(x) = sum_k a_k M(2x - k)` with `a = (1, 4, 6, 4, 1) / 8`.
pub fn refine(grid: &Grid, coefficients: &[f64], channels: usize) -> Result<Vec<f64>> {
    check_coefficients(grid, coefficients, channels)?;
    check_finite("coefficients", coefficients)?;
    Ok(refine_raw(grid, coefficients, channels))
}

/// [`refine`] without the checks.
pub(crate) fn refine_raw(grid: &Grid, coefficients: &[f64], channels: usize) -> Vec<f64> {
    let mut out = vec![0.0; (2 * grid.n_intervals + 3) * channels];
    refine_into(grid, coefficients, channels, &mut out);
    out
}

/// [`refine`] into `out` of `(2n + 3, channels)`.
pub(crate) fn refine_into(grid: &Grid, coefficients: &[f64], channels: usize, out: &mut [f64]) {
    refine_op(grid, coefficients, channels, Refined::Set, out);
}

/// What [`refine_op`] writes to an output row `o` of the refined curve `r`.
#[derive(Clone, Copy)]
pub(crate) enum Refined<'a> {
    /// `o = r`.
    Set,
    /// `o -= r`.
    SubInPlace,
    /// `o = x - r` with `x` of the output's shape.
    SubFrom(&'a [f64]),
}

/// The refined curve of [`refine`] combined into `out` of `(2n + 3, channels)`
/// as `op` says: a layer of a hierarchy is the difference of two levels' fits,
/// taken in one pass. Returns whether every value written is finite.
pub(crate) fn refine_op(
    grid: &Grid,
    coefficients: &[f64],
    channels: usize,
    op: Refined,
    out: &mut [f64],
) -> bool {
    crate::simd::dispatch(
        #[inline(always)]
        |_| refine_op_impl(grid, coefficients, channels, op, out),
    )
}

#[inline(always)]
fn refine_op_impl(
    grid: &Grid,
    coefficients: &[f64],
    channels: usize,
    op: Refined,
    out: &mut [f64],
) -> bool {
    let n = grid.n_intervals;
    let ch = channels;
    let out = &mut out[..(2 * n + 3) * ch];
    let mut bad = false;
    // Refined row r holds R_(r-1); R_2i = (Q_i-1 + 6 Q_i + Q_i+1) / 8 and
    // R_2i+1 = (Q_i + Q_i+1) / 2, with Q_i stored at row i + 1.
    for (i, pair) in out.chunks_mut(2 * ch).enumerate() {
        let (even, odd) = pair.split_at_mut(ch.min(pair.len()));
        let a = &coefficients[i * ch..(i + 1) * ch];
        let b = &coefficients[(i + 1) * ch..(i + 2) * ch];
        bad |= combine::<false>(op, 2 * i * ch, even, a, b, b);
        if !odd.is_empty() {
            let c = &coefficients[(i + 2) * ch..(i + 3) * ch];
            bad |= combine::<true>(op, (2 * i + 1) * ch, odd, a, b, c);
        }
    }
    !bad
}

/// One refined row (`(a + 6b + c) / 8` if `ODD`, else `(a + b) / 2`) into
/// `out`, which starts at element `at` of the refined array. Returns whether
/// some value written is not finite.
#[inline(always)]
pub(super) fn combine<const ODD: bool>(
    op: Refined,
    at: usize,
    out: &mut [f64],
    a: &[f64],
    b: &[f64],
    c: &[f64],
) -> bool {
    let rows = a.iter().zip(b).zip(c).map(|((&a, &b), &c)| {
        if ODD {
            (a + 6.0 * b + c) * 0.125
        } else {
            (a + b) * 0.5
        }
    });
    let put = |o: &mut f64, v: f64| {
        *o = v;
        !v.is_finite()
    };
    match op {
        Refined::Set => out
            .iter_mut()
            .zip(rows)
            .fold(false, |bad, (o, r)| bad | put(o, r)),
        Refined::SubInPlace => out
            .iter_mut()
            .zip(rows)
            .fold(false, |bad, (o, r)| bad | put(o, *o - r)),
        Refined::SubFrom(x) => {
            let x = &x[at..at + out.len()];
            (out.iter_mut().zip(x).zip(rows)).fold(false, |bad, ((o, &x), r)| bad | put(o, x - r))
        }
    }
}
