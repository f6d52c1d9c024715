//! The blend sweeps after the first pass, and the final check at every
//! check point when they did not settle (see the module documentation).

use super::*;

/// Re-checks blend zones whose levels differ on the final trajectory until
/// none is violated (or `max_iterations` runs out): the larger level owns a
/// violation and is searched again with its neighbours fixed. Returns the
/// sweeps run and whether they settled (every zone and range passed its
/// last check).
pub(super) fn blend_sweeps(
    eng: &Engine,
    levels: &mut [f64],
    status: &[Status],
    baked: &mut Baked,
    options: &Options,
) -> (usize, bool) {
    let (model, fine, pts) = (eng.model, eng.fine, eng.pts);
    let joints = model.joints;
    let s_n = model.n_segments();
    let mut d = SegData::new();
    let mut lanes = Lanes {
        mask: Vec::new(),
        want: Vec::new(),
        caps: Vec::new(),
        found: Vec::new(),
    };
    let mut sc = Scratch::new(eng);
    let infeasible =
        |st: &[Status], s: usize, j: usize| matches!(st[s * joints + j], Status::Infeasible(_));
    let mut dirty: Vec<bool> = (0..=s_n)
        .map(|i| {
            i > 0
                && i < s_n
                && (0..joints).any(|j| levels[(i - 1) * joints + j] != levels[i * joints + j])
        })
        .collect();
    // (segment, joint) whose level was set without a search of its whole range.
    let mut unverified = vec![false; s_n * joints];
    let mut todo = vec![false; s_n * joints];
    let mut g = Vec::new();
    let mut iterations = 0;
    let mut converged = false;
    let mut stuck = false;
    while iterations < options.max_iterations {
        if !dirty.iter().any(|&x| x) && !unverified.iter().any(|&x| x) {
            converged = true;
            break;
        }
        iterations += 1;
        todo.copy_from_slice(&unverified);
        let zones: Vec<usize> = (1..s_n).filter(|&i| dirty[i]).collect();
        zones.iter().for_each(|&i| dirty[i] = false);
        let marks = violation_owners(eng, baked, levels, status, &zones, &mut sc, &mut g);
        marks.into_iter().for_each(|k| todo[k] = true);
        for s in 0..s_n {
            if !(0..joints).any(|j| todo[s * joints + j] && !infeasible(status, s, j)) {
                continue;
            }
            let cols: Vec<usize> = (0..joints)
                .filter(|&j| todo[s * joints + j] && !infeasible(status, s, j))
                .collect();
            let lv = &levels;
            let st = &status;
            let mut prepare = |e: &Engine, d: &SegData, ln: &mut Lanes| {
                let w = cols.len();
                ln.mask.clear();
                for q in 0..d.n {
                    let own = pts.owner[d.p0 + q] as usize;
                    for &j in &cols {
                        let a = lv[s * joints + j];
                        let responsible = match d.side[q] {
                            0 => true,
                            1 => s == 0 || lv[(s - 1) * joints + j] <= a,
                            2 => s + 1 == s_n || lv[(s + 1) * joints + j] <= a,
                            _ => false,
                        };
                        ln.mask.push(responsible && !infeasible(st, own, j));
                    }
                }
                ln.want.clear();
                ln.caps.clear();
                ln.found.clear();
                ln.found.resize(w, None);
                for (l, &j) in cols.iter().enumerate() {
                    let a = lv[s * joints + j];
                    let bad = e.worst(d, l, a, &e.detect[j], &ln.mask).is_some();
                    ln.want.push(bad);
                    ln.caps.push(a);
                }
            };
            eng.rebuild_search(s, lv, &cols, &mut d, &mut sc, &mut prepare, &mut lanes);
            for &j in &cols {
                unverified[s * joints + j] = false;
            }
            if !lanes.want.iter().any(|&x| x) {
                continue;
            }
            let (changed, none_lower) =
                lower_levels(s, s_n, joints, &cols, &lanes, levels, &mut unverified);
            stuck |= none_lower;
            if changed {
                baked.bake(model, fine, levels, s);
                if s > 0 {
                    dirty[s] = true;
                }
                if s + 1 < s_n {
                    dirty[s + 1] = true;
                }
            }
        }
    }

    (iterations, converged && !stuck)
}

