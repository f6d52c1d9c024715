//! The closed-form search over segments (the first pass) and the direct checks.

use super::*;

impl Engine<'_> {
    /// For each joint with `want[j]`, the largest level `<= caps[j]` meeting
    /// the search bounds on its masked points (None: not even level 0).
    #[inline(always)]
    pub(super) fn search_joints(
        &self,
        d: &SegData,
        caps: &[f64],
        want: &[bool],
        mask: &[bool],
        out: &mut [Option<f64>],
        sc: &mut Scratch,
    ) {
        let jn = d.cols.len();
        let l_n = self.model.n_layers();
        let mut layer = vec![0usize; jn];
        let mut xcap = vec![0.0; jn];
        let mut pending = want.to_vec();
        let mut fresh = want.to_vec();
        let mut ok = vec![false; jn];
        let mut pos = vec![false; jn];
        let mut pos_known = false;
        for j in 0..jn {
            if want[j] {
                let cap = caps[j].clamp(0.0, l_n as f64);
                let k = (cap.floor() as usize).min(l_n - 1);
                layer[j] = k;
                xcap[j] = (cap - k as f64).min(1.0);
            }
        }
        while let Some(k) = (0..jn).filter(|&j| pending[j]).map(|j| layer[j]).max() {
            // Most joints meet the limits at their cap already.
            if (0..jn).any(|j| pending[j] && layer[j] == k && fresh[j]) {
                let lanes: Vec<bool> = (0..jn)
                    .map(|j| pending[j] && layer[j] == k && fresh[j])
                    .collect();
                self.test_lanes(d, k, &xcap, mask, &lanes, &mut ok);
                for j in 0..jn {
                    if pending[j] && layer[j] == k && fresh[j] {
                        fresh[j] = false;
                        if ok[j] {
                            out[j] = Some(k as f64 + xcap[j]);
                            pending[j] = false;
                        }
                    }
                }
                if !(0..jn).any(|j| pending[j] && layer[j] == k) {
                    continue;
                }
            }
            if !pos_known {
                // Only for the joints that missed their cap (the first time here).
                self.positions_bind(d, mask, &pending, &mut pos);
                pos_known = true;
            }
            let here_pos = (0..jn).any(|j| pending[j] && layer[j] == k && pos[j]);
            let orders = [here_pos, true, true];
            for j in 0..jn {
                let here = pending[j] && layer[j] == k;
                sc.xlo[j] = if here { 0.0 } else { f64::INFINITY };
                sc.xhi[j] = if here { xcap[j] } else { f64::NEG_INFINITY };
            }
            let (mut xlo, mut xhi) = (std::mem::take(&mut sc.xlo), std::mem::take(&mut sc.xhi));
            let lanes: Vec<bool> = (0..jn).map(|j| pending[j] && layer[j] == k).collect();
            self.interval_lanes(d, k, mask, &orders, &lanes, &mut xlo, &mut xhi);
            for j in 0..jn {
                if !(pending[j] && layer[j] == k) {
                    continue;
                }
                if xlo[j] <= xhi[j] {
                    out[j] = Some(k as f64 + xhi[j]);
                    pending[j] = false;
                } else if k == 0 {
                    out[j] = None;
                    pending[j] = false;
                } else {
                    layer[j] = k - 1;
                    xcap[j] = 1.0;
                }
            }
            sc.xlo = xlo;
            sc.xhi = xhi;
        }
    }

    #[inline(always)]
    pub(super) fn layer_of(&self, level: f64) -> (usize, f64) {
        let l_n = self.model.n_layers();
        let k = (level.floor().max(0.0) as usize).min(l_n - 1);
        (k, (level - k as f64).clamp(0.0, 1.0))
    }

    /// The worst violated check point of joint `j` at `level` over the points
    /// where `mask[q * joints + j]`; positions first, then velocities.
    pub(super) fn worst(
        &self,
        d: &SegData,
        j: usize,
        level: f64,
        bnd: &Bounds,
        mask: &[bool],
    ) -> Option<Violation> {
        let jn = d.cols.len();
        let (k, x) = self.layer_of(level);
        let mut best: Option<(usize, f64, usize, f64, f64)> = None;
        // Without positions held, none can reach the bounds (`pos_skip`).
        for m in usize::from(!d.has_pos)..self.orders {
            if !bnd.active(m) {
                continue;
            }
            let g = |q: usize| {
                let a = d.v[d.at(q, k, m) + j];
                a + x * (d.v[d.at(q, k + 1, m) + j] - a)
            };
            for q in 0..d.n {
                if !mask[q * jn + j] {
                    continue;
                }
                let f = g(q);
                let (sts, ns) = self.stencils(d.p0, d.n, q);
                let e = sts[..ns].iter().fold(0.0f64, |e, &(c, w)| {
                    let (cm, cp) = (c.saturating_sub(1), (c + 1).min(d.n - 1));
                    e.max((w[0] * g(cm) + w[1] * g(c) + w[2] * g(cp)).abs())
                });
                let up = f + e - bnd.hi[m];
                let down = bnd.lo[m] - (f - e);
                let (excess, limit) = if up >= down {
                    (up, bnd.hi[m])
                } else {
                    (down, bnd.lo[m])
                };
                if excess > 0.0 && best.is_none_or(|b| excess > b.1) {
                    best = Some((m, excess, q, f, limit));
                }
            }
            if best.is_some() {
                break;
            }
        }
        best.map(|(m, excess, q, f, limit)| {
            let p = d.p0 + q;
            let u = self.pts.u[p];
            Violation {
                kind: KINDS[m],
                time: self.pts.tau[p],
                beat: u,
                value: f,
                estimate: if limit == bnd.hi[m] {
                    limit + excess
                } else {
                    limit - excess
                },
                limit,
                in_blend: matches!(self.model.mix_at(u), Mix::Blend { .. }),
            }
        })
    }

    /// Pass 0 for the segments from `s0` on (as many as `levels` has rows):
    /// the largest constant level over each extended range. Points of other
    /// segments where the reference itself fails are left to those segments.
    pub(super) fn pass0(
        &self,
        s0: usize,
        levels: &mut [f64],
        status: &mut [Status],
        stop: &AtomicBool,
    ) {
        crate::simd::dispatch(
            #[inline(always)]
            |_| self.pass0_impl(s0, levels, status, stop),
        )
    }

    /// [`Self::build`] of the joints `cols` of segment `s` with the
    /// neighbours' levels blended in, then [`Self::search_joints`] with the
    /// mask, wishes and caps that `prepare` sets from the data (the blend
    /// iterations; lanes are positions in `cols`).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn rebuild_search(
        &self,
        s: usize,
        levels: &[f64],
        cols: &[usize],
        d: &mut SegData,
        sc: &mut Scratch,
        prepare: &mut WantFn,
        lanes: &mut Lanes,
    ) {
        crate::simd::dispatch(
            #[inline(always)]
            |_| self.build(s, Some(levels), cols, d, sc),
        );
        prepare(self, d, lanes);
        if !lanes.want.iter().any(|&x| x) {
            return;
        }
        let Lanes {
            mask,
            want,
            caps,
            found,
        } = lanes;
        crate::simd::dispatch(
            #[inline(always)]
            |_| self.search_joints(d, caps, want, mask, found, sc),
        )
    }

    #[inline(always)]
    /// With `fail_fast`, `stop` is raised at the first infeasible segment
    /// and joint, and every piece then stops.
    pub(super) fn pass0_impl(
        &self,
        s0: usize,
        levels: &mut [f64],
        status: &mut [Status],
        stop: &AtomicBool,
    ) {
        let jn = self.model.joints;
        let l_n = self.model.n_layers();
        let mut d = SegData::new();
        let mut sc = Scratch::new(self);
        let mut ok = Vec::new();
        let mut mask = Vec::new();
        let caps = vec![l_n as f64; jn];
        let mut want = vec![true; jn];
        let mut out = vec![None; jn];
        let cols: Vec<usize> = (0..jn).collect();
        let (mut calm, mut calm_ref) = (Vec::new(), Vec::new());
        for (r, (lv, st)) in levels.chunks_mut(jn).zip(status.chunks_mut(jn)).enumerate() {
            if self.fail_fast && stop.load(Ordering::Relaxed) {
                return;
            }
            let s = s0 + r;
            self.build(s, None, &cols, &mut d, &mut sc);
            // Joints whose reference or full motion keeps clear of the limits
            // on the whole range skip those point checks.
            self.quiet(&d, 0, &mut calm_ref);
            self.quiet(&d, l_n, &mut calm);
            for j in 0..jn {
                calm_ref[j] &= d.pos_clear[j];
                want[j] = !(calm[j] && d.pos_clear[j]);
                out[j] = (!want[j]).then_some(l_n as f64);
            }
            self.ref_ok(&d, &calm_ref, &mut ok);
            mask.clear();
            for q in 0..d.n {
                let own = self.pts.owner[d.p0 + q] as usize == s;
                mask.extend(ok[q * jn..(q + 1) * jn].iter().map(|&x| x || own));
            }
            self.search_joints(&d, &caps, &want, &mask, &mut out, &mut sc);
            for j in 0..jn {
                match out[j] {
                    Some(a) => lv[j] = a,
                    None => {
                        lv[j] = 0.0;
                        for q in 0..d.n {
                            let own = self.pts.owner[d.p0 + q] as usize == s;
                            for jj in 0..jn {
                                mask[q * jn + jj] = own;
                            }
                        }
                        let v =
                            self.worst(&d, j, 0.0, &self.search[j], &mask)
                                .unwrap_or(Violation {
                                    kind: LimitKind::Position,
                                    time: self.pts.tau[d.p0],
                                    beat: self.pts.u[d.p0],
                                    value: f64::NAN,
                                    estimate: f64::NAN,
                                    limit: f64::NAN,
                                    in_blend: false,
                                });
                        st[j] = Status::Infeasible(v);
                        stop.store(true, Ordering::Relaxed);
                    }
                }
            }
        }
    }

    /// Check point range of the blend zone around boundary `i`.
    pub(super) fn zone(&self, i: usize) -> (usize, usize) {
        let b = self.model.bounds[i];
        let half = 0.5 * self.model.blend;
        let p0 = self.pts.u.partition_point(|&x| x < b - half - U_SLACK);
        let p1 = self.pts.u.partition_point(|&x| x <= b + half + U_SLACK);
        (p0, p1)
    }

    /// The trajectory at `levels` on check points `p0..p1`, into
    /// `g[(q * orders + m) * joints + j]`.
    pub(super) fn direct(
        &self,
        baked: &Baked,
        p0: usize,
        p1: usize,
        sc: &mut Scratch,
        g: &mut Vec<f64>,
    ) {
        crate::simd::dispatch(
            #[inline(always)]
            |_| self.direct_impl(baked, p0, p1, sc, g),
        )
    }

    #[inline(always)]
    pub(super) fn direct_impl(
        &self,
        baked: &Baked,
        p0: usize,
        p1: usize,
        sc: &mut Scratch,
        g: &mut Vec<f64>,
    ) {
        let jn = self.model.joints;
        let w = self.orders * jn;
        g.clear();
        g.resize((p1 - p0) * w, 0.0);
        let mut seg = 0;
        for (p, out) in (p0..p1).zip(g.chunks_exact_mut(w)) {
            let u = self.pts.u[p];
            baked.theta(
                self.model,
                self.model.mix_in(self.model.segment_near(u, &mut seg), u),
                u,
                self.pts.d1[p],
                self.pts.d2[p],
                self.orders,
                &mut sc.vals,
                out,
            );
        }
    }

    /// Calls `found(p, j, m, value, bound, excess)` for every check point
    /// `p`, order `m` and joint `j` (not `skip(p, j)`) where `g` from
    /// [`Self::direct`] breaks `bounds`.
    pub(super) fn violations(
        &self,
        g: &[f64],
        p0: usize,
        p1: usize,
        bounds: &LaneBounds,
        skip: impl Fn(usize, usize) -> bool,
        found: impl FnMut(usize, usize, usize, f64, f64, f64),
    ) {
        crate::simd::dispatch(
            #[inline(always)]
            |_| self.violations_impl(g, p0, p1, bounds, skip, found),
        )
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn violations_impl(
        &self,
        g: &[f64],
        p0: usize,
        p1: usize,
        bounds: &LaneBounds,
        skip: impl Fn(usize, usize) -> bool,
        mut found: impl FnMut(usize, usize, usize, f64, f64, f64),
    ) {
        let jn = self.model.joints;
        let orders = self.orders;
        let n = p1 - p0;
        let mut e = vec![0.0f64; jn];
        for q in 0..n {
            let p = p0 + q;
            let (sts, ns) = self.stencils(p0, n, q);
            for m in 0..orders {
                let row = |qq: usize| &g[(qq * orders + m) * jn..][..jn];
                let f = row(q);
                let (lo, hi) = (&bounds.lo[m * jn..][..jn], &bounds.hi[m * jn..][..jn]);
                e.fill(0.0);
                for &(c, w) in &sts[..ns] {
                    let (cm, cp) = (c.saturating_sub(1), (c + 1).min(n - 1));
                    let (a0, a1, a2) = (row(cm), row(c), row(cp));
                    for j in 0..jn {
                        e[j] = e[j].max((w[0] * a0[j] + w[1] * a1[j] + w[2] * a2[j]).abs());
                    }
                }
                // Vectorised detection first: violations are rare.
                let mut any = false;
                for j in 0..jn {
                    any |= (f[j] + e[j] > hi[j]) | (f[j] - e[j] < lo[j]);
                }
                if !any {
                    continue;
                }
                for j in 0..jn {
                    let up = f[j] + e[j] - hi[j];
                    let down = lo[j] - (f[j] - e[j]);
                    if (up > 0.0 || down > 0.0) && !skip(p, j) {
                        let (excess, limit) = if up >= down {
                            (up, hi[j])
                        } else {
                            (down, lo[j])
                        };
                        found(p, j, m, f[j], limit, excess);
                    }
                }
            }
        }
    }
}
