//! Per-segment values, joint lanes and the rows the closed-form search reads.

use super::*;

/// Per-segment data: with `Q` the part fixed by the reference and the
/// neighbours, and `P_k` layer k's term under this segment's own weight, so
/// that `theta^(m) = Q^(m) + sum_k w_k(a) P_k^(m)`, curve `c` holds the
/// output-time derivatives `m` of `S_c = Q + sum_(i<c) P_i` at every check
/// point of the segment's extended range (attenuating layer `k` moves theta
/// from `S_k` to `S_(k+1)`). Layout `[point][curve][m][joint]`, so that the
/// searches run over all joints at once.
pub(super) struct SegData {
    pub(super) p0: usize,
    pub(super) n: usize,
    /// The joints held, one lane each.
    pub(super) cols: Vec<usize>,
    /// Their search bounds, `[m * lanes + lane]`.
    pub(super) bounds: LaneBounds,
    pub(super) curves: usize,
    pub(super) orders: usize,
    /// No lane's positions can reach the bounds here (see [`Engine::positions_clear`]).
    pub(super) pos_skip: bool,
    /// Per lane: its positions cannot reach the bounds here.
    pub(super) pos_clear: Vec<bool>,
    /// Built for all joints without neighbours' levels (reusable by the next).
    pub(super) plain: bool,
    /// Rows of `v` (a power of two, at least `n`).
    pub(super) slots: usize,
    /// Whether `v` holds the positions (`m = 0`): a plain build leaves them
    /// out where no lane's positions can reach the bounds.
    pub(super) has_pos: bool,
    pub(super) v: Vec<f64>,
    /// Per point: 0 own constant weights, 1 left blend zone, 2 right blend
    /// zone, 3 a neighbour's constant weights.
    pub(super) side: Vec<u8>,
}

impl SegData {
    pub(super) fn new() -> Self {
        Self {
            p0: 0,
            n: 0,
            cols: Vec::new(),
            bounds: LaneBounds {
                lo: Vec::new(),
                hi: Vec::new(),
            },
            curves: 0,
            orders: 0,
            pos_skip: false,
            pos_clear: Vec::new(),
            plain: false,
            slots: 1,
            has_pos: true,
            v: Vec::new(),
            side: Vec::new(),
        }
    }

    /// Offset of `S_c^(m)` for all lanes at local point `q`.
    #[inline(always)]
    pub(super) fn at(&self, q: usize, c: usize, m: usize) -> usize {
        ((self.slot(q) * self.curves + c) * self.orders + m) * self.cols.len()
    }

    /// Row of local point `q` in `v`, a ring over the global point index:
    /// consecutive ranges share their overlap without moving it.
    #[inline(always)]
    pub(super) fn slot(&self, q: usize) -> usize {
        (self.p0 + q) & (self.slots - 1)
    }
}

/// Bounds of all joints for one tolerance, `[m * joints + j]`.
pub(super) struct LaneBounds {
    pub(super) lo: Vec<f64>,
    pub(super) hi: Vec<f64>,
}

impl LaneBounds {
    pub(super) fn new(b: &[Bounds]) -> Self {
        let jn = b.len();
        let mut lo = vec![0.0; 3 * jn];
        let mut hi = vec![0.0; 3 * jn];
        for (j, x) in b.iter().enumerate() {
            for m in 0..3 {
                lo[m * jn + j] = x.lo[m];
                hi[m * jn + j] = x.hi[m];
            }
        }
        Self { lo, hi }
    }
}

/// Per-lane inputs and results of a search in the blend iterations.
pub(super) struct Lanes {
    /// `[q * lanes + lane]`: whether the point counts for the lane.
    pub(super) mask: Vec<bool>,
    pub(super) want: Vec<bool>,
    pub(super) caps: Vec<f64>,
    pub(super) found: Vec<Option<f64>>,
}

/// Sets the [`Lanes`] inputs from the segment data.
pub(super) type WantFn<'a> = dyn FnMut(&Engine, &SegData, &mut Lanes) + 'a;

