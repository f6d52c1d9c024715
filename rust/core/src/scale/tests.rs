//! Unit tests of the scaling kernel.

use super::*;
use crate::fit::{fit_hierarchy, Samples};
use crate::spline::evaluate;

struct Setup {
    grids: Vec<Grid>,
    layers: Vec<Vec<f64>>,
    reference: (Grid, Vec<f64>),
    joints: usize,
    beats: usize,
}

impl Setup {
    fn curves(&self) -> Vec<Curve<'_>> {
        self.grids
            .iter()
            .zip(&self.layers)
            .map(|(&grid, c)| Curve {
                grid,
                coefficients: c,
            })
            .collect()
    }

    fn reference(&self) -> Curve<'_> {
        Curve {
            grid: self.reference.0,
            coefficients: &self.reference.1,
        }
    }

    fn boundaries(&self) -> Vec<f64> {
        (0..=self.beats).map(|b| b as f64).collect()
    }
}

/// A dance-like signal per joint: a slow sway plus faster detail, split
/// into `levels` layers on a one-beat coarsest grid; reference = rest pose.
fn setup(joints: usize, beats: usize, levels: usize, rest: &[f64]) -> Setup {
    setup_with(joints, beats, levels, rest, |_, _| 0.0)
}

fn setup_with(
    joints: usize,
    beats: usize,
    levels: usize,
    rest: &[f64],
    extra: impl Fn(usize, f64) -> f64,
) -> Setup {
    let per_beat = 64;
    let u: Vec<f64> = (0..=beats * per_beat)
        .map(|i| i as f64 / per_beat as f64)
        .collect();
    let mut y = vec![0.0; u.len() * joints];
    for (i, &x) in u.iter().enumerate() {
        for j in 0..joints {
            let p = j as f64;
            y[i * joints + j] = rest[j]
                + 0.6 * (0.7 * x + p).sin()
                + 0.25 * (3.1 * x + 2.0 * p).sin()
                + 0.1 * (9.3 * x + 0.5 * p).cos()
                + 0.04 * (23.0 * x + p).sin()
                + extra(j, x);
        }
    }
    let grid = Grid::new(0.0, 1.0, beats).unwrap();
    let s = Samples::new(&u, &y, joints, None, &[]).unwrap();
    let layers = fit_hierarchy(&grid, levels, &s, None).unwrap();
    let mut grids = vec![grid];
    for k in 1..levels {
        grids.push(grids[k - 1].refined());
    }
    let rgrid = Grid::new(0.0, beats as f64, 1).unwrap();
    let rcoef: Vec<f64> = (0..4).flat_map(|_| rest.iter().copied()).collect();
    Setup {
        grids,
        layers,
        reference: (rgrid, rcoef),
        joints,
        beats,
    }
}

fn dense_times(r: &Scaled, opts: &Options, factor: usize) -> Vec<f64> {
    let bt = r.boundary_times();
    let (t0, t1) = (bt[0], bt[bt.len() - 1]);
    let step = 1.0 / (opts.rate * opts.oversample as f64 * factor as f64);
    let n = ((t1 - t0) / step).ceil() as usize;
    (0..=n)
        .map(|i| t0 + (t1 - t0) * i as f64 / n as f64)
        .collect()
}

fn eval(r: &Scaled, tau: &[f64], nu: u32) -> Vec<f64> {
    let mut out = vec![0.0; tau.len() * r.n_joints()];
    r.evaluate(tau, nu, &mut out).unwrap();
    out
}

/// Max |nu-th derivative| per joint of the full hierarchy under `warp`.
/// Beat times of `beats` half-second beats played `speed` times faster,
/// each interval jittered by `jitter` of a sinusoid (`freq` per beat).
fn jittered_beats(beats: usize, speed: f64, jitter: f64, phase: f64, freq: f64) -> Vec<f64> {
    let mut t = vec![0.0];
    for i in 0..beats {
        t.push(t[i] + (0.5 + jitter * (phase + freq * i as f64).sin()) / speed);
    }
    t
}

/// 2001 times over `[0, end]` to probe a motion's peaks on.
fn probe_times(end: f64) -> Vec<f64> {
    (0..=2000).map(|i| end * i as f64 / 2000.0).collect()
}

