"""Hypothesis strategies and checks for testing code built on retempo, the
same ones retempo's own property tests use (as ``polars.testing`` ships its
own).

Strategies (they need ``hypothesis``, in the ``test`` extra):

- :func:`beat_grids`: increasing beat grids with any spacing;
- :func:`motions`: small random skeletons and their poses;
- :func:`dances`: a smooth multi-joint trajectory on a constant-tempo grid;
- :func:`joint_limits`: limits that bind on a given trajectory, from the
  share of its own range and peak speed they leave;
- :func:`target_grids`: a target grid for a source grid at some speed, with a
  constant, stepped, ramped or jittered tempo.

Checks: :func:`assert_within_limits` evaluates a :class:`retempo.ScaleResult`
on a grid much denser than its output and asserts every limit;
:func:`check_robot` is the conformance kit of a robot plugin (names, limits,
segments, rest pose, compile, and optionally standing).

Example::

    from hypothesis import given
    from retempo import testing as rt

    @given(rt.dances(), rt.speeds())
    def test_my_robot_keeps_its_limits(dance, speed):
        traj, grid = dance
        result = retempo.scale(traj, grid, speed=speed, robot=my_robot)
        rt.assert_within_limits(result, my_robot.limits)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .beats import BeatGrid
from .errors import RetempoError
from .limits import JointLimits
from .motion import Motion
from .trajectory import JointTrajectory

try:
    from hypothesis import strategies as st
except ModuleNotFoundError as exc:  # pragma: no cover - the test extra is installed in CI
    raise ModuleNotFoundError(
        "retempo.testing needs hypothesis: pip install 'retempo[test]'", name=exc.name
    ) from exc

__all__ = [
    "assert_within_limits",
    "check_robot",
    "beat_grids",
    "dances",
    "joint_limits",
    "motions",
    "speeds",
    "target_grid",
    "target_grids",
]

TEMPI = ("constant", "step", "ramp", "jitter")
"""How :func:`target_grid` changes the tempo within a piece."""


def beat_grids(
    min_beats: int = 2,
    max_beats: int = 40,
    min_interval: float = 0.05,
    max_interval: float = 5.0,
) -> st.SearchStrategy[BeatGrid]:
    """Beat grids of ``min_beats``..``max_beats`` beats, each interval in
    ``[min_interval, max_interval]`` [s], starting anywhere in [-100, 100] s."""

    @st.composite
    def draw_grid(draw: st.DrawFn) -> BeatGrid:
        n = draw(st.integers(min_beats, max_beats))
        intervals = draw(
            st.lists(
                st.floats(min_interval, max_interval, allow_nan=False),
                min_size=n - 1,
                max_size=n - 1,
            )
        )
        start = draw(st.floats(-100.0, 100.0, allow_nan=False))
        return BeatGrid(start + np.concatenate([[0.0], np.cumsum(intervals)]))

    return draw_grid()


def motions(max_joints: int = 6, max_frames: int = 5) -> st.SearchStrategy[Motion]:
    """Random skeletons (1..``max_joints`` joints, any tree) with random
    rotations over 1..``max_frames`` frames at 24, 60 or 120 fps, and one end
    site on the last joint."""
    from scipy.spatial.transform import Rotation

    @st.composite
    def draw_motion(draw: st.DrawFn) -> Motion:
        n_joints = draw(st.integers(1, max_joints))
        n_frames = draw(st.integers(1, max_frames))
        parents = [-1] + [draw(st.integers(0, j - 1)) for j in range(1, n_joints)]
        floats = st.floats(-1.0, 1.0)
        offsets = np.array(
            draw(st.lists(st.tuples(floats, floats, floats), min_size=n_joints, max_size=n_joints))
        )
        seed = draw(st.integers(0, 2**31))
        rng = np.random.default_rng(seed)
        rot = Rotation.random(n_frames * n_joints, random_state=seed).as_quat()
        return Motion(
            [f"j{k}" for k in range(n_joints)],
            parents,
            offsets,
            rot.reshape(n_frames, n_joints, 4),
            rng.normal(size=(n_frames, 3)),
            fps=draw(st.sampled_from([24.0, 60.0, 120.0])),
            end_site_names=["tip"],
            end_site_parents=[n_joints - 1],
            end_site_offsets=[[0.0, 0.1, 0.0]],
        )

    return draw_motion()


def dance(
    seed: int,
    joints: int,
    beats: int,
    bpm: float,
    t0: float = 0.0,
    fmax: float = 1.0,
    rate: float = 100.0,
) -> tuple[JointTrajectory, BeatGrid]:
    """A smooth dance of ``joints`` joints (two sines each, frequencies up to
    ``fmax`` [Hz], amplitudes 0.1-0.6 rad) over ``beats`` beats at ``bpm``,
    sampled at ``rate`` [Hz] from ``t0`` [s], and its beat grid."""
    rng = np.random.default_rng(seed)
    period = 60.0 / bpm
    t = t0 + np.arange(0.0, beats * period + 1e-9, 1.0 / rate)
    q = np.zeros((t.size, joints))
    for j in range(joints):
        for _ in range(2):
            f = rng.uniform(0.2, fmax)
            q[:, j] += rng.uniform(0.1, 0.6) * np.sin(2 * np.pi * f * (t - t0) + rng.uniform(0, 6))
    names = [f"j{j}" for j in range(joints)]
    return JointTrajectory(q, names, times=t), BeatGrid(t0 + period * np.arange(beats + 1))


def dances(
    max_joints: int = 3, min_beats: int = 4, max_beats: int = 9
) -> st.SearchStrategy[tuple[JointTrajectory, BeatGrid]]:
    """:func:`dance` with drawn seed, joints, beats, tempo (70-170 BPM),
    start time and frequency content."""
    return st.builds(
        dance,
        seed=st.integers(0, 10_000),
        joints=st.integers(1, max_joints),
        beats=st.integers(min_beats, max_beats),
        bpm=st.floats(70, 170),
        t0=st.sampled_from([0.0, 3.0, 0.37]),
        fmax=st.floats(0.3, 2.0),
    )


def speeds(low: float = 0.5, high: float = 2.0) -> st.SearchStrategy[float]:
    """Playback speeds in ``[low, high]``."""
    return st.floats(low, high)


def limits_for(
    traj: JointTrajectory,
    velocity_share: float,
    acceleration_share: float | None = None,
    range_cut: float = 0.0,
) -> JointLimits:
    """Limits that bind on ``traj``: velocity ``velocity_share`` times its
    peak speed [rad/s] (from finite differences), acceleration
    ``acceleration_share`` times 40 x that (or none), and the position range
    of the motion less ``range_cut`` of it at each end."""
    q = traj.positions
    peak = np.abs(np.diff(q, axis=0)).max(axis=0) / np.diff(traj.times).min() + 1e-6
    lo, hi = q.min(axis=0), q.max(axis=0)
    cut = range_cut * (hi - lo)
    acc = None if acceleration_share is None else acceleration_share * 40.0 * peak
    return JointLimits(traj.joint_names, lo + cut, hi - cut, velocity_share * peak, acc)


def joint_limits(traj: JointTrajectory, speed: float = 1.0) -> st.SearchStrategy[JointLimits]:
    """:func:`limits_for` ``traj`` played ``speed`` times faster, with drawn
    shares: velocity 0.3-3 x the peak, acceleration none or 0.3-3 x, and up to
    40 % of the range cut off at each end."""
    return st.builds(
        lambda v, a, cut: limits_for(traj, v * speed, None if a is None else a * speed, cut),
        st.floats(0.3, 3.0),
        st.one_of(st.none(), st.floats(0.3, 3.0)),
        st.floats(0.0, 0.4),
    )


def target_grid(grid: BeatGrid, speed: float, tempo: str, seed: int = 0) -> BeatGrid:
    """``grid`` played ``speed`` times faster, its tempo ``"constant"``, or
    15 % faster from the middle on (``"step"``), ramping up by a third
    (``"ramp"``), or each interval within 5 % (``"jitter"``)."""
    if tempo not in TEMPI:
        raise RetempoError(f"tempo: must be one of {', '.join(TEMPI)}, got {tempo!r}")
    times = grid.times
    d = np.diff(times) / speed
    if tempo == "step":
        d[d.size // 2 :] *= 0.85
    elif tempo == "ramp":
        d *= np.linspace(1.0, 0.75, d.size)
    elif tempo == "jitter":
        d *= 1 + np.random.default_rng(seed).uniform(-0.05, 0.05, d.size)
    return BeatGrid(times[0] / speed + np.concatenate([[0.0], np.cumsum(d)]))


def target_grids(grid: BeatGrid, speed: float) -> st.SearchStrategy[BeatGrid]:
    """:func:`target_grid` of ``grid`` at ``speed`` with a drawn tempo change."""
    return st.builds(
        target_grid, st.just(grid), st.just(speed), st.sampled_from(TEMPI), st.integers(0, 9999)
    )


def assert_within_limits(result: Any, limits: JointLimits, density: int = 64) -> None:
    """Asserts that ``result`` (a :class:`retempo.ScaleResult`) keeps
    ``limits`` on a grid ``density`` times denser than its output: positions
    within 1e-12 of the range, velocities and accelerations within a relative
    1e-9, independently of the kernel's own verification. Also asserts that
    the report's maxima are at least what the dense grid sees."""
    t = result.trajectory.times
    dense = np.linspace(t[0], t[-1], (t.size - 1) * int(density) + 1)
    cols = [result.joint_names.index(n) for n in limits.names]
    q = result.evaluate(dense, 0)[:, cols]
    v = result.evaluate(dense, 1)[:, cols]
    a = result.evaluate(dense, 2)[:, cols]
    span = np.where(np.isfinite(limits.upper - limits.lower), limits.upper - limits.lower, 0.0)
    assert np.all(q <= limits.upper + 1e-12 * span + 1e-12), "position above its upper limit"
    assert np.all(q >= limits.lower - 1e-12 * span - 1e-12), "position below its lower limit"
    assert np.all(np.abs(v) <= limits.velocity * (1 + 1e-9)), np.abs(v).max(axis=0)
    if limits.acceleration is not None:
        assert np.all(np.abs(a) <= limits.acceleration * (1 + 1e-9)), np.abs(a).max(axis=0)
    rep = result.report
    assert rep.max_velocity_ratio >= np.max(np.abs(v) / limits.velocity) * (1 - 1e-9)
    if limits.acceleration is not None:
        assert rep.max_acceleration_ratio >= np.max(np.abs(a) / limits.acceleration) * (1 - 1e-9)


