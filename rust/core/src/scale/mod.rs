//! Temporal scaling under joint limits (Sec. III-B, Eq. 13-17).
//!
//! # Model
//!
//! The motion is a hierarchy of `L` layers `f_0 .. f_(L-1)` over `J` joints in
//! the beat parameter `u` (layer `k` on a grid of spacing `h0 / 2^k`, or a
//! dyadic refinement of it that refines layer `k - 1`'s), plus a
//! reference curve `r` (the keypose-interpolating curve, or a constant rest
//! pose). A [`TimeWarp`] maps output time `tau` [s] to `u`. The output is
//!
//! ```text
//! theta_j(tau) = r_j(u) + sum_k w_jk(u) d_jk(u),   d_j0 = f_j0 - r_j,  d_jk = f_jk (k >= 1)
//! ```
//!
//! i.e. `theta = (1 - w_0) r + w_0 f_0 + sum_(k>=1) w_k f_k`: attenuating the
//! coarsest layer draws the motion toward the reference, never toward zero.
//! Each beat segment `s = [b_s, b_(s+1))` and joint has a *detail level*
//! `a in [0, L]` with weights `w_k = clamp(a - k, 0, 1)` (Fig. 6: the layers
//! below the current one at 1, the current one in (0, 1], the finer ones at 0;
//! `a = L` is the full motion, `a = 0` the reference).
//!
//! Across a boundary `b` the weights (not only the trajectories, which is the
//! same thing since `theta` is linear in them) are blended by Eq. 16-17 over
//! `[b - Lb/2, b + Lb/2]`: `w(u) = alpha(x) w^A + (1 - alpha(x)) w^B` with
//! `x = (u - (b - Lb/2)) / Lb`. The blended weights are C2 in `u`, and so is
//! `theta`; the derivative checks include the `dw/du`, `d2w/du2` terms.
//!
//! # Limits and check points
//!
//! Positions must stay in `[lower, upper]` [rad], `|dtheta/dtau| <= v_max`
//! [rad/s] and, when given, `|d2theta/dtau2| <= a_max` [rad/s^2], where
//! `dtheta/dtau = theta_u u'` and `d2theta/dtau2 = theta_uu u'^2 + theta_u u''`.
//! They are checked on a grid in output time with `oversample` points per
//! output sample interval `1 / rate`, plus every segment boundary, blend edge,
//! knot of every curve and integer beat (so for a constant tempo the piecewise
//! linear acceleration is checked at its kinks). Between check points a
//! quantity `g` can overshoot its sampled values by up to `max|g''| h^2 / 8`
//! (`h` the local spacing), so each check is `g +- E <= limit` with `E`
//! twice that bound, `g''` estimated by the second divided difference of the
//! samples of `g`. On top of that the limits are tightened by the relative
//! `margin` (velocity and acceleration by the factor `1 - margin`, positions by
//! `margin * (upper - lower)`), which absorbs round-off.
//!
//! # Search (closed form)
//!
//! For the layer `k` being attenuated, `theta` and its derivatives at every
//! check point are affine in the fraction `x = a - k`, and so is `E`. Each
//! check point therefore gives an interval of feasible `x`; their intersection
//! is computed directly. The search starts at the finest layer with
//! `x in [0, 1]` and takes the largest feasible `x`; when none is feasible it
//! moves to the next coarser layer. If even `a = 0` fails on a segment's own
//! check points, that segment and joint is infeasible and its [`Violation`]
//! (position, velocity or acceleration; time, value and bound of the worst
//! check point) is reported; its level is then 0.
//!
//! A segment is first searched with constant weights over its own check
//! points and those within `Lb / 2` beyond each boundary (the blend zones).
//! Then, iterating (one *sweep* each): every blend zone whose two levels
//! differ, and whose neighbourhood changed, is checked on the final blended
//! trajectory; where it is violated, the segment with the larger level is
//! searched again, with its neighbours fixed and the blend terms included,
//! for the largest level not above its current one over the check points it
//! answers for (its own constant part and the zones toward lower levels).
//! When there is none, its level drops to the neighbour's, which removes the
//! blend, and that range is checked again in the next sweep. Levels only fall
//! and equal levels remove the blend, so this settles; the sweeps are
//! reported. If `max_iterations` runs out first, every check point of the
//! final trajectory is verified against the untightened limits and what fails
//! is reported as infeasible (`in_blend` marks points in a zone). Check points
//! of segments that are themselves infeasible are left out of their
//! neighbours' searches.
//!
//! # Cost
//!
//! The per-point layer values do not depend on the levels: per segment they
//! are evaluated once into `S_c = r + f_0 + .. + f_(c-1)` (in output time)
//! for all joints, from the cumulative curves refined onto the finest grid
//! (`Fine`, one basis for all of them), and the searches then run over all
//! joints at once. Consecutive segments share their overlap in place (a
//! ring over the check points). The first pass runs over segments in
//! parallel (the calling thread and its pool, see `crate::par`), and the hot
//! loops are compiled a second time for AVX2 + FMA, picked at run time.
//! Positions are not evaluated or checked where a joint's coefficient hull
//! keeps clear of the limits near a segment, and a joint whose reference or
//! full motion provably keeps the velocity limit there (hull bounds on its
//! derivatives and the warp's) skips those point checks. With the levels
//! fixed, every segment's output is one spline on the finest grid
//! (`Baked`). A 3-minute, 30-joint, 5-layer dance at 1.5x with 200 Hz
//! output (~100k check points, velocity limits binding) takes ~0.11 s of
//! CPU, ~0.15 s with acceleration limits too (see the ignored
//! `bench_three_minute_dance` test).

