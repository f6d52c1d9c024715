"""Joint roles from the kinematic tree (retempo.robot.tree): a humanoid whose
names say nothing, the bundled robots' tables, and every named humanoid."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import retempo
from retempo.errors import RetempoError
from retempo.robot import RobotWarning, find_roles, load_robot

mujoco = pytest.importorskip("mujoco")

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
HRP4C = SHARED / "robots" / "hrp4c" / "HRP4Cmain.urdf"


def _capsule(a: str, b: str) -> str:
    return f'<geom type="capsule" fromto="{a} {b}" size="0.02" mass="0.5"/>'


_BALL = '<geom type="sphere" size="0.02" mass="0.1"/>'


def _arm(side: float, k: int) -> str:
    """One arm of the nameless humanoid, on the side of y = ``side``: a
    clavicle joint, a 2-joint shoulder, an upper-arm twist half way down, an
    elbow, a forearm twist, a wrist and a gripper joint 5 cm beyond it."""
    out = 0.12 * side  # clavicle length [m]
    _ball = _BALL
    return f"""
      <body name="b{k}0" pos="0 {0.08 * side} 0.3">
        <joint name="j{k}0" axis="1 0 0" range="-0.5 0.5"/>{_capsule("0 0 0", f"0 {out} 0")}
        <body name="b{k}1" pos="0 {out} 0">
          <joint name="j{k}1" axis="0 1 0" range="-3 1"/>{_ball}
          <body name="b{k}2" pos="0 0 0">
            <joint name="j{k}2" axis="1 0 0" range="-1.5 1.5"/>{_capsule("0 0 0", "0 0 -0.14")}
            <body name="b{k}3" pos="0 0 -0.14">
              <joint name="j{k}3" axis="0 0 1" range="-1.5 1.5"/>{_capsule("0 0 0", "0 0 -0.14")}
              <body name="b{k}4" pos="0 0 -0.14">
                <joint name="j{k}4" axis="0 1 0" range="-2.5 0"/>{_capsule("0 0 0", "0 0 -0.25")}
                <body name="b{k}5" pos="0 0 0">
                  <joint name="j{k}5" axis="0 0 1" range="-1.5 1.5"/>{_ball}
                  <body name="b{k}6" pos="0 0 -0.25">
                    <joint name="j{k}6" axis="0 1 0" range="-1 1"/>
                    <geom type="sphere" size="0.03" mass="0.2"/>
                    <body name="b{k}7" pos="0 0 -0.05">
                      <joint name="j{k}7" axis="1 0 0" range="0 1"/>
                      <geom type="box" size="0.01 0.02 0.03" mass="0.1"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>"""


def _leg(side: float, k: int) -> str:
    return f"""
    <body name="b{k}0" pos="0 {0.09 * side} -0.05">
      <joint name="j{k}0" axis="1 0 0" range="-1 1"/>
      <joint name="j{k}1" axis="0 1 0" range="-2 1"/>{_capsule("0 0 0", "0 0 -0.4")}
      <body name="b{k}2" pos="0 0 -0.4">
        <joint name="j{k}2" axis="0 1 0" range="0 2.5"/>{_capsule("0 0 0", "0 0 -0.4")}
        <body name="b{k}3" pos="0 0 -0.4">
          <joint name="j{k}3" axis="0 1 0" range="-1 1"/>
          <geom type="box" size="0.1 0.05 0.02" pos="0.04 0 -0.03" mass="1"/>
        </body>
      </body>
    </body>"""


def nameless_humanoid(mirror: bool = False) -> str:
    """MJCF of a humanoid whose body and joint names say nothing about roles:
    two legs, a 3-joint waist, no neck joint, two 8-joint arms."""
    s = -1.0 if mirror else 1.0
    return f"""
