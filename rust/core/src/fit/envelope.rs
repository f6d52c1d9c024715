//! An envelope (skyline) Cholesky factor for the constrained normal matrix.

/// Cholesky factor of the Schur complement `S = W' W`, stored by rows
/// from each row's first nonzero (its envelope, which the factor keeps):
/// constraints far apart do not interact, so the work grows with the
/// constraint count rather than its cube. Pivots of dependent rows
/// (redundant constraints) are dropped, which is exact for the consistent
/// systems the zero-velocity constraints give.
pub(super) struct Envelope {
    /// Row `i` holds columns `first[i]..=i` at `start[i]..start[i + 1]`.
    pub(super) l: Vec<f64>,
    pub(super) first: Vec<usize>,
    pub(super) start: Vec<usize>,
    pub(super) keep: Vec<bool>,
    /// Smallest kept pivot relative to its diagonal entry.
    pub(super) min_pivot: f64,
}

impl Envelope {
    /// Factors `W' W` for columns `w[i]` covering rows `spans[i]` of `W`
    /// (spans sorted by their start).
    /// Pivots below `tol` times their diagonal entry are dropped, and so
    /// are the rows `keep` rules out.
    pub(super) fn schur(
        w: &[Vec<f64>],
        spans: &[(usize, usize)],
        tol: f64,
        keep: Option<&[bool]>,
    ) -> Self {
        let p = w.len();
        let mut first = Vec::with_capacity(p);
        let mut start = vec![0];
        // Runs of ascending starts (one per priority), with their longest span.
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        for (i, sp) in spans.iter().enumerate() {
            match runs.last_mut() {
                Some(r) if spans[r.1 - 1].0 <= sp.0 => {
                    r.1 = i + 1;
                    r.2 = r.2.max(sp.1 - sp.0);
                }
                _ => runs.push((i, i + 1, sp.1 - sp.0)),
            }
        }
        let overlaps = |i: usize, j: usize| spans[j].0 < spans[i].1 && spans[i].0 < spans[j].1;
        for i in 0..p {
            let mut f = i;
            for &(a, b, len) in &runs {
                if a >= i {
                    break;
                }
                let from = a + spans[a..b].partition_point(|sp| sp.0 + len <= spans[i].0);
                if let Some(j) = (from..b.min(i))
                    .take_while(|&j| spans[j].0 < spans[i].1)
                    .find(|&j| overlaps(i, j))
                {
                    f = j;
                    break;
                }
            }
            first.push(f);
            start.push(start[i] + i - f + 1);
        }
        let mut l = vec![0.0; start[p]];
        for i in 0..p {
            for j in first[i]..=i {
                let (lo, hi) = (spans[i].0.max(spans[j].0), spans[i].1.min(spans[j].1));
                let mut d = 0.0;
                for r in lo..hi.max(lo) {
                    d += w[i][r - spans[i].0] * w[j][r - spans[j].0];
                }
                l[start[i] + j - first[i]] = d;
            }
        }
        let mut keep = keep.map_or_else(|| vec![true; p], <[bool]>::to_vec);
        let mut min_pivot = f64::INFINITY;
        for i in 0..p {
            let row = start[i];
            let diag0 = l[row + i - first[i]];
            for j in first[i]..i {
                let mut v = l[row + j - first[i]];
                if keep[j] {
                    for k in first[i].max(first[j])..j {
                        v -= l[row + k - first[i]] * l[start[j] + k - first[j]];
                    }
                    v /= l[start[j] + j - first[j]];
                } else {
                    v = 0.0;
                }
                l[row + j - first[i]] = v;
            }
            let mut d = diag0;
            for k in first[i]..i {
                d -= l[row + k - first[i]] * l[row + k - first[i]];
            }
            if !keep[i] || d.is_nan() || d <= f64::MIN_POSITIVE.max(tol * diag0) {
                keep[i] = false;
                l[row..start[i + 1]].fill(0.0);
            } else {
                min_pivot = min_pivot.min(d / diag0);
                l[row + i - first[i]] = d.sqrt();
            }
        }
        Self {
            l,
            first,
            start,
            keep,
            min_pivot,
        }
    }

    /// Solves `S x = b` in place for `b` of shape `(p, m)` row-major
    /// (dropped rows get zero).
    pub(super) fn solve_in_place(&self, b: &mut [f64], m: usize) {
        let p = self.first.len();
        let at = |i: usize, j: usize| self.l[self.start[i] + j - self.first[i]];
        for i in 0..p {
            let (head, tail) = b.split_at_mut(i * m);
            let bi = &mut tail[..m];
            if !self.keep[i] {
                bi.fill(0.0);
                continue;
            }
            for k in self.first[i]..i {
                let lik = at(i, k);
                if lik != 0.0 {
                    for (v, &bk) in bi.iter_mut().zip(&head[k * m..(k + 1) * m]) {
                        *v -= lik * bk;
                    }
                }
            }
            let inv = 1.0 / at(i, i);
            bi.iter_mut().for_each(|v| *v *= inv);
        }
        for i in (0..p).rev() {
            if !self.keep[i] {
                continue;
            }
            let (head, tail) = b.split_at_mut(i * m);
            let bi = &mut tail[..m];
            let inv = 1.0 / at(i, i);
            bi.iter_mut().for_each(|v| *v *= inv);
            for k in self.first[i]..i {
                let lik = at(i, k);
                if lik != 0.0 {
                    for (v, &x) in head[k * m..(k + 1) * m].iter_mut().zip(bi.iter()) {
                        *v -= lik * x;
                    }
                }
            }
        }
    }
}
