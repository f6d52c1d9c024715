//! Check points in output time and the limit bounds at them.

use super::*;

/// Chunk length that spreads `n` evaluations over the calling thread's pool
/// ([`crate::par`]), a few chunks per thread so that a helper that wakes late
/// still takes a share (one chunk when `n` is too small to pay for a thread).
pub(super) fn split(n: usize) -> usize {
    if n < 2048 {
        n.max(1)
    } else {
        crate::par::enter();
        n.div_ceil(4 * rayon::current_num_threads()).max(512)
    }
}

/// Check points in output time, sorted.
pub(super) struct Points {
    pub(super) tau: Vec<f64>,
    pub(super) u: Vec<f64>,
    pub(super) d1: Vec<f64>,
    pub(super) d2: Vec<f64>,
    pub(super) owner: Vec<u32>,
    /// Weights of `E = c0 g[p-1] + c1 g[p] + c2 g[p+1]` centred at `p`.
    pub(super) stencil: Vec<[f64; 3]>,
    /// The stencil centres used at each point: itself, or where the point is
    /// a knot, beat, boundary or blend edge (where the checked quantities may
    /// kink) the neighbours on either side, so that no stencil straddles a kink.
    pub(super) cent: Vec<[u32; 2]>,
}

pub(super) fn build_points(m: &Model, opts: &Options) -> Result<Points> {
    let b = &m.bounds;
    let s_n = m.n_segments();
    let (u0, u1) = (b[0], b[s_n]);
    let tau0 = m.warp.inverse(u0);
    let tau1 = m.warp.inverse(u1);
    let delta = 1.0 / (opts.rate * opts.oversample as f64);
    let span = tau1 - tau0;
    // The uniform points lie on one lattice from the time of beat 0, so a
    // run over a window of beats checks the same points as a run over the
    // whole piece (and finds the same weights there).
    let anchor = m.warp.beat_times()[0];
    let k_lo = ((tau0 - anchor) / delta).ceil();
    let k_hi = ((tau1 - anchor) / delta).floor();
    let n_uni = (k_hi - k_lo + 1.0).max(0.0);
    if n_uni.is_nan() || n_uni > MAX_POINTS as f64 {
        return Err(invalid(
            "rate",
            format!(
                "{n_uni} check points over {span} s at {} Hz x {} are too many",
                opts.rate, opts.oversample
            ),
        ));
    }
    let n_uni = n_uni as usize;
    let k_lo = k_lo as i64;
    let kept = kinks(m, u0, u1, delta)?;
    let total = n_uni + kept.len();
    let mut tau = Vec::with_capacity(total);
    let mut u = Vec::with_capacity(total);
    let mut d1 = Vec::with_capacity(total);
    let mut d2 = Vec::with_capacity(total);
    let mut brk = Vec::with_capacity(total);
    let mut owner = Vec::with_capacity(total);
    let (mut piece, mut seg) = (0, 0);
    // A kept point's beat is exact; a uniform one's is the warp's.
    let mut push = |t: f64, x: Option<f64>| {
        let w = m.warp.eval_near(t, &mut piece);
        brk.push(x.is_some());
        let x = x.unwrap_or(w[0]);
        tau.push(t);
        u.push(x);
        d1.push(w[1]);
        d2.push(w[2]);
        owner.push(m.segment_near(x, &mut seg) as u32);
    };
    let min_gap = 0.25 * delta;
    let mut e = 0;
    for i in 0..n_uni {
        let t = anchor + (k_lo + i as i64) as f64 * delta;
        while e < kept.len() && kept[e].0 <= t {
            push(kept[e].0, Some(kept[e].1));
            e += 1;
        }
        let near_prev = e > 0 && t - kept[e - 1].0 < min_gap;
        let near_next = e < kept.len() && kept[e].0 - t < min_gap;
        if !(near_prev || near_next) {
            push(t, None);
        }
    }
    while e < kept.len() {
        push(kept[e].0, Some(kept[e].1));
        e += 1;
    }
    let (stencil, cent) = stencils(&tau, &brk);
    Ok(Points {
        tau,
        u,
        d1,
        d2,
        owner,
        stencil,
        cent,
    })
}

