//! The hierarchical decomposition of Sec. II-A, layer by layer.

use super::*;

pub(super) fn hierarchy_on_worker(
    grid: &Grid,
    levels: usize,
    s: &Samples,
    residual: Option<&mut [f64]>,
) -> Result<Vec<Vec<f64>>> {
    if levels == 0 {
        return Err(invalid("levels", "must be >= 1"));
    }
    if levels > 24 {
        return Err(invalid("levels", format!("must be <= 24, got {levels}")));
    }
    let ch = s.channels;
    let m = s.u.len();
    if let Some(r) = &residual {
        check_len("residual", r.len(), m * ch)?;
    }
    let mut grids = vec![*grid];
    for k in 1..levels {
        let g = grids[k - 1].refined();
        grids.push(g);
    }
    let top = levels - 1;
    let at = Locator::new(grid, top as u32);
    let sites = sorted_sites(grid, s);
    // Samples that determine the finest level determine every coarser one
    // (its splines are among the finest level's), so one check usually does.
    let all_determined =
        schoenberg_whitney(&sites, (1u64 << top) as f64, grids[top].n_coefficients());
    // The finest level's normal matrix is assembled from the samples, the
    // coarser ones by exact restriction (a pass over the samples each cost
    // several times more). Levels the samples do not determine get the
    // smoothing prior, which leaves them ill-conditioned, as are some they
    // barely determine: there the normal matrix and the right-hand side are
    // assembled from the samples, as in the sequential definition, since the
    // round-off of restricted ones would be amplified. The matrices and the right-hand sides do not depend
    // on each other (the domain check is the normals'; the rhs pass clamps),
    // so they are built side by side.
    let (mats, rhss) = rayon::join(
        || -> Result<_> {
            let mut direct = Vec::with_capacity(levels);
            let mut factors = Vec::with_capacity(levels);
            let mut normals = vec![normal_matrix(Locator::new(grid, top as u32), s, true)
                .map_err(|i| domain_error(grid, "u", i, s.u[i]))?];
            for k in (0..top).rev() {
                let coarse = restrict_normal(normals.last().expect("finest"), grids[k].n_intervals);
                normals.push(coarse);
            }
            for ((k, g), nk) in grids.iter().enumerate().zip(normals.into_iter().rev()) {
                let determined = all_determined
                    || schoenberg_whitney(&sites, (1u64 << k) as f64, g.n_coefficients());
                let (mut factor, mut smoothed) = factor_level_flag(nk, determined)?;
                let mut ill = smoothed || factor.min_pivot() < ILL_CONDITIONED;
                if ill && k < top {
                    // Such a level amplifies round-off: it is solved as the
                    // sequential definition does, from its own assembled
                    // normal matrix (whose round-off the restricted one does
                    // not share).
                    let own = normal_matrix(Locator::new(grid, k as u32), s, true)
                        .map_err(|i| domain_error(grid, "u", i, s.u[i]))?;
                    (factor, smoothed) = factor_level_flag(own, determined)?;
                    ill = smoothed || factor.min_pivot() < ILL_CONDITIONED;
                }
                direct.push(ill);
                factors.push(factor);
            }
            // The levels' constraint factors are independent: a helper done
            // with the right-hand sides takes some of them.
            let projectors = {
                use rayon::prelude::*;
                grids
                    .par_iter()
                    .zip(factors.par_iter())
                    .enumerate()
                    .map(|(k, (g, f))| Projector::new(g, f, s, k))
                    .collect::<Result<Vec<_>>>()?
            };
            Ok((direct, factors, projectors))
        },
        || level_rhs(at, s, &grids),
    );
    let (direct, factors, projectors) = mats?;
    let level = Level {
        grids: &grids,
        factors: &factors,
        projectors: &projectors,
        direct: &direct,
        s,
    };
    // All channels in one block: splitting them over two threads (then
    // interleaving the blocks) was measured slower on the 2-core development
    // machine at 21,600 and at 216,000 samples.
    // `total`, the sum of all layers on the finest grid, gives the residual.
    // It may run beside the layers' differences, hence in pieces: the thread
    // computing those takes its share when done.
    let residual_of = |total: &[f64]| -> Result<()> {
        s.check_fitted(s.y, total)?;
        if let Some(r) = residual {
            // Slack of the coarsest grid, which every parameter was checked against.
            let slack = DOMAIN_SLACK * (1u64 << top) as f64;
            eval_par(
                &grids[top],
                0,
                total,
                ch,
                s.u,
                Mode::SubFrom(s.y),
                slack,
                r,
                4,
            )
            .map_err(|_| invalid("u", "outside the domain"))?;
        }
        Ok(())
    };
    level.solve(rhss, residual_of)
}

