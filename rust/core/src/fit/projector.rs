//! Exact zero-velocity constraints: the projector that keeps them through the solve.

use super::*;

/// Targets of the value constraints for a block of channels.
#[derive(Clone, Copy)]
pub(super) struct Targets<'a> {
    pub(super) values: &'a [f64],
    pub(super) channels: usize,
    pub(super) c0: usize,
    pub(super) cw: usize,
}

impl<'a> Targets<'a> {
    pub(super) fn all(s: &Samples<'_>, values: &'a [f64]) -> Self {
        Self {
            values,
            channels: s.channels,
            c0: 0,
            cw: s.channels,
        }
    }
}

/// How an orthonormal constraint row mixes the value constraints: (index, coefficient).
pub(super) type Mix = Vec<(usize, f64)>;

/// A constraint: (parameter, first column, row, value-constraint index, priority).
pub(super) type RawRow = (f64, usize, [f64; 4], Option<usize>, u8);

/// The equality constraints of one level (velocity rows of Eq. 11 at
/// `zero_velocity_at`, value rows at `pin_at`), prepared once and applied to
/// any block of channels: the exact equality-constrained least-squares
/// solution is the projection of `x = N^-1 b` onto `C x = d` in the metric of
/// `N`, through the Schur complement `S = C N^-1 C'`.
///
/// Rows closer than half a knot spacing are first replaced by an orthonormal
/// basis of their span (nearly coincident constraints would make `S`
/// ill-conditioned); `combine` records how each basis row mixes the value
/// constraints, to transform their targets the same way. `S` is formed as
/// `W' W` with `W = L^-1 C'` from the band factor `N = L L'`, whose columns
/// decay fast, so `S` and its factor keep the envelope of overlapping rows
/// and the work grows with the constraint count, not its cube.
pub(super) struct Projector {
    pub(super) rows: Vec<(usize, Vec<f64>)>,
    pub(super) combine: Vec<Mix>,
    /// Per row: 0 posture (or vanishing), 1 pinned zero velocity, 2 other.
    pub(super) priority: Vec<u8>,
    pub(super) chol: Cholesky,
    /// `C N^-1 C'` and `C C'`, factored.
    pub(super) factor: Envelope,
    pub(super) euclid: Envelope,
}

impl Projector {
    pub(super) fn new(
        grid: &Grid,
        chol: &Cholesky,
        s: &Samples,
        level: usize,
    ) -> Result<Option<Self>> {
        let vanish = if level > 0 { s.vanish_at } else { &[] };
        if s.zero_velocity_at.is_empty() && s.pin_at.is_empty() && vanish.is_empty() {
            return Ok(None);
        }
        // (parameter, first column, row, value-constraint index, priority).
        // Where the constraints outnumber the coefficients the later ones
        // give way: postures first, then the zero velocity of pinned keyposes.
        let mut raw: Vec<RawRow> = Vec::new();
        let n_pins = s.pin_at.len();
        for (k, &v) in s.pin_at.iter().enumerate() {
            let (i, t) = grid.locate("pin_at", k, v)?;
            if s.pin_level(k) <= level {
                raw.push((v, i, basis(t, 0), Some(k), 0));
            }
        }
        for (k, &v) in vanish.iter().enumerate() {
            let (i, t) = grid.locate("vanish_at", k, v)?;
            raw.push((v, i, basis(t, 0), None, 0));
        }
        // The pins by parameter: the zero velocity of one this level carries
        // or inherits targets the velocity row of the level's constraints.
        // One a finer layer carries gets no row here: that layer meets what
        // the coarser ones leave of its velocity, and a coarse layer asked
        // for the zero velocities of keyposes closer than it can carry can
        // only meet them with wild coefficients.
        let mut pins: Vec<(f64, usize)> = (0..n_pins).map(|k| (s.pin_at[k], k)).collect();
        pins.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (k, &v) in s.zero_velocity_at.iter().enumerate() {
            let (i, t) = grid.locate("zero_velocity_at", k, v)?;
            let pin = pins
                .binary_search_by(|p| p.0.total_cmp(&v))
                .ok()
                .map(|j| pins[j].1);
            if pin.is_some_and(|p| s.pin_level(p) > level) {
                continue;
            }
            raw.push((
                v,
                i,
                basis(t, 1).map(|b| b / grid.spacing),
                pin.map(|p| n_pins + p),
                if pin.is_some() { 1 } else { 2 },
            ));
        }
        raw.sort_by(|a, b| a.0.total_cmp(&b.0));
        // In order of position the factors stay banded. Which row of a
        // dependent set gives way matters only when that row is a posture or
        // a pinned keypose's zero velocity; then order by priority.
        let local = Self::build(grid, chol, &raw, false, false);
        if local.well_posed() && local.dropped_are(|p| p == 2) {
            return Ok(Some(local));
        }
        let ranked = Self::build(grid, chol, &raw, false, true);
        if ranked.well_posed() {
            return Ok(Some(ranked));
        }
        Ok(Some(Self::build(grid, chol, &raw, true, true)))
    }

