"""JointLimits validation, margins, files, and the built-in limit policies."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import retempo
from retempo import JointLimits, RetempoError, Robot, limits_for
from retempo import plugins as registry


def small_limits(acc: bool = False) -> JointLimits:
    return JointLimits(
        ["a", "b", "c"],
        [-1.0, -2.0, -math.inf],
        [1.0, 0.5, math.inf],
        [2.0, 3.0, 4.0],
        [10.0, 20.0, 30.0] if acc else None,
    )


def small_robot(limits: JointLimits | None = None) -> Robot:
    limits = limits or small_limits()
    return Robot(
        "toy",
        limits.names,
        limits,
        upper_body=["a", "b"],
        control_rate=100.0,
        segments={},
    )


# -- construction -----------------------------------------------------------------------------


def test_arrays_names_and_lookup():
    lim = small_limits(acc=True)
    assert lim.names == ("a", "b", "c")
    assert len(lim) == 3
    assert lim.index("b") == 1
    np.testing.assert_array_equal(lim.lower, [-1.0, -2.0, -math.inf])
    np.testing.assert_array_equal(lim.acceleration, [10.0, 20.0, 30.0])
    np.testing.assert_array_equal(lim.continuous, [False, False, True])
    with pytest.raises(ValueError):
        lim.lower[0] = 5.0  # read-only


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lower": [-1, 2], "upper": [1, 1], "velocity": [1, 1]}, "'q2'.*lower limit 2.0"),
        ({"lower": [0, 0], "upper": [1, 1], "velocity": [1, 0]}, "'q2'.*velocity"),
        ({"lower": [0, 0], "upper": [1, 1], "velocity": [-3, 1]}, "'q1'.*velocity"),
        ({"lower": [0, 0], "upper": [1, 1], "velocity": [1, math.inf]}, "'q2'.*velocity"),
        ({"lower": [0, math.nan], "upper": [1, 1], "velocity": [1, 1]}, "lower.*'q2'.*NaN"),
        (
            {"lower": [0, 0], "upper": [1, 1], "velocity": [1, 1], "acceleration": [1, 0]},
            "'q2'.*acc",
        ),
        ({"lower": [math.inf, 0], "upper": [math.inf, 1], "velocity": [1, 1]}, "'q1'.*not a range"),
        ({"lower": [0, 0, 0], "upper": [1, 1], "velocity": [1, 1]}, "lower: expected 2"),
    ],
)
def test_bad_limits_name_the_joint(kwargs, message):
    with pytest.raises(RetempoError, match=message):
        JointLimits(["q1", "q2"], **kwargs)


def test_duplicate_and_unknown_names():
    with pytest.raises(RetempoError, match="'a' appears twice"):
        JointLimits(["a", "a"], 0, 1, 1)
    with pytest.raises(RetempoError, match="joint 'zz' has no limits"):
        small_limits().index("zz")


def test_scalars_broadcast():
    lim = JointLimits(["x", "y"], -1, 1, 2.5)
    np.testing.assert_array_equal(lim.velocity, [2.5, 2.5])


def test_subset_keeps_values_in_new_order():
    lim = small_limits(acc=True)
    sub = lim.subset(["c", "a"])
    assert sub.names == ("c", "a")
    np.testing.assert_array_equal(sub.upper, [math.inf, 1.0])
    np.testing.assert_array_equal(sub.velocity, [4.0, 2.0])
    np.testing.assert_array_equal(sub.acceleration, [30.0, 10.0])
    with pytest.raises(RetempoError, match="'nope'"):
        lim.subset(["a", "nope"])


# -- margins ------------------------------------------------------------------------------------

finite_range = st.tuples(
    st.floats(-10, 10, allow_nan=False), st.floats(0, 10, allow_nan=False)
).map(lambda p: (p[0], p[0] + p[1]))


@given(
    ranges=st.lists(finite_range, min_size=1, max_size=6),
    fraction=st.floats(0, 0.99, allow_nan=False),
)
def test_margin_shrinks_about_the_centre(ranges, fraction):
    lo = [r[0] for r in ranges]
    hi = [r[1] for r in ranges]
    names = [f"j{i}" for i in range(len(ranges))]
    lim = JointLimits(names, lo, hi, 1.0 + np.arange(len(ranges)), 5.0)
    m = lim.with_margin(fraction)
    np.testing.assert_allclose((m.lower + m.upper) / 2, (lim.lower + lim.upper) / 2, atol=1e-12)
    np.testing.assert_allclose(
        m.upper - m.lower, (lim.upper - lim.lower) * (1 - fraction), rtol=1e-9, atol=1e-12
    )
    assert np.all(m.lower >= lim.lower - 1e-12) and np.all(m.upper <= lim.upper + 1e-12)
    np.testing.assert_allclose(m.velocity, lim.velocity * (1 - fraction))
    np.testing.assert_allclose(m.acceleration, 5.0 * (1 - fraction))


def test_margin_keeps_continuous_joints_infinite_and_checks_fraction():
    m = small_limits().with_margin(0.2)
    assert m.lower[2] == -math.inf and m.upper[2] == math.inf
    np.testing.assert_allclose([m.lower[0], m.upper[0]], [-0.8, 0.8])
    for bad in (-0.1, 1.0, "x", math.nan):
        with pytest.raises(RetempoError, match="fraction"):
            small_limits().with_margin(bad)


# -- files --------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".json", ".toml"])
@pytest.mark.parametrize("acc", [False, True])
def test_save_and_read_back(tmp_path, suffix, acc):
    lim = small_limits(acc=acc)
    path = tmp_path / f"limits{suffix}"
    lim.save(path)
    assert JointLimits.from_file(path) == lim
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp file left


def test_degrees_file(tmp_path):
    path = tmp_path / "deg.toml"
    path.write_text('unit = "deg"\n[joints.a]\nlower = -90\nupper = 45\nvelocity = 180\n')
    lim = JointLimits.from_file(path)
    np.testing.assert_allclose(
        [lim.lower[0], lim.upper[0], lim.velocity[0]], [-np.pi / 2, np.pi / 4, np.pi]
    )


@pytest.mark.parametrize(
    ("text", "suffix", "message"),
    [
        ("[joints.a\nlower=1", ".toml", "not valid TOML"),
        ('{"joints": {"a": {"lower": 0, "upper": 1}}}', ".json", "'a' has no 'velocity'"),
        ('{"joints": {"a": {"lower": 2, "upper": 1, "velocity": 1}}}', ".json", "'a'.*lower limit"),
        ('{"joints": {"a": {"lower": "x", "upper": 1, "velocity": 1}}}', ".json", "'a'.*number"),
        ('{"joints": {"a": {"low": 0}}}', ".json", "'a'.*unknown keys"),
        ('{"joints": [1, 2', ".json", r":1: not valid JSON"),
        ('{"unit": "grad", "joints": {}}', ".json", "unit"),
    ],
)
def test_bad_files_name_file_and_joint(tmp_path, text, suffix, message):
    path = tmp_path / f"bad{suffix}"
    path.write_text(text)
    with pytest.raises(RetempoError, match=message) as info:
        JointLimits.from_file(path)
    assert str(path) in str(info.value)


def test_wrong_suffix_and_missing_file(tmp_path):
    with pytest.raises(RetempoError, match="toml or .json"):
        JointLimits.from_file(tmp_path / "x.yaml")
    with pytest.raises(RetempoError, match="cannot read"):
        JointLimits.from_file(tmp_path / "missing.toml")


# -- policies -----------------------------------------------------------------------------------


def test_builtin_policies_are_registered():
    assert {"model", "margin", "override"} <= set(registry.get("limit_policies"))


def test_model_and_margin_policies():
    robot = small_robot()
    assert limits_for(robot) == robot.limits
    assert limits_for(robot, "model") == robot.limits
    assert limits_for(robot, "margin", fraction=0.5) == robot.limits.with_margin(0.5)
    assert limits_for(robot, "margin") == robot.limits.with_margin(0.05)
    with pytest.raises(RetempoError, match="limit policy 'model': bad options"):
        limits_for(robot, "model", fraction=0.1)


def test_override_policy_replaces_only_listed_values(tmp_path):
    robot = small_robot()
    path = tmp_path / "over.toml"
    path.write_text("[joints.b]\nupper = 0.25\nvelocity = 1.5\n")
    lim = limits_for(robot, "override", path=path)
    np.testing.assert_array_equal(lim.upper, [1.0, 0.25, math.inf])
    np.testing.assert_array_equal(lim.velocity, [2.0, 1.5, 4.0])
    np.testing.assert_array_equal(lim.lower, robot.limits.lower)
    shrunk = limits_for(robot, "override", path=path, margin=0.1)
    assert shrunk == lim.with_margin(0.1)


def test_override_policy_errors(tmp_path):
    robot = small_robot()
    with pytest.raises(RetempoError, match="needs path="):
        limits_for(robot, "override")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"joints": {"elbow": {"upper": 1.0}}}))
    with pytest.raises(RetempoError, match=r"bad\.json: robot 'toy' has no joint 'elbow'"):
        limits_for(robot, "override", path=bad)
    flipped = tmp_path / "flip.json"
    flipped.write_text(json.dumps({"joints": {"a": {"lower": 1.5}}}))
    with pytest.raises(RetempoError, match=r"flip\.json: joint 'a': lower limit 1.5"):
        limits_for(robot, "override", path=flipped)
    partial_acc = tmp_path / "acc.json"
    partial_acc.write_text(json.dumps({"joints": {"a": {"acceleration": 3.0}}}))
    with pytest.raises(RetempoError, match="acceleration of every joint"):
        limits_for(robot, "override", path=partial_acc)


def test_unknown_policy_lists_installed():
    with pytest.raises(RetempoError, match=r"no limit policy named 'tight'.*margin"):
        limits_for(small_robot(), "tight")


def test_policy_from_a_plugin_and_robot_default():
    class Plugin:
        @retempo.hookimpl
        def register_limit_policies(self, register):
            def halve(robot):
                lim = robot.limits
                return JointLimits(lim.names, lim.lower, lim.upper, lim.velocity / 2)

            register("halve_speed", halve)

    name = registry.register_plugin(Plugin(), name="test-halve-speed")
    try:
        robot = small_robot()
        np.testing.assert_array_equal(limits_for(robot, "halve_speed").velocity, [1.0, 1.5, 2.0])
        lim = small_limits()
        slow = Robot(
            "slow",
            lim.names,
            lim,
            upper_body=[],
            control_rate=50,
            segments={},
            default_limit_policy="halve_speed",
        )
        np.testing.assert_array_equal(limits_for(slow).velocity, [1.0, 1.5, 2.0])
    finally:
        registry.unregister_plugin(name)
    with pytest.raises(RetempoError, match="halve_speed"):
        limits_for(small_robot(), "halve_speed")


def test_policy_returning_wrong_type_is_reported():
    class Plugin:
        @retempo.hookimpl
        def register_limit_policies(self, register):
            register("broken_policy", lambda robot: {"not": "limits"})

    name = registry.register_plugin(Plugin(), name="test-broken-policy")
    try:
        with pytest.raises(RetempoError, match="'broken_policy' returned dict"):
            limits_for(small_robot(), "broken_policy")
    finally:
        registry.unregister_plugin(name)