/// Verifies the final trajectory at every check point against the
/// untightened limits; what fails becomes infeasible with its worst point.
pub(super) fn final_check(eng: &Engine, baked: &Baked, status: &mut [Status]) {
    let (model, pts) = (eng.model, eng.pts);
    let joints = model.joints;
    let s_n = model.n_segments();
    let infeasible =
        |st: &[Status], s: usize, j: usize| matches!(st[s * joints + j], Status::Infeasible(_));
    let mut sc = Scratch::new(eng);
    let mut g = Vec::new();
    let mut worst_found: Vec<Option<(Violation, f64)>> = vec![None; s_n * joints];
    let n = pts.tau.len();
    let step = 4096;
    let mut p0 = 0;
    while p0 < n {
        let p1 = (p0 + step).min(n);
        eng.direct(baked, p0, p1, &mut sc, &mut g);
        eng.violations(
            &g,
            p0,
            p1,
            &eng.raw_lanes,
            #[inline(always)]
            |p, j| infeasible(status, pts.owner[p] as usize, j),
            |p, j, m, value, limit, excess| {
                let s = pts.owner[p] as usize;
                let v = Violation {
                    kind: KINDS[m],
                    time: pts.tau[p],
                    beat: pts.u[p],
                    value,
                    estimate: if limit == eng.raw_lanes.hi[m * joints + j] {
                        limit + excess
                    } else {
                        limit - excess
                    },
                    limit,
                    in_blend: matches!(model.mix_at(pts.u[p]), Mix::Blend { .. }),
                };
                worst_found[s * joints + j] = match worst_found[s * joints + j] {
                    Some((w, e)) if (w.kind as usize, -e) <= (m, -excess) => Some((w, e)),
                    _ => Some((v, excess)),
                };
            },
        );
        p0 = p1;
    }
    for (st, w) in status.iter_mut().zip(&worst_found) {
        if let (Status::Ok, Some((v, _))) = (*st, w) {
            *st = Status::Infeasible(*v);
        }
    }
}

/// The (segment, joint) pairs, as `segment * joints + joint`, that own a
/// violation in blend zones `zones` on the baked trajectory.
fn violation_owners(
    eng: &Engine,
    baked: &Baked,
    levels: &[f64],
    status: &[Status],
    zones: &[usize],
    sc: &mut Scratch,
    g: &mut Vec<f64>,
) -> Vec<usize> {
    let (joints, pts) = (eng.model.joints, eng.pts);
    let infeasible =
        |st: &[Status], s: usize, j: usize| matches!(st[s * joints + j], Status::Infeasible(_));
    // The zones only read the levels, so they are checked in parallel
    // (the first sweep checks nearly all of them); each marks the
    // (segment, joint) pairs that own a violation.
    let check = |i: usize, sc: &mut Scratch, g: &mut Vec<f64>, marks: &mut Vec<usize>| {
        let (p0, p1) = eng.zone(i);
        eng.direct(baked, p0, p1, sc, g);
        eng.violations(
            g,
            p0,
            p1,
            &eng.detect_lanes,
            #[inline(always)]
            |p, j| infeasible(status, pts.owner[p] as usize, j),
            #[inline(always)]
            |p, j, _, _, _, _| {
                let (la, lb) = (levels[(i - 1) * joints + j], levels[i * joints + j]);
                let h = if la > lb {
                    i - 1
                } else if lb > la {
                    i
                } else {
                    pts.owner[p] as usize
                };
                marks.push(h * joints + j);
            },
        );
    };
    if zones.len() >= 32 {
        use rayon::prelude::*;
        zones
            .par_iter()
            .map_init(
                || (Scratch::new(eng), Vec::new()),
                |(sc, g), &i| {
                    let mut m = Vec::new();
                    check(i, sc, g, &mut m);
                    m
                },
            )
            .flatten_iter()
            .collect()
    } else {
        let mut m = Vec::new();
        for &i in zones {
            check(i, sc, g, &mut m);
        }
        m
    }
}

/// Lowers the level of each joint of segment `s` in `cols` that the search
/// wanted: to what it found, else to the lowest neighbour's level (which
/// removes the blend) or the reference. Returns whether any level changed,
/// and whether one had nothing left to lower (the final check reports it).
fn lower_levels(
    s: usize,
    s_n: usize,
    joints: usize,
    cols: &[usize],
    lanes: &Lanes,
    levels: &mut [f64],
    unverified: &mut [bool],
) -> (bool, bool) {
    let mut stuck = false;
    let mut changed = false;
    for (l, &j) in cols.iter().enumerate() {
        if !lanes.want[l] {
            continue;
        }
        let a = levels[s * joints + j];
        let next = match lanes.found[l] {
            Some(x) => x,
            None => {
                // Equal levels remove the blend; check that next round.
                let left = (s > 0).then(|| levels[(s - 1) * joints + j]);
                let right = (s + 1 < s_n).then(|| levels[(s + 1) * joints + j]);
                let mut lower = [left, right]
                    .into_iter()
                    .flatten()
                    .filter(|&x| x <= a)
                    .fold(a, f64::min);
                if lower >= a {
                    // Already at the lowest neighbour: fall back to the
                    // reference, which pass 0 found feasible here, and
                    // leave the zones to the (now larger) neighbours.
                    lower = 0.0;
                }
                unverified[s * joints + j] = lower < a;
                // Nothing left to lower: the final check reports it.
                stuck |= lower >= a;
                lower
            }
        };
        if next < a {
            levels[s * joints + j] = next;
            changed = true;
        }
    }
    (changed, stuck)
}
