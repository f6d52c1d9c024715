"""The public surface after the move into one-concept rooms (issue 17, items 3 and 5):
functions no longer shadow modules, old module paths say where they went, and
core errors carry what they are about as attributes."""

from __future__ import annotations

import importlib
import inspect

import numpy as np
import pytest

import retempo
from retempo import _core
from retempo.errors import RetempoError


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("retempo.scale", "retempo.scaling"),
        ("retempo.retarget", "retempo.retargeting"),
        ("retempo.robots", "retempo.robot"),
        ("retempo.render", "retempo.physics.rendering"),
        ("retempo.sim", "retempo.physics.simulation"),
    ],
)
def test_an_old_module_path_names_the_new_one(old, new):
    with pytest.raises(ModuleNotFoundError, match=f"it is now '{new}'"):
        importlib.import_module(old)
    importlib.import_module(new)


def test_the_functions_are_functions_and_the_modules_are_packages():
    for name in ("scale", "retarget", "render", "simulate", "robots"):
        assert callable(getattr(retempo, name)) and not isinstance(
            getattr(retempo, name), type(retempo)
        )
    for package in ("scaling", "retargeting", "physics", "robot", "perform", "batch", "cli"):
        assert hasattr(importlib.import_module(f"retempo.{package}"), "__path__")


def test_dir_lists_no_stray_names():
    public = [n for n in dir(retempo) if not n.startswith("_")]
    assert "annotations" not in public and "logging" not in public
    assert set(retempo.__all__) <= set(dir(retempo))


def test_a_core_error_carries_its_argument_and_index():
    with pytest.raises(RetempoError, match=r"u\[1\] = 9 is outside the domain") as info:
        _core.evaluate(np.zeros((5, 1)), 0.0, 1.0, np.array([0.5, 9.0]))
    assert (info.value.arg, info.value.index, info.value.line) == ("u", 1, None)
    with pytest.raises(RetempoError) as info:
        _core.evaluate(np.zeros((5, 1)), 0.0, 1.0, np.array([0.5, np.nan, 1.0]))
    assert (info.value.arg, info.value.index) == ("u", 1)


def test_a_bad_mocap_file_error_carries_file_and_line(tmp_path):
    path = tmp_path / "bad.bvh"
    path.write_text("HIERARCHY\nROOT hips\n{\n  OFFSET 0 0 x\n}\n")
    with pytest.raises(RetempoError, match=r"bad\.bvh: line 4: ") as info:
        retempo.load_motion(path)
    assert info.value.file == str(path) and info.value.line == 4


def test_a_bad_skeleton_is_named_as_the_file_at_fault(tmp_path):
    asf = tmp_path / "s.asf"
    asf.write_text(":version 1.10\n:units\n  mass 1.0\n  length x\n")
    amc = tmp_path / "m.amc"
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\n")
    with pytest.raises(RetempoError) as info:
        retempo.load_motion(amc, skeleton=asf, fps=120)
    assert str(info.value).startswith(f"{asf}: line ")
    assert info.value.file == str(asf) and info.value.line is not None


def test_errors_raised_in_python_have_the_attributes_too():
    err = RetempoError("speed: must be > 0")
    assert (err.arg, err.index, err.file, err.line) == (None, None, None, None)


def test_limits_cross_into_the_core_validated_once():
    lo, hi, vel = np.array([-1.0, -2.0]), np.array([1.0, 2.0]), np.array([3.0, 4.0])
    limits = _core.Limits(lo, hi, vel)
    assert limits.joints_count == 2 and limits.acceleration is None
    half = limits.scaled_rates(0.5)
    np.testing.assert_array_equal(half.velocity, [1.5, 2.0])
    np.testing.assert_array_equal(half.lower, lo)
    with pytest.raises(RetempoError, match="lower limit 1 rad is above upper") as info:
        _core.Limits(np.array([1.0]), np.array([0.0]), np.array([1.0]))
    assert info.value.arg == "limits"
    with pytest.raises(RetempoError, match="velocity limit must be > 0"):
        _core.Limits(lo, hi, np.array([3.0, 0.0]))
    with pytest.raises(RetempoError, match="acceleration has length 1, expected 2"):
        _core.Limits(lo, hi, vel, np.array([1.0]))
    with pytest.raises(RetempoError, match="factor"):
        limits.scaled_rates(1.5)