    /// Whether the Euclidean factor is well conditioned and every row it
    /// dropped is implied by the others.
    pub(super) fn well_posed(&self) -> bool {
        self.euclid.min_pivot > WELL_POSED && self.dropped_are_implied()
    }

    /// Whether every dropped row has a priority for which `ok` holds.
    pub(super) fn dropped_are(&self, ok: impl Fn(u8) -> bool) -> bool {
        self.euclid
            .keep
            .iter()
            .zip(&self.priority)
            .all(|(&k, &p)| k || ok(p))
    }

    /// Rows closer than half a knot spacing can be nearly dependent (and
    /// make the Schur complement ill-conditioned), so they are
    /// orthonormalised together, in groups that stay local. Rows that still
    /// depend on each other through a chain of overlaps are only recognised
    /// reliably when every chain of overlapping rows is orthonormalised as
    /// one cluster (`chained`), which costs more.
    pub(super) fn build(
        grid: &Grid,
        chol: &Cholesky,
        raw: &[RawRow],
        chained: bool,
        ranked: bool,
    ) -> Self {
        // (priority, first column, row) and the value mix of each row.
        let mut basis_rows: Vec<(u8, usize, Vec<f64>, Mix)> = Vec::with_capacity(raw.len());
        let near = 0.5 * grid.spacing;
        let mut k = 0;
        while k < raw.len() {
            let mut stop = k + 1;
            let mut end = raw[k].1 + 4;
            while stop < raw.len()
                && if chained {
                    raw[stop].1 < end
                } else {
                    raw[stop].0 - raw[stop - 1].0 < near
                }
            {
                end = end.max(raw[stop].1 + 4);
                stop += 1;
            }
            let group = &raw[k..stop];
            let start = group.iter().map(|r| r.1).min().expect("non-empty");
            let width = group.iter().map(|r| r.1 + 4).max().expect("non-empty") - start;
            // (row, mix, original norm, priority), orthogonalised against the
            // basis as it grows (modified Gram-Schmidt).
            let mut left: Vec<(Vec<f64>, Mix, f64, u8)> = group
                .iter()
                .map(|&(_, i, b, pin, priority)| {
                    let mut v = vec![0.0; width];
                    v[i - start..i - start + 4].copy_from_slice(&b);
                    let norm0 = v.iter().map(|a| a * a).sum::<f64>().sqrt();
                    (
                        v,
                        pin.map(|j| vec![(j, 1.0)]).unwrap_or_default(),
                        norm0,
                        priority,
                    )
                })
                .collect();
            let mut basis: Vec<(Vec<f64>, Mix)> = Vec::new();
            // Highest priority first and, within it, the row with most left
            // (column pivoting): a near-duplicate comes last and is then
            // recognised as dependent rather than amplifying round-off.
            while let Some((pick, _)) = left
                .iter()
                .enumerate()
                .map(|(n, r)| (n, (r.3, -norm(&r.0) / r.2)))
                .min_by(|a, b| a.1 .0.cmp(&b.1 .0).then(a.1 .1.total_cmp(&b.1 .1)))
            {
                let (mut v, mut mix, norm0, priority) = left.swap_remove(pick);
                // Twice is enough (Kahan-Parlett) for orthogonality to round-off.
                for (q, qmix) in &basis {
                    orthogonalise(&mut v, &mut mix, q, qmix);
                }
                let nv = norm(&v);
                if nv > DEPENDENT_TOL * norm0 {
                    v.iter_mut().for_each(|a| *a /= nv);
                    mix.iter_mut().for_each(|e| e.1 /= nv);
                    for r in &mut left {
                        orthogonalise(&mut r.0, &mut r.1, &v, &mix);
                    }
                    basis_rows.push((priority, start, v.clone(), mix.clone()));
                    basis.push((v, mix));
                }
            }
            k = stop;
        }
        // Rows close together are now orthonormal; rows further apart are
        // well conditioned, and the Schur factor drops whichever of them depend
        // on rows before them: `ranked` puts them in order of priority.
        if ranked {
            basis_rows.sort_by_key(|r| (r.0, r.1));
        } else {
            basis_rows.sort_by_key(|r| (r.1, r.0));
        }
        let priority: Vec<u8> = basis_rows.iter().map(|r| r.0).collect();
        let (rows, combine): (Vec<_>, Vec<_>) = basis_rows
            .into_iter()
            .map(|(_, start, v, mix)| ((start, v), mix))
            .unzip();
        // S = W' W with W = L^-1 C' (N = L L'); each column of W is local.
        let w: Vec<Vec<f64>> = rows
            .iter()
            .map(|(start, row)| chol.forward_column(*start, row))
            .collect();
        let spans: Vec<(usize, usize)> = rows
            .iter()
            .zip(&w)
            .map(|((start, _), col)| (*start, start + col.len()))
            .collect();
        // Which rows depend on earlier ones is decided in the Euclidean
        // metric; N^-1 would scale it by the data density.
        let own: Vec<Vec<f64>> = rows.iter().map(|r| r.1.clone()).collect();
        let own_spans: Vec<(usize, usize)> =
            rows.iter().map(|(st, r)| (*st, st + r.len())).collect();
        let euclid = Envelope::schur(&own, &own_spans, PIVOT_TOL, None);
        let factor = Envelope::schur(&w, &spans, 0.0, Some(&euclid.keep));
        Self {
            rows,
            combine,
            priority,
            chol: chol.clone(),
            factor,
            euclid,
        }
    }