def check_robot(robot: Any, *, stand: float | None = None) -> None:
    """Asserts that a robot (a :class:`retempo.Robot`, e.g. from a plugin
    under test) is one retempo can use: unique joint names, limits ordered
    with positive velocities, the upper body among its joints, a rest pose
    inside the limits, a model that compiles and holds every joint, the four
    arm segments on bodies of the model with human-like lengths, and, with
    ``stand`` [s], that it stands that long in :func:`retempo.simulate` with
    the defaults (the base does not fall).

    A robot plugin's own tests call it::

        def test_my_robot():
            retempo.testing.check_robot(retempo.load_robot("my-robot"), stand=2.0)
    """
    from ._optional import import_mujoco
    from .robot import REQUIRED_SEGMENTS, Robot

    assert isinstance(robot, Robot), f"expected a retempo.Robot, got {type(robot).__name__}"
    names = robot.joint_names
    assert len(set(names)) == len(names), "joint names repeat"
    lim = robot.limits
    assert np.all(lim.lower <= lim.upper), "a lower limit is above its upper limit"
    assert np.all(lim.velocity > 0) and np.all(np.isfinite(lim.velocity)), "velocity limits"
    assert set(robot.upper_body) <= set(names), "upper body outside the joints"
    assert robot.upper_body, "no upper-body joints: the scaler would drive nothing"
    rest = np.asarray(robot.rest_pose)
    assert np.all((rest >= lim.lower) & (rest <= lim.upper)), "rest pose outside the limits"
    mujoco = import_mujoco()
    model = robot.model()
    for j in names:
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) >= 0, f"no joint {j!r}"
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    missing = [s for s in REQUIRED_SEGMENTS if s not in robot.segments]
    assert not missing, f"missing segments {missing} (retargeting needs them)"
    for seg in REQUIRED_SEGMENTS:
        a, b = robot.segments[seg]
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, x) for x in (a, b)]
        assert min(ids) >= 0, f"segment {seg}: body {a if ids[0] < 0 else b!r} not in the model"
        length = float(np.linalg.norm(data.xpos[ids[1]] - data.xpos[ids[0]]))
        assert 0.02 <= length <= 1.0, f"segment {seg} is {length:.3f} m long"
    if stand is not None:
        from .physics import simulate

        times = np.array([0.0, float(stand)])
        still = JointTrajectory(np.tile(rest, (2, 1)), names, times=times)
        result = simulate(still, robot)
        assert not result.fell, f"{robot.name} falls standing still (at {result.fall_time} s)"
