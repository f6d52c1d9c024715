"""The retempo-hrp2 plugin: HRP-2's MJCF model, its limits, standing balance, entry point."""

from __future__ import annotations

import importlib.metadata
import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="MuJoCo is not installed (pip install mujoco)")
hrp2 = pytest.importorskip(
    "retempo_hrp2", reason="the retempo-hrp2 plugin is not installed (make install)"
)

from retempo_hrp2 import build, spec  # noqa: E402

import retempo  # noqa: E402

# HRP-2's joint names and order, written out independently of the plugin's table.
EXPECTED_JOINTS = [
    *(f"RLEG_JOINT{i}" for i in range(6)),
    *(f"LLEG_JOINT{i}" for i in range(6)),
    "CHEST_JOINT0",
    "CHEST_JOINT1",
    "HEAD_JOINT0",
    "HEAD_JOINT1",
    *(f"RARM_JOINT{i}" for i in range(7)),
    *(f"LARM_JOINT{i}" for i in range(7)),
]

DT = 0.002


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(hrp2.MJCF_PATH))


def _id(model, kind, name):
    i = mujoco.mj_name2id(model, kind, name)
    assert i >= 0, f"{name} not in model"
    return i


def _hinges(model):
    return [
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        for j in range(model.njnt)
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
    ]


def _numeric(model, name):
    i = _id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    return float(model.numeric_data[model.numeric_adr[i]])


def _home(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, _id(model, mujoco.mjtObj.mjOBJ_KEY, "home"))
    mujoco.mj_forward(model, data)
    return data


def _tilt_deg(data, body):
    # angle between the body's z axis and the vertical
    return math.degrees(math.acos(np.clip(data.xmat[body].reshape(3, 3)[2, 2], -1.0, 1.0)))


def test_model_has_hrp2_joints_free_base_and_position_servos(model):
    assert _hinges(model) == EXPECTED_JOINTS
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    assert (
        len(free) == 1 and mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, free[0]) == "WAIST"
    )
    assert model.nv == 6 + 30
    assert model.nu == 30
    for a in range(model.nu):
        joint = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, model.actuator_trnid[a, 0])
        assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) == joint
        kp, kv = model.actuator_gainprm[a, 0], -model.actuator_biasprm[a, 2]
        # a position servo: force = kp * (ctrl - q) - kv * qdot
        assert kp > 0 and model.actuator_biasprm[a, 1] == -kp and kv > 0, joint
    assert spec.JOINT_NAMES == tuple(EXPECTED_JOINTS)


def test_limits_in_model_match_the_table(model):
    for j in spec.JOINTS:
        jid = _id(model, mujoco.mjtObj.mjOBJ_JOINT, j.name)
        assert model.jnt_limited[jid]
        np.testing.assert_allclose(model.jnt_range[jid], [j.lower, j.upper], rtol=0, atol=1e-9)
        aid = _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, j.name)
        np.testing.assert_allclose(model.actuator_ctrlrange[aid], [j.lower, j.upper], atol=1e-9)
        assert _numeric(model, f"velocity_limit:{j.name}") == pytest.approx(
            spec.VELOCITY_LIMITS[j.name], abs=1e-9
        )
    assert _numeric(model, "control_rate") == 200.0


def test_table_holds_the_published_figures():
    by = {j.name: j for j in spec.JOINTS}
    # stack-of-tasks/sot-torque-control robot_data_test.py (hrp2_14_reduced.urdf), in rad
    assert (by["RLEG_JOINT3"].lower, by["RLEG_JOINT3"].upper) == (-0.0349066, 2.61799)
    assert (by["RARM_JOINT0"].lower, by["RARM_JOINT0"].upper) == (-3.14159, 1.0472)
    assert (by["LARM_JOINT1"].lower, by["LARM_JOINT1"].upper) == (-0.174533, 1.65806)
    assert (by["LLEG_JOINT0"].lower, by["LLEG_JOINT0"].upper) == (-0.523599, 0.785398)
    # hpp-rbprm-corba hrp2 URDFs: chest and head velocity limits [rad/s]
    assert by["CHEST_JOINT0"].velocity == 4.40217
    assert by["CHEST_JOINT1"].velocity == 2.3963
    assert by["HEAD_JOINT1"].velocity == 6.87679
    # left limbs mirror the right ones: yaw/roll ranges negated, pitch ranges equal
    for limb, n in (("LEG", 6), ("ARM", 7)):
        for i in range(n):
            r, left = by[f"R{limb}_JOINT{i}"], by[f"L{limb}_JOINT{i}"]
            assert r.axis == left.axis and r.velocity == left.velocity
            if r.axis == (0.0, 1.0, 0.0) or (limb == "ARM" and i != 1):
                assert (left.lower, left.upper) == (r.lower, r.upper)
            else:
                assert (left.lower, left.upper) == (-r.upper, -r.lower)
    for j in spec.JOINTS:
        assert j.lower < j.upper and j.velocity > 0
        assert j.range_source and j.velocity_source


