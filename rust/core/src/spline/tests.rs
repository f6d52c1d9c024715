#[test]
fn segment_energy_integrates_the_square() {
    // A cubic over three intervals; segments cut inside them.
    let g = Grid::new(-1.0, 0.5, 6).unwrap();
    let c: Vec<f64> = (0..9).flat_map(|r| [(r as f64 * 0.7).sin(), 1.0]).collect();
    let b = [-1.0, -0.8, 0.1, 0.25, 2.0];
    let mut e = vec![0.0; 8];
    segment_energy(&g, &c, 2, &b, &mut e).unwrap();
    // A fine midpoint rule on the evaluated curve.
    for s in 0..4 {
        let m = 20000;
        let du = (b[s + 1] - b[s]) / m as f64;
        let u: Vec<f64> = (0..m).map(|k| b[s] + (k as f64 + 0.5) * du).collect();
        let mut f = vec![0.0; 2 * m];
        evaluate(&g, &c, 2, &u, 0, &mut f).unwrap();
        for j in 0..2 {
            let want: f64 = (0..m).map(|k| f[2 * k + j].powi(2) * du).sum();
            assert!(
                (e[2 * s + j] - want).abs() < 1e-8,
                "{s} {j}: {} vs {want}",
                e[2 * s + j]
            );
        }
    }
    // A constant channel of 1 integrates to the segment length.
    assert!((e[3] - 0.9).abs() < 1e-12);
    assert!(segment_energy(&g, &c, 2, &[0.0, 0.0], &mut e[..2]).is_err());
    assert!(segment_energy(&g, &c, 2, &[0.0, 9.0], &mut e[..2]).is_err());
}
use super::*;

#[test]
fn basis_is_partition_of_unity_and_derivatives_sum_to_zero() {
    for k in 0..=20 {
        let t = k as f64 / 20.0;
        let s: f64 = basis(t, 0).iter().sum();
        assert!((s - 1.0).abs() < 1e-15);
        for nu in 1..=3 {
            let d: f64 = basis(t, nu).iter().sum();
            assert!(d.abs() < 1e-14, "nu={nu} t={t} sum={d}");
        }
    }
}

#[test]
fn basis_derivatives_match_finite_differences() {
    let h = 1e-6;
    for k in 1..20 {
        let t = k as f64 / 20.0;
        for nu in 0..3 {
            let (p, m, d) = (basis(t + h, nu), basis(t - h, nu), basis(t, nu + 1));
            for r in 0..4 {
                assert!(((p[r] - m[r]) / (2.0 * h) - d[r]).abs() < 1e-6);
            }
        }
    }
}

#[test]
fn c2_at_knots() {
    let grid = Grid::new(-0.5, 0.7, 5).unwrap();
    let coef: Vec<f64> = (0..8).map(|i| ((i * 7919) % 13) as f64 - 6.0).collect();
    for knot in 1..5 {
        let u0 = grid.origin + knot as f64 * grid.spacing;
        for nu in 0..3 {
            let (mut l, mut r) = ([0.0], [0.0]);
            evaluate(&grid, &coef, 1, &[u0 - 1e-9], nu, &mut l).unwrap();
            evaluate(&grid, &coef, 1, &[u0 + 1e-9], nu, &mut r).unwrap();
            assert!((l[0] - r[0]).abs() < 1e-6, "knot {knot} nu {nu}");
        }
    }
}

#[test]
fn refine_is_exact() {
    let grid = Grid::new(1.0, 0.5, 4).unwrap();
    let coef: Vec<f64> = (0..14).map(|i| (i as f64 * 1.3).sin()).collect();
    let fine = refine(&grid, &coef, 2).unwrap();
    let u: Vec<f64> = (0..=100).map(|k| 1.0 + 2.0 * k as f64 / 100.0).collect();
    for nu in 0..3 {
        let mut a = vec![0.0; 202];
        let mut b = vec![0.0; 202];
        evaluate(&grid, &coef, 2, &u, nu, &mut a).unwrap();
        evaluate(&grid.refined(), &fine, 2, &u, nu, &mut b).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12);
        }
    }
}

#[test]
fn out_of_domain_names_index() {
    let grid = Grid::new(0.0, 1.0, 2).unwrap();
    let mut out = vec![0.0; 3];
    let err = evaluate(&grid, &[0.0; 5], 1, &[0.0, 1.0, 2.5], 0, &mut out).unwrap_err();
    assert!(matches!(err, CoreError::OutOfDomain { index: 2, .. }));
    let err = evaluate(&grid, &[0.0; 5], 1, &[f64::NAN, 1.0, 2.0], 0, &mut out).unwrap_err();
    assert!(matches!(err, CoreError::NotFinite { index: 0, .. }));
}