fn full_peak(st: &Setup, warp: &TimeWarp, tau: &[f64], nu: u32) -> Vec<f64> {
    let jn = st.joints;
    let mut peak = vec![0.0f64; jn];
    for &t in tau {
        let [u, u1, u2, _] = warp.eval(t);
        let mut th = [vec![0.0; jn], vec![0.0; jn], vec![0.0; jn]];
        for (g, c) in st.grids.iter().zip(&st.layers) {
            for (n, acc) in th.iter_mut().enumerate() {
                let mut o = vec![0.0; jn];
                evaluate(g, c, jn, &[u], n as u32, &mut o).unwrap();
                for (a, b) in acc.iter_mut().zip(&o) {
                    *a += b;
                }
            }
        }
        for j in 0..jn {
            let v = match nu {
                0 => th[0][j],
                1 => th[1][j] * u1,
                _ => th[2][j] * u1 * u1 + th[1][j] * u2,
            };
            peak[j] = peak[j].max(v.abs());
        }
    }
    peak
}

fn assert_fig6_pattern(r: &Scaled) {
    let (s_n, l_n, j_n) = (r.n_segments(), r.n_layers(), r.n_joints());
    let w = r.weights();
    for s in 0..s_n {
        for j in 0..j_n {
            let col: Vec<f64> = (0..l_n).map(|k| w[(s * l_n + k) * j_n + j]).collect();
            assert!(col.iter().all(|&x| (0.0..=1.0).contains(&x)));
            // Non-increasing from coarse to fine with at most one fraction.
            assert!(col.windows(2).all(|p| p[0] >= p[1]), "{col:?}");
            let fractions = col.iter().filter(|&&x| x > 0.0 && x < 1.0).count();
            assert!(fractions <= 1, "{col:?}");
        }
    }
}

#[test]
fn loose_limits_keep_full_detail() {
    let rest = [0.1, -0.2, 0.0];
    let st = setup(3, 8, 4, &rest);
    let warp = TimeWarp::from_speed(
        &st.boundaries().iter().map(|b| b * 0.5).collect::<Vec<_>>(),
        1.3,
    )
    .unwrap();
    let limits = Limits {
        lower: &[-10.0; 3],
        upper: &[10.0; 3],
        velocity: &[1e3; 3],
        acceleration: Some(&[1e6; 3]),
    };
    let opts = Options::new(100.0);
    let r = scale(
        &st.curves(),
        &st.reference(),
        3,
        &limits,
        &st.boundaries(),
        &warp,
        &opts,
    )
    .unwrap();
    assert!(r.feasible());
    assert!(r.levels().iter().all(|&a| a == 4.0), "{:?}", r.levels());
    assert!(r.weights().iter().all(|&w| w == 1.0));
    let tau = dense_times(&r, &opts, 2);
    for nu in 0..3u32 {
        let got = eval(&r, &tau, nu);
        for (i, &t) in tau.iter().enumerate() {
            let [u, u1, u2, _] = warp.eval(t);
            let mut th = [[0.0; 3]; 3];
            for (g, c) in st.grids.iter().zip(&st.layers) {
                for (n, acc) in th.iter_mut().enumerate() {
                    let mut o = [0.0; 3];
                    evaluate(g, c, 3, &[u], n as u32, &mut o).unwrap();
                    for j in 0..3 {
                        acc[j] += o[j];
                    }
                }
            }
            for j in 0..3 {
                let want = match nu {
                    0 => th[0][j],
                    1 => th[1][j] * u1,
                    _ => th[2][j] * u1 * u1 + th[1][j] * u2,
                };
                assert!((got[i * 3 + j] - want).abs() < 1e-9 * (1.0 + want.abs()));
            }
        }
    }
}

fn tight_velocity() -> (Setup, TimeWarp, Scaled, Options, Vec<f64>) {
    let rest = [0.0, 0.3, -0.2];
    let st = setup(3, 12, 5, &rest);
    // 120 bpm source played 1.5x faster.
    let src: Vec<f64> = st.boundaries().iter().map(|b| b * 0.5).collect();
    let warp = TimeWarp::from_speed(&src, 1.5).unwrap();
    let opts = Options::new(200.0);
    let probe: Vec<f64> = (0..=4000).map(|i| 4.0 * i as f64 / 4000.0).collect();
    let peak = full_peak(&st, &warp, &probe, 1);
    let v = vec![0.45 * peak[0], 0.8 * peak[1], 2.0 * peak[2]];
    let limits = Limits {
        lower: &[-3.0; 3],
        upper: &[3.0; 3],
        velocity: &v,
        acceleration: None,
    };
    let r = scale(
        &st.curves(),
        &st.reference(),
        3,
        &limits,
        &st.boundaries(),
        &warp,
        &opts,
    )
    .unwrap();
    (st, warp, r, opts, v)
}