/// `P_k = B_k' W y` of every level, finest first: one pass over the samples
/// on the finest grid, then exact restriction (the spline spaces are nested).
pub(super) fn level_rhs(at: Locator, s: &Samples, grids: &[Grid]) -> Vec<Vec<f64>> {
    let width = s.channels;
    let top = grids.len() - 1;
    let rows = |k: usize| grids[k].n_coefficients() * width;
    let mut p = pool::take(rows(top));
    accumulate_rhs(at, s.u, s.y, s.weights, width, 0, width, width, &mut p);
    let mut rhss = vec![p];
    for k in (0..top).rev() {
        let mut coarse = pool::take_any(rows(k));
        restrict_rhs(
            rhss.last().expect("finest level"),
            grids[k].n_intervals,
            width,
            &mut coarse,
        );
        rhss.push(coarse);
    }
    rhss
}

/// What the levels of a hierarchy fit share.
pub(super) struct Level<'a> {
    pub(super) grids: &'a [Grid],
    pub(super) factors: &'a [Cholesky],
    /// Equality constraints per level.
    pub(super) projectors: &'a [Option<Projector>],
    /// Levels whose right-hand side comes from the samples directly.
    pub(super) direct: &'a [bool],
    pub(super) s: &'a Samples<'a>,
}

