//! The result of a search: levels, statuses and the scaled output.

use super::*;

/// The result of [`scale`]: levels, weights, statuses and the continuous
/// output trajectory.
#[derive(Debug, Clone)]
pub struct Scaled {
    pub(super) model: Model,
    pub(super) baked: Baked,
    pub(super) levels: Vec<f64>,
    pub(super) status: Vec<Status>,
    pub(super) iterations: usize,
    pub(super) check_points: usize,
    pub(super) verification: Option<Verification>,
}

impl Scaled {
    /// The exact continuous-time extremes of the output over the segments'
    /// range (see `verify`), computed before [`scale`] returns; `None` only
    /// for a `fail_fast` run that stopped early.
    pub fn verification(&self) -> Option<&Verification> {
        self.verification.as_ref()
    }

    /// Verifies the output exactly over the segments' range under `limits`.
    pub fn verify(&self, limits: &Limits) -> Result<Verification> {
        self.verify_with(limits, true)
    }

    /// [`Scaled::verify`], with the maxima closed exactly or only bounded
    /// (see [`Options::exact_maxima`]).
    pub(super) fn verify_with(&self, limits: &Limits, exact_maxima: bool) -> Result<Verification> {
        limits.validate(self.model.joints)?;
        let b = &self.model.bounds;
        Ok(verify::verify(
            &self.model,
            &self.baked,
            limits,
            b[0],
            b[b.len() - 1],
            exact_maxima,
        ))
    }

    /// Takes the exact verification's verdict: a segment and joint is
    /// infeasible exactly where the output breaks a limit.
    pub(super) fn adopt(&mut self, v: Verification) {
        let jn = self.model.joints;
        self.status.iter_mut().for_each(|s| *s = Status::Ok);
        for &(s, j, viol) in &v.violations {
            self.status[s * jn + j] = Status::Infeasible(viol);
        }
        self.verification = Some(v);
    }

    pub fn n_segments(&self) -> usize {
        self.model.n_segments()
    }

    pub fn n_joints(&self) -> usize {
        self.model.joints
    }

    pub fn n_layers(&self) -> usize {
        self.model.n_layers()
    }

    /// Detail level `a` per segment and joint, `(segments, joints)`, in [0, L].
    pub fn levels(&self) -> &[f64] {
        &self.levels
    }

    /// Layer weights `w_k = clamp(a - k, 0, 1)`, `(segments, layers, joints)`.
    pub fn weights(&self) -> Vec<f64> {
        let (s_n, l_n, j_n) = (self.n_segments(), self.n_layers(), self.n_joints());
        let mut w = vec![0.0; s_n * l_n * j_n];
        for s in 0..s_n {
            for k in 0..l_n {
                for j in 0..j_n {
                    w[(s * l_n + k) * j_n + j] = weight(self.levels[s * j_n + j], k);
                }
            }
        }
        w
    }

    /// Status per segment and joint, `(segments, joints)`.
    pub fn status(&self) -> &[Status] {
        &self.status
    }

    /// Whether every segment and joint met the limits.
    pub fn feasible(&self) -> bool {
        self.status.iter().all(|s| matches!(s, Status::Ok))
    }

    /// Blend re-check sweeps made.
    pub fn iterations(&self) -> usize {
        self.iterations
    }

    /// Number of check points in output time.
    pub fn check_points(&self) -> usize {
        self.check_points
    }

    /// The time warp of the result.
    pub fn warp(&self) -> &TimeWarp {
        &self.model.warp
    }

    /// Output times [s] of the segment boundaries (beats `b_s`).
    pub fn boundary_times(&self) -> Vec<f64> {
        self.model
            .bounds
            .iter()
            .map(|&b| self.model.warp.inverse(b))
            .collect()
    }

