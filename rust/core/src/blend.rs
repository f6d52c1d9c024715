//! The C2 quintic blend of Eq. 17, and the limit check of a blend between
//! two sampled trajectories in continuous time (the online performer's
//! transitions between plans).
//!
//! A transition from piece `A` to piece `B` over `[t0, t0 + d]` is the C2
//! blend `A + alpha(x) (B - A)`, `x = (t - t0) / d`, with the quintic `alpha`
//! of Eq. 17. Given both pieces' derivatives on a uniform grid, its limits
//! hold in continuous time when at every grid point `|g| + E` keeps them,
//! with `E` twice the overshoot bound `h^2 / 8 max|g''|` between points,
//! `g''` from second differences (the largest over the point and its two
//! neighbours).

use crate::error::{check_finite, check_len, invalid, Result};
use crate::limits::Limits;

/// The quintic blending function of Eq. 17, `alpha(x) = -6x^5 + 15x^4 - 10x^3 + 1`,
/// or its `nu`-th derivative. It is 1 before 0 and 0 after 1, so it is C2 on the
/// whole line.
pub fn quintic_alpha(x: f64, nu: u32) -> f64 {
    if x <= 0.0 {
        return if nu == 0 { 1.0 } else { 0.0 };
    }
    if x >= 1.0 {
        return 0.0;
    }
    let x2 = x * x;
    match nu {
        0 => 1.0 + x2 * x * (-10.0 + x * (15.0 - 6.0 * x)),
        1 => x2 * (-30.0 + x * (60.0 - 30.0 * x)),
        2 => x * (-60.0 + x * (180.0 - 120.0 * x)),
        3 => -60.0 + x * (360.0 - 360.0 * x),
        4 => 360.0 - 720.0 * x,
        5 => -720.0,
        _ => 0.0,
    }
}

/// Relative allowance on the velocity and acceleration limits (round-off).
const RELATIVE: f64 = 1e-9;
/// Allowance on the position limits [rad] (round-off).
const ABSOLUTE: f64 = 1e-12;

/// Whether the transition `a + alpha((t - t0) / d) (b - a)` (see the module
/// documentation) keeps `limits` on the uniform grid `t` and between its
/// points. `a[m]` and `b[m]` are the pieces' `m`-th time derivatives at `t`,
/// `(t.len(), joints)` row-major, for `m` below 2 (positions, velocities) or
/// 3 (accelerations too, which are then checked when `limits` has them).
pub fn blend_within(
    t: &[f64],
    t0: f64,
    d: f64,
    a: &[&[f64]],
    b: &[&[f64]],
    joints: usize,
    limits: &Limits,
) -> Result<bool> {
    crate::simd::dispatch(
        #[inline(always)]
        |_| blend_within_impl(t, t0, d, a, b, joints, limits),
    )
}