use crate::blend::quintic_alpha;
use crate::error::{check_finite, check_len, invalid, CoreError, Result};
use crate::spline::{basis, refine_raw, Grid};
use crate::warp::TimeWarp;
use std::sync::atomic::{AtomicBool, Ordering};

mod verify;
pub use verify::{Verification, FEASIBLE_TOL};
mod baked;
mod engine;
mod lanes;
mod model;
mod pass;
mod points;
mod result;
mod sweeps;
mod validate;

use crate::limits::KINDS;
pub use crate::limits::{LimitKind, Limits, Violation};
use baked::*;
use engine::*;
use lanes::*;
use model::*;
use points::*;
pub use result::Scaled;
use sweeps::*;
use validate::*;

/// Safety factor on the between-check-points overshoot bound.
const TAYLOR: f64 = 2.0;
/// Upper bound on the number of check points (memory guard).
const MAX_POINTS: usize = 50_000_000;
/// Upper bound on the values held for one segment (memory guard, 256 MB).
const MAX_SEGMENT_VALUES: usize = 1 << 25;
/// Tolerance [beats] when assigning check points to segment ranges.
const U_SLACK: f64 = 1e-9;

/// A uniform cubic spline over all joints: coefficients `(n + 3, joints)` row-major.
#[derive(Debug, Clone, Copy)]
pub struct Curve<'a> {
    pub grid: Grid,
    pub coefficients: &'a [f64],
}

/// Tuning of [`scale`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Output sample rate [Hz].
    pub rate: f64,
    /// Check points per output sample interval (>= 1).
    pub oversample: usize,
    /// Relative safety margin on the limits, in [0, 0.5).
    pub margin: f64,
    /// Blend length `Lb` [beats] (Eq. 16), > 0 and at most the shortest segment.
    pub blend: f64,
    /// Bound on the blend re-check sweeps.
    pub max_iterations: usize,
    /// Stop at the first infeasible segment and joint: the result then only
    /// says that the run is infeasible (its levels and other statuses are
    /// incomplete). For callers that would discard such a run anyway.
    pub fail_fast: bool,
    /// Close the reported maxima to a relative 2e-13 (else they are sound
    /// upper bounds). The verdict is exact either way; a caller that needs
    /// only the verdict, such as the performer, saves most of the check.
    pub exact_maxima: bool,
}

impl Options {
    /// Defaults for output at `rate` [Hz]: 4x oversampling, margin 1e-6,
    /// quarter-beat blends, at most 100 sweeps.
    pub fn new(rate: f64) -> Self {
        Self {
            rate,
            oversample: 4,
            margin: 1e-6,
            blend: 0.25,
            max_iterations: 100,
            fail_fast: false,
            exact_maxima: true,
        }
    }
}