    /// The `nu`-th derivative (0, 1, 2) with respect to output time of the
    /// final continuous trajectory (blends included) at each `tau` [s],
    /// written `(tau.len(), joints)` row-major into `out` ([rad], [rad/s],
    /// [rad/s^2]). Outside the boundaries the end segments' weights hold; `tau`
    /// must map inside every curve's domain.
    pub fn evaluate(&self, tau: &[f64], nu: u32, out: &mut [f64]) -> Result<()> {
        let jn = self.model.joints;
        check_len("out", out.len(), tau.len() * jn)?;
        if nu > 2 {
            return Err(invalid("nu", format!("must be 0, 1 or 2, got {nu}")));
        }
        check_finite("tau", tau)?;
        let nu = nu as usize;
        let chunks = split(tau.len());
        let write = |t: &[f64], first: usize, o: &mut [f64]| {
            self.each(
                t,
                first,
                nu + 1,
                #[inline(always)]
                |i, th| {
                    o[i * jn..(i + 1) * jn].copy_from_slice(&th[nu * jn..(nu + 1) * jn]);
                },
            )
        };
        if chunks >= tau.len() {
            // Short calls (the performer's) stay on the caller's thread.
            return write(tau, 0, out);
        }
        use rayon::prelude::*;
        tau.par_chunks(chunks)
            .zip(out.par_chunks_mut(chunks * jn))
            .enumerate()
            .try_for_each(|(c, (t, o))| write(t, c * chunks, o))
    }

    /// Derivatives `0..orders` (at most 3) of the output at each `tau` [s],
    /// written `(orders, tau.len(), joints)` row-major into `out`: one pass
    /// for all of them.
    pub fn evaluate_orders(&self, tau: &[f64], orders: usize, out: &mut [f64]) -> Result<()> {
        let jn = self.model.joints;
        if !(1..=3).contains(&orders) {
            return Err(invalid(
                "orders",
                format!("must be 1, 2 or 3, got {orders}"),
            ));
        }
        let n = tau.len();
        check_len("out", out.len(), orders * n * jn)?;
        check_finite("tau", tau)?;
        let mut planes: Vec<&mut [f64]> = out.chunks_mut(n * jn).collect();
        self.each(
            tau,
            0,
            orders,
            #[inline(always)]
            |i, th| {
                for (m, plane) in planes.iter_mut().enumerate() {
                    plane[i * jn..(i + 1) * jn].copy_from_slice(&th[m * jn..(m + 1) * jn]);
                }
            },
        )
    }

    /// The largest position excursion beyond `limits` [rad] (0 inside),
    /// max |v| / v_max and, when `limits` has accelerations, max |a| / a_max
    /// over the output times `tau` [s], without storing the trajectory.
    pub fn extremes(&self, tau: &[f64], limits: &Limits) -> Result<(f64, f64, Option<f64>)> {
        self.extremes_sampling(tau, limits, 1, &mut [])
    }