    /// Whether every row the Euclidean factor dropped lies in the span of
    /// the kept rows (to 1e-10, after one refinement), so that enforcing
    /// the kept rows enforces it too.
    pub(super) fn dropped_are_implied(&self) -> bool {
        let rows = &self.rows;
        let n = rows.iter().map(|(st, r)| st + r.len()).max().unwrap_or(0);
        let overlap = |a: &(usize, Vec<f64>), e: &[f64]| -> f64 {
            a.1.iter()
                .zip(&e[a.0..a.0 + a.1.len()])
                .map(|(x, y)| x * y)
                .sum()
        };
        let mut e = vec![0.0; n];
        let mut alpha = vec![0.0; rows.len()];
        self.euclid
            .keep
            .iter()
            .enumerate()
            .filter(|(_, &k)| !k)
            .all(|(d, _)| {
                e.fill(0.0);
                let (st, r) = &rows[d];
                e[*st..st + r.len()].copy_from_slice(r);
                let norm0 = norm(r);
                for _ in 0..2 {
                    for (a, row) in alpha.iter_mut().zip(rows) {
                        *a = overlap(row, &e);
                    }
                    self.euclid.solve_in_place(&mut alpha, 1);
                    for (&a, (st, row)) in alpha.iter().zip(rows) {
                        for (ev, &b) in e[*st..st + row.len()].iter_mut().zip(row) {
                            *ev -= a * b;
                        }
                    }
                }
                norm(&e) <= 1e-10 * norm0
            })
    }