#[test]
fn tight_velocity_limit_holds_densely_and_attenuates_fine_first() {
    let (_st, _warp, r, opts, v) = tight_velocity();
    assert!(r.feasible(), "{:?}", r.status());
    let lv = r.levels();
    let jn = 3;
    let lv0: Vec<f64> = (0..r.n_segments()).map(|s| lv[s * jn]).collect();
    assert!(lv0.iter().any(|&a| a < 5.0), "joint 0 untouched: {lv0:?}");
    assert!(lv0.iter().all(|&a| a > 0.0), "joint 0 flattened: {lv0:?}");
    assert!((0..r.n_segments()).all(|s| lv[s * jn + 2] == 5.0));
    assert_fig6_pattern(&r);
    // Mean weights fall from coarse to fine.
    let w = r.weights();
    let mean = |k: usize| {
        (0..r.n_segments())
            .map(|s| w[(s * 5 + k) * jn])
            .sum::<f64>()
            / r.n_segments() as f64
    };
    assert!(
        mean(0) == 1.0 && mean(4) < mean(1),
        "{} {}",
        mean(1),
        mean(4)
    );
    let tau = dense_times(&r, &opts, 16);
    let vel = eval(&r, &tau, 1);
    let pos = eval(&r, &tau, 0);
    for i in 0..tau.len() {
        for j in 0..jn {
            let x = vel[i * jn + j];
            assert!(
                x.abs() <= v[j] * (1.0 + 1e-6),
                "t {} joint {j}: {x} > {}",
                tau[i],
                v[j]
            );
            assert!(pos[i * jn + j].abs() <= 3.0);
        }
    }
    // Close to the limit somewhere: the search keeps what it can.
    let top = (0..tau.len())
        .map(|i| vel[i * jn].abs())
        .fold(0.0, f64::max);
    assert!(top > 0.97 * v[0], "{top} vs {}", v[0]);
}

#[test]
fn layers_on_a_finer_grid_scale_alike() {
    // Every layer refined exactly onto the finest grid is the same model.
    let (st, warp, r, opts, v) = tight_velocity();
    let fine = *st.grids.last().unwrap();
    let refined: Vec<Vec<f64>> = st
        .grids
        .iter()
        .zip(&st.layers)
        .map(|(&g, c)| {
            let (mut g, mut c) = (g, c.clone());
            while g != fine {
                c = refine_raw(&g, &c, st.joints);
                g = g.refined();
            }
            c
        })
        .collect();
    let curves: Vec<Curve> = refined
        .iter()
        .map(|c| Curve {
            grid: fine,
            coefficients: c,
        })
        .collect();
    let limits = Limits {
        lower: &[-3.0; 3],
        upper: &[3.0; 3],
        velocity: &v,
        acceleration: None,
    };
    let q = scale(
        &curves,
        &st.reference(),
        3,
        &limits,
        &st.boundaries(),
        &warp,
        &opts,
    )
    .unwrap();
    assert_eq!(q.feasible(), r.feasible());
    for (a, b) in q.levels().iter().zip(r.levels()) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    let tau = dense_times(&r, &opts, 1);
    for (a, b) in eval(&q, &tau, 1).iter().zip(eval(&r, &tau, 1)) {
        assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
    }
    // A grid that is not a halving of the one before is refused.
    let mut bad = st.curves();
    bad[2].grid = st.grids[0];
    let err = scale(
        &bad,
        &st.reference(),
        3,
        &limits,
        &st.boundaries(),
        &warp,
        &opts,
    );
    assert!(err.unwrap_err().to_string().contains("layer 2"));
}

#[test]
fn position_limits_hold_densely() {
    let rest = [0.0, 0.1];
    let st = setup(2, 8, 4, &rest);
    let src: Vec<f64> = st.boundaries().iter().map(|b| b * 0.5).collect();
    let warp = TimeWarp::from_speed(&src, 1.2).unwrap();
    let opts = Options::new(100.0);
    let probe: Vec<f64> = (0..=3000).map(|i| 3.3 * i as f64 / 3000.0).collect();
    let peak = full_peak(&st, &warp, &probe, 0);
    // Joint 0 may not reach its full swing; the rest pose is well inside.
    let upper = [0.8 * peak[0], 5.0];
    let lower = [-0.8 * peak[0], -5.0];
    let limits = Limits {
        lower: &lower,
        upper: &upper,
        velocity: &[1e3, 1e3],
        acceleration: None,
    };
    let r = scale(
        &st.curves(),
        &st.reference(),
        2,
        &limits,
        &st.boundaries(),
        &warp,
        &opts,
    )
    .unwrap();
    assert!(r.feasible(), "{:?}", r.status());
    assert!(r.levels().iter().step_by(2).any(|&a| a < 4.0));
    assert_fig6_pattern(&r);
    let tau = dense_times(&r, &opts, 16);
    let pos = eval(&r, &tau, 0);
    for i in 0..tau.len() {
        for j in 0..2 {
            let x = pos[i * 2 + j];
            assert!(
                x <= upper[j] + 1e-9 && x >= lower[j] - 1e-9,
                "t {} j {j}: {x}",
                tau[i]
            );
        }
    }
}

