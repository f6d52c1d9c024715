//! Randomized test, at Ruckig's scale, of the promise of [`scale`]: a result
//! marked feasible never breaks a limit.
//!
//! Every case is generated from a 64-bit seed (derived from its index) by a
//! splitmix64 generator: 1-3 joints, 3-10 beats at 60-180 BPM with 0-8 %
//! jitter (a quarter of them with a tempo step or ramp, 1 in 40 with one
//! abrupt short beat, which the warp may reject: such cases are skipped and
//! counted), a sum of 1-3 sinusoids per joint sampled at 60-240 Hz and fitted
//! with [`fit_hierarchy`] (2-6 levels on a one-beat grid; the reference a
//! rest pose or layer 0), limits relative to the motion's own peaks, random
//! options (a quarter of them with the maxima only bounded, as the
//! performer runs), segments of 1, 1/2 or 1/4 beat and a speed of 0.5-2.
//!
//! Cost: every case pays ~2.5 ms of CPU whatever its size (the search, the
//! exact verification, the fit), and more with its output samples. So the
//! beats and the output rate (50-400 Hz) are drawn within a size budget
//! ([`BUDGET`]): a long (slow) output gets few beats and a low rate, below
//! 50 Hz if need be (down to 10 Hz, and at least 8 samples per beat, the
//! density 50 Hz gives at 180 BPM and 2x). Each result is then checked
//! independently of the crate's verifier:
//!
//! 1. `scale` returns `Ok`;
//! 2. every (segment, joint) with `Status::Ok` keeps its limits on a grid 64x
//!    denser than the output rate, and between those samples where they come
//!    within 1 % of a limit (zooming in on their local maxima);
//! 3. every `Status::Infeasible(v)` is genuine: the output at `v.time` is
//!    `v.value`, beyond `v.limit`, which is the joint's own limit;
//! 4. the maxima of `Scaled::verification()` bound every dense sample and,
//!    where exact, are close to the (locally refined) dense maxima;
//! 5. a joint with plainly feasible limits (speed <= 1, velocity limit >= 2x
//!    its peak, 50 % room around its range, no or a loose acceleration
//!    limit) is Ok everywhere.
//!
//! `RETEMPO_FUZZ_CASES=n` sets the number of cases, `RETEMPO_FUZZ_SEED=s`
//! (decimal or 0x-hex, as printed) reruns the one case of seed `s` and prints
//! its parameters, and `RETEMPO_FUZZ_BUDGET=lo,hi` changes the range of case
//! sizes (see [`BUDGET`]):
//!
//! ```text
//! cargo test --release --test fuzz_limits -- --nocapture
//! RETEMPO_FUZZ_SEED=0x1234 cargo test --release --test fuzz_limits -- --nocapture
//! cargo test --release --test fuzz_limits -- --ignored --nocapture   # 10^6 cases
//! ```

use rayon::prelude::*;
use retempo_core::spline::{evaluate, refine};
use retempo_core::{
    fit_hierarchy, scale, Curve, Grid, LimitKind, Limits, Options, Samples, Scaled, Status,
    TimeWarp,
};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Mutex;
use std::time::Instant;

/// Dense check points per output sample interval.
const DENSE: f64 = 64.0;
/// Slack of the dense limit checks: absolute for positions [rad], relative
/// for velocities and accelerations.
const SLACK: f64 = 1e-9;
/// Local maxima of the dense samples of an Ok segment this close to a limit
/// (relative; of the range for positions) are zoomed into.
const ZOOM_BAND: f64 = 0.01;
/// How close (relative) the exact maxima must be to the dense ones.
const MAX_TOL: f64 = 1e-3;
/// Output rates [Hz]: drawn in this range unless the case's size budget
/// needs a lower one, but never fewer than `MIN_PER_BEAT` output samples per
/// beat (what 50 Hz gives at 180 BPM and 2x speed) nor below `FLOOR_RATE`.
const MIN_RATE: f64 = 50.0;
const MAX_RATE: f64 = 400.0;
const FLOOR_RATE: f64 = 10.0;
const MIN_PER_BEAT: f64 = 8.0;
/// Range of the size budget of a case (log-uniform): output samples times
/// joints. What a case costs grows with it (the search, the exact
/// verification and the dense check); see `Case::generate`. Override with
/// `RETEMPO_FUZZ_BUDGET=lo,hi` (then give it to reruns too).
const BUDGET: (f64, f64) = (12.0, 192.0);
/// Failures printed in full at the end of a run.
const SHOWN: usize = 20;

// ---------------------------------------------------------------- generator

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of case `index`.
fn case_seed(index: u64) -> u64 {
    splitmix64(index ^ 0x7265_7465_6D70_6F21)
}