<mujoco model="nameless">
  <compiler angle="radian"/>
  <worldbody>
    <body name="b0" pos="0 0 0.95">
      <freejoint name="root"/>
      <geom type="box" size="0.1 0.15 0.05" mass="5"/>{_leg(s, 1)}{_leg(-s, 2)}
      <body name="b3" pos="0 0 0.1">
        <joint name="j30" axis="0 0 1" range="-1 1"/>{_BALL}
        <body name="b4" pos="0 0 0">
          <joint name="j40" axis="1 0 0" range="-0.5 0.5"/>
          <joint name="j41" axis="0 1 0" range="-0.5 1"/>
          <geom type="box" size="0.08 0.15 0.2" pos="0 0 0.2" mass="8"/>
          {_arm(s, 5)}{_arm(-s, 6)}
          <body name="b7" pos="0 0 0.4">
            <geom type="sphere" size="0.1" pos="0 0 0.1" mass="2"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def _load(tmp_path: Path, text: str) -> retempo.Robot:
    path = tmp_path / "nameless.xml"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RobotWarning)  # no velocity limits in the file
        return load_robot(path)


@pytest.mark.parametrize("mirror", [False, True])
def test_roles_come_from_geometry_when_names_say_nothing(tmp_path, mirror):
    robot = _load(tmp_path, nameless_humanoid(mirror))
    roles = find_roles(robot.model(), "nameless")
    # REP 103: +y is left; mirrored, the arm built as "5" is on the right.
    left, right = ("6", "5") if mirror else ("5", "6")
    assert roles.arms["left"].side_from == "geometry"
    assert sorted(roles.legs) == ["b10", "b20"]
    assert roles.chest == "b4"
    assert roles.waist == ["j30", "j40", "j41"]
    assert roles.neck == [] and roles.neck_body is None
    for side, k in (("left", left), ("right", right)):
        arm = roles.arms[side]
        # The shoulder is the 2-joint one (not the clavicle), the twist half way
        # down the upper arm is skipped, the forearm twist too.
        assert (arm.shoulder, arm.elbow, arm.wrist) == (f"b{k}2", f"b{k}4", f"b{k}6")
        # Up to the wrist; the gripper 5 cm beyond it is not driven.
        assert arm.joints == [f"j{k}{i}" for i in range(7)]
    assert "torso" not in roles.segments
    assert set(robot.upper_body) == set(roles.upper_body)
    assert robot.segments == roles.segments
    assert robot.metadata["roles"] == "tree"


def test_names_that_say_the_side_win_over_geometry(tmp_path):
    text = nameless_humanoid().replace('name="b50"', 'name="right_clavicle"')
    text = text.replace('name="b60"', 'name="left_clavicle"')
    roles = find_roles(_load(tmp_path, text).model(), "named")
    assert roles.arms["left"].root == "left_clavicle"
    assert roles.arms["left"].side_from == "names"
    assert roles.arms["left"].shoulder == "b62"  # on the -y side, as its name says


def test_two_arms_named_for_one_side_are_told_apart_by_geometry(tmp_path):
    text = nameless_humanoid().replace('name="b50"', 'name="left_arm_a"')
    text = text.replace('name="b60"', 'name="left_arm_b"')
    robot = _load(tmp_path, text)
    with pytest.warns(RobotWarning, match="both arms .* are named left; telling them apart"):
        roles = find_roles(robot.model(), "twins")
    assert roles.arms["left"].root == "left_arm_a"  # the one on +y
    assert roles.arms["left"].side_from == "geometry"


def test_a_robot_without_two_arms_falls_back_to_names(tmp_path):
    text = nameless_humanoid()
    start = text.index('<body name="b60"')
    end = text.index('<body name="b7"')
    one_arm = text[:start] + text[end:]
    with pytest.raises(RetempoError, match="found no two arms"):
        find_roles(_load(tmp_path, one_arm).model(), "one-armed")
    assert _load(tmp_path, one_arm).metadata["roles"].startswith("names: ")