#[test]
fn unsettled_blends_are_verified_not_trusted() {
    let rest = [0.0, 0.3, -0.2];
    let st = setup(3, 12, 5, &rest);
    let src: Vec<f64> = st.boundaries().iter().map(|b| b * 0.5).collect();
    let warp = TimeWarp::from_speed(&src, 1.5).unwrap();
    let probe: Vec<f64> = (0..=4000).map(|i| 4.0 * i as f64 / 4000.0).collect();
    let peak = full_peak(&st, &warp, &probe, 1);
    let v = [0.45 * peak[0], 0.8 * peak[1], 2.0 * peak[2]];
    let limits = Limits {
        lower: &[-3.0; 3],
        upper: &[3.0; 3],
        velocity: &v,
        acceleration: None,
    };
    // Short blends with no iterations: whatever they break is reported.
    let opts = Options {
        max_iterations: 0,
        blend: 0.05,
        ..Options::new(200.0)
    };
    let r = scale(
        &st.curves(),
        &st.reference(),
        3,
        &limits,
        &st.boundaries(),
        &warp,
        &opts,
    )
    .unwrap();
    assert_eq!(r.iterations(), 0);
    let bt = r.boundary_times();
    let tau = dense_times(&r, &opts, 4);
    let vel = eval(&r, &tau, 1);
    let mut reported = 0;
    for (i, &t) in tau.iter().enumerate() {
        let s = bt
            .partition_point(|&b| b <= t)
            .saturating_sub(1)
            .min(r.n_segments() - 1);
        for j in 0..3 {
            match r.status()[s * 3 + j] {
                Status::Ok => {
                    assert!(vel[i * 3 + j].abs() <= v[j] * (1.0 + 1e-6), "t {t} j {j}")
                }
                Status::Infeasible(x) => {
                    assert!(x.in_blend && x.kind == LimitKind::Velocity, "{x:?}");
                    reported += 1;
                }
            }
        }
    }
    // The full run needed sweeps, so without them something must show.
    let full = scale(
        &st.curves(),
        &st.reference(),
        3,
        &limits,
        &st.boundaries(),
        &warp,
        &Options {
            blend: 0.05,
            ..Options::new(200.0)
        },
    )
    .unwrap();
    assert!(full.feasible());
    assert!(full.iterations() > 0);
    assert!(reported > 0 && !r.feasible());
}

#[test]
fn blends_are_c2() {
    let (_st, _warp, r, _opts, _v) = tight_velocity();
    let bt = r.boundary_times();
    let w = r.warp();
    let jn = 3;
    let mut differing = 0;
    for (i, &tb) in bt.iter().enumerate().take(bt.len() - 1).skip(1) {
        if r.levels()[(i - 1) * jn] != r.levels()[i * jn] {
            differing += 1;
        }
        let b = i as f64;
        // Edges, boundary, and points between knots (theta''' jumps at
        // knots, which central differences would see as error).
        for u in [
            b - 0.125,
            b - 0.1,
            b - 0.03,
            b,
            b + 0.02,
            b + 0.09,
            b + 0.125,
        ] {
            let t = w.inverse(u);
            let eps = 1e-7;
            for nu in 0..3u32 {
                let l = eval(&r, &[t - eps], nu);
                let rr = eval(&r, &[t + eps], nu);
                let scale = [1.0, 10.0, 1000.0][nu as usize];
                for j in 0..jn {
                    assert!(
                        (l[j] - rr[j]).abs() < 1e-4 * scale,
                        "beat {u} nu {nu} joint {j}: {} vs {}",
                        l[j],
                        rr[j]
                    );
                }
            }
            // Derivatives agree with central differences.
            if ((u - b).abs() * 16.0).fract() == 0.0 {
                continue;
            }
            let h = 1e-5;
            for nu in 0..2u32 {
                let p = eval(&r, &[t + h], nu);
                let m = eval(&r, &[t - h], nu);
                let d = eval(&r, &[t], nu + 1);
                for j in 0..jn {
                    let fd = (p[j] - m[j]) / (2.0 * h);
                    assert!(
                        (fd - d[j]).abs() < 1e-4 * (1.0 + d[j].abs()),
                        "beat {u} nu {} joint {j}: fd {fd} vs {}",
                        nu + 1,
                        d[j]
                    );
                }
            }
        }
        let _ = tb;
    }
    assert!(differing > 0, "no blend to test");
}

