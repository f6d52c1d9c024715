"""retempo plugin providing the robot ``"hrp2"``: an HRP-2 (Kawada/AIST) MJCF model
written for retempo from published figures (sources in the plugin README).

>>> import retempo
>>> robot = retempo.load_robot("hrp2")
>>> robot.control_rate
200.0
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from retempo import JointLimits, RetempoError, Robot
from retempo.hookspecs import hookimpl

from . import spec

__all__ = ["MJCF_PATH", "SEGMENTS", "make_robot", "register_robots"]

MJCF_PATH = Path(__file__).with_name("hrp2.xml")
"""The model, generated from :mod:`retempo_hrp2.spec` by :mod:`retempo_hrp2.build`."""

SEGMENTS: dict[str, tuple[str, str]] = {
    # (proximal body, distal body): the segment runs between the two body origins.
    "left_upper_arm": ("LARM_LINK2", "LARM_LINK3"),  # shoulder -> elbow
    "left_forearm": ("LARM_LINK3", "LARM_LINK5"),  # elbow -> wrist
    "right_upper_arm": ("RARM_LINK2", "RARM_LINK3"),
    "right_forearm": ("RARM_LINK3", "RARM_LINK5"),
    "torso": ("BODY", "HEAD_LINK0"),  # waist -> neck
    "chest": ("CHEST_LINK1", "HEAD_LINK0"),
    "left_thigh": ("LLEG_LINK2", "LLEG_LINK3"),  # hip -> knee
    "left_shank": ("LLEG_LINK3", "LLEG_LINK4"),  # knee -> ankle
    "right_thigh": ("RLEG_LINK2", "RLEG_LINK3"),
    "right_shank": ("RLEG_LINK3", "RLEG_LINK4"),
}


def make_robot(**options: Any) -> Robot:
    """The HRP-2 robot: 30 joints (legs, chest, head, arms, 1-DoF grippers) with
    position servos, standing on a floor plane; ``rest_pose`` is half-sitting.

    Takes no options (limit variants come from limit policies, e.g.
    ``retempo.limits_for(robot, "margin", fraction=0.1)``).
    """
    if options:
        raise RetempoError(f"robot 'hrp2' takes no options, got {sorted(options)}")
    limits = JointLimits(
        spec.JOINT_NAMES,
        [j.lower for j in spec.JOINTS],
        [j.upper for j in spec.JOINTS],
        [j.velocity for j in spec.JOINTS],
    )
    return Robot(
        "hrp2",
        spec.JOINT_NAMES,
        limits,
        upper_body=spec.UPPER_BODY,
        control_rate=spec.CONTROL_RATE,
        segments=SEGMENTS,
        rest_pose=spec.REST_POSE,
        mjcf_path=MJCF_PATH,
        default_limit_policy="model",
        metadata={
            "description": "HRP-2 (Kawada/AIST), MJCF written for retempo from published figures",
            "sources": "plugins/retempo-hrp2/README.md",
            "limits_from": "published HRP-2 figures (retempo-hrp2 README, per joint)",
            "control_rate_from": "HRP-2's 5 ms servo period (controlDT=0.005)",
            "root_body": "BODY",
            "root_joint": "WAIST",
            "torso_body": "CHEST_LINK1",
            "floor_geom": "floor",
            "foot_geoms": ("RLEG_SOLE", "LLEG_SOLE"),
            "sole_sites": ("RLEG_SOLE", "LLEG_SOLE"),
            "rest_keyframe": "home",
            "published_mass": spec.PUBLISHED_MASS,
            "range_sources": {j.name: j.range_source for j in spec.JOINTS},
            "velocity_sources": {j.name: j.velocity_source for j in spec.JOINTS},
        },
    )


@hookimpl
def register_robots(register: Any) -> None:
    register("hrp2", make_robot)
