use super::*;
use crate::spline::evaluate;

#[test]
fn envelope_factor_solves_like_dense() {
    // Local rows in two runs of ascending starts, as priorities give.
    let starts = [0usize, 0, 2, 3, 5, 1, 4, 6, 6];
    let mut seed = 7u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let w: Vec<Vec<f64>> = starts
        .iter()
        .map(|_| (0..4).map(|_| rnd()).collect())
        .collect();
    let spans: Vec<(usize, usize)> = starts.iter().map(|&s| (s, s + 4)).collect();
    let p = w.len();
    let n = 10;
    let mut c = vec![0.0; p * n];
    for (i, (&s, row)) in starts.iter().zip(&w).enumerate() {
        c[i * n + s..i * n + s + 4].copy_from_slice(row);
    }
    let mut g = vec![0.0; p * p];
    for i in 0..p {
        for j in 0..p {
            g[i * p + j] = (0..n).map(|r| c[i * n + r] * c[j * n + r]).sum();
        }
    }
    let f = Envelope::schur(&w, &spans, 1e-13, None);
    assert!(f.keep.iter().all(|&k| k));
    let b: Vec<f64> = (0..p).map(|_| rnd()).collect();
    let mut x = b.clone();
    f.solve_in_place(&mut x, 1);
    for i in 0..p {
        let gx: f64 = (0..p).map(|j| g[i * p + j] * x[j]).sum();
        assert!((gx - b[i]).abs() < 1e-9, "row {i}: {gx} vs {}", b[i]);
    }
}

fn sample_grid() -> (Grid, Vec<f64>) {
    let grid = Grid::new(0.0, 1.0, 6).unwrap();
    let u: Vec<f64> = (0..=240).map(|k| k as f64 / 40.0).collect();
    (grid, u)
}

#[test]
fn reproduces_cubics() {
    let (grid, u) = sample_grid();
    let y: Vec<f64> = u
        .iter()
        .map(|&x| 0.3 - 1.2 * x + 0.5 * x * x - 0.07 * x * x * x)
        .collect();
    let s = Samples::new(&u, &y, 1, None, &[]).unwrap();
    let c = fit(&grid, &s).unwrap();
    let mut out = vec![0.0; u.len()];
    evaluate(&grid, &c, 1, &u, 0, &mut out).unwrap();
    for (a, b) in out.iter().zip(&y) {
        assert!((a - b).abs() < 1e-10);
    }
}

#[test]
fn zero_velocity_holds_and_duplicates_are_harmless() {
    let (grid, u) = sample_grid();
    let y: Vec<f64> = u.iter().map(|&x| (2.0 * x).sin()).collect();
    let at = [1.3, 2.0, 2.0, 4.7];
    let s = Samples::new(&u, &y, 1, None, &at).unwrap();
    let c = fit(&grid, &s).unwrap();
    let mut v = vec![0.0; at.len()];
    evaluate(&grid, &c, 1, &at, 1, &mut v).unwrap();
    assert!(v.iter().all(|x| x.abs() < 1e-12), "{v:?}");
}

#[test]
fn postures_win_over_zero_velocity_when_constraints_outnumber_coefficients() {
    // Zero velocity at every beat and postures at every other beat give
    // more constraints than a spline with knots on the beats can meet:
    // the postures and the pinned velocities hold, the others give way.
    let grid = Grid::new(0.0, 1.0, 12).unwrap();
    let u: Vec<f64> = (0..=480).map(|k| k as f64 / 40.0).collect();
    let y: Vec<f64> = u.iter().map(|&x| (1.7 * x).sin() + 0.3 * x).collect();
    let zv: Vec<f64> = (1..12).map(f64::from).collect();
    let pin_at = [2.0, 4.0, 6.0, 8.0, 10.0];
    let pin_values = [0.5, -0.4, 0.9, -0.2, 0.1];
    let s = Samples::new(&u, &y, 1, None, &zv)
        .unwrap()
        .with_pins(&pin_at, &pin_values)
        .unwrap();
    let c = fit(&grid, &s).unwrap();
    assert!(c.iter().all(|x| x.is_finite()));
    let (mut q, mut v) = (vec![0.0; 5], vec![0.0; 5]);
    evaluate(&grid, &c, 1, &pin_at, 0, &mut q).unwrap();
    evaluate(&grid, &c, 1, &pin_at, 1, &mut v).unwrap();
    for k in 0..5 {
        assert!((q[k] - pin_values[k]).abs() < 1e-10, "posture {k}: {q:?}");
        assert!(v[k].abs() < 1e-10, "velocity at pin {k}: {v:?}");
    }
}

