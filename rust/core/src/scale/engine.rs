//! The search engine: per-segment set-up and the point tests.

use super::*;

pub(super) struct Engine<'a> {
    pub(super) model: &'a Model,
    pub(super) fine: &'a Fine,
    pub(super) fail_fast: bool,
    pub(super) pts: &'a Points,
    pub(super) orders: usize,
    pub(super) search: Vec<Bounds>,
    pub(super) search_lanes: LaneBounds,
    pub(super) detect: Vec<Bounds>,
    pub(super) detect_lanes: LaneBounds,
    pub(super) raw_lanes: LaneBounds,
    /// Per joint, a bound on the positions' overshoot term (see [`position_overshoot`]).
    pub(super) pos_e: Vec<f64>,
}

pub(super) struct Scratch {
    pub(super) vals: Vec<f64>,
    pub(super) acc: Vec<f64>,
    pub(super) xlo: Vec<f64>,
    pub(super) xhi: Vec<f64>,
}

impl Scratch {
    pub(super) fn new(eng: &Engine) -> Self {
        let jn = eng.model.joints;
        Self {
            vals: vec![0.0; eng.model.curves.len() * eng.orders * jn],
            acc: vec![0.0; 3 * jn],
            xlo: vec![0.0; jn],
            xhi: vec![0.0; jn],
        }
    }
}

/// A check point: beat `u`, the warp's rates there, and its row in `SegData::v`.
#[derive(Clone, Copy)]
struct Point {
    u: f64,
    u1: f64,
    u2: f64,
    row0: usize,
}