/// Per joint, a bound on the overshoot term `E` of positions at every
/// level, blend and beat: `|E| <= TAYLOR h^2 / 8 max|theta''|`, with
/// `|theta''|` bounded through the differenced coefficients (the convex hull
/// of a B-spline's derivative), the blend weights' derivatives and the warp.
pub(super) fn position_overshoot(m: &Model, pts: &Points) -> Vec<f64> {
    let jn = m.joints;
    // Per curve and joint: max|.|, max|'|, max|''| (in u), rows outer so that
    // the joints of a row are read together.
    let stats = |c: &OwnedCurve| {
        let rows = c.grid.n_coefficients();
        let h = c.grid.spacing;
        let (mut d0, mut d1, mut d2) = (vec![0.0f64; jn], vec![0.0f64; jn], vec![0.0f64; jn]);
        for r in 0..rows {
            let v0 = &c.coef[r * jn..(r + 1) * jn];
            for j in 0..jn {
                d0[j] = d0[j].max(v0[j].abs());
            }
            if r + 1 < rows {
                let v1 = &c.coef[(r + 1) * jn..(r + 2) * jn];
                for j in 0..jn {
                    d1[j] = d1[j].max((v1[j] - v0[j]).abs() / h);
                }
            }
            if r + 2 < rows {
                let (v1, v2) = (
                    &c.coef[(r + 1) * jn..(r + 2) * jn],
                    &c.coef[(r + 2) * jn..(r + 3) * jn],
                );
                for j in 0..jn {
                    d2[j] = d2[j].max((v2[j] - 2.0 * v1[j] + v0[j]).abs() / (h * h));
                }
            }
        }
        (d0, d1, d2)
    };
    let u1 = pts.d1.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
    let u2 = pts.d2.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
    let h = pts.tau.windows(2).fold(0.0f64, |a, w| a.max(w[1] - w[0]));
    // max|alpha'| = 15/8 and max|alpha''| = 10/sqrt(3) on [0, 1].
    let (w1, w2) = (1.875 / m.blend, 5.774 / (m.blend * m.blend));
    let r = stats(&m.curves[0]);
    let layers: Vec<_> = m.curves[1..].iter().map(stats).collect();
    (0..jn)
        .map(|j| {
            let (mut b1, mut b2) = (r.1[j], r.2[j]);
            for (k, f) in layers.iter().enumerate() {
                // d_0 = f_0 - r.
                let [d0, d1, d2] = if k == 0 {
                    [f.0[j] + r.0[j], f.1[j] + r.1[j], f.2[j] + r.2[j]]
                } else {
                    [f.0[j], f.1[j], f.2[j]]
                };
                b1 += d1 + w1 * d0;
                b2 += d2 + 2.0 * w1 * d1 + w2 * d0;
            }
            TAYLOR * h * h / 8.0 * (b2 * u1 * u1 + b1 * u2)
        })
        .collect()
}

/// Runs of 4-joint chunks holding at least one `true` lane, as `[j0, j1)`:
/// the vector loops skip the chunks with nothing to do.
pub(super) fn spans(lanes: &[bool]) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for j0 in (0..lanes.len()).step_by(4) {
        let j1 = (j0 + 4).min(lanes.len());
        if lanes[j0..j1].iter().any(|&x| x) {
            match out.last_mut() {
                Some(last) if last.1 == j0 => last.1 = j1,
                _ => out.push((j0, j1)),
            }
        }
    }
    out
}