def test_the_torso_without_a_neck_turns_with_the_chest(tmp_path, shared):
    """Without a neck joint the spine runs to between the shoulders: the waist
    follows the human's chest instead of sitting on its limits."""
    robot = _load(tmp_path, nameless_humanoid())
    cmu = shared / "data" / "cmu"
    motion = retempo.load_motion(cmu / "05_09.amc", skeleton=cmu / "05.asf", fps=120.0)
    traj, report = retempo.retarget(motion, robot, report=True)
    waist = [robot.joint_index(j) for j in ("j30", "j40", "j41")]
    q = traj.positions[:, waist]
    lo = robot.limits.lower[waist]
    hi = robot.limits.upper[waist]
    at_limit = np.mean((q <= lo + 1e-3) | (q >= hi - 1e-3))
    assert at_limit < 0.05, at_limit
    assert (np.ptp(q, axis=0) > 0.05).all()  # every waist joint moves
    assert report.median_error()["torso"] < 5.0


def _named_robots() -> list[str]:
    return retempo.robots()


def test_every_named_robot_has_its_arms(tmp_path):
    names = _named_robots()
    for name in names:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RobotWarning)
            robot = load_robot(name)
        for seg in ("left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm"):
            assert seg in robot.segments, (name, seg)
        roles = find_roles(robot.model(), name)
        # The bundled tables agree with the tree: same joints, and each segment
        # joins the same points in the zero pose.
        assert set(roles.upper_body) == set(robot.upper_body), name
        model = robot.model()
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)

        def at(body: str, model=model, data=data) -> np.ndarray:
            return data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)]

        for seg, (a, b) in roles.segments.items():
            ta, tb = robot.segments[seg]
            np.testing.assert_allclose(at(a), at(ta), atol=1e-9, err_msg=f"{name} {seg}")
            np.testing.assert_allclose(at(b), at(tb), atol=1e-9, err_msg=f"{name} {seg}")


def test_hrp4c_roles_from_the_tree():
    if not HRP4C.is_file():
        pytest.skip(f"HRP-4C URDF not available at {HRP4C}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RobotWarning)
        robot = load_robot(HRP4C)
    assert robot.metadata["roles"] == "tree"
    roles = find_roles(robot.model(), "HRP-4C")
    assert roles.neck == ["NECK_Y", "NECK_R", "NECK_P"]  # the face joints are not driven
    assert roles.arms["left"].joints[-1] == "L_WRIST_R"  # the hand joints are not


# Robots whose median arm-direction error on 05_09 is still above 10 degrees
# (issue 16): their shoulder ranges bind in most frames (iCub) or the roles
# are not yet right for every motion.
_ABOVE_10_DEG = {"talos", "romeo", "icub", "simple_humanoid"}


@pytest.mark.parametrize("name", _named_robots())
def test_every_named_robot_dances_within_its_limits(name, shared):
    from retempo.testing import assert_within_limits

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RobotWarning)
        robot = load_robot(name)
    cmu = shared / "data" / "cmu"
    motion = retempo.load_motion(cmu / "05_09.amc", skeleton=cmu / "05.asf", fps=120.0)
    traj, report = retempo.retarget(motion, robot, report=True)
    result = retempo.scale(traj, retempo.beats.from_motion(motion), speed=1.5, robot=robot)
    assert result.report.feasible
    assert_within_limits(result, robot.limits)
    errors = report.median_error()
    worst = max(
        errors[s] for s in ("left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm")
    )
    if name in _ABOVE_10_DEG:
        assert worst > 10.0, f"{name} is now within 10 deg: take it out of _ABOVE_10_DEG"
        pytest.xfail(f"{name}: median arm-direction error {worst:.1f} deg (issue 16)")
    assert worst <= 10.0, errors


@pytest.mark.parametrize("name", _named_robots())
def test_every_named_robot_passes_the_conformance_kit_and_stands(name):
    from retempo.testing import check_robot

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RobotWarning)
        robot = load_robot(name)
    check_robot(robot, stand=10.0)


def test_the_conformance_kit_catches_a_broken_robot(tmp_path):
    from retempo.testing import check_robot

    robot = _load(tmp_path, nameless_humanoid())
    broken = retempo.Robot(
        robot.name,
        robot.joint_names,
        robot.limits,
        upper_body=robot.upper_body,
        control_rate=robot.control_rate,
        segments={**robot.segments, "left_forearm": ("b54", "b55")},  # 0 m long
        model_factory=robot.model,
    )
    with pytest.raises(AssertionError, match="segment left_forearm is 0.000 m long"):
        check_robot(broken)
