"""The scaled output is C2 across segment boundaries and blends (Eq. 16-17),
on random motions, limits, tempos and policies.

At every segment boundary, and at the edges of the blend around it, the
position, velocity and acceleration must not jump: their change across a
gap of 2e shrinks with e, by at least 3x from e = 1e-6 s to 1e-7 s (about
10x for a continuous quantity; a jump would stay put).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

import retempo
from retempo import testing as rt
from retempo.errors import InfeasibleError, RetempoError


def _jumps(result, t: np.ndarray, e: float) -> np.ndarray:
    """``|f(t + e) - f(t - e)|`` for position, velocity, acceleration: (3, len(t), joints)."""
    return np.stack(
        [np.abs(result.evaluate(t + e, nu) - result.evaluate(t - e, nu)) for nu in range(3)]
    )


@given(
    st.fixed_dictionaries(
        {
            "seed": st.integers(0, 10_000),
            "joints": st.integers(1, 3),
            "beats": st.integers(4, 9),
            "bpm": st.floats(70, 170),
            "fmax": st.floats(0.3, 2.0),
            "vfrac": st.floats(0.3, 2.0),
            "afrac": st.one_of(st.none(), st.floats(0.3, 3.0)),
            "speed": st.floats(0.7, 2.0),
            "tempo": st.sampled_from(["constant", "step", "ramp", "jitter"]),
            "blend": st.sampled_from([0.125, 0.25, 0.5]),
            "per_beat": st.integers(1, 2),
            "policy": st.sampled_from(["degrade", "error"]),
        }
    )
)
def test_scaled_output_is_c2_across_segments_and_blends(p):
    traj, grid = rt.dance(p["seed"], p["joints"], p["beats"], p["bpm"], 0.0, p["fmax"])
    q = traj.positions
    # The naive playback's peak speed [rad/s] at 100 Hz, at the target speed.
    peak = (np.abs(np.diff(q, axis=0)).max(axis=0) * 100.0 + 1e-6) * p["speed"]
    acc = None if p["afrac"] is None else p["afrac"] * 40.0 * peak
    lo, hi = q.min(axis=0) - 0.1, q.max(axis=0) + 0.1
    limits = retempo.JointLimits(traj.joint_names, lo, hi, p["vfrac"] * peak, acc)
    target = rt.target_grid(grid, p["speed"], p["tempo"], p["seed"])
    try:
        result = retempo.scale(
            traj,
            grid,
            target_beats=target,
            limits=limits,
            rate=100.0,
            blend=p["blend"],
            segments_per_beat=p["per_beat"],
            policy=p["policy"],
        )
    except InfeasibleError as exc:
        result = exc.result  # an infeasible result is still one C2 curve
    except RetempoError as exc:
        assert "time warp is not increasing" in str(exc), exc
        return
    inner = result.segments[1:, 0]
    if not inner.size:
        return
    half = 0.5 * p["blend"]
    beats = np.concatenate([inner, inner - half, inner + half])
    t = np.asarray(result.target_beats.to_time(beats), dtype=float)
    t0, t1 = result.trajectory.times[0], result.trajectory.times[-1]
    t = t[(t > t0 + 1e-3) & (t < t1 - 1e-3)]
    if not t.size:
        return
    wide, narrow = _jumps(result, t, 1e-6), _jumps(result, t, 1e-7)
    # Scale of each quantity, so that round-off in the differences passes.
    scale = np.stack([np.abs(result.evaluate(t, nu)).max(axis=0) + 1.0 for nu in range(3)])[
        :, None, :
    ]
    assert np.all(narrow <= 0.3 * wide + 1e-9 * scale), (
        "a jump at",
        t[np.argmax((narrow - 0.3 * wide).max(axis=(0, 2)))],
    )