/// splitmix64 as a stream.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }

    /// Log-uniform in [a, b].
    fn log_range(&mut self, a: f64, b: f64) -> f64 {
        (a.ln() + (b.ln() - a.ln()) * self.unit()).exp()
    }

    /// Uniform integer in [a, b].
    fn int(&mut self, a: usize, b: usize) -> usize {
        a + (self.next() % (b - a + 1) as u64) as usize
    }

    fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum TempoChange {
    None,
    /// The beat period is multiplied by `factor` from beat `at` on.
    Step {
        at: usize,
        factor: f64,
    },
    /// The beat period goes linearly from 1x to `factor`x over the beats.
    Ramp {
        factor: f64,
    },
    /// Beat `at` alone lasts `factor` (< 1) periods: an abrupt tempo change
    /// that the warp may reject (then the case is skipped).
    Abrupt {
        at: usize,
        factor: f64,
    },
}

/// Position limits of a joint relative to its motion's range `[lo, hi]`
/// (`range = hi - lo`).
#[derive(Debug, Clone, Copy, PartialEq)]
enum PosLimit {
    /// `[lo - below * range, hi + above * range]`.
    Room { below: f64, above: f64 },
    /// `[lo + below * range, hi - above * range]`.
    Cut { below: f64, above: f64 },
}

#[derive(Debug, Clone)]
struct Case {
    seed: u64,
    joints: usize,
    beats: usize,
    bpm: f64,
    jitter: f64,
    change: TempoChange,
    speed: f64,
    /// Per joint: `(amplitude [rad], frequency [Hz of source time], phase)`.
    sines: Vec<Vec<[f64; 3]>>,
    offset: Vec<f64>,
    sample_rate: f64,
    levels: usize,
    /// Constant rest pose reference, or layer 0 as the reference.
    rest: Option<Vec<f64>>,
    vfac: Vec<f64>,
    afac: Option<Vec<f64>>,
    pos: Vec<PosLimit>,
    rate: f64,
    oversample: usize,
    margin: f64,
    blend: f64,
    /// Segments per beat: 1, 2 or 4.
    per_beat: usize,
    /// `Options::exact_maxima` (the performer's plans run without).
    exact_maxima: bool,
}

impl Case {
    fn generate(seed: u64, budgets: (f64, f64)) -> Self {
        let mut g = Rng(seed);
        let joints = g.int(1, 3);
        let bpm = g.range(60.0, 180.0);
        let jitter = if g.chance(0.2) {
            0.0
        } else {
            g.range(0.0, 0.08)
        };
        let speed = g.range(0.5, 2.0);
        // The size budget: output samples times joints. The beats are drawn
        // within it at the least output rate, and the rate within it below.
        let budget = g.log_range(budgets.0, budgets.1);
        let kind = g.int(0, 39);
        let factor = match kind {
            0..=19 => g.log_range(0.5, 2.0),
            20 => g.log_range(0.04, 0.3),
            _ => 1.0,
        };
        let fit = budget / (joints as f64 * MIN_PER_BEAT);
        let beats = g.int(3, (fit as usize).clamp(3, 10));
        let change = match kind {
            0..=9 => TempoChange::Step {
                at: g.int(1, beats - 1),
                factor,
            },
            10..=19 => TempoChange::Ramp { factor },
            20 => TempoChange::Abrupt {
                at: g.int(0, beats - 1),
                factor,
            },
            _ => TempoChange::None,
        };
        let fmax = g.range(0.3, 2.0);
        let mut sines: Vec<Vec<[f64; 3]>> = Vec::new();
        let mut offset = Vec::new();
        for _ in 0..joints {
            let n = g.int(1, 3);
            sines.push(
                (0..n)
                    .map(|_| {
                        [
                            g.log_range(0.05, 1.0),
                            g.range(0.05, fmax),
                            g.range(0.0, std::f64::consts::TAU),
                        ]
                    })
                    .collect(),
            );
            offset.push(g.range(-1.0, 1.0));
        }
        let sample_rate = g.range(60.0, 240.0);
        let levels = g.int(2, 6);
        let rest = if g.chance(0.5) {
            Some(
                (0..joints)
                    .map(|j| {
                        let amp: f64 = sines[j].iter().map(|s| s[0]).sum();
                        offset[j] + g.range(-0.6, 0.6) * amp
                    })
                    .collect(),
            )
        } else {
            None
        };
        let vfac = (0..joints).map(|_| g.range(0.3, 3.0)).collect();
        let afac = g
            .chance(0.5)
            .then(|| (0..joints).map(|_| g.range(0.3, 3.0)).collect());
        let pos = (0..joints)
            .map(|_| match g.int(0, 2) {
                0 => PosLimit::Room {
                    below: g.range(0.5, 2.0),
                    above: g.range(0.5, 2.0),
                },
                1 => PosLimit::Room {
                    below: g.range(0.0, 0.5),
                    above: g.range(0.0, 0.5),
                },
                _ => {
                    let cut = g.range(0.0, 0.3);
                    let share = match g.int(0, 2) {
                        0 => 0.0,
                        1 => 1.0,
                        _ => g.unit(),
                    };
                    PosLimit::Cut {
                        below: cut * share,
                        above: cut * (1.0 - share),
                    }
                }
            })
            .collect();
        let oversample = g.int(1, 4);
        let margin = match g.int(0, 9) {
            0 => 0.0,
            1 => 1e-3,
            _ => 1e-6,
        };
        let per_beat = [1, 2, 4][g.int(0, 2)];
        let blend = g.range(0.1, (1.0 / per_beat as f64).min(0.5));
        let mut c = Case {
            seed,
            joints,
            beats,
            bpm,
            jitter,
            change,
            speed,
            sines,
            offset,
            sample_rate,
            levels,
            rest,
            vfac,
            afac,
            pos,
            oversample,
            margin,
            blend,
            per_beat,
            rate: MIN_RATE,
            exact_maxima: true,
        };
        let duration = c.source_times()[beats] / speed;
        let tempo = beats as f64 / duration;
        let least = (MIN_PER_BEAT * tempo).clamp(FLOOR_RATE, MIN_RATE);
        let want = budget / (joints as f64 * duration);
        let (lo, hi) = if want < MIN_RATE {
            (least, want.max(least))
        } else {
            (MIN_RATE, want.min(MAX_RATE))
        };
        c.rate = g.log_range(lo, hi);
        c.exact_maxima = !g.chance(0.25);
        c
    }