#[test]
fn acceleration_limit_with_varying_tempo() {
    let rest = [0.0, 0.2];
    let st = setup(2, 10, 5, &rest);
    let mut t = vec![0.0];
    for i in 0..10 {
        t.push(t[i] + 0.42 - 0.012 * i as f64 + 0.02 * (2.3 * i as f64).sin());
    }
    let warp = TimeWarp::new(&t).unwrap();
    let opts = Options::new(150.0);
    let probe: Vec<f64> = (0..=6000).map(|i| t[10] * i as f64 / 6000.0).collect();
    let vpk = full_peak(&st, &warp, &probe, 1);
    let apk = full_peak(&st, &warp, &probe, 2);
    let v = [0.9 * vpk[0], 0.7 * vpk[1]];
    let a = [0.5 * apk[0], 0.8 * apk[1]];
    let limits = Limits {
        lower: &[-2.0, -2.0],
        upper: &[2.0, 2.0],
        velocity: &v,
        acceleration: Some(&a),
    };
    let r = scale(
        &st.curves(),
        &st.reference(),
        2,
        &limits,
        &st.boundaries(),
        &warp,
        &opts,
    )
    .unwrap();
    assert!(r.feasible(), "{:?}", r.status());
    assert_fig6_pattern(&r);
    assert!(r.levels().iter().any(|&x| x < 5.0));
    let tau = dense_times(&r, &opts, 16);
    let vel = eval(&r, &tau, 1);
    let acc = eval(&r, &tau, 2);
    for i in 0..tau.len() {
        for j in 0..2 {
            assert!(
                vel[i * 2 + j].abs() <= v[j] * (1.0 + 1e-6),
                "v t {} j {j}",
                tau[i]
            );
            assert!(
                acc[i * 2 + j].abs() <= a[j] * (1.0 + 1e-6),
                "a t {} j {j}: {} > {}",
                tau[i],
                acc[i * 2 + j],
                a[j]
            );
        }
    }
}

#[test]
fn infeasible_reference_is_reported_where_it_fails() {
    // Joint 1: the reference is the coarse layer itself, a swing up to
    // ~1.4 rad around beat 5.5, plus a little fine detail. Where the
    // reference exceeds 0.5 rad no weighting can help (theta is between
    // the reference and the reference plus 0.01 rad of detail).
    let beats = 10;
    let g0 = Grid::new(0.0, 1.0, beats).unwrap();
    let g1 = g0.refined();
    let mut c0 = vec![0.0; g0.n_coefficients() * 2];
    let mut c1 = vec![0.0; g1.n_coefficients() * 2];
    for r in 0..g0.n_coefficients() {
        c0[r * 2] = 0.3 * (r as f64).sin();
    }
    c0[6 * 2 + 1] = 1.5;
    c0[7 * 2 + 1] = 1.5;
    for r in 0..g1.n_coefficients() {
        c1[r * 2] = 0.05 * (2.0 * r as f64).cos();
        c1[r * 2 + 1] = 0.01 * (3.0 * r as f64).sin();
    }
    let layers = [
        Curve {
            grid: g0,
            coefficients: &c0,
        },
        Curve {
            grid: g1,
            coefficients: &c1,
        },
    ];
    let bounds: Vec<f64> = (0..=beats).map(|b| b as f64).collect();
    let src: Vec<f64> = bounds.iter().map(|b| b * 0.5).collect();
    let warp = TimeWarp::from_speed(&src, 1.0).unwrap();
    let limits = Limits {
        lower: &[-5.0, -5.0],
        upper: &[5.0, 0.5],
        velocity: &[100.0, 100.0],
        acceleration: None,
    };
    let opts = Options::new(100.0);
    let r = scale(&layers, &layers[0], 2, &limits, &bounds, &warp, &opts).unwrap();
    // Which segments the reference leaves the range in, sampled densely.
    let mut expect = vec![false; beats];
    for (s, ex) in expect.iter_mut().enumerate() {
        let u: Vec<f64> = (0..1000).map(|i| s as f64 + i as f64 / 1000.0).collect();
        let mut y = vec![0.0; u.len() * 2];
        evaluate(&g0, &c0, 2, &u, 0, &mut y).unwrap();
        let top = (0..u.len()).map(|i| y[i * 2 + 1]).fold(f64::MIN, f64::max);
        assert!((top - 0.5).abs() > 0.02, "segment {s} is borderline: {top}");
        *ex = top > 0.5;
    }
    assert!(expect.iter().filter(|&&x| x).count() >= 2 && !expect[0] && !expect[9]);
    assert!(!r.feasible());
    for (s, &ex) in expect.iter().enumerate() {
        assert_eq!(r.status()[s * 2], Status::Ok, "segment {s} joint 0");
        match r.status()[s * 2 + 1] {
            Status::Ok => assert!(!ex, "segment {s} should be infeasible"),
            Status::Infeasible(v) => {
                assert!(ex, "segment {s} reported: {v:?}");
                assert_eq!(v.kind, LimitKind::Position);
                assert!(
                    v.value > 0.5 && v.limit <= 0.5 && v.estimate >= v.value,
                    "{v:?}"
                );
                // The worst point may be the boundary the segment shares.
                assert!(v.beat >= s as f64 && v.beat <= s as f64 + 1.0, "{v:?}");
                assert!((v.time - 0.5 * v.beat).abs() < 1e-12);
                assert!(!v.in_blend || v.beat < s as f64 + 0.125 || v.beat > s as f64 + 0.875);
                assert_eq!(r.levels()[s * 2 + 1], 0.0);
            }
        }
    }
    // Failing fast finds it infeasible too; a feasible run is unchanged.
    let fast = Options {
        fail_fast: true,
        ..opts
    };
    let f = scale(&layers, &layers[0], 2, &limits, &bounds, &warp, &fast).unwrap();
    assert!(!f.feasible());
    let loose = Limits {
        upper: &[5.0, 5.0],
        ..limits
    };
    let a = scale(&layers, &layers[0], 2, &loose, &bounds, &warp, &opts).unwrap();
    let b = scale(&layers, &layers[0], 2, &loose, &bounds, &warp, &fast).unwrap();
    assert!(a.feasible() && b.feasible());
    assert_eq!(a.levels(), b.levels());
    // Velocity: a reference moving faster than the limit.
    let slow = Limits {
        lower: &[-5.0, -5.0],
        upper: &[5.0, 5.0],
        velocity: &[100.0, 0.5],
        acceleration: None,
    };
    let r = scale(&layers, &layers[0], 2, &slow, &bounds, &warp, &opts).unwrap();
    let kinds: Vec<LimitKind> = r
        .status()
        .iter()
        .filter_map(|s| match s {
            Status::Infeasible(v) => Some(v.kind),
            Status::Ok => None,
        })
        .collect();
    assert!(!kinds.is_empty() && kinds.iter().all(|&k| k == LimitKind::Velocity));
}