def test_shipped_xml_is_generated_from_the_table():
    assert hrp2.MJCF_PATH.read_text(encoding="utf-8") == build.build_xml(), (
        "hrp2.xml is stale: run `python -m retempo_hrp2.build`"
    )


def test_mass_dimensions_and_centre_of_mass(model):
    total = float(model.body_subtreemass[0])
    links = sum(spec.LINK_MASSES.values()) + 2 * spec.HAND_FINGER_MASS
    assert total == pytest.approx(links, abs=1e-6)
    assert 55.0 < total <= 58.0  # published 58 kg includes what the link list leaves out
    data = _home(model)

    def pos(name):
        return data.xpos[_id(model, mujoco.mjtObj.mjOBJ_BODY, name)]

    def dist(a, b):
        return float(np.linalg.norm(pos(a) - pos(b)))

    # published link lengths: thigh/shank 0.30 m, upper arm/forearm 0.25 m
    assert dist("RLEG_LINK2", "RLEG_LINK3") == pytest.approx(0.30)
    assert dist("LLEG_LINK3", "LLEG_LINK4") == pytest.approx(0.30)
    assert dist("RARM_LINK2", "RARM_LINK3") == pytest.approx(0.25)
    assert dist("LARM_LINK3", "LARM_LINK5") == pytest.approx(0.25)
    # feet 0.19 m apart, waist at 0.6487 m and CoM at 0.814 m in half-sitting
    assert pos("LLEG_LINK5")[1] - pos("RLEG_LINK5")[1] == pytest.approx(0.19)
    assert data.qpos[2] == pytest.approx(0.648702)
    com = data.subtree_com[_id(model, mujoco.mjtObj.mjOBJ_BODY, "BODY")]
    assert com[2] == pytest.approx(0.814, abs=1e-4)
    # the CoM projects inside the support polygon of the two soles
    corners = []
    for side in ("RLEG_SOLE", "LLEG_SOLE"):
        g = _id(model, mujoco.mjtObj.mjOBJ_GEOM, side)
        c, half, rot = data.geom_xpos[g], model.geom_size[g], data.geom_xmat[g].reshape(3, 3)
        for sx in (-1, 1):
            for sy in (-1, 1):
                corners.append(c + rot @ (half * [sx, sy, -1]))
    corners = np.array(corners)
    assert np.allclose(corners[:, 2], 0.0, atol=1e-6)  # soles flat on the floor
    assert corners[:, 0].min() + 0.03 < com[0] < corners[:, 0].max() - 0.03
    assert corners[:, 1].min() + 0.03 < com[1] < corners[:, 1].max() - 0.03


def test_rest_pose_is_half_sitting_and_the_home_keyframe(model):
    robot = hrp2.make_robot()
    rest = dict(zip(robot.joint_names, np.degrees(robot.rest_pose), strict=True))
    assert rest["RLEG_JOINT3"] == pytest.approx(50) and rest["LLEG_JOINT2"] == pytest.approx(-26)
    assert rest["RARM_JOINT1"] == pytest.approx(-10) and rest["LARM_JOINT1"] == pytest.approx(10)
    data = _home(model)
    np.testing.assert_allclose(data.qpos[robot.qpos_indices(model)], robot.rest_pose, atol=1e-8)
    np.testing.assert_allclose(data.ctrl, robot.rest_pose, atol=1e-8)


def test_no_self_collision_in_half_sitting(model):
    data = _home(model)
    floor = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    for _ in range(200):
        mujoco.mj_step(model, data)
    pairs = {
        tuple(
            sorted(
                mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in (c.geom1, c.geom2)
            )
        )
        for c in data.contact[: data.ncon]
    }
    assert pairs == {("LLEG_SOLE", "floor"), ("RLEG_SOLE", "floor")}
    assert all(floor in (c.geom1, c.geom2) for c in data.contact[: data.ncon])