impl Engine<'_> {
    #[inline(always)]
    pub(super) fn range(&self, s: usize) -> (usize, usize) {
        let b = &self.model.bounds;
        let half = 0.5 * self.model.blend;
        let lo = (b[s] - half).max(b[0]) - U_SLACK;
        let hi = (b[s + 1] + half).min(b[b.len() - 1]) + U_SLACK;
        let p0 = self.pts.u.partition_point(|&x| x < lo);
        let p1 = self.pts.u.partition_point(|&x| x <= hi);
        (p0, p1)
    }

    /// Fills `d` for segment `s`; with `levels`, the neighbours' weights are
    /// blended in (Eq. 16), else the segment's weights hold on its whole range.
    #[inline(always)]
    pub(super) fn build(
        &self,
        s: usize,
        levels: Option<&[f64]>,
        cols: &[usize],
        d: &mut SegData,
        sc: &mut Scratch,
    ) {
        let m = self.model;
        let all = cols.len() == m.joints;
        let (p0, p1) = self.range(s);
        let kept = self.layout(s, levels, cols, d);
        let row = (m.n_layers() + 1) * self.orders * cols.len();
        let mut seg = s;
        for (q, p) in (p0..p1).enumerate() {
            let u = self.pts.u[p];
            let (u1, u2) = (self.pts.d1[p], self.pts.d2[p]);
            // Own weight factor beta (and its u-derivatives) and the other segment.
            let mix = m.mix_in(m.segment_near(u, &mut seg), u);
            let (side, beta, other) = match mix {
                Mix::Const(t) if t == s => (0, [1.0, 0.0, 0.0], None),
                Mix::Const(t) => (3, [0.0, 0.0, 0.0], Some(t)),
                Mix::Blend { left, alpha } if left + 1 == s => {
                    (1, [1.0 - alpha[0], -alpha[1], -alpha[2]], Some(left))
                }
                Mix::Blend { left, alpha } if left == s => (2, alpha, Some(s + 1)),
                // A point of a farther zone (only with blends longer than a
                // segment, which `scale` refuses): the neighbour's weights.
                Mix::Blend { left, .. } => (3, [0.0, 0.0, 0.0], Some(left)),
            };
            d.side.push(side);
            if q < kept {
                continue;
            }
            let row0 = d.slot(q) * row;
            match (levels, other) {
                (Some(lv), Some(t)) => {
                    let at = Point { u, u1, u2, row0 };
                    self.blended(at, &beta, &lv[t * m.joints..], cols, d, sc)
                }
                _ => {
                    self.cumulative(u, u1, u2, cols, all, d.has_pos, &mut d.v[row0..row0 + row]);
                }
            }
        }
    }

    /// Sets `d` up for segment `s` (its check points, position checks,
    /// lanes and bounds) and returns how many of its first points keep the
    /// values `d` already holds: without neighbours' levels the values at a
    /// point do not depend on the segment, so pass 0 reuses the overlap of
    /// consecutive ranges.
    #[inline(always)]
    fn layout(&self, s: usize, levels: Option<&[f64]>, cols: &[usize], d: &mut SegData) -> usize {
        let m = self.model;
        let (jn, l_n, orders) = (cols.len(), m.n_layers(), self.orders);
        let all = jn == m.joints;
        let (p0, p1) = self.range(s);
        let n = p1 - p0;
        let stride = orders * jn;
        let row = (l_n + 1) * stride;
        let plain = levels.is_none() && all;
        let pos_clear = if n > 0 {
            let (ulo, uhi) = (self.pts.u[p0], self.pts.u[p1 - 1]);
            let mut c = std::mem::take(&mut d.pos_clear);
            self.positions_clear(ulo, uhi, cols, &mut c);
            c
        } else {
            let mut c = std::mem::take(&mut d.pos_clear);
            c.clear();
            c.resize(cols.len(), true);
            c
        };
        let pos_skip = pos_clear.iter().all(|&x| x);
        let has_pos = !(plain && pos_skip);
        let kept = if plain
            && d.plain
            && (d.has_pos || !has_pos)
            && n <= d.slots
            && p0 >= d.p0
            && p0 < d.p0 + d.n
        {
            (d.p0 + d.n).min(p1) - p0
        } else {
            d.slots = n.next_power_of_two().max(d.slots);
            0
        };
        d.pos_clear = pos_clear;
        d.pos_skip = pos_skip;
        // Kept rows have positions only if the ones before did too.
        d.has_pos = has_pos && (kept == 0 || d.has_pos);
        d.plain = plain;
        d.p0 = p0;
        d.n = n;
        d.cols.clear();
        d.cols.extend_from_slice(cols);
        d.curves = l_n + 1;
        d.orders = orders;
        d.bounds.lo.clear();
        d.bounds.hi.clear();
        for mm in 0..3 {
            for &j in cols {
                d.bounds.lo.push(self.search_lanes.lo[mm * m.joints + j]);
                d.bounds.hi.push(self.search_lanes.hi[mm * m.joints + j]);
            }
        }
        // Every value is written below, so stale contents need no zeroing.
        d.v.resize(d.slots * row, 0.0);
        d.side.clear();
        kept
    }

    /// The values at one check point where the segment blends with a
    /// neighbour whose levels per joint are `lv`: each layer weighted by
    /// the neighbour's weight times `1 - beta` plus `beta` (`beta` and its
    /// u-derivatives are this segment's weight factor).
    #[inline(always)]
    fn blended(
        &self,
        at: Point,
        beta: &[f64; 3],
        lv: &[f64],
        cols: &[usize],
        d: &mut SegData,
        sc: &mut Scratch,
    ) {
        let m = self.model;
        let (jn, l_n, orders) = (cols.len(), m.n_layers(), self.orders);
        let all = jn == m.joints;
        let stride = orders * jn;
        let Point { u, u1, u2, row0 } = at;
        if all {
            m.eval_curves(u, orders, &mut sc.vals);
        } else {
            m.eval_cols(u, orders, cols, &mut sc.vals);
        }
        let acc = &mut sc.acc[..stride];
        let vals = &sc.vals;
        let chain = Chain {
            row0,
            stride,
            jn,
            orders,
            u1,
            u2,
        };
        // Neighbours' levels blended in.
        let gamma = [1.0 - beta[0], -beta[1], -beta[2]];
        let r = &vals[..stride];
        // d_k^(n) for joint j.
        let dk = |k: usize, nn: usize, j: usize| {
            let x = vals[(k + 1) * stride + nn * jn + j];
            if k == 0 {
                x - r[nn * jn + j]
            } else {
                x
            }
        };
        // Leibniz: (c * d)^(n) for a weight factor c(u).
        let mixed = |c: &[f64; 3], k: usize, nn: usize, j: usize| match nn {
            0 => c[0] * dk(k, 0, j),
            1 => c[0] * dk(k, 1, j) + c[1] * dk(k, 0, j),
            _ => c[0] * dk(k, 2, j) + 2.0 * c[1] * dk(k, 1, j) + c[2] * dk(k, 0, j),
        };
        for j in 0..jn {
            for nn in 0..orders {
                let mut x = r[nn * jn + j];
                for k in 0..l_n {
                    let wo = weight(lv[cols[j]], k);
                    if wo != 0.0 {
                        x += wo * mixed(&gamma, k, nn, j);
                    }
                }
                acc[nn * jn + j] = x;
            }
        }
        chain.write(&mut d.v, acc, 0);
        for k in 0..l_n {
            for j in 0..jn {
                for nn in 0..orders {
                    acc[nn * jn + j] += mixed(beta, k, nn, j);
                }
            }
            chain.write(&mut d.v, acc, k + 1);
        }
    }

    /// `S_c` (`c = 0..=L`, [`Fine`]) of the lanes `cols` at beat `u` (warp
    /// rates `u1`, `u2`) into `out[(c * orders + m) * lanes + lane]`, in
    /// output time: the chain rule is folded into the basis weights.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn cumulative(
        &self,
        u: f64,
        u1: f64,
        u2: f64,
        cols: &[usize],
        all: bool,
        positions: bool,
        out: &mut [f64],
    ) {
        let (jn, orders) = (self.model.joints, self.orders);
        let lanes = CurveRows {
            jn,
            orders,
            m0: usize::from(!positions),
            cols,
            all,
        };
        let fine = self.fine;
        let (i, b) = chain_weights(&fine.grid, u, u1, u2);
        match &fine.reference {
            Some(r) => lanes.put(i, &b, r, 0, out),
            None => {
                let r = &self.model.curves[0];
                let (ri, rb) = chain_weights(&r.grid, u, u1, u2);
                lanes.put(ri, &rb, &r.coef, 0, out);
            }
        }
        for (c, coef) in fine.cum.iter().enumerate() {
            lanes.put(i, &b, coef, c + 1, out);
        }
    }

    /// Whether joint `j`'s positions stay clear of its search bounds on
    /// `[ulo, uhi]` at every level and blend: theta is pointwise a convex
    /// combination of the cumulative curves `S_0 = r`,
    /// `S_c = f_0 + .. + f_(c-1)` (a blend mixes two such), each inside the
    /// hull of its coefficients there on the finest grid, and the overshoot
    /// term is bounded.
    #[inline(always)]
    pub(super) fn positions_clear(&self, ulo: f64, uhi: f64, cols: &[usize], out: &mut Vec<bool>) {
        let jn = self.model.joints;
        let (mut lo, mut hi) = (vec![f64::INFINITY; jn], vec![f64::NEG_INFINITY; jn]);
        let hull = |g: &Grid, coef: &[f64], lo: &mut [f64], hi: &mut [f64]| {
            let row = |u: f64| {
                let x = ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
                (x.floor() as usize).min(g.n_intervals - 1)
            };
            for r in row(ulo)..=row(uhi) + 3 {
                let v = &coef[r * jn..(r + 1) * jn];
                for j in 0..jn {
                    lo[j] = lo[j].min(v[j]);
                    hi[j] = hi[j].max(v[j]);
                }
            }
        };
        let fine = self.fine;
        let g = &fine.grid;
        match &fine.reference {
            Some(r) => hull(g, r, &mut lo, &mut hi),
            None => {
                let r = &self.model.curves[0];
                hull(&r.grid, &r.coef, &mut lo, &mut hi);
            }
        }
        let x = |u: f64| ((u - g.origin) / g.spacing).clamp(0.0, g.n_intervals as f64);
        let r0 = (x(ulo).floor() as usize).min(g.n_intervals - 1);
        let r1 = (x(uhi).floor() as usize).min(g.n_intervals - 1) + 3;
        for r in r0..=r1 {
            for f in &fine.cum {
                let v = &f[r * jn..(r + 1) * jn];
                for j in 0..jn {
                    lo[j] = lo[j].min(v[j]);
                    hi[j] = hi[j].max(v[j]);
                }
            }
        }
        out.clear();
        out.extend(cols.iter().map(|&j| {
            let (b, e) = (&self.search[j], self.pos_e[j]);
            lo[j] - e > b.lo[0] && hi[j] + e < b.hi[0]
        }));
    }

    /// The one or two stencils (local centre, weights) for local point `q`
    /// of a range `p0..p0 + n`; zero weights on ranges too short for any.
    #[inline(always)]
    pub(super) fn stencils(
        &self,
        p0: usize,
        n: usize,
        q: usize,
    ) -> ([(usize, [f64; 3]); 2], usize) {
        if n < 3 {
            return ([(q, [0.0; 3]); 2], 1);
        }
        let cen = self.pts.cent[p0 + q];
        let (ca, cb) = (
            (cen[0] as usize).saturating_sub(p0).clamp(1, n - 2),
            (cen[1] as usize).saturating_sub(p0).clamp(1, n - 2),
        );
        let (a, b) = (
            (ca, self.pts.stencil[p0 + ca]),
            (cb, self.pts.stencil[p0 + cb]),
        );
        if a.0 == b.0 {
            ([a, a], 1)
        } else {
            ([a, b], 2)
        }
    }

    /// Per lane of a plain build `d`, whether curve `S_c` keeps the velocity
    /// search bound at every check point of the range, overshoot term
    /// included: by the hulls of its differenced coefficients (which bound its
    /// derivatives) and bounds on the warp's derivatives. The point checks of
    /// that curve then need not run. Only without acceleration limits (else
    /// every lane is `false`).
    #[inline(always)]
    pub(super) fn quiet(&self, d: &SegData, c: usize, out: &mut Vec<bool>) {
        let jn = d.cols.len();
        out.clear();
        out.resize(jn, false);
        if self.orders > 2 || d.n < 3 || jn != self.model.joints {
            return;
        }
        let (p0, p1) = (d.p0, d.p0 + d.n);
        let tau = &self.pts.tau[p0..p1];
        let [u1, u2, u3] = self.model.warp.rate_bounds(tau[0], tau[d.n - 1]);
        let h = tau.windows(2).fold(0.0f64, |a, w| a.max(w[1] - w[0]));
        let (grid, coef) = match (c, &self.fine.reference) {
            (0, Some(r)) => (&self.fine.grid, &r[..]),
            (0, None) => (&self.model.curves[0].grid, &self.model.curves[0].coef[..]),
            _ => (&self.fine.grid, &self.fine.cum[c - 1][..]),
        };
        let row = |u: f64| {
            let x = ((u - grid.origin) / grid.spacing).clamp(0.0, grid.n_intervals as f64);
            (x.floor() as usize).min(grid.n_intervals - 1)
        };
        let (r0, r1) = (row(self.pts.u[p0]), row(self.pts.u[p1 - 1]) + 3);
        // Largest first, second and third differences per joint.
        let mut dd = vec![[0.0f64; 3]; jn];
        for r in r0..=r1 {
            let at = |k: usize| &coef[(r + k) * jn..(r + k + 1) * jn];
            let c0 = at(0);
            if r < r1 {
                let c1 = at(1);
                for j in 0..jn {
                    dd[j][0] = dd[j][0].max((c1[j] - c0[j]).abs());
                }
            }
            if r + 1 < r1 {
                let (c1, c2) = (at(1), at(2));
                for j in 0..jn {
                    dd[j][1] = dd[j][1].max((c2[j] - 2.0 * c1[j] + c0[j]).abs());
                }
            }
            if r + 2 < r1 {
                let (c1, c2, c3) = (at(1), at(2), at(3));
                for j in 0..jn {
                    let x = c3[j] - 3.0 * c2[j] + 3.0 * c1[j] - c0[j];
                    dd[j][2] = dd[j][2].max(x.abs());
                }
            }
        }
        let s = grid.spacing;
        for (j, o) in out.iter_mut().enumerate() {
            let (d1, d2, d3) = (dd[j][0] / s, dd[j][1] / (s * s), dd[j][2] / (s * s * s));
            // |v| <= d1 u1 and |v''| <= d3 u1^3 + 3 d2 u1 u2 + d1 u3 between kinks.
            let e = TAYLOR * h * h / 8.0 * (d3 * u1 * u1 * u1 + 3.0 * d2 * u1 * u2 + d1 * u3);
            *o = d1 * u1 + e <= d.bounds.hi[jn + j] * (1.0 - 1e-9);
        }
    }

    /// Per point and joint (`out[q * joints + j]`), whether the reference
    /// (`S_0`) meets the search bounds.
    #[inline(always)]
    pub(super) fn ref_ok(&self, d: &SegData, skip: &[bool], out: &mut Vec<bool>) {
        let jn = d.cols.len();
        let b = &d.bounds;
        out.clear();
        out.resize(d.n * jn, true);
        if skip.iter().all(|&x| x) {
            return;
        }
        let m0 = usize::from(d.pos_skip);
        for q in 0..d.n {
            let (sts, ns) = self.stencils(d.p0, d.n, q);
            let o = &mut out[q * jn..(q + 1) * jn];
            for &(c, w) in &sts[..ns] {
                let (cm, cp) = (c.saturating_sub(1), (c + 1).min(d.n - 1));
                for m in m0..self.orders {
                    let f = &d.v[d.at(q, 0, m)..][..jn];
                    let (lo, hi) = (&b.lo[m * jn..][..jn], &b.hi[m * jn..][..jn]);
                    let g0 = &d.v[d.at(cm, 0, m)..][..jn];
                    let g1 = &d.v[d.at(c, 0, m)..][..jn];
                    let g2 = &d.v[d.at(cp, 0, m)..][..jn];
                    for j in 0..jn {
                        let e = (w[0] * g0[j] + w[1] * g1[j] + w[2] * g2[j]).abs();
                        o[j] &= skip[j] | (f[j] + e <= hi[j] && f[j] - e >= lo[j]);
                    }
                }
            }
        }
    }

    /// Calls `f(rows, w, j0, j1)` for every point and stencil of `d`, every
    /// checked order `m` with `on(m)` and every run `j0..j1` of `lanes`, with
    /// `S_k`, `S_(k+1)`, the bounds and the mask of those lanes: the traversal
    /// the searches of layer `k` share.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn for_rows(
        &self,
        d: &SegData,
        k: usize,
        mask: &[bool],
        lanes: &[bool],
        on: impl Fn(usize) -> bool,
        mut f: impl FnMut(&Rows, [f64; 3], usize, usize),
    ) {
        let jn = d.cols.len();
        let b = &d.bounds;
        let spans = spans(lanes);
        for q in 0..d.n {
            let (sts, ns) = self.stencils(d.p0, d.n, q);
            for &(c, w) in &sts[..ns] {
                let (cm, cp) = (c.saturating_sub(1), (c + 1).min(d.n - 1));
                let mrow = &mask[q * jn..(q + 1) * jn];
                for m in (0..self.orders).filter(|&m| on(m)) {
                    let sl = |qq: usize| &d.v[d.at(qq, k, m)..][..jn];
                    let sh = |qq: usize| &d.v[d.at(qq, k + 1, m)..][..jn];
                    let (aq, bq) = (sl(q), sh(q));
                    let (a0, a1, a2) = (sl(cm), sl(c), sl(cp));
                    let (b0, b1, b2) = (sh(cm), sh(c), sh(cp));
                    let (lo, hi) = (&b.lo[m * jn..][..jn], &b.hi[m * jn..][..jn]);
                    for &(j0, j1) in &spans {
                        let rows = Rows {
                            aq: &aq[j0..j1],
                            bq: &bq[j0..j1],
                            a: [&a0[j0..j1], &a1[j0..j1], &a2[j0..j1]],
                            b: [&b0[j0..j1], &b1[j0..j1], &b2[j0..j1]],
                            lo: &lo[j0..j1],
                            hi: &hi[j0..j1],
                            mask: &mrow[j0..j1],
                        };
                        f(&rows, w, j0, j1);
                    }
                }
            }
        }
    }

    /// Narrows `[xlo_j, xhi_j]` of every joint to the fractions `x` of layer
    /// `k` that meet the search bounds on the points where `mask[q * joints + j]`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn interval_lanes(
        &self,
        d: &SegData,
        k: usize,
        mask: &[bool],
        orders: &[bool; 3],
        lanes: &[bool],
        xlo: &mut [f64],
        xhi: &mut [f64],
    ) {
        let jn = d.cols.len();
        let xlo = &mut xlo[..jn];
        let xhi = &mut xhi[..jn];
        self.for_rows(
            d,
            k,
            mask,
            lanes,
            #[inline(always)]
            |m| orders[m],
            #[inline(always)]
            |rows, w, j0, j1| {
                narrow(rows, w, &mut xlo[j0..j1], &mut xhi[j0..j1]);
            },
        );
    }

    /// Per joint in `lanes`, whether the level `k + x[j]` meets the search
    /// bounds on the masked points (cheap: no divisions), into `ok`.
    #[inline(always)]
    pub(super) fn test_lanes(
        &self,
        d: &SegData,
        k: usize,
        x: &[f64],
        mask: &[bool],
        lanes: &[bool],
        ok: &mut [bool],
    ) {
        let jn = d.cols.len();
        let x = &x[..jn];
        let ok = &mut ok[..jn];
        ok.fill(true);
        let m0 = usize::from(d.pos_skip);
        self.for_rows(
            d,
            k,
            mask,
            lanes,
            #[inline(always)]
            |m| m >= m0,
            #[inline(always)]
            |rows, w, j0, j1| {
                test_row(rows, w, &x[j0..j1], &mut ok[j0..j1]);
            },
        );
    }

    /// Whether the position bounds can bind for joint `j` on the masked
    /// points at any level: theta and its overshoot term are convex
    /// combinations of those of `S_k` and `S_(k+1)`, so if every `S_c` keeps
    /// clear of the bounds, so does every level.
    #[inline(always)]
    pub(super) fn positions_bind(
        &self,
        d: &SegData,
        mask: &[bool],
        lanes: &[bool],
        out: &mut [bool],
    ) {
        let jn = d.cols.len();
        let l_n = self.model.n_layers();
        let b = &d.bounds;
        let out = &mut out[..jn];
        out.fill(false);
        if d.pos_skip {
            return;
        }
        let lanes: Vec<bool> = (0..jn).map(|j| lanes[j] && !d.pos_clear[j]).collect();
        let spans = spans(&lanes);
        if spans.is_empty() {
            return;
        }
        let (lo, hi) = (&b.lo[..jn], &b.hi[..jn]);
        for q in 0..d.n {
            let (sts, ns) = self.stencils(d.p0, d.n, q);
            for &(c, w) in &sts[..ns] {
                let (cm, cp) = (c.saturating_sub(1), (c + 1).min(d.n - 1));
                let mrow = &mask[q * jn..(q + 1) * jn];
                for cc in 0..=l_n {
                    let sv = |qq: usize| &d.v[d.at(qq, cc, 0)..][..jn];
                    let (f, a0, a1, a2) = (sv(q), sv(cm), sv(c), sv(cp));
                    for &(j0, j1) in &spans {
                        let r = j0..j1;
                        bind_row(
                            &f[r.clone()],
                            [&a0[r.clone()], &a1[r.clone()], &a2[r.clone()]],
                            w,
                            &lo[r.clone()],
                            &hi[r.clone()],
                            &mrow[r.clone()],
                            &mut out[r],
                        );
                    }
                }
            }
        }
    }
}