#[test]
fn bad_input_is_named() {
    let st = setup(2, 4, 2, &[0.0, 0.0]);
    let warp = TimeWarp::from_speed(&[0.0, 0.5, 1.0, 1.5, 2.0], 1.0).unwrap();
    let b = st.boundaries();
    let opts = Options::new(100.0);
    let run = |lo: [f64; 2], hi: [f64; 2], v: [f64; 2], bounds: &[f64], o: &Options| {
        let limits = Limits {
            lower: &lo,
            upper: &hi,
            velocity: &v,
            acceleration: None,
        };
        scale(&st.curves(), &st.reference(), 2, &limits, bounds, &warp, o)
            .unwrap_err()
            .to_string()
    };
    let ok = ([-1.0; 2], [1.0; 2], [1.0; 2]);
    assert!(run([-1.0, f64::NAN], ok.1, ok.2, &b, &opts).contains("joint 1"));
    assert!(run([-1.0, 2.0], ok.1, ok.2, &b, &opts).contains("joint 1"));
    assert!(run(ok.0, ok.1, [0.0, 1.0], &b, &opts).contains("joint 0"));
    assert!(run(ok.0, ok.1, ok.2, &[0.0, 2.0, 2.0, 4.0], &opts).contains("boundaries[2]"));
    assert!(run(ok.0, ok.1, ok.2, &[0.0, 2.0, 5.0], &opts).contains("boundaries"));
    let long = Options { blend: 1.5, ..opts };
    assert!(run(ok.0, ok.1, ok.2, &b, &long).contains("blend"));
    let r = scale(
        &st.curves(),
        &st.reference(),
        2,
        &Limits {
            lower: &ok.0,
            upper: &ok.1,
            velocity: &ok.2,
            acceleration: None,
        },
        &b,
        &warp,
        &opts,
    )
    .unwrap();
    let mut out = vec![0.0; 2];
    assert!(r.evaluate(&[100.0], 0, &mut out).is_err());
    assert!(r.evaluate(&[0.5], 3, &mut out).is_err());
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(48))]

    /// Random motions, tempos, blends and limits: every (segment, joint)
    /// reported Ok meets its limits on a grid 16x denser than the check
    /// points, the weights follow Fig. 6, and what is reported infeasible
    /// is what the output really does at the stated time.
    #[test]
    fn limits_hold_where_reported_ok(
        speed in 0.5f64..2.0,
        vfrac in 0.15f64..1.5,
        afrac in proptest::option::of(0.15f64..1.5),
        pfrac in 0.4f64..1.5,
        jitter in 0.0f64..0.08,
        phase in 0.0f64..6.0,
        blend in 0.1f64..0.6,
    ) {
        let beats = 6;
        let st = setup_with(2, beats, 3, &[0.0, 0.0], |j, x| 0.3 * (5.1 * x + phase + j as f64).sin());
        let t = jittered_beats(beats, speed, jitter, phase, 2.3);
        let warp = TimeWarp::new(&t).unwrap();
        let opts = Options { blend, ..Options::new(120.0) };
        let probe = probe_times(t[beats]);
        let (p, v, a) = (
            full_peak(&st, &warp, &probe, 0),
            full_peak(&st, &warp, &probe, 1),
            full_peak(&st, &warp, &probe, 2),
        );
        let upper = [pfrac * p[0], pfrac * p[1]];
        let lower = [-upper[0], -upper[1]];
        let vmax = [vfrac * v[0], vfrac * v[1]];
        let amax = afrac.map(|f| [f * a[0], f * a[1]]);
        let limits = Limits {
            lower: &lower,
            upper: &upper,
            velocity: &vmax,
            acceleration: amax.as_ref().map(|x| &x[..]),
        };
        let r = scale(&st.curves(), &st.reference(), 2, &limits, &st.boundaries(), &warp, &opts)
            .unwrap();
        assert_fig6_pattern(&r);
        let bt = r.boundary_times();
        let tau = dense_times(&r, &opts, 16);
        let (pos, vel) = (eval(&r, &tau, 0), eval(&r, &tau, 1));
        let acc = eval(&r, &tau, 2);
        for (i, &tt) in tau.iter().enumerate() {
            let s = bt.partition_point(|&b| b <= tt).saturating_sub(1).min(beats - 1);
            for j in 0..2 {
                match r.status()[s * 2 + j] {
                    Status::Ok => {
                        let x = pos[i * 2 + j];
                        proptest::prop_assert!(x <= upper[j] + 1e-9 && x >= lower[j] - 1e-9,
                            "pos t {} j {}: {} not in [{}, {}]", tt, j, x, lower[j], upper[j]);
                        proptest::prop_assert!(vel[i * 2 + j].abs() <= vmax[j] * (1.0 + 1e-6),
                            "vel t {} j {}: {} > {}", tt, j, vel[i * 2 + j], vmax[j]);
                        if let Some(am) = amax {
                            proptest::prop_assert!(acc[i * 2 + j].abs() <= am[j] * (1.0 + 1e-6),
                                "acc t {} j {}: {} > {}", tt, j, acc[i * 2 + j], am[j]);
                        }
                    }
                    Status::Infeasible(x) => {
                        // A true reason: the output is what was reported,
                        // against the joint's own limit.
                        let nu = x.kind as u32;
                        let at = eval(&r, &[x.time], nu)[j];
                        proptest::prop_assert!((at - x.value).abs() <= 1e-6 * (1.0 + x.value.abs()), "{:?} vs {}", x, at);
                        let bounds = [[lower[j], upper[j]], [-vmax[j], vmax[j]], amax.map_or([f64::NAN; 2], |m| [-m[j], m[j]])];
                        proptest::prop_assert!(bounds[x.kind as usize].contains(&x.limit), "{:?}", x);
                        let beyond = if x.limit > 0.0 { x.estimate > x.limit } else { x.estimate < x.limit };
                        proptest::prop_assert!(beyond, "{:?}", x);
                    }
                }
            }
        }
    }

    /// Without exact maxima the verdict is the same, and the maxima
    /// reported bound the exact ones from above.
    #[test]
    fn bounded_maxima_keep_the_verdict(
        speed in 0.5f64..2.0,
        vfrac in 0.3f64..1.5,
        afrac in proptest::option::of(0.3f64..1.5),
        jitter in 0.0f64..0.08,
        phase in 0.0f64..6.0,
    ) {
        let beats = 6;
        let st = setup_with(2, beats, 3, &[0.0, 0.0], |j, x| 0.3 * (4.3 * x + phase + j as f64).sin());
        let t = jittered_beats(beats, speed, jitter, phase, 1.9);
        let warp = TimeWarp::new(&t).unwrap();
        let probe = probe_times(t[beats]);
        let v = full_peak(&st, &warp, &probe, 1);
        let a = full_peak(&st, &warp, &probe, 2);
        let vmax = [vfrac * v[0], vfrac * v[1]];
        let amax = afrac.map(|f| [f * a[0], f * a[1]]);
        let limits = Limits {
            lower: &[-0.31, -0.35],
            upper: &[0.33, 0.31],
            velocity: &vmax,
            acceleration: amax.as_ref().map(|x| &x[..]),
        };
        let exact = Options::new(120.0);
        let bounded = Options { exact_maxima: false, ..exact };
        let run = |o: &Options| {
            scale(&st.curves(), &st.reference(), 2, &limits, &st.boundaries(), &warp, o).unwrap()
        };
        let (e, b) = (run(&exact), run(&bounded));
        proptest::prop_assert_eq!(e.status(), b.status());
        let (ve, vb) = (e.verification().unwrap(), b.verification().unwrap());
        proptest::prop_assert!(!vb.exact);
        for j in 0..2 {
            let slack = |x: f64| 1e-12 * x.abs().max(1.0);
            proptest::prop_assert!(vb.position_max[j] >= ve.position_max[j] - slack(ve.position_max[j]));
            proptest::prop_assert!(vb.position_min[j] <= ve.position_min[j] + slack(ve.position_min[j]));
            proptest::prop_assert!(vb.velocity_max[j] >= ve.velocity_max[j] * (1.0 - 1e-12));
            proptest::prop_assert!(vb.acceleration_max[j] >= ve.acceleration_max[j] * (1.0 - 1e-12));
        }
    }
}