def test_stands_still_for_10_s_on_its_position_servos(model):
    assert model.opt.timestep == pytest.approx(DT)
    data = _home(model)
    robot = hrp2.make_robot()
    qadr = robot.qpos_indices(model)
    body = _id(model, mujoco.mjtObj.mjOBJ_BODY, "BODY")
    chest = _id(model, mujoco.mjtObj.mjOBJ_BODY, "CHEST_LINK1")
    foot = _id(model, mujoco.mjtObj.mjOBJ_BODY, "RLEG_LINK5")
    z0, foot0 = float(data.qpos[2]), data.xpos[foot].copy()
    data.ctrl[:] = robot.rest_pose
    min_z, max_tilt, max_err = z0, 0.0, 0.0
    for _ in range(int(round(10.0 / DT))):
        mujoco.mj_step(model, data)
        min_z = min(min_z, float(data.qpos[2]))
        max_tilt = max(max_tilt, _tilt_deg(data, body), _tilt_deg(data, chest))
        max_err = max(max_err, float(np.abs(data.qpos[qadr] - robot.rest_pose).max()))
    assert np.isfinite(data.qpos).all()
    assert min_z > z0 - 0.02, f"pelvis dropped from {z0:.3f} m to {min_z:.3f} m"
    assert max_tilt < 10.0, f"torso tilted {max_tilt:.1f} deg"
    assert max_err < 0.05, f"servo error {max_err:.3f} rad"
    assert np.linalg.norm(data.xpos[foot] - foot0) < 0.01  # the feet do not slide


def test_servos_track_an_arm_swing_within_the_velocity_limit(model):
    data = _home(model)
    robot = hrp2.make_robot()
    j = robot.joint_index("RARM_JOINT0")
    adr = robot.qpos_indices(model)[j]
    amp, freq = 0.3, 1.0  # peak 1.9 rad/s, under the 2.9 rad/s limit
    assert amp * 2 * math.pi * freq < robot.limits.velocity[j]
    errs = []
    for k in range(int(round(2.0 / DT))):
        target = robot.rest_pose[j] - amp * math.sin(2 * math.pi * freq * k * DT)
        data.ctrl[:] = robot.rest_pose
        data.ctrl[j] = target
        mujoco.mj_step(model, data)
        errs.append(abs(data.qpos[adr] - target))
    assert max(errs) < 0.1
    assert _tilt_deg(data, _id(model, mujoco.mjtObj.mjOBJ_BODY, "BODY")) < 5.0


def test_load_robot_through_the_entry_point():
    eps = importlib.metadata.entry_points(group="retempo")
    assert any(ep.name == "hrp2" and ep.value == "retempo_hrp2" for ep in eps)
    assert "hrp2" in retempo.robots()
    robot = retempo.load_robot("hrp2")
    assert isinstance(robot, retempo.Robot)
    assert list(robot.joint_names) == EXPECTED_JOINTS
    assert robot.control_rate == 200.0
    assert set(robot.upper_body) == {
        n for n in EXPECTED_JOINTS if not n.startswith(("RLEG", "LLEG")) and n[-1] != "6"
    }
    np.testing.assert_array_equal(
        robot.limits.velocity, [spec.VELOCITY_LIMITS[n] for n in EXPECTED_JOINTS]
    )
    assert robot.limits.acceleration is None
    m = robot.model()
    assert _hinges(m) == EXPECTED_JOINTS
    for seg in ("left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm"):
        for b in robot.segments[seg]:
            _id(m, mujoco.mjtObj.mjOBJ_BODY, b)
    limits = retempo.limits_for(robot)
    np.testing.assert_array_equal(limits.upper, robot.limits.upper)


def test_generic_mjcf_loader_reads_the_same_limits():
    from retempo.robot import load_mjcf

    robot, generic = hrp2.make_robot(), load_mjcf(hrp2.MJCF_PATH)
    assert generic.joint_names == robot.joint_names
    for field in ("lower", "upper", "velocity"):
        np.testing.assert_allclose(getattr(generic.limits, field), getattr(robot.limits, field))
    assert generic.control_rate == robot.control_rate
    np.testing.assert_allclose(generic.rest_pose, robot.rest_pose, atol=1e-8)


def test_unknown_option_is_an_error_naming_it():
    with pytest.raises(retempo.RetempoError, match="colour"):
        retempo.load_robot("hrp2", colour="red")