    /// Source beat times [s].
    fn source_times(&self) -> Vec<f64> {
        let mut g = Rng(self.seed ^ 0xB0B5);
        let p = 60.0 / self.bpm;
        let mut t = vec![0.0];
        for i in 0..self.beats {
            let base = match self.change {
                TempoChange::None => p,
                TempoChange::Step { at, factor } => {
                    if i >= at {
                        p * factor
                    } else {
                        p
                    }
                }
                TempoChange::Ramp { factor } => {
                    p * (1.0 + (factor - 1.0) * i as f64 / (self.beats - 1) as f64)
                }
                TempoChange::Abrupt { at, factor } => {
                    if i == at {
                        p * factor
                    } else {
                        p
                    }
                }
            };
            let d = base * (1.0 + self.jitter * g.range(-1.0, 1.0));
            t.push(t[i] + d);
        }
        t
    }

    fn motion(&self, j: usize, t: f64) -> f64 {
        self.offset[j]
            + self.sines[j]
                .iter()
                .map(|s| s[0] * (std::f64::consts::TAU * s[1] * t + s[2]).sin())
                .sum::<f64>()
    }
}

// ---------------------------------------------------------------- one case

#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    cases: u64,
    skipped: u64,
    feasible: u64,
    infeasible: u64,
    /// Cases with at least one failed assertion.
    failed: u64,
    /// Failed assertions.
    violations: u64,
    /// Joints whose limits are plainly feasible (assertion 5).
    plain_joints: u64,
    /// Verifications whose maxima are bounds, not exact (assertion 4's
    /// closeness is not checked then).
    inexact: u64,
    /// Dense points evaluated.
    dense_points: u64,
}

impl Counts {
    fn add(mut self, o: Self) -> Self {
        self.cases += o.cases;
        self.skipped += o.skipped;
        self.feasible += o.feasible;
        self.infeasible += o.infeasible;
        self.failed += o.failed;
        self.violations += o.violations;
        self.plain_joints += o.plain_joints;
        self.inexact += o.inexact;
        self.dense_points += o.dense_points;
        self
    }
}

struct Outcome {
    counts: Counts,
    failures: Vec<String>,
}

fn nu_of(kind: LimitKind) -> u32 {
    match kind {
        LimitKind::Position => 0,
        LimitKind::Velocity => 1,
        LimitKind::Acceleration => 2,
    }
}

