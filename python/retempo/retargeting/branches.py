"""Continuity in time: the Euler branch a Viterbi pass picks, and the DLS
tracker that replaces jumps faster than the human arm moves."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .._validate import FloatArray

if TYPE_CHECKING:
    pass

from .kinematics import FD_STEP, angle

# An arm joint may move at most this many times the human arm's local segment
# angular speed (or at its velocity limit, when that is higher) [-]; faster
# per-frame steps (branch changes at singularities or limits) become transitions.
SPEED_FACTOR = 1.0


# [s] Window of the running maximum of the human speed used for that bound.
_SPEED_WINDOW = 0.2


# [s] Longest task-space tracking after the last jump of a run while the tracked
# solution is no worse than the per-frame one, before heading back to the latter.
_TRACK_HORIZON = 2.0


_TRACK_DAMPING = 1e-2  # DLS damping while tracking: bounds the steps near singularities


_REJOIN_TOL_DEG = 2.0


TRACK_PASSES = 6


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end) of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(
        zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True)
    )


def human_speed(u: FloatArray, f: FloatArray, fps: float) -> FloatArray:
    """(N - 1,) per step: the faster of the two segment angular speeds of the
    directions ``u``, ``f`` (N, 3), as a running maximum over :data:`_SPEED_WINDOW` [rad/s]."""
    from scipy.ndimage import maximum_filter1d

    speed = np.maximum(angle(u[1:], u[:-1]), angle(f[1:], f[:-1])) * fps
    width = max(1, int(round(_SPEED_WINDOW * fps)) | 1)
    return maximum_filter1d(speed, width, mode="nearest")


def track_jumps(
    q: FloatArray,
    cols: Sequence[int],
    residual_at: Any,
    lower: FloatArray,
    upper: FloatArray,
    fps: float,
    cap: FloatArray,
    iterations: int,
    tracked: NDArray[np.bool_],
) -> tuple[FloatArray, bool]:
    """Replaces the per-frame solution around steps faster than ``cap``
    ((frames - 1, len(cols)) [rad/s], per step into the next frame and joint:
    singular arm directions, branch changes forced by the limits) by damped
    least squares warm-started from the previous frame, with steps bounded by
    ``cap``, until it rejoins the per-frame solution. When its error gets
    worse than the per-frame solution's (or :data:`_TRACK_HORIZON` s after the
    jump), it heads for the per-frame solution in joint space instead (a
    transition at bounded speed instead of a jump).
    Runs are processed in parallel, frame by frame. Returns the new angles and
    whether there was no jump."""
    n = q.shape[0]
    if n < 2:
        return q, True
    cols = list(cols)
    limit = cap / fps  # [rad/frame] per step (into frame k + 1) and joint
    # A little slack: the tracker itself moves at exactly the bound.
    step = (np.abs(np.diff(q[:, cols], axis=0)) / limit).max(axis=1)
    jump = np.concatenate([[False], step > 1.01])
    if not jump.any():
        return q, True
    # Start a few frames early so the tracker is already moving when the jump comes.
    lead = max(1, int(round(0.02 * fps)))
    mask = jump.copy()
    for k in range(1, lead + 1):
        mask[:-k] |= jump[k:]
    mask[0] = False
    horizon = int(round(_TRACK_HORIZON * fps))
    runs = _runs(mask)
    merged = [runs[0]]
    for a, b in runs[1:]:
        if a - merged[-1][1] <= horizon:  # close jumps: one tracking run
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    starts = np.array([a for a, _ in merged])
    ends = np.array([b for _, b in merged])
    stop = np.append(starts[1:], n)
    out = q.copy()
    current = q[starts - 1][:, cols].copy()
    active = np.ones(len(merged), dtype=bool)
    returning = np.zeros(len(merged), dtype=bool)
    lo, hi = lower[cols], upper[cols]
    tol = math.radians(_REJOIN_TOL_DEG)
    for k in range(int((stop - starts).max())):
        frames = starts + k
        active &= frames < stop
        if not active.any():
            break
        idx = np.flatnonzero(active)
        f = frames[idx]
        qq = q[f].copy()
        qq[:, cols] = current[idx]
        # Once the tracked solution is worse than the per-frame one (e.g. held at a
        # limit the other branch avoids), head for the per-frame one in joint space.
        late = returning[idx] | (f >= ends[idx] + horizon)
        task = np.flatnonzero(~late)
        if task.size:
            res = residual_at(f[task])
            qt = qq[task]
            for _ in range(iterations):
                r0 = res(qt)
                jac = np.empty(r0.shape + (len(cols),))
                for c_i, c in enumerate(cols):
                    qp = qt.copy()
                    qp[:, c] += FD_STEP
                    jac[..., c_i] = (res(qp) - r0) / FD_STEP
                jt = np.swapaxes(jac, 1, 2)
                lhs = jt @ jac + _TRACK_DAMPING * np.eye(len(cols))
                dq = np.linalg.solve(lhs, -(jt @ r0[..., None]))[..., 0]
                qt[:, cols] = np.clip(qt[:, cols] + dq, lo, hi)
            qq[task] = qt
            worse = np.linalg.norm(res(qt), axis=1) > np.linalg.norm(res(q[f[task]]), axis=1) + 0.05
            returning[idx[task[worse]]] = True
        if late.any():
            qq[np.ix_(np.flatnonzero(late), np.asarray(cols))] = q[f[late]][:, cols]
        # Bounded steps: the tracker moves at most at the speed bound.
        move = qq[:, cols] - current[idx]
        big = (np.abs(move) / limit[f - 1]).max(axis=1, keepdims=True)
        scale = np.minimum(1.0, 1.0 / np.maximum(big, 1e-12))
        qq[:, cols] = current[idx] + move * scale
        rejoined = (f >= ends[idx]) & (np.abs(qq[:, cols] - q[f][:, cols]).max(axis=1) < tol)
        keep = ~rejoined
        out[np.ix_(f[keep], np.asarray(cols))] = qq[keep][:, cols]
        tracked[f[keep]] = True
        current[idx] = qq[:, cols]
        active[idx[rejoined]] = False
    return out, False


def wrap(a: FloatArray) -> FloatArray:
    """Angles wrapped into [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def euler_candidates(rot: FloatArray, seq: str, signs: FloatArray) -> FloatArray:
    """(2, N, 3) joint angles [rad] of both Tait-Bryan solutions of the rotations ``rot``."""
    with warnings.catch_warnings():
        # At gimbal lock scipy picks one split; the callers re-solve those frames.
        warnings.simplefilter("ignore", UserWarning)
        ang = Rotation.from_matrix(rot).as_euler(seq) * signs
    return np.stack([ang, _alternative_euler(ang, signs)])


def continuous_branch(cand: FloatArray, lo: FloatArray, hi: FloatArray, fps: float) -> FloatArray:
    """(N, 3) joint angles [rad] choosing, per frame, one of the candidate solutions
    (2, N, 3) and, per joint with a range under 2π, the representative modulo 2π
    just inside or beyond either limit, so that the path is continuous and inside
    the limits: a Viterbi pass minimising the summed joint steps [rad] plus the
    limit violation [rad] weighted by 30 / fps (a violation lasting ~1 s
    outweighs a jump). Joints with a range of 2π or more are unwrapped."""
    two_pi = 2.0 * math.pi
    n = cand.shape[1]
    bounded = (hi - lo) < two_pi
    # Per joint: smallest representative >= lo and largest <= hi (the same when in range).
    up = cand + two_pi * np.ceil((lo - cand) / two_pi)
    down = cand + two_pi * np.floor((hi - cand) / two_pi)
    up = np.where(bounded, up, cand)
    down = np.where(bounded, down, cand)
    combos = [(b, c) for b in range(2) for c in np.ndindex(2, 2, 2)]
    states = np.stack(
        [np.where(np.array(c, dtype=bool), down[b], up[b]) for b, c in combos], axis=1
    )  # (N, S, 3)
    viol = (np.maximum(lo - states, 0.0) + np.maximum(states - hi, 0.0)).sum(axis=-1)
    unary = viol * (30.0 / fps)
    cost = unary[0].copy()
    back = np.zeros((max(n - 1, 0), states.shape[1]), dtype=np.intp)
    idx = np.arange(states.shape[1])
    for f in range(1, n):
        d = states[f][None] - states[f - 1][:, None]
        d = np.where(bounded, np.abs(d), np.abs(wrap(d))).sum(axis=-1)
        total = cost[:, None] + d
        arg = np.argmin(total, axis=0)
        back[f - 1] = arg
        cost = total[arg, idx] + unary[f]
    choice = np.empty(n, dtype=np.intp)
    choice[-1] = int(np.argmin(cost))
    for f in range(n - 1, 0, -1):
        choice[f - 1] = back[f - 1, choice[f]]
    path = states[np.arange(n), choice]
    if (~bounded).any():
        path[:, ~bounded] = np.unwrap(path[:, ~bounded], axis=0)
    return path


def _alternative_euler(ang: FloatArray, signs: FloatArray) -> FloatArray:
    """The other Tait-Bryan solution (a + π, π - b, c + π), in joint-angle signs."""
    e = ang * signs
    alt = np.stack([e[:, 0] + math.pi, math.pi - e[:, 1], e[:, 2] + math.pi], axis=1)
    alt = (alt + math.pi) % (2.0 * math.pi) - math.pi
    return alt * signs