/// One check point's rows for every joint (see [`narrow`]).
pub(super) struct Rows<'a> {
    /// `S_k` and `S_(k+1)` at the point.
    pub(super) aq: &'a [f64],
    pub(super) bq: &'a [f64],
    /// The same at the three stencil points.
    pub(super) a: [&'a [f64]; 3],
    pub(super) b: [&'a [f64]; 3],
    pub(super) lo: &'a [f64],
    pub(super) hi: &'a [f64],
    pub(super) mask: &'a [bool],
}

/// Narrows each joint's `[xlo, xhi]` to the `x` with `lo <= g +- E <= hi`
/// at one check point, `g = S_k + x (S_(k+1) - S_k)`. Branch-free.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn narrow(r: &Rows, w: [f64; 3], xlo: &mut [f64], xhi: &mut [f64]) {
    const INF: f64 = f64::INFINITY;
    let n = xlo.len();
    let (xhi, aq, bq) = (&mut xhi[..n], &r.aq[..n], &r.bq[..n]);
    let (a0, a1, a2) = (&r.a[0][..n], &r.a[1][..n], &r.a[2][..n]);
    let (b0, b1, b2) = (&r.b[0][..n], &r.b[1][..n], &r.b[2][..n]);
    let (lo, hi, mask) = (&r.lo[..n], &r.hi[..n], &r.mask[..n]);
    // The constraints are affine in x: where they hold at both ends of a
    // lane's interval they hold on all of it. A pass without divisions finds
    // whether any lane must narrow at all (at most points none binds).
    let mut need = false;
    for j in 0..n {
        let a = aq[j];
        let s = bq[j] - a;
        let ea = w[0] * a0[j] + w[1] * a1[j] + w[2] * a2[j];
        let eb = w[0] * (b0[j] - a0[j]) + w[1] * (b1[j] - a1[j]) + w[2] * (b2[j] - a2[j]);
        let (x0, x1) = (xlo[j], xhi[j]);
        let (l, h) = (lo[j], hi[j]);
        let mut inside = true;
        for (aa, bb) in [(a + ea, s + eb), (a - ea, s - eb)] {
            let (g0, g1) = (aa + x0 * bb, aa + x1 * bb);
            inside &= g0 >= l && g0 <= h && g1 >= l && g1 <= h;
        }
        need |= mask[j] && x0 <= x1 && !inside;
    }
    if !need {
        return;
    }
    for j in 0..n {
        let a = aq[j];
        let s = bq[j] - a;
        let ea = w[0] * a0[j] + w[1] * a1[j] + w[2] * a2[j];
        let eb = w[0] * (b0[j] - a0[j]) + w[1] * (b1[j] - a1[j]) + w[2] * (b2[j] - a2[j]);
        let pen = if mask[j] { 0.0 } else { INF };
        let (l, h) = (lo[j] - pen, hi[j] + pen);
        let (mut x0, mut x1) = (xlo[j], xhi[j]);
        for (aa, bb) in [(a + ea, s + eb), (a - ea, s - eb)] {
            let rcp = 1.0 / bb;
            let (u, v) = ((l - aa) * rcp, (h - aa) * rcp);
            let (umin, umax) = if u < v { (u, v) } else { (v, u) };
            // A flat constraint holds for every x or for none.
            let inside = aa >= l && aa <= h;
            let zero = bb == 0.0;
            let t0 = if zero {
                if inside {
                    -INF
                } else {
                    INF
                }
            } else {
                umin
            };
            let t1 = if zero {
                if inside {
                    INF
                } else {
                    -INF
                }
            } else {
                umax
            };
            x0 = if t0 > x0 { t0 } else { x0 };
            x1 = if t1 < x1 { t1 } else { x1 };
        }
        xlo[j] = x0;
        xhi[j] = x1;
    }
}

/// Clears `ok[j]` where `g +- E` at fraction `x[j]` leaves the bounds.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn test_row(r: &Rows, w: [f64; 3], x: &[f64], ok: &mut [bool]) {
    let n = ok.len();
    let (x, aq, bq) = (&x[..n], &r.aq[..n], &r.bq[..n]);
    let (a0, a1, a2) = (&r.a[0][..n], &r.a[1][..n], &r.a[2][..n]);
    let (b0, b1, b2) = (&r.b[0][..n], &r.b[1][..n], &r.b[2][..n]);
    let (lo, hi, mask) = (&r.lo[..n], &r.hi[..n], &r.mask[..n]);
    for j in 0..n {
        let g = |a: f64, b: f64| a + x[j] * (b - a);
        let f = g(aq[j], bq[j]);
        let e = (w[0] * g(a0[j], b0[j]) + w[1] * g(a1[j], b1[j]) + w[2] * g(a2[j], b2[j])).abs();
        let inside = f + e <= hi[j] && f - e >= lo[j];
        ok[j] &= !mask[j] | inside;
    }
}

/// Sets `out[j]` where `f +- E` (E from the stencil rows) leaves the bounds.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn bind_row(
    f: &[f64],
    a: [&[f64]; 3],
    w: [f64; 3],
    lo: &[f64],
    hi: &[f64],
    mask: &[bool],
    out: &mut [bool],
) {
    let n = out.len();
    let (f, a0, a1, a2) = (&f[..n], &a[0][..n], &a[1][..n], &a[2][..n]);
    let (lo, hi, mask) = (&lo[..n], &hi[..n], &mask[..n]);
    for j in 0..n {
        let e = (w[0] * a0[j] + w[1] * a1[j] + w[2] * a2[j]).abs();
        let inside = f[j] + e <= hi[j] && f[j] - e >= lo[j];
        out[j] |= mask[j] & !inside;
    }
}

/// The interval of `u` on `g` and the basis weights that give a curve's
/// output-time derivatives there (`u1`, `u2`: the warp's rates), so that
/// the chain rule costs nothing per lane.
#[inline(always)]
pub(super) fn chain_weights(g: &Grid, u: f64, u1: f64, u2: f64) -> (usize, [[f64; 4]; 3]) {
    let x = ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
    let i = (x.floor() as usize).min(g.n_intervals - 1);
    let t = x - i as f64;
    let h = g.spacing;
    let (b0, b1) = (basis(t, 0), basis(t, 1).map(|v| v / h));
    let b2 = basis(t, 2).map(|v| v / (h * h));
    let mut b = [[0.0; 4]; 3];
    for r in 0..4 {
        b[0][r] = b0[r];
        b[1][r] = b1[r] * u1;
        b[2][r] = b2[r] * u1 * u1 + b1[r] * u2;
    }
    (i, b)
}