impl Level<'_> {
    /// Layers from their [`level_rhs`] (finest first), after which `tail` is
    /// called with the refined sum of all layers on the finest grid.
    pub(super) fn solve(
        &self,
        mut rhss: Vec<Vec<f64>>,
        tail: impl FnOnce(&[f64]) -> Result<()> + Send,
    ) -> Result<Vec<Vec<f64>>> {
        rhss.reverse();
        self.fit_determined(&mut rhss);
        let (layers, total) = if self.s.constrained() || self.direct.iter().any(|&d| d) {
            let (layers, total) = self.combine(rhss)?;
            // Every layer is refined into `total`, so it is finite iff they all are.
            tail(&total)?;
            (layers, total)
        } else {
            let total = rhss.pop().expect("levels >= 1");
            let (layers, done) = rayon::join(|| self.differences(rhss, &total), || tail(&total));
            done?;
            (layers?, total)
        };
        pool::give(total);
        Ok(layers)
    }

    /// `x_k = N_k^-1 P_k`, the fit of the data on grid `k`, in place of `P_k`
    /// for every level the samples determine. The levels do not depend on
    /// each other, and the finest is about half the work.
    pub(super) fn fit_determined(&self, xs: &mut [Vec<f64>]) {
        let width = self.s.channels;
        let solve = |k: usize, x: &mut Vec<f64>| {
            if !self.direct[k] {
                self.factors[k].solve_in_place(x, width);
            }
        };
        let (finest, coarser) = xs.split_last_mut().expect("levels >= 1");
        let top = coarser.len();
        rayon::join(
            || solve(top, finest),
            || {
                for (k, x) in coarser.iter_mut().enumerate() {
                    solve(k, x);
                }
            },
        );
    }

    /// Unconstrained layers from the fits `x_k` when the samples determine
    /// every level: the fit of the coarser layers' residual is `x_k` minus
    /// those layers (nested spaces), so layer `k` is `x_k` minus `x_(k-1)`
    /// refined, and `x_top` is the sum of all layers.
    pub(super) fn differences(
        &self,
        mut xs: Vec<Vec<f64>>,
        total: &[f64],
    ) -> Result<Vec<Vec<f64>>> {
        let width = self.s.channels;
        let mut finest = pool::take_any(total.len());
        // Differences of finite fits can still overflow, so each is checked
        // as it is written.
        let mut finite = match xs.last() {
            Some(below) => refine_op(
                &self.grids[xs.len() - 1],
                below,
                width,
                Refined::SubFrom(total),
                &mut finest,
            ),
            None => {
                finest.copy_from_slice(total);
                true
            }
        };
        for k in (1..xs.len()).rev() {
            let (coarse, fine) = xs.split_at_mut(k);
            let grid = &self.grids[k - 1];
            finite &= refine_op(
                grid,
                &coarse[k - 1],
                width,
                Refined::SubInPlace,
                &mut fine[0],
            );
        }
        let coarsest = xs.first().unwrap_or(&finest);
        self.s
            .check_finite_fit(self.s.y, || finite && first_non_finite(coarsest).is_none())?;
        xs.push(finest);
        Ok(xs)
    }

    /// Layers and their refined sum in order, coarsest first, when some
    /// level is constrained or not determined by the samples: the layers
    /// depend on the ones before them. `xs` holds `x_k` of the determined
    /// levels ([`Level::fit_determined`]) and `P_k` of the others.
    pub(super) fn combine(&self, xs: Vec<Vec<f64>>) -> Result<(Vec<Vec<f64>>, Vec<f64>)> {
        let s = self.s;
        let (c0, cw, width) = (0, s.channels, s.channels);
        let levels = self.grids.len();
        let top = levels - 1;
        let rows = |k: usize| self.grids[k].n_coefficients() * width;
        let mut layers = Vec::with_capacity(levels);
        let mut total = pool::take_any(rows(top));
        let mut spare = pool::take_any(rows(top));
        for (k, mut x) in xs.into_iter().enumerate() {
            let len = rows(k);
            if k > 0 {
                refine_into(&self.grids[k - 1], &total, width, &mut spare);
                std::mem::swap(&mut total, &mut spare);
            }
            // The layer carrying a pin meets what the coarser ones leave of
            // its posture and velocity there; the finer layers vanish there.
            let values = if s.pin_at.is_empty() {
                Vec::new()
            } else {
                s.level_targets(&self.grids[k], k, &total[..len])?
            };
            let targets = (!values.is_empty()).then_some(Targets {
                values: &values,
                channels: s.channels,
                c0,
                cw,
            });
            let projector = self.projectors[k].as_ref();
            if self.direct[k] {
                // Smoothed level: the prior makes the fit of the residual
                // differ from fit-minus-coarser, so solve for the layer.
                x.fill(0.0);
                residual_rhs(
                    Locator::new(&self.grids[0], k as u32),
                    s,
                    &self.grids[..k],
                    &layers,
                    c0,
                    cw,
                    width,
                    &mut x,
                )?;
                self.factors[k].solve_in_place(&mut x, width);
                if let Some(pj) = projector {
                    pj.apply(&mut x, width, targets);
                }
                if k == 0 {
                    total[..len].copy_from_slice(&x);
                } else {
                    add_into(&mut total[..len], &x);
                }
            } else {
                // Nested spaces: the fit of the residual is x_k - F_k (before
                // the constraints, which act on the layer alone).
                if k == 0 {
                    total[..len].fill(0.0);
                }
                layer_from_fit(&mut x, &mut total[..len], projector.is_none());
                if let Some(pj) = projector {
                    pj.apply(&mut x, width, targets);
                    add_into(&mut total[..len], &x);
                }
            }
            layers.push(x);
        }
        pool::give(spare);
        Ok((layers, total))
    }
}

/// `x - f` into `x` (the layer), and `x` into `f` when `take` (the new sum).
pub(super) fn layer_from_fit(x: &mut [f64], f: &mut [f64], take: bool) {
    crate::simd::dispatch(
        #[inline(always)]
        |_| layer_from_fit_impl(x, f, take),
    )
}

#[inline(always)]
fn layer_from_fit_impl(x: &mut [f64], f: &mut [f64], take: bool) {
    if take {
        for (xv, fv) in x.iter_mut().zip(f.iter_mut()) {
            let fit = *xv;
            *xv = fit - *fv;
            *fv = fit;
        }
    } else {
        for (xv, &fv) in x.iter_mut().zip(f.iter()) {
            *xv -= fv;
        }
    }
}

pub(super) fn add_into(a: &mut [f64], b: &[f64]) {
    crate::simd::dispatch(
        #[inline(always)]
        |_| add_into_impl(a, b),
    )
}

#[inline(always)]
fn add_into_impl(a: &mut [f64], b: &[f64]) {
    for (x, &y) in a.iter_mut().zip(b) {
        *x += y;
    }
}