    /// [`Self::extremes`], also writing the positions at `tau[0]`,
    /// `tau[every]`, `tau[2 every]`, ... into `out` (`ceil(len / every)`
    /// rows of joints) when `out` is not empty: a dense check and the
    /// samples on the coarser grid inside it in one pass.
    pub fn extremes_sampling(
        &self,
        tau: &[f64],
        limits: &Limits,
        every: usize,
        out: &mut [f64],
    ) -> Result<(f64, f64, Option<f64>)> {
        let jn = self.model.joints;
        limits.validate(jn)?;
        check_finite("tau", tau)?;
        if every == 0 {
            return Err(invalid("every", "must be >= 1"));
        }
        let keep = !out.is_empty();
        if keep {
            check_len("out", out.len(), tau.len().div_ceil(every) * jn)?;
        }
        let orders = if limits.acceleration.is_some() { 3 } else { 2 };
        // Pieces start on a kept sample, so each writes rows of its own.
        let chunks = split(tau.len()).div_ceil(every) * every;
        let inv_v: Vec<f64> = limits.velocity[..jn].iter().map(|v| 1.0 / v).collect();
        let inv_a: Option<Vec<f64>> = limits
            .acceleration
            .map(|a| a[..jn].iter().map(|v| 1.0 / v).collect());
        let measure = |t: &[f64], first: usize, o: &mut [f64]| {
            // Per-joint maxima in lanes of their own, so that the updates
            // vectorise; folded at the end.
            let (mut ep, mut ev, mut ea) = (vec![0.0f64; jn], vec![0.0f64; jn], vec![0.0f64; jn]);
            let (lower, upper) = (&limits.lower[..jn], &limits.upper[..jn]);
            self.each(
                t,
                first,
                orders,
                #[inline(always)]
                |i, th| {
                    let (q, v) = (&th[..jn], &th[jn..2 * jn]);
                    if keep && i % every == 0 {
                        o[i / every * jn..(i / every + 1) * jn].copy_from_slice(q);
                    }
                    for j in 0..jn {
                        let x = (q[j] - upper[j]).max(lower[j] - q[j]);
                        ep[j] = if x > ep[j] { x } else { ep[j] };
                        let r = v[j].abs() * inv_v[j];
                        ev[j] = if r > ev[j] { r } else { ev[j] };
                    }
                    if let Some(ia) = &inv_a {
                        let a = &th[2 * jn..3 * jn];
                        for j in 0..jn {
                            let r = a[j].abs() * ia[j];
                            ea[j] = if r > ea[j] { r } else { ea[j] };
                        }
                    }
                },
            )
            .map(|()| {
                let top = |e: &[f64]| e.iter().fold(0.0f64, |a, &b| a.max(b));
                [top(&ep), top(&ev), top(&ea)]
            })
        };
        let rows = chunks / every * jn;
        let parts = if chunks >= tau.len() {
            vec![measure(tau, 0, out)?]
        } else if keep {
            use rayon::prelude::*;
            tau.par_chunks(chunks)
                .zip(out.par_chunks_mut(rows))
                .enumerate()
                .map(|(c, (t, o))| measure(t, c * chunks, o))
                .collect::<Result<Vec<[f64; 3]>>>()?
        } else {
            use rayon::prelude::*;
            tau.par_chunks(chunks)
                .enumerate()
                .map(|(c, t)| measure(t, c * chunks, &mut []))
                .collect::<Result<Vec<[f64; 3]>>>()?
        };
        let e = parts.iter().fold([0.0f64; 3], |a, b| {
            [a[0].max(b[0]), a[1].max(b[1]), a[2].max(b[2])]
        });
        Ok((e[0], e[1], limits.acceleration.map(|_| e[2])))
    }

    /// Calls `f(i, theta)` for each `tau[i]` with the first `orders`
    /// derivatives of the output, `(orders, joints)`; `first` is the index of
    /// `tau[0]` in the caller's array (for error messages).
    pub(super) fn each(
        &self,
        tau: &[f64],
        first: usize,
        orders: usize,
        f: impl FnMut(usize, &[f64]),
    ) -> Result<()> {
        crate::simd::dispatch(
            #[inline(always)]
            |_| self.each_impl(tau, first, orders, f),
        )
    }

    #[inline(always)]
    pub(super) fn each_impl(
        &self,
        tau: &[f64],
        first: usize,
        orders: usize,
        mut f: impl FnMut(usize, &[f64]),
    ) -> Result<()> {
        let m = &self.model;
        let jn = m.joints;
        let (lo, hi) = m.domain();
        let mut tmp = vec![0.0; orders * jn];
        let mut th = vec![0.0; orders * jn];
        let (mut piece, mut seg) = (0, 0);
        for (i, &t) in tau.iter().enumerate() {
            let [u, u1, u2, _] = m.warp.eval_near(t, &mut piece);
            if !(u >= lo && u <= hi) {
                return Err(invalid(
                    "tau",
                    format!(
                        "tau[{}] = {t} s maps to beat {u}, outside the motion [{lo}, {hi}]",
                        first + i
                    ),
                ));
            }
            let mix = m.mix_in(m.segment_near(u, &mut seg), u);
            self.baked
                .theta(m, mix, u, u1, u2, orders, &mut tmp, &mut th);
            f(i, &th);
        }
        Ok(())
    }
}