/// Outcome per segment and joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Status {
    Ok,
    Infeasible(Violation),
}
/// Scales the hierarchy `layers` (coarse to fine) onto the output time of
/// `warp` under `limits`, per segment between consecutive `boundaries`
/// [beats] (strictly increasing, at least two) and joint; see the module
/// documentation for the model. `reference` is what attenuating the coarsest
/// layer draws toward. Infeasible segments are reported in
/// [`Scaled::status`], not as an error; errors are for bad input only.
///
/// Before it returns, the result is verified exactly in continuous time
/// (every polynomial piece of position, velocity and acceleration, blends
/// included, through its extrema; see `verify`), and the statuses are that
/// verdict: a segment and joint is infeasible exactly where the output
/// breaks a limit (beyond a relative [`FEASIBLE_TOL`]). Where the search's
/// point checks passed a plan that the exact check rejects, the search runs
/// again on denser check points (4x, then 16x) and then with a larger margin.
pub fn scale(
    layers: &[Curve],
    reference: &Curve,
    joints: usize,
    limits: &Limits,
    boundaries: &[f64],
    warp: &TimeWarp,
    options: &Options,
) -> Result<Scaled> {
    let mut opts = *options;
    let mut res = search(layers, reference, joints, limits, boundaries, warp, &opts)?;
    if opts.fail_fast && !res.feasible() {
        return Ok(res);
    }
    for retry in 0..4 {
        let v = res.verify_with(limits, opts.exact_maxima)?;
        if v.feasible() || !res.feasible() || retry == 3 {
            res.adopt(v);
            return Ok(res);
        }
        if retry < 2 {
            opts.oversample = opts.oversample.saturating_mul(4);
        } else {
            opts.margin = (opts.margin * 100.0).clamp(1e-4, 0.1);
        }
        match search(layers, reference, joints, limits, boundaries, warp, &opts) {
            Ok(r) => res = r,
            // Denser checks would exceed the memory guard: keep the verdict.
            Err(_) => {
                res.adopt(v);
                return Ok(res);
            }
        }
    }
    Ok(res)
}

/// The weight search behind [`scale`], without the exact verification.
fn search(
    layers: &[Curve],
    reference: &Curve,
    joints: usize,
    limits: &Limits,
    boundaries: &[f64],
    warp: &TimeWarp,
    options: &Options,
) -> Result<Scaled> {
    let model = build_model(layers, reference, joints, limits, boundaries, warp, options)?;
    let pts = build_points(&model, options)?;
    check_segment_sizes(&model, &pts)?;
    let acc = limits.acceleration;
    let orders = if acc.is_some_and(|a| a.iter().any(|v| v.is_finite())) {
        3
    } else {
        2
    };
    let bounds_at = |shrink: f64| -> Vec<Bounds> {
        (0..joints)
            .map(|j| {
                Bounds::new(
                    limits.lower[j],
                    limits.upper[j],
                    limits.velocity[j],
                    acc.map_or(f64::INFINITY, |a| a[j]),
                    shrink,
                )
            })
            .collect()
    };
    let fine = Fine::new(&model);
    let eng = Engine {
        model: &model,
        fine: &fine,
        fail_fast: options.fail_fast,
        pts: &pts,
        orders,
        search: bounds_at(options.margin),
        search_lanes: LaneBounds::new(&bounds_at(options.margin)),
        detect: bounds_at(0.5 * options.margin),
        detect_lanes: LaneBounds::new(&bounds_at(0.5 * options.margin)),
        raw_lanes: LaneBounds::new(&bounds_at(0.0)),
        pos_e: position_overshoot(&model, &pts),
    };
    let s_n = model.n_segments();
    let mut levels = vec![0.0; s_n * joints];
    let mut status = vec![Status::Ok; s_n * joints];

    // Pass 0: constant weights over each extended range, segments in parallel
    // in the calling thread's pool ([`crate::par`]): it starts at once, and a
    // helper that wakes late (the performer's short windows find them
    // asleep) takes whatever pieces are left.
    crate::par::enter();
    let piece = s_n.div_ceil(4 * rayon::current_num_threads()).max(4);
    let stop = AtomicBool::new(false);
    {
        use rayon::prelude::*;
        levels
            .par_chunks_mut(piece * joints)
            .zip(status.par_chunks_mut(piece * joints))
            .enumerate()
            .for_each(|(c, (lv, st))| eng.pass0(c * piece, lv, st, &stop));
    }
    if options.fail_fast && stop.load(Ordering::Relaxed) {
        let baked = Baked::new(&model, &fine, &levels);
        drop(eng);
        return Ok(Scaled {
            model,
            baked,
            levels,
            status,
            iterations: 0,
            check_points: pts.tau.len(),
            verification: None,
        });
    }

    let mut baked = Baked::new(&model, &fine, &levels);
    let (iterations, settled) = blend_sweeps(&eng, &mut levels, &status, &mut baked, options);
    if !settled {
        final_check(&eng, &baked, &mut status);
    }

    drop(eng);
    Ok(Scaled {
        model,
        baked,
        levels,
        status,
        iterations,
        check_points: pts.tau.len(),
        verification: None,
    })
}