fn run_case(c: &Case, verbose: bool) -> Outcome {
    let mut counts = Counts {
        cases: 1,
        ..Counts::default()
    };
    let mut fail: Vec<String> = Vec::new();
    let jn = c.joints;
    let beats = c.beats;

    // Beat grids: bad (too abrupt) tempo changes are bad input, skipped.
    let src = c.source_times();
    let tgt: Vec<f64> = src.iter().map(|t| t / c.speed).collect();
    let (src_warp, warp) = match (TimeWarp::new(&src), TimeWarp::new(&tgt)) {
        (Ok(a), Ok(b)) => (a, b),
        (a, b) => {
            if verbose {
                eprintln!("skipped: {:?} {:?}", a.err(), b.err());
            }
            counts.skipped = 1;
            return Outcome {
                counts,
                failures: fail,
            };
        }
    };

    // The motion, sampled in source time and fitted in beats.
    let t_end = src[beats];
    let m = (t_end * c.sample_rate).floor() as usize;
    let mut ts: Vec<f64> = (0..=m).map(|i| i as f64 / c.sample_rate).collect();
    if t_end - ts[m] > 1e-9 {
        ts.push(t_end);
    }
    let u: Vec<f64> = ts
        .iter()
        .map(|&t| src_warp.eval(t)[0].clamp(0.0, beats as f64))
        .collect();
    let mut y = vec![0.0; ts.len() * jn];
    for (i, &t) in ts.iter().enumerate() {
        for j in 0..jn {
            y[i * jn + j] = c.motion(j, t);
        }
    }
    let grid = Grid::new(0.0, 1.0, beats).unwrap();
    let layers = match Samples::new(&u, &y, jn, None, &[])
        .and_then(|s| fit_hierarchy(&grid, c.levels, &s, None))
    {
        Ok(l) => l,
        Err(e) => {
            fail.push(format!("fit_hierarchy failed: {e}"));
            return finish(counts, fail);
        }
    };
    let mut grids = vec![grid];
    for k in 1..c.levels {
        grids.push(grids[k - 1].refined());
    }

    // The full motion on the finest grid, and its naive peaks under the warp.
    let mut full = layers[0].clone();
    for k in 1..c.levels {
        full = refine(&grids[k - 1], &full, jn).unwrap();
        for (a, b) in full.iter_mut().zip(&layers[k]) {
            *a += b;
        }
    }
    let fine = grids[c.levels - 1];
    let n_probe = (4 * fine.n_intervals).max(256);
    let t_n = tgt[beats];
    let probe: Vec<[f64; 4]> = (0..=n_probe)
        .map(|i| warp.eval(t_n * i as f64 / n_probe as f64))
        .collect();
    let pu: Vec<f64> = probe
        .iter()
        .map(|p| p[0].clamp(0.0, beats as f64))
        .collect();
    let mut th = [
        vec![0.0; pu.len() * jn],
        vec![0.0; pu.len() * jn],
        vec![0.0; pu.len() * jn],
    ];
    for (nu, o) in th.iter_mut().enumerate() {
        evaluate(&fine, &full, jn, &pu, nu as u32, o).unwrap();
    }
    let mut lo = vec![f64::INFINITY; jn];
    let mut hi = vec![f64::NEG_INFINITY; jn];
    let mut vpeak = vec![0.0f64; jn];
    let mut apeak = vec![0.0f64; jn];
    for (i, p) in probe.iter().enumerate() {
        for j in 0..jn {
            let k = i * jn + j;
            lo[j] = lo[j].min(th[0][k]);
            hi[j] = hi[j].max(th[0][k]);
            vpeak[j] = vpeak[j].max((th[1][k] * p[1]).abs());
            apeak[j] = apeak[j].max((th[2][k] * p[1] * p[1] + th[1][k] * p[2]).abs());
        }
    }

    // The scale of round-off in the derivatives, per joint: the largest
    // coefficient times the finest grid's factor per derivative.
    let u1max = probe.iter().fold(0.0f64, |m, p| m.max(p[1]));
    let cmax = layers
        .iter()
        .flatten()
        .chain(c.rest.iter().flatten())
        .fold(1.0f64, |m, x| m.max(x.abs()));
    let f1 = u1max / fine.spacing;
    let roundoff = [cmax, cmax * f1, cmax * f1 * f1];

    // Limits relative to the naive peaks.
    let range: Vec<f64> = (0..jn).map(|j| (hi[j] - lo[j]).max(1e-6)).collect();
    let mut lower = vec![0.0; jn];
    let mut upper = vec![0.0; jn];
    for j in 0..jn {
        (lower[j], upper[j]) = match c.pos[j] {
            PosLimit::Room { below, above } => (lo[j] - below * range[j], hi[j] + above * range[j]),
            PosLimit::Cut { below, above } => (lo[j] + below * range[j], hi[j] - above * range[j]),
        };
    }
    let vmax: Vec<f64> = (0..jn).map(|j| c.vfac[j] * vpeak[j].max(1e-6)).collect();
    let amax: Option<Vec<f64>> = c.afac.as_ref().map(|f| {
        (0..jn)
            .map(|j| f[j] * apeak[j].max(1e-6))
            .collect::<Vec<f64>>()
    });
    let limits = Limits {
        lower: &lower,
        upper: &upper,
        velocity: &vmax,
        acceleration: amax.as_deref(),
    };
    let rest_coef: Vec<f64>;
    let reference = match &c.rest {
        Some(rest) => {
            rest_coef = (0..4).flat_map(|_| rest.iter().copied()).collect();
            Curve {
                grid: Grid::new(0.0, beats as f64, 1).unwrap(),
                coefficients: &rest_coef,
            }
        }
        None => Curve {
            grid,
            coefficients: &layers[0],
        },
    };
    let curves: Vec<Curve> = grids
        .iter()
        .zip(&layers)
        .map(|(&grid, l)| Curve {
            grid,
            coefficients: l,
        })
        .collect();
    let bounds: Vec<f64> = (0..=beats * c.per_beat)
        .map(|k| k as f64 / c.per_beat as f64)
        .collect();
    let opts = Options {
        oversample: c.oversample,
        margin: c.margin,
        blend: c.blend,
        exact_maxima: c.exact_maxima,
        ..Options::new(c.rate)
    };
    if verbose {
        eprintln!("{c:#?}");
        eprintln!("source beat times {src:?}\ntarget beat times {tgt:?}");
        eprintln!("naive motion: range [{lo:?}, {hi:?}], peak |v| {vpeak:?}, peak |a| {apeak:?}");
        eprintln!(
            "limits: lower {lower:?} upper {upper:?} velocity {vmax:?} acceleration {amax:?}"
        );
        eprintln!("boundaries {bounds:?}\noptions {opts:?}");
    }

    // 1. No error for good input.
    let r = match scale(&curves, &reference, jn, &limits, &bounds, &warp, &opts) {
        Ok(r) => r,
        Err(e) => {
            fail.push(format!("scale returned an error: {e}"));
            return finish(counts, fail);
        }
    };
    if r.feasible() {
        counts.feasible = 1;
    } else {
        counts.infeasible = 1;
    }
    if verbose {
        eprintln!(
            "levels {:?}\nstatus {:?}\nverification {:?}",
            r.levels(),
            r.status(),
            r.verification()
        );
    }
    let s_n = bounds.len() - 1;
    let status = r.status();

    // 2. The dense check of every Ok (segment, joint).
    let bt = r.boundary_times();
    let (t0, t1) = (bt[0], bt[s_n]);
    let n = (((t1 - t0) * c.rate * DENSE).ceil() as usize).max(1);
    let tau: Vec<f64> = (0..=n)
        .map(|i| t0 + (t1 - t0) * i as f64 / n as f64)
        .collect();
    counts.dense_points = tau.len() as u64;
    let orders = if amax.is_some() { 3 } else { 2 };
    let np = tau.len();
    let mut out = vec![0.0; orders * np * jn];
    if let Err(e) = r.evaluate_orders(&tau, orders, &mut out) {
        fail.push(format!("evaluate_orders failed: {e}"));
        return finish(counts, fail);
    }
    // Now and then, evaluate (one order at a time) must agree.
    if c.seed % 64 == 0 {
        for nu in 0..orders {
            let mut o = vec![0.0; np * jn];
            r.evaluate(&tau, nu as u32, &mut o).unwrap();
            if o[..] != out[nu * np * jn..(nu + 1) * np * jn] {
                fail.push(format!("evaluate(nu = {nu}) differs from evaluate_orders"));
            }
        }
    }
    let at = |nu: usize, i: usize, j: usize| out[(nu * np + i) * jn + j];
    // Per (segment, joint, kind): the worst excess and where.
    let mut worst: Vec<Option<(f64, f64, f64, f64)>> = vec![None; s_n * jn * 3];
    // Dense maxima per joint: pos max, -pos min, |v|, |a|.
    let mut dmax = vec![[f64::NEG_INFINITY; 4]; jn];
    let mut seg = 0;
    // First dense index of each segment (and the end).
    let mut first = vec![0; s_n + 1];
    first[s_n] = np;
    for (i, &t) in tau.iter().enumerate() {
        while seg + 1 < s_n && t >= bt[seg + 1] {
            seg += 1;
            first[seg] = i;
        }
        for j in 0..jn {
            let (x, v) = (at(0, i, j), at(1, i, j));
            let a = if orders == 3 { at(2, i, j) } else { 0.0 };
            let d = &mut dmax[j];
            d[0] = d[0].max(x);
            d[1] = d[1].max(-x);
            d[2] = d[2].max(v.abs());
            d[3] = d[3].max(a.abs());
            if status[seg * jn + j] != Status::Ok {
                continue;
            }
            let mut note = |k: usize, excess: f64, value: f64, limit: f64| {
                let w = &mut worst[(seg * jn + j) * 3 + k];
                if w.is_none_or(|(e, ..)| excess > e) {
                    *w = Some((excess, t, value, limit));
                }
            };
            if x > upper[j] + SLACK {
                note(0, x - upper[j], x, upper[j]);
            }
            if x < lower[j] - SLACK {
                note(0, lower[j] - x, x, lower[j]);
            }
            if v.abs() > vmax[j] * (1.0 + SLACK) {
                note(1, v.abs() / vmax[j] - 1.0, v, vmax[j]);
            }
            if let Some(am) = &amax {
                if a.abs() > am[j] * (1.0 + SLACK) {
                    note(2, a.abs() / am[j] - 1.0, a, am[j]);
                }
            }
        }
    }
    // Between the samples: zoom in on the local maxima of Ok segments that
    // come within `ZOOM_BAND` of a limit.
    for s in 0..s_n {
        for j in 0..jn {
            if status[s * jn + j] != Status::Ok {
                continue;
            }
            let lims = [
                upper[j],
                -lower[j],
                vmax[j],
                amax.as_ref().map_or(f64::INFINITY, |a| a[j]),
            ];
            for (q, &lim) in lims.iter().enumerate().take(orders + 1) {
                let band = if q < 2 {
                    ZOOM_BAND * range[j]
                } else {
                    ZOOM_BAND * lim
                };
                let g = |i: usize| quantity(&out, np, jn, i, j, q);
                let mut cand: Vec<(f64, usize)> = (first[s]..first[s + 1])
                    .filter(|&i| {
                        let v = g(i);
                        v >= lim - band
                            && (i == 0 || v >= g(i - 1))
                            && (i + 1 == np || v >= g(i + 1))
                    })
                    .map(|i| (g(i), i))
                    .collect();
                cand.sort_by(|a, b| b.0.total_cmp(&a.0));
                for &(_, i) in cand.iter().take(8) {
                    let (a, b) = (tau[i.saturating_sub(1)], tau[(i + 1).min(np - 1)]);
                    // Only this segment's part of the window.
                    let (a, b) = (a.max(bt[s]), b.min(bt[s + 1]));
                    let (v, t) = zoom(&r, orders, j, q, a, b, 4, 32);
                    let over = if q < 2 {
                        v - lim > SLACK
                    } else {
                        v > lim * (1.0 + SLACK)
                    };
                    if over {
                        let (k, excess, value, limit) = match q {
                            0 => (0, v - lim, v, lim),
                            1 => (0, v - lim, -v, -lim),
                            _ => (q - 1, v / lim - 1.0, v, lim),
                        };
                        let w = &mut worst[(s * jn + j) * 3 + k];
                        if w.is_none_or(|(e, ..)| excess > e) {
                            *w = Some((excess, t, value, limit));
                        }
                    }
                }
            }
        }
    }
    for (k, w) in worst.iter().enumerate() {
        if let Some((excess, t, value, limit)) = w {
            let (s, j, kind) = (k / (3 * jn), k / 3 % jn, k % 3);
            fail.push(format!(
                "segment {s} joint {j} is Ok but breaks its {} limit at tau {t:.15} s \
                 (beat {:.12}): value {value:e}, limit {limit:e}, excess {excess:e} ({})",
                ["position", "velocity", "acceleration"][kind],
                warp.eval(*t)[0],
                if kind == 0 { "abs" } else { "rel" },
            ));
        }
    }

    // 3. Every infeasible (segment, joint) is genuine.
    for s in 0..s_n {
        for j in 0..jn {
            let Status::Infeasible(v) = status[s * jn + j] else {
                continue;
            };
            let nu = nu_of(v.kind);
            let mut o = vec![0.0; jn];
            if let Err(e) = r.evaluate(&[v.time], nu, &mut o) {
                fail.push(format!("segment {s} joint {j}: evaluate at {v:?}: {e}"));
                continue;
            }
            let got = o[j];
            let scale_q = if nu == 0 { range[j] } else { 0.0 };
            let tol = SLACK * v.value.abs().max(v.limit.abs()).max(scale_q);
            if (got - v.value).abs() > tol {
                fail.push(format!(
                    "segment {s} joint {j}: reported {v:?} but the output there is {got:e} \
                     (diff {:e})",
                    got - v.value
                ));
            }
            let own = match v.kind {
                LimitKind::Position => [lower[j], upper[j]],
                LimitKind::Velocity => [-vmax[j], vmax[j]],
                LimitKind::Acceleration => amax.as_ref().map_or([f64::NAN; 2], |a| [-a[j], a[j]]),
            };
            if !own.contains(&v.limit) {
                fail.push(format!(
                    "segment {s} joint {j}: {v:?} names a limit {} that is not the joint's {own:?}",
                    v.limit
                ));
            }
            let beyond = if v.limit == own[1] {
                v.value > v.limit && got > v.limit
            } else {
                v.value < v.limit && got < v.limit
            };
            if !beyond {
                fail.push(format!(
                    "segment {s} joint {j}: {v:?} is not beyond its limit (output {got:e})"
                ));
            }
            let slack = 1e-9 * (1.0 + v.beat.abs());
            if v.beat < bounds[s] - slack || v.beat > bounds[s + 1] + slack {
                fail.push(format!(
                    "segment {s} joint {j}: {v:?} lies outside the segment [{}, {}]",
                    bounds[s],
                    bounds[s + 1]
                ));
            }
        }
    }

    // 4. The exact maxima bound the dense samples and are close to them.
    match r.verification() {
        None => fail.push("no verification".to_string()),
        Some(ver) => {
            if !ver.exact && c.exact_maxima {
                counts.inexact = 1;
            }
            for (j, d) in dmax.iter().enumerate() {
                let exact = [
                    ver.position_max[j],
                    -ver.position_min[j],
                    ver.velocity_max[j],
                    ver.acceleration_max[j],
                ];
                let pscale = (ver.position_max[j] - ver.position_min[j])
                    .max(ver.position_max[j].abs())
                    .max(ver.position_min[j].abs())
                    .max(1e-12);
                let names = [
                    "position_max",
                    "-position_min",
                    "velocity_max",
                    "acceleration_max",
                ];
                // Round-off is relative to the motion's size, not to the
                // maximum (a joint held at a constant reference is ~1e-16).
                let naive = [range[j], range[j], vpeak[j], apeak[j]];
                // Cancellation in the sum of the layers: the coefficients'
                // size times the finest grid's derivative factors.
                let cancel = [0.0, 0.0, roundoff[1], roundoff[2]];
                for q in 0..orders + 1 {
                    let sc = if q < 2 {
                        pscale
                    } else {
                        exact[q]
                            .max(d[q])
                            .max(1e-6 * naive[q])
                            .max(1e-3 * cancel[q])
                            .max(1e-300)
                    };
                    if exact[q] < d[q] - SLACK * sc {
                        fail.push(format!(
                            "joint {j}: exact {} {:e} is below a dense sample {:e}",
                            names[q], exact[q], d[q]
                        ));
                    }
                    if verbose {
                        let refined = refine_max(&r, &tau, &out, orders, j, q, exact[q], sc);
                        eprintln!(
                            "joint {j} {}: exact {:e}, dense {:e}, refined {refined:e}",
                            names[q], exact[q], d[q]
                        );
                    }
                    if ver.exact && exact[q] > d[q] + MAX_TOL * sc {
                        let refined = refine_max(&r, &tau, &out, orders, j, q, exact[q], sc);
                        if exact[q] > refined + MAX_TOL * sc {
                            fail.push(format!(
                                "joint {j}: exact {} {:e} is above the dense maximum {:e} \
                                 (refined {refined:e}) by more than {MAX_TOL} relative",
                                names[q], exact[q], d[q]
                            ));
                        }
                    }
                }
            }
        }
    }

    // 5. Plainly feasible joints are Ok everywhere.
    for j in 0..jn {
        let roomy =
            matches!(c.pos[j], PosLimit::Room { below, above } if below >= 0.5 && above >= 0.5);
        let plain = c.speed <= 1.0
            && c.vfac[j] >= 2.0
            && roomy
            && c.afac.as_ref().is_none_or(|a| a[j] >= 2.0);
        if !plain {
            continue;
        }
        counts.plain_joints += 1;
        for s in 0..s_n {
            if let Status::Infeasible(v) = status[s * jn + j] {
                fail.push(format!(
                    "joint {j} has plainly feasible limits but segment {s} is infeasible: {v:?}"
                ));
            }
        }
    }
    finish(counts, fail)
}