def test_kernel_options_are_keyword_only():
    params = inspect.signature(_core.scale_layers).parameters
    flags = {"fail_fast": False, "exact_maxima": True}
    options = {"rate", "oversample", "margin", "blend", "max_iterations", *flags}
    assert {n for n, p in params.items() if p.kind is p.KEYWORD_ONLY} == options
    # Left out, they take the core's defaults: one place, not repeated here.
    assert all(params[n].default is None for n in options - {"rate", *flags})
    assert {n: params[n].default for n in flags} == flags


def test_a_problem_is_a_typed_record_that_reads_as_a_mapping():
    p = retempo.Problem(
        segment=3, beats=(3.0, 4.0), joint="RARM_JOINT1", kind="velocity", time=1.25,
        beat=3.5, value=2.2, estimate=2.21, limit=2.0, in_blend=False,
    )  # fmt: skip
    assert p.kind == "velocity" and p["joint"] == "RARM_JOINT1"
    assert dict(p)["limit"] == 2.0 and len(p) == 10 and "value" in p
    with pytest.raises(KeyError):
        p["nope"]
    from retempo._io import plain

    assert plain([p])[0]["beats"] == [3.0, 4.0]
    err = retempo.InfeasibleError("infeasible", [p])
    assert err.problems == [p]


def test_the_shipped_strategies_and_check_work_on_a_real_run():
    from hypothesis import given, settings

    from retempo import testing as rt

    @settings(max_examples=3, deadline=None)
    @given(rt.dances(max_joints=2), rt.speeds(1.0, 1.5), st_data())
    def run(dance, speed, data):
        traj, grid = dance
        limits = data.draw(rt.joint_limits(traj, speed))
        target = data.draw(rt.target_grids(grid, speed))
        try:
            result = retempo.scale(traj, grid, target_beats=target, limits=limits, rate=100)
        except RetempoError as exc:  # a tempo step too abrupt for a monotone warp
            assert "time warp is not increasing" in str(exc)
            return
        rt.assert_within_limits(result, limits)

    run()
    with pytest.raises(RetempoError, match="tempo: must be one of"):
        rt.target_grid(retempo.BeatGrid([0.0, 1.0, 2.0]), 1.0, "swing")


def st_data():
    from hypothesis import strategies as st

    return st.data()


def test_on_infeasible_is_policy_under_a_clearer_name():
    from retempo.examples import synthetic_dance

    dance = synthetic_dance(n_joints=2, n_beats=8, bpm=110.0, fps=60.0)
    traj = retempo.JointTrajectory(dance.positions, dance.joint_names, rate=dance.fps)
    peak = np.abs(np.gradient(dance.positions, 1 / dance.fps, axis=0)).max(axis=0)
    lim = retempo.JointLimits(dance.joint_names, [-3, -3], [3, 3], 0.5 * peak)
    kw = dict(speed=1.5, limits=lim, rate=60, keyposes=dance.keypose_beats)
    a = retempo.scale(traj, dance.beats, policy="clamp", **kw)
    b = retempo.scale(traj, dance.beats, on_infeasible="clamp", **kw)
    np.testing.assert_array_equal(a.trajectory.positions, b.trajectory.positions)
    with pytest.raises(RetempoError, match="disagrees with policy='stretch'"):
        retempo.scale(traj, dance.beats, policy="stretch", on_infeasible="clamp", **kw)
    with pytest.raises(RetempoError, match="policy: must be one of"):
        retempo.scale(traj, dance.beats, on_infeasible="maybe", **kw)


def test_motion_and_trajectory_spell_times_and_index_alike():
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (4, 2, 1))
    m = retempo.Motion(["hips", "spine"], [-1, 0], np.eye(3)[:2], quats, np.zeros((4, 3)), 60.0)
    np.testing.assert_allclose(m.times, np.arange(4) / 60.0)
    assert m.index("spine") == 1
    with pytest.warns(DeprecationWarning, match="Motion.times"):
        np.testing.assert_array_equal(m.frame_times, m.times)
    with pytest.warns(DeprecationWarning, match="Motion.index"):
        assert m.joint_index("hips") == 0