/// The validated inputs as a [`Model`] (the blend no longer than a segment).
fn build_model(
    layers: &[Curve],
    reference: &Curve,
    joints: usize,
    limits: &Limits,
    boundaries: &[f64],
    warp: &TimeWarp,
    options: &Options,
) -> Result<Model> {
    if joints == 0 {
        return Err(invalid("joints", "must be >= 1"));
    }
    if layers.is_empty() || layers.len() > 24 {
        return Err(invalid(
            "layers",
            format!("need 1 to 24 layers, got {}", layers.len()),
        ));
    }
    let mut curves = vec![validate_curve("reference", None, reference, joints)?];
    for (k, c) in layers.iter().enumerate() {
        curves.push(validate_curve("layers", Some(k), c, joints)?);
        // A layer may sit on a finer grid than its own spacing needs (e.g.
        // with keypose corrections): any dyadic refinement of the last one.
        if k > 0 && layers[k - 1].grid.refinements_to(&c.grid).is_none() {
            return Err(invalid(
                "layers",
                format!(
                    "layer {k}'s grid {:?} is neither layer {}'s ({:?}) nor a halving of it",
                    c.grid,
                    k - 1,
                    layers[k - 1].grid
                ),
            ));
        }
    }
    limits.validate(joints)?;
    if boundaries.len() < 2 {
        return Err(invalid("boundaries", "need at least 2 (one segment)"));
    }
    check_finite("boundaries", boundaries)?;
    for i in 1..boundaries.len() {
        if boundaries[i] <= boundaries[i - 1] {
            return Err(invalid(
                "boundaries",
                format!(
                    "must be strictly increasing: boundaries[{i}] = {} <= boundaries[{}] = {}",
                    boundaries[i],
                    i - 1,
                    boundaries[i - 1]
                ),
            ));
        }
    }
    validate_options(options, boundaries)?;
    let model = Model {
        joints,
        curves,
        warp: warp.clone(),
        bounds: boundaries.to_vec(),
        // Never longer than a segment (validated up to round-off).
        blend: boundaries
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(options.blend, f64::min),
    };
    let (lo, hi) = model.domain();
    let (b0, bn) = (boundaries[0], boundaries[boundaries.len() - 1]);
    if b0 < lo || bn > hi {
        return Err(CoreError::OutOfDomain {
            arg: "boundaries",
            index: if b0 < lo { 0 } else { boundaries.len() - 1 },
            value: if b0 < lo { b0 } else { bn },
            lo,
            hi,
        });
    }
    Ok(model)
}

/// Refuses segments whose check points would exceed the memory guard.
fn check_segment_sizes(model: &Model, pts: &Points) -> Result<()> {
    let joints = model.joints;
    let per_point = (model.n_layers() + 1) * 3 * joints;
    for s in 0..model.n_segments() {
        let b = &model.bounds;
        let half = 0.5 * model.blend;
        let lo = (b[s] - half).max(b[0]);
        let hi = (b[s + 1] + half).min(b[b.len() - 1]);
        let n = pts.u.partition_point(|&x| x <= hi) - pts.u.partition_point(|&x| x < lo);
        if n.saturating_mul(per_point) > MAX_SEGMENT_VALUES {
            return Err(invalid(
                "boundaries",
                format!(
                    "segment {s} spans {n} check points, too many for {joints} joints; \
                     use shorter segments or a lower rate or oversampling"
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