/// Quantity `q` (0: position, 1: -position, 2: |v|, 3: |a|) of joint `j` at
/// point `i` of `out`, `(orders, n, joints)` as from `evaluate_orders`.
fn quantity(out: &[f64], n: usize, jn: usize, i: usize, j: usize, q: usize) -> f64 {
    let x = |nu: usize| out[(nu * n + i) * jn + j];
    match q {
        0 => x(0),
        1 => -x(0),
        2 => x(1).abs(),
        _ => x(2).abs(),
    }
}

/// The largest value (and where) of quantity `q` of joint `j` found by
/// zooming into `[a, b]`: `pts + 1` points, then the same between the
/// neighbours of the best of them, `rounds` times (`pts / 2` times finer each
/// round), which homes in on a smooth maximum and on a kink alike.
#[allow(clippy::too_many_arguments)]
fn zoom(
    r: &Scaled,
    orders: usize,
    j: usize,
    q: usize,
    mut a: f64,
    mut b: f64,
    rounds: usize,
    pts: usize,
) -> (f64, f64) {
    let jn = r.n_joints();
    let mut best = (f64::NEG_INFINITY, a);
    let mut o = vec![0.0; orders * (pts + 1) * jn];
    for _ in 0..rounds {
        let sub: Vec<f64> = (0..=pts)
            .map(|k| a + (b - a) * k as f64 / pts as f64)
            .collect();
        r.evaluate_orders(&sub, orders, &mut o).unwrap();
        let mut at = 0;
        let mut top = f64::NEG_INFINITY;
        for k in 0..=pts {
            let v = quantity(&o, pts + 1, jn, k, j, q);
            if v > top {
                (top, at) = (v, k);
            }
        }
        if top > best.0 {
            best = (top, sub[at]);
        }
        (a, b) = (sub[at.saturating_sub(1)], sub[(at + 1).min(pts)]);
    }
    best
}