/// The points where the checked quantities may kink, `(tau, u, is a segment
/// boundary)` in order: segment boundaries, blend edges, the knots of the
/// coarsest and finest layers and the integer beats in `[u0, u1]`, those
/// closer than round-off (`1e-9 delta` [s]) merged.
fn kinks(m: &Model, u0: f64, u1: f64, delta: f64) -> Result<Vec<(f64, f64, bool)>> {
    let b = &m.bounds;
    let s_n = m.n_segments();
    // Extra points in beats; `true` marks segment boundaries, which win ties.
    let mut extras: Vec<(f64, bool)> = b.iter().map(|&x| (x, true)).collect();
    let half = 0.5 * m.blend;
    for &x in &b[1..s_n] {
        extras.push((x - half, false));
        extras.push((x + half, false));
    }
    // Every layer's knots are among the finest layer's (the grids halve).
    for c in [&m.curves[0], &m.curves[m.n_layers()]] {
        let g = &c.grid;
        let k0 = ((u0 - g.origin) / g.spacing).ceil();
        let k1 = ((u1 - g.origin) / g.spacing).floor();
        if k1 - k0 > MAX_POINTS as f64 {
            return Err(invalid(
                "layers",
                "knot spacing is too fine for the check grid",
            ));
        }
        let mut k = k0;
        while k <= k1 {
            extras.push((g.origin + k * g.spacing, false));
            k += 1.0;
        }
    }
    let (mut k, k1) = (u0.ceil(), u1.floor());
    while k <= k1 {
        extras.push((k, false));
        k += 1.0;
    }
    extras.retain(|&(x, _)| x >= u0 && x <= u1);
    extras.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Kinks are kept however close: merging two would leave one inside a
    // stencil that assumes smoothness. Only coinciding ones (up to round-off)
    // are one point.
    let same = 1e-9 * delta;
    let mut kept: Vec<(f64, f64, bool)> = Vec::with_capacity(extras.len());
    for (x, prio) in extras {
        let t = m.warp.inverse(x);
        match kept.last_mut() {
            Some(last) if t - last.0 < same => {
                if prio && !last.2 {
                    *last = (t, x, prio);
                }
            }
            _ => kept.push((t, x, prio)),
        }
    }
    Ok(kept)
}

/// The second-difference stencil at each point and the stencil centres
/// used there (see [`Points`]); `brk` marks the kinks.
fn stencils(tau: &[f64], brk: &[bool]) -> (Vec<[f64; 3]>, Vec<[u32; 2]>) {
    let n = tau.len();
    let mut stencil = vec![[0.0; 3]; n];
    for p in 1..n.saturating_sub(1) {
        let hm = tau[p] - tau[p - 1];
        let hp = tau[p + 1] - tau[p];
        let h = hm.max(hp);
        let c = TAYLOR * h * h / 8.0;
        let wp = 2.0 / (hp * (hm + hp));
        let wm = 2.0 / (hm * (hm + hp));
        stencil[p] = [c * wm, -c * (wm + wp), c * wp];
    }
    let smooth = |c: usize| c >= 1 && c + 1 < n && !brk[c];
    let cent = (0..n)
        .map(|p| {
            let l = p.checked_sub(1).filter(|&c| smooth(c));
            let r = Some(p + 1).filter(|&c| smooth(c));
            let [a, b] = match (smooth(p), l, r) {
                (true, _, _) => [p, p],
                (false, Some(a), Some(b)) => [a, b],
                (false, Some(a), None) | (false, None, Some(a)) => [a, a],
                (false, None, None) => [p, p],
            };
            [a as u32, b as u32]
        })
        .collect();
    (stencil, cent)
}

/// Bounds of the checked quantities (position, velocity, acceleration) of one joint.
#[derive(Debug, Clone, Copy)]
pub(super) struct Bounds {
    pub(super) lo: [f64; 3],
    pub(super) hi: [f64; 3],
}

impl Bounds {
    pub(super) fn new(lower: f64, upper: f64, v: f64, a: f64, shrink: f64) -> Self {
        let range = upper - lower;
        let d = if range.is_finite() {
            shrink * range
        } else {
            shrink
        };
        let v = v * (1.0 - shrink);
        let a = a * (1.0 - shrink);
        Self {
            lo: [lower + d, -v, -a],
            hi: [upper - d, v, a],
        }
    }

    #[inline]
    pub(super) fn active(&self, m: usize) -> bool {
        self.lo[m] > f64::NEG_INFINITY || self.hi[m] < f64::INFINITY
    }
}