#[inline(always)]
fn blend_within_impl(
    t: &[f64],
    t0: f64,
    d: f64,
    a: &[&[f64]],
    b: &[&[f64]],
    joints: usize,
    limits: &Limits,
) -> Result<bool> {
    let n = t.len();
    let orders = a.len();
    if !(2..=3).contains(&orders) || b.len() != orders {
        return Err(invalid(
            "pieces",
            format!(
                "need 2 or 3 derivatives of each piece, got {} and {}",
                a.len(),
                b.len()
            ),
        ));
    }
    if !(d.is_finite() && d > 0.0 && t0.is_finite()) {
        return Err(invalid(
            "d",
            format!("the transition needs a finite start and a length > 0 s, got {t0}, {d}"),
        ));
    }
    check_finite("t", t)?;
    for (name, g) in [("a", a), ("b", b)] {
        for x in g.iter() {
            check_len(name, x.len(), n * joints)?;
        }
    }
    limits.validate(joints)?;
    let acc = if orders == 3 {
        limits.acceleration
    } else {
        None
    };
    if n == 0 {
        return Ok(true);
    }
    // The blend's derivatives, order by order, then each order's check.
    let mut g = vec![0.0; n * joints];
    for m in 0..if acc.is_some() { 3 } else { 2 } {
        for (i, &ti) in t.iter().enumerate() {
            let x = ((ti - t0) / d).clamp(0.0, 1.0);
            // The transition rises from A to B: 1 - alpha.
            let a0 = 1.0 - quintic_alpha(x, 0);
            let a1 = -quintic_alpha(x, 1);
            let a2 = -quintic_alpha(x, 2);
            let r = i * joints..(i + 1) * joints;
            let out = &mut g[r.clone()];
            let (p0, q0) = (&a[0][r.clone()], &b[0][r.clone()]);
            match m {
                0 => {
                    for j in 0..joints {
                        out[j] = p0[j] + a0 * (q0[j] - p0[j]);
                    }
                }
                1 => {
                    let (p1, q1) = (&a[1][r.clone()], &b[1][r.clone()]);
                    let c1 = a1 / d;
                    for j in 0..joints {
                        out[j] = p1[j] + a0 * (q1[j] - p1[j]) + c1 * (q0[j] - p0[j]);
                    }
                }
                _ => {
                    let (p1, q1) = (&a[1][r.clone()], &b[1][r.clone()]);
                    let (p2, q2) = (&a[2][r.clone()], &b[2][r]);
                    let (c1, c2) = (2.0 * a1 / d, a2 / (d * d));
                    for j in 0..joints {
                        out[j] = p2[j]
                            + a0 * (q2[j] - p2[j])
                            + c1 * (q1[j] - p1[j])
                            + c2 * (q0[j] - p0[j]);
                    }
                }
            }
        }
        // Per joint: positions within [lo, hi]; rates within [-hi, hi].
        let (lo, hi): (Vec<f64>, Vec<f64>) = match m {
            0 => (
                limits.lower.iter().map(|x| x - ABSOLUTE).collect(),
                limits.upper.iter().map(|x| x + ABSOLUTE).collect(),
            ),
            1 => {
                let v: Vec<f64> = limits
                    .velocity
                    .iter()
                    .map(|x| x * (1.0 - RELATIVE))
                    .collect();
                (v.iter().map(|x| -x).collect(), v)
            }
            _ => {
                let a: Vec<f64> = acc
                    .unwrap_or(&[])
                    .iter()
                    .map(|x| x * (1.0 - RELATIVE))
                    .collect();
                (a.iter().map(|x| -x).collect(), a)
            }
        };
        let ok = within(&g, n, joints, &lo, &hi);
        if !ok {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Whether `lo <= g - E` and `g + E <= hi` at every point and joint of `g`
/// (`(n, joints)`, bounds per joint), with `E` the overshoot term of the
/// module documentation. A NaN fails.
fn within(g: &[f64], n: usize, joints: usize, lo: &[f64], hi: &[f64]) -> bool {
    crate::simd::dispatch(
        #[inline(always)]
        |_| within_impl(g, n, joints, lo, hi),
    )
}

#[inline(always)]
fn within_impl(g: &[f64], n: usize, joints: usize, lo: &[f64], hi: &[f64]) -> bool {
    // c = |second difference| / 4 at the interior points (the ends take
    // their neighbour's); E = the largest c over a point and its neighbours.
    let mut c = vec![0.0; n * joints];
    if n >= 3 {
        for i in 1..n - 1 {
            let (gm, g0, gp) = (
                &g[(i - 1) * joints..i * joints],
                &g[i * joints..(i + 1) * joints],
                &g[(i + 1) * joints..(i + 2) * joints],
            );
            let ci = &mut c[i * joints..(i + 1) * joints];
            for j in 0..joints {
                ci[j] = 0.25 * (gp[j] - 2.0 * g0[j] + gm[j]).abs();
            }
        }
        c.copy_within(joints..2 * joints, 0);
        c.copy_within((n - 2) * joints..(n - 1) * joints, (n - 1) * joints);
    }
    let (lo, hi) = (&lo[..joints], &hi[..joints]);
    for i in 0..n {
        let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
        let (ca, ci, cb) = (
            &c[a * joints..(a + 1) * joints],
            &c[i * joints..(i + 1) * joints],
            &c[b * joints..(b + 1) * joints],
        );
        let gi = &g[i * joints..(i + 1) * joints];
        let mut bad = false;
        for j in 0..joints {
            let m = if ca[j] > ci[j] { ca[j] } else { ci[j] };
            let e = if cb[j] > m { cb[j] } else { m };
            // Written so that a NaN sample fails (and branch-free, to vectorise).
            bad |= !((gi[j] + e <= hi[j]) & (gi[j] - e >= lo[j]));
        }
        if bad {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits<'a>(lo: &'a [f64], hi: &'a [f64], v: &'a [f64], a: Option<&'a [f64]>) -> Limits<'a> {
        Limits {
            lower: lo,
            upper: hi,
            velocity: v,
            acceleration: a,
        }
    }

    #[test]
    fn blend_of_rest_poses_needs_the_quintic_peak_speed() {
        // From 0 to 1 rad over 1 s: peak speed 1.875 rad/s, peak |acc| 5.77 rad/s^2.
        let n = 401;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / 400.0).collect();
        let zero = vec![0.0; n];
        let one = vec![1.0; n];
        let a = [&zero[..], &zero[..], &zero[..]];
        let b = [&one[..], &zero[..], &zero[..]];
        let (lo, hi) = ([-1.0], [2.0]);
        let ok = |v: f64, acc: Option<f64>| {
            let am = acc.map(|x| [x]);
            blend_within(
                &t,
                0.0,
                1.0,
                &a,
                &b,
                1,
                &limits(&lo, &hi, &[v], am.as_ref().map(|x| &x[..])),
            )
            .unwrap()
        };
        assert!(ok(1.876, None));
        assert!(!ok(1.87, None));
        assert!(ok(1.9, Some(5.8)));
        assert!(!ok(1.9, Some(5.7)));
        // Position: the target above the upper limit fails.
        assert!(
            !blend_within(&t, 0.0, 1.0, &a, &b, 1, &limits(&lo, &[0.9], &[9.0], None)).unwrap()
        );
    }

    #[test]
    fn bad_shapes_and_lengths_are_errors() {
        let t = [0.0, 0.5, 1.0];
        let x = [0.0; 3];
        let (lo, hi, v) = ([-1.0], [1.0], [1.0]);
        let l = limits(&lo, &hi, &v, None);
        assert!(blend_within(&t, 0.0, 1.0, &[&x], &[&x], 1, &l).is_err());
        assert!(blend_within(&t, 0.0, 0.0, &[&x, &x], &[&x, &x], 1, &l).is_err());
        assert!(blend_within(&t, 0.0, 1.0, &[&x[..2], &x], &[&x, &x], 1, &l).is_err());
        assert!(blend_within(&t, 0.0, 1.0, &[&x, &x], &[&x, &x], 1, &l).unwrap());
    }

    #[test]
    fn alpha_end_conditions() {
        assert_eq!(quintic_alpha(0.0, 0), 1.0);
        assert_eq!(quintic_alpha(1.0, 0), 0.0);
        for nu in 1..=2 {
            assert!(quintic_alpha(1e-12, nu).abs() < 1e-9);
            assert!(quintic_alpha(1.0 - 1e-12, nu).abs() < 1e-9);
        }
        assert!((quintic_alpha(0.5, 0) - 0.5).abs() < 1e-15);
    }
}