/// Where [`Engine::cumulative`] writes: the lanes `cols` of `jn` joints.
pub(super) struct CurveRows<'a> {
    pub(super) jn: usize,
    pub(super) orders: usize,
    /// The lowest order written (1: positions are not needed).
    pub(super) m0: usize,
    pub(super) cols: &'a [usize],
    pub(super) all: bool,
}

impl CurveRows<'_> {
    /// Curve `c` (coefficients `coef`, interval `i`, weights `b`) into `out`.
    #[inline(always)]
    pub(super) fn put(&self, i: usize, b: &[[f64; 4]; 3], coef: &[f64], c: usize, out: &mut [f64]) {
        let (jn, orders, w) = (self.jn, self.orders, self.cols.len());
        let rows = &coef[i * jn..(i + 4) * jn];
        let (c0, rest) = rows.split_at(jn);
        let (c1, rest) = rest.split_at(jn);
        let (c2, c3) = rest.split_at(jn);
        for (mm, bm) in b.iter().enumerate().take(orders).skip(self.m0) {
            let o = &mut out[(c * orders + mm) * w..(c * orders + mm + 1) * w];
            if self.all {
                spline_row(*bm, [c0, c1, c2, c3], o);
            } else {
                for (o, &j) in o.iter_mut().zip(self.cols) {
                    *o = bm[0] * c0[j] + bm[1] * c1[j] + bm[2] * c2[j] + bm[3] * c3[j];
                }
            }
        }
    }
}

/// `row[j] = sum_r (a[r] p_r[j] + b[r] q_r[j])` over two blocks of four rows.
#[inline(always)]
pub(super) fn spline_row2(
    a: [f64; 4],
    p: [&[f64]; 4],
    b: [f64; 4],
    q: [&[f64]; 4],
    row: &mut [f64],
) {
    let n = row.len();
    let (p0, p1, p2, p3) = (&p[0][..n], &p[1][..n], &p[2][..n], &p[3][..n]);
    let (q0, q1, q2, q3) = (&q[0][..n], &q[1][..n], &q[2][..n], &q[3][..n]);
    for j in 0..n {
        row[j] = a[0] * p0[j]
            + a[1] * p1[j]
            + a[2] * p2[j]
            + a[3] * p3[j]
            + (b[0] * q0[j] + b[1] * q1[j] + b[2] * q2[j] + b[3] * q3[j]);
    }
}

/// `row[j] = sum_r b[r] c_r[j]` over the four coefficient rows.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn spline_row(b: [f64; 4], c: [&[f64]; 4], row: &mut [f64]) {
    let n = row.len();
    let (c0, c1, c2, c3) = (&c[0][..n], &c[1][..n], &c[2][..n], &c[3][..n]);
    for j in 0..n {
        row[j] = b[0] * c0[j] + b[1] * c1[j] + b[2] * c2[j] + b[3] * c3[j];
    }
}

/// Where [`Engine::build`] writes the curves of one check point, and the
/// warp rates that take their u-derivatives to output time. A method rather
/// than a closure, so that it is inlined into the AVX2 builds.
pub(super) struct Chain {
    pub(super) row0: usize,
    pub(super) stride: usize,
    pub(super) jn: usize,
    pub(super) orders: usize,
    pub(super) u1: f64,
    pub(super) u2: f64,
}

impl Chain {
    /// Writes chain(acc) as curve `c`.
    #[inline(always)]
    pub(super) fn write(&self, v: &mut [f64], acc: &[f64], c: usize) {
        let (jn, u1, u2) = (self.jn, self.u1, self.u2);
        let o = self.row0 + c * self.stride;
        let (a0, a1) = acc.split_at(jn);
        let out = &mut v[o..o + self.stride];
        let (o0, rest) = out.split_at_mut(jn);
        let (o1, o2) = rest.split_at_mut(jn);
        o0.copy_from_slice(a0);
        if self.orders > 2 {
            let (a1, a2) = a1.split_at(jn);
            for j in 0..jn {
                o1[j] = a1[j] * u1;
                o2[j] = a2[j] * u1 * u1 + a1[j] * u2;
            }
        } else {
            for j in 0..jn {
                o1[j] = a1[j] * u1;
            }
        }
    }
}