/// The maximum of quantity `q` of joint `j`: the dense samples, and a zoom
/// around each of their local maxima that may come close to `target`.
#[allow(clippy::too_many_arguments)]
fn refine_max(
    r: &Scaled,
    tau: &[f64],
    out: &[f64],
    orders: usize,
    j: usize,
    q: usize,
    target: f64,
    sc: f64,
) -> f64 {
    let jn = r.n_joints();
    let np = tau.len();
    let g = |i: usize| quantity(out, np, jn, i, j, q);
    let mut best = (0..np).map(g).fold(f64::NEG_INFINITY, f64::max);
    let mut cand: Vec<(f64, usize)> = (0..np)
        .filter(|&i| {
            let v = g(i);
            v >= target - 0.5 * sc && (i == 0 || v >= g(i - 1)) && (i + 1 == np || v >= g(i + 1))
        })
        .map(|i| (g(i), i))
        .collect();
    cand.sort_by(|a, b| b.0.total_cmp(&a.0));
    for &(_, i) in cand.iter().take(32) {
        let (a, b) = (tau[i.saturating_sub(1)], tau[(i + 1).min(np - 1)]);
        best = best.max(zoom(r, orders, j, q, a, b, 8, 64).0);
    }
    best
}

fn finish(mut counts: Counts, failures: Vec<String>) -> Outcome {
    counts.violations = failures.len() as u64;
    counts.failed = u64::from(!failures.is_empty());
    Outcome { counts, failures }
}