    /// `C x - d` for the basis rows, `(p, width)`; `d` is zero without targets.
    pub(super) fn residual(
        &self,
        x: &[f64],
        width: usize,
        targets: Option<Targets>,
        g: &mut [f64],
    ) {
        apply_rows(&self.rows, x, width, g);
        if let Some(t) = targets {
            for (j, mix) in self.combine.iter().enumerate() {
                let gj = &mut g[j * width..j * width + t.cw];
                for &(raw, c) in mix {
                    let src = &t.values[raw * t.channels + t.c0..raw * t.channels + t.c0 + t.cw];
                    for (gv, &tv) in gj.iter_mut().zip(src) {
                        *gv -= c * tv;
                    }
                }
            }
        }
    }

    /// Enforces the constraints on `x` (`(n, width)`), exactly.
    pub(super) fn apply(&self, x: &mut [f64], width: usize, targets: Option<Targets>) {
        let p = self.rows.len();
        let mut g = vec![0.0; p * width];
        let mut step = pool::take(x.len());
        // A second pass removes most of what round-off left of C x - d.
        for pass in 0..2 {
            self.residual(x, width, targets, &mut g);
            self.factor.solve_in_place(&mut g, width);
            // x -= N^-1 C' g, through the band factor.
            if pass > 0 {
                step.fill(0.0);
            }
            for ((start, row), gj) in self.rows.iter().zip(g.chunks_exact(width)) {
                for (r, &b) in row.iter().enumerate() {
                    let sr = &mut step[(start + r) * width..(start + r + 1) * width];
                    for (sv, &gv) in sr.iter_mut().zip(gj) {
                        *sv += b * gv;
                    }
                }
            }
            self.chol.solve_in_place(&mut step, width);
            for (xv, &sv) in x.iter_mut().zip(&step) {
                *xv -= sv;
            }
        }
        pool::give(step);
        // What is left comes from an ill-conditioned N (sparse data); the
        // Euclidean projection onto C x = d removes it exactly and, being as
        // small as that residual, leaves the least-squares optimum intact.
        // Rows close together make C C' ill-conditioned: refine once.
        for _ in 0..2 {
            self.residual(x, width, targets, &mut g);
            self.euclid.solve_in_place(&mut g, width);
            for ((start, row), gj) in self.rows.iter().zip(g.chunks_exact(width)) {
                for (r, &b) in row.iter().enumerate() {
                    let xr = &mut x[(start + r) * width..(start + r + 1) * width];
                    for (xv, &gv) in xr.iter_mut().zip(gj) {
                        *xv -= b * gv;
                    }
                }
            }
        }
    }
}

pub(super) fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

/// Removes from `v` (and its value mix) its component along the unit row `q`.
pub(super) fn orthogonalise(v: &mut [f64], mix: &mut Mix, q: &[f64], qmix: &Mix) {
    let d: f64 = q.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
    for (vv, qq) in v.iter_mut().zip(q) {
        *vv -= d * qq;
    }
    for &(j, c) in qmix {
        match mix.iter_mut().find(|e| e.0 == j) {
            Some(e) => e.1 -= d * c,
            None => mix.push((j, -d * c)),
        }
    }
}

/// `out[j] = rows[j] . m` for row-major `m` of `width` columns.
pub(super) fn apply_rows(rows: &[(usize, Vec<f64>)], m: &[f64], width: usize, out: &mut [f64]) {
    for (j, (start, row)) in rows.iter().enumerate() {
        let o = &mut out[j * width..(j + 1) * width];
        o.fill(0.0);
        for (r, &b) in row.iter().enumerate() {
            let src = &m[(start + r) * width..(start + r + 1) * width];
            for (ov, &sv) in o.iter_mut().zip(src) {
                *ov += b * sv;
            }
        }
    }
}