/// `cargo test -p retempo-core --release -- --ignored --nocapture bench_`
#[test]
fn interval_polynomials_match_the_evaluation() {
    for (speed, jitter, blend) in [(1.0, 0.0, 0.25), (0.5, 0.05, 0.1), (1.7, 0.04, 0.55)] {
        let st = setup(2, 10, 4, &[0.0, 0.3]);
        let times: Vec<f64> = (0..=10)
            .map(|b| b as f64 / speed + jitter * (b as f64 * 1.7).sin())
            .collect();
        let warp = TimeWarp::new(&times).unwrap();
        let limits = Limits {
            lower: &[-0.8, -0.5],
            upper: &[0.8, 1.0],
            velocity: &[0.5, 0.6],
            acceleration: None,
        };
        let mut opts = Options::new(100.0);
        opts.blend = blend;
        let r = scale(
            &st.curves(),
            &st.reference(),
            2,
            &limits,
            &st.boundaries(),
            &warp,
            &opts,
        )
        .unwrap();
        let mut hint = 0;
        for k in 0..=2000 {
            let u = 10.0 * k as f64 / 2000.0;
            let want = verify::u_derivatives_at(&r.model, &r.baked, u);
            let mix = r.model.mix_in(r.model.segment_near(u, &mut hint), u);
            let (mut tmp, mut th) = (vec![0.0; 6], vec![0.0; 6]);
            r.baked
                .theta(&r.model, mix, u, 1.0, 0.0, 3, &mut tmp, &mut th);
            for j in 0..2 {
                for nu in 0..3 {
                    let (a, b) = (want[j][nu], th[nu * 2 + j]);
                    assert!(
                        (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                        "u {u} j {j} nu {nu}: {a} vs {b} ({mix:?})"
                    );
                }
            }
        }
    }
}

#[test]
#[ignore]
fn bench_three_minute_dance() {
    let joints = 30;
    let beats = 360;
    let rest = vec![0.0; joints];
    let st = setup(joints, beats, 5, &rest);
    let src: Vec<f64> = st.boundaries().iter().map(|b| b * 0.5).collect();
    let warp = TimeWarp::from_speed(&src, 1.5).unwrap();
    let probe: Vec<f64> = (0..=4000).map(|i| 20.0 * i as f64 / 4000.0).collect();
    let peak = full_peak(&st, &warp, &probe, 1);
    let v: Vec<f64> = peak.iter().map(|p| 0.6 * p).collect();
    let lo = vec![-3.0; joints];
    let hi = vec![3.0; joints];
    for acc in [None, Some(vec![60.0; joints])] {
        let limits = Limits {
            lower: &lo,
            upper: &hi,
            velocity: &v,
            acceleration: acc.as_deref(),
        };
        let opts = Options::new(200.0);
        let cpu = || {
            let st = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
            let f: Vec<f64> = st
                .rsplit(')')
                .next()
                .unwrap_or("")
                .split_whitespace()
                .map(|x| x.parse().unwrap_or(0.0))
                .collect();
            // utime + stime [clock ticks of 10 ms].
            f.get(11)
                .zip(f.get(12))
                .map_or(0.0, |(a, b)| (a + b) * 10.0)
        };
        let c0 = cpu();
        let t = std::time::Instant::now();
        let r = scale(
            &st.curves(),
            &st.reference(),
            joints,
            &limits,
            &st.boundaries(),
            &warp,
            &opts,
        )
        .unwrap();
        let wall = t.elapsed().as_secs_f64() * 1e3;
        eprintln!(
            "accel {}: {:.1} ms wall, {:.0} ms cpu, {} check points, {} sweeps, feasible {}, mean level {:.3}",
            acc.is_some(),
            wall,
            cpu() - c0,
            r.check_points(),
            r.iterations(),
            r.feasible(),
            r.levels().iter().sum::<f64>() / r.levels().len() as f64
        );
    }
}