/// Runs one case, turning a panic into a failure.
fn guarded(c: &Case, verbose: bool) -> Outcome {
    match catch_unwind(AssertUnwindSafe(|| run_case(c, verbose))) {
        Ok(o) => o,
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            finish(
                Counts {
                    cases: 1,
                    ..Counts::default()
                },
                vec![format!("panicked: {msg}")],
            )
        }
    }
}

// ---------------------------------------------------------------- driver

fn parse_u64(s: &str) -> u64 {
    let s = s.trim().replace('_', "");
    match s.strip_prefix("0x") {
        Some(h) => u64::from_str_radix(h, 16),
        None => s.parse(),
    }
    .unwrap_or_else(|e| panic!("cannot parse {s:?}: {e}"))
}

/// A failed case: its index (none for a rerun by seed), seed and messages.
type Failure = (Option<u64>, u64, Vec<String>);

fn run(default_cases: u64) {
    let started = Instant::now();
    let failures: Mutex<Vec<Failure>> = Mutex::new(Vec::new());
    let single = std::env::var("RETEMPO_FUZZ_SEED")
        .ok()
        .map(|s| parse_u64(&s));
    let budgets = std::env::var("RETEMPO_FUZZ_BUDGET")
        .ok()
        .map_or(BUDGET, |s| {
            let v: Vec<f64> = s.split(',').map(|x| x.trim().parse().unwrap()).collect();
            assert!(
                v.len() == 2 && v[0] > 0.0 && v[0] <= v[1],
                "RETEMPO_FUZZ_BUDGET=lo,hi"
            );
            (v[0], v[1])
        });
    // A case is its seed under the budget range: reruns need the same.
    let rerun = if budgets == BUDGET {
        String::new()
    } else {
        format!(" RETEMPO_FUZZ_BUDGET={},{}", budgets.0, budgets.1)
    };
    let counts = if let Some(seed) = single {
        let c = Case::generate(seed, budgets);
        let o = guarded(&c, true);
        if !o.failures.is_empty() {
            failures.lock().unwrap().push((None, seed, o.failures));
        }
        o.counts
    } else {
        let cases = std::env::var("RETEMPO_FUZZ_CASES")
            .ok()
            .map_or(default_cases, |s| parse_u64(&s));
        (0..cases)
            .into_par_iter()
            .map(|i| {
                let seed = case_seed(i);
                let o = guarded(&Case::generate(seed, budgets), false);
                if !o.failures.is_empty() {
                    failures.lock().unwrap().push((Some(i), seed, o.failures));
                }
                o.counts
            })
            .reduce(Counts::default, Counts::add)
    };
    let secs = started.elapsed().as_secs_f64();
    let mut failures = failures.into_inner().unwrap();
    failures.sort_by_key(|f| f.0);
    for (i, seed, msgs) in failures.iter().take(SHOWN) {
        let case = i.map_or("the case".to_string(), |i| format!("case {i}"));
        eprintln!(
            "FAILED {case} (RETEMPO_FUZZ_SEED={seed:#x}{rerun}):\n  {}",
            msgs.join("\n  ")
        );
    }
    if failures.len() > SHOWN {
        eprintln!("... and {} more failed cases", failures.len() - SHOWN);
    }
    let run = counts.cases - counts.skipped;
    println!(
        "fuzz_limits: {} cases run, {} skipped (bad warp), {} feasible, {} infeasible, \
         {} violations found ({} cases), {:.1} s ({:.0} cases/s on {} threads; {} plain joints, \
         {} inexact verifications, {:.0} dense points/case)",
        run,
        counts.skipped,
        counts.feasible,
        counts.infeasible,
        counts.violations,
        counts.failed,
        secs,
        counts.cases as f64 / secs,
        rayon::current_num_threads(),
        counts.plain_joints,
        counts.inexact,
        counts.dense_points as f64 / run.max(1) as f64,
    );
    assert_eq!(counts.violations, 0, "limit promise broken; see above");
}

#[test]
fn fuzz_limits_ci() {
    run(10_000);
}

#[test]
#[ignore]
fn fuzz_limits_full() {
    run(1_000_000);
}