#[test]
fn a_pin_too_close_for_layer_0_is_carried_by_a_finer_layer() {
    // Pins a beat apart: layer 0 (knots on the beats) carries every other
    // one, layer 1 the rest. Sums of layers 0..=k meet every pin of
    // level <= k with zero velocity.
    let grid = Grid::new(0.0, 1.0, 10).unwrap();
    let u: Vec<f64> = (0..=800).map(|k| k as f64 / 80.0).collect();
    let y: Vec<f64> = u
        .iter()
        .map(|&x| (2.3 * x).sin() + 0.4 * (7.0 * x).cos())
        .collect();
    let pin_at = [2.0, 3.0, 4.0, 5.0, 6.5, 6.75];
    let pin_values = [0.3, -0.6, 0.8, 0.1, -0.2, 0.4];
    let levels = [0, 1, 0, 1, 0, 3];
    let s = Samples::new(&u, &y, 1, None, &pin_at)
        .unwrap()
        .with_pins(&pin_at, &pin_values)
        .unwrap()
        .with_pin_levels(&levels)
        .unwrap();
    let layers = fit_hierarchy(&grid, 4, &s, None).unwrap();
    let mut g = grid;
    let (mut q, mut v) = (vec![0.0; 6], vec![0.0; 6]);
    for (k, c) in layers.iter().enumerate() {
        if k > 0 {
            g = g.refined();
        }
        let (mut qk, mut vk) = (vec![0.0; 6], vec![0.0; 6]);
        evaluate(&g, c, 1, &pin_at, 0, &mut qk).unwrap();
        evaluate(&g, c, 1, &pin_at, 1, &mut vk).unwrap();
        for p in 0..6 {
            q[p] += qk[p];
            v[p] += vk[p];
            if levels[p] <= k as u32 {
                assert!(
                    (q[p] - pin_values[p]).abs() < 1e-9,
                    "layer {k} pin {p}: {q:?}"
                );
                assert!(v[p].abs() < 1e-9, "layer {k} pin {p} velocity: {v:?}");
            }
        }
    }
    assert!(Samples::new(&u, &y, 1, None, &[])
        .unwrap()
        .with_pins(&pin_at, &pin_values)
        .unwrap()
        .with_pin_levels(&levels[..2])
        .is_err());
}

#[test]
fn empty_intervals_give_finite_smooth_fit() {
    let grid = Grid::new(0.0, 1.0, 8).unwrap();
    let u = [0.1, 0.5, 0.9, 7.5];
    let y = [1.0, 2.0, 1.5, -1.0];
    let s = Samples::new(&u, &y, 1, None, &[]).unwrap();
    let c = fit(&grid, &s).unwrap();
    assert!(c.iter().all(|v| v.is_finite()));
    let one = Samples::new(&[3.0], &[2.5], 1, None, &[]).unwrap();
    let c = fit(&grid, &one).unwrap();
    assert!(c.iter().all(|v| (v - 2.5).abs() < 1e-6), "{c:?}");
}

#[test]
fn restricted_normals_equal_assembled_ones() {
    // Uneven weights and samples up to both ends of the domain.
    for n in [1, 2, 3, 7, 12] {
        let grid = Grid::new(-1.0, 0.5, n).unwrap();
        let u: Vec<f64> = (0..=97)
            .map(|k| -1.0 + 0.5 * n as f64 * k as f64 / 97.0)
            .collect();
        let w: Vec<f64> = (0..u.len()).map(|k| 0.5 + (k % 5) as f64).collect();
        let y = vec![0.0; u.len()];
        let s = Samples::new(&u, &y, 1, Some(&w), &[]).unwrap();
        let fine = normal_matrix(Locator::new(&grid, 1), &s, true).unwrap();
        let direct = normal_matrix(Locator::new(&grid, 0), &s, true).unwrap();
        let restricted = restrict_normal(&fine, n);
        assert_eq!(restricted.n, direct.n);
        for i in 0..direct.n {
            for d in 0..W.min(i + 1) {
                let (a, b) = (restricted.band[W * i + d], direct.band[W * i + d]);
                assert!(
                    (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                    "n={n} ({i},{d}): {a} vs {b}"
                );
            }
        }
    }
}

#[test]
fn hierarchy_residual_does_not_grow() {
    let (grid, u) = sample_grid();
    let y: Vec<f64> = u
        .iter()
        .map(|&x| (x).sin() + 0.2 * (9.0 * x).sin() + 0.05 * (31.0 * x).cos())
        .collect();
    let s = Samples::new(&u, &y, 1, None, &[]).unwrap();
    let mut last = f64::INFINITY;
    for levels in 1..=5 {
        let mut r = Vec::new();
        fit_hierarchy(&grid, levels, &s, Some(&mut r)).unwrap();
        let e: f64 = r.iter().map(|v| v * v).sum();
        assert!(e <= last * (1.0 + 1e-12));
        last = e;
    }
}

#[test]
fn bad_input_is_named() {
    let err = Samples::new(&[0.0, 1.0], &[0.0, f64::NAN], 1, None, &[]).unwrap_err();
    assert!(matches!(
        err,
        CoreError::NotFiniteAt {
            arg: "y",
            row: 1,
            col: 0,
            ..
        }
    ));
    let err = Samples::new(&[0.0, 1.0], &[0.0, 1.0], 1, Some(&[1.0, -1.0]), &[]).unwrap_err();
    assert!(matches!(err, CoreError::Negative { index: 1, .. }));
}
