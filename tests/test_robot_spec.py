"""Robot spec files (TOML overrides) and ``retempo robots --check``."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from retempo.cli import main
from retempo.errors import RetempoError
from retempo.robot import RobotWarning, load_robot

pytest.importorskip("mujoco")

from test_robot_tree import nameless_humanoid  # noqa: E402

SPEC = """
name = "renamed"
control_rate = 500.0
upper_body = ["j30", "j40", "j41", "j51", "j52", "j54", "j61", "j62", "j64"]
torso = ["b0", "b7"]

[segments]
left_forearm = ["b54", "b57"]

[rest_pose]
j54 = -0.3

[limits.velocity]
j54 = 1.25
"""


@pytest.fixture
def robot_file(tmp_path: Path) -> Path:
    path = tmp_path / "nameless.xml"
    path.write_text(nameless_humanoid())
    return path


def _load(path: Path, spec: Path | None = None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RobotWarning)
        return load_robot(path, spec=spec)


def test_a_spec_file_overrides_the_robot(robot_file, tmp_path):
    spec = tmp_path / "robot.toml"
    spec.write_text(SPEC)
    base = _load(robot_file)
    robot = _load(robot_file, spec)
    assert robot.name == "renamed" and robot.control_rate == 500.0
    assert robot.upper_body == ("j30", "j40", "j41", "j51", "j52", "j54", "j61", "j62", "j64")
    assert robot.segments["torso"] == ("b0", "b7")
    assert robot.segments["left_forearm"] == ("b54", "b57")
    assert robot.segments["left_upper_arm"] == base.segments["left_upper_arm"]  # kept
    i = robot.joint_index("j54")
    assert robot.rest_pose[i] == -0.3 and robot.limits.velocity[i] == 1.25
    assert robot.limits.acceleration is None
    others = [k for k in range(robot.n_joints) if k != i]
    np.testing.assert_array_equal(robot.limits.velocity[others], base.limits.velocity[others])
    assert robot.metadata["roles"] == "given" and robot.metadata["spec"] == str(spec)
    assert robot.model().nbody == base.model().nbody


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("speed = 2.0\n", r":1: unknown key 'speed'"),
        ("\n[rest_pose]\nnope = 0.1\n", r":3: rest_pose: robot 'nameless' has no joint 'nope'"),
        (
            '[segments]\nleft_forearm = ["b54", "ghost"]\n',
            r":2: segment left_forearm: robot "
            r"'nameless' has no body 'ghost'",
        ),
        ('[limits.velocity]\nj54 = "fast"\n', r":2: j54 = 'fast' is not a finite number"),
        ("[limits.jerk]\nj54 = 1.0\n", r"\[limits.jerk\]: unknown"),
        ('upper_body = "j30"\n', r"upper_body must be a list of names"),
        ("name = [1\n", r"not a TOML robot spec"),
        ("[limits.lower]\nj54 = 5.0\n", r"\[limits\]"),
    ],
)
def test_spec_mistakes_name_the_file_line_and_name(robot_file, tmp_path, text, message):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    with pytest.raises(RetempoError, match=message) as info:
        _load(robot_file, spec)
    assert str(info.value).startswith(str(spec))


def test_robots_check_prints_what_was_found_and_draws_it(robot_file, tmp_path):
    png = tmp_path / "check.png"
    result = CliRunner().invoke(main, ["robots", "--check", str(robot_file), "--png", str(png)])
    assert result.exit_code == 0, result.output
    assert "found in the kinematic tree" in result.output
    assert "left_upper_arm: b52 -> b54 (0.280 m)" in result.output
    assert "j56: [-1, 1], 3.142, rest 0" in result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_robot_spec_applies_on_the_command_line(robot_file, tmp_path):
    spec = tmp_path / "robot.toml"
    spec.write_text(SPEC)
    result = CliRunner().invoke(
        main, ["robots", "--check", str(robot_file), "--robot-spec", str(spec)]
    )
    assert result.exit_code == 0, result.output
    assert "\nrenamed: 27 joints, 9 upper body" in result.output
    assert "given by the robot or spec" in result.output
    assert "control rate: 500 Hz" in result.output
    assert "left_forearm: b54 -> b57" in result.output


def test_png_needs_check(tmp_path):
    result = CliRunner().invoke(main, ["robots", "--png", str(tmp_path / "x.png")])
    assert result.exit_code == 1 and "--png: needs --check ROBOT" in result.output
