"""Guessing a robot's upper-body joints and arm segments from its joint names
and model: the fallback of :func:`retempo.robot.tree.default_roles` where the
kinematic tree shows no two arms (a single arm, a toy model). Generic
patterns only; a robot's own table belongs in its plugin."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .._optional import import_mujoco

if TYPE_CHECKING:
    pass


# Name patterns shared by URDF/MJCF models of humanoids (ROS and other conventions).
_LOWER = re.compile(r"leg|hip|knee|ankle|toe|foot|crotch|thigh|shin", re.I)


_NOT_DRIVEN = re.compile(
    r"hand|finger|thumb|index|little|middle|ring|grip|eye|lid|brow|mouth|lip|cheek|jaw|"
    r"camera|lidar|laser",
    re.I,
)


_UPPER = re.compile(
    r"chest|waist|torso|trunk|spine|abdomen|neck|head|shoulder|elbow|wrist|arm", re.I
)


_ELBOW = re.compile(r"elbow", re.I)


_WRIST = re.compile(r"wrist", re.I)


_SIDES = {
    "left": re.compile(r"^(L_|LARM|LLEG|LHAND|l_|left)|_[lL]$|[._-]left", re.I),
    "right": re.compile(r"^(R_|RARM|RLEG|RHAND|r_|right)|_[rR]$|[._-]right", re.I),
}


def guess_upper_body(joint_names: Sequence[str]) -> list[str]:
    """The joints that look like waist/chest, neck/head, arm and wrist joints by name
    (legs, hands/fingers and face joints excluded)."""
    return [
        j
        for j in joint_names
        if _UPPER.search(j) and not _LOWER.search(j) and not _NOT_DRIVEN.search(j)
    ]


def _side_of(name: str) -> str | None:
    for side, pat in _SIDES.items():
        if pat.search(name):
            return side
    return None


def guess_segments(model: Any, joint_names: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Segments found from joint names and the kinematic tree.

    The side of a joint comes from its name (``L_``, ``LARM``, ``left``, ``_l``...)
    or else from its body's name. For each side, the elbow joint (``*elbow*``)
    gives the elbow body; the upper arm runs from the topmost
    body of that arm's chain (the shoulder) to the elbow body, and the forearm
    from the elbow body to the first body below it whose origin is over 2 cm
    away and carries a wrist joint (``*wrist*``), or else
    the first over 2 cm away. ``torso`` runs from the root body to the first
    neck/head joint's body when there is one.
    """
    mujoco = import_mujoco()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)

    def body_of(joint: str) -> int:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        return -1 if jid < 0 else int(model.jnt_bodyid[jid])

    def bname(b: int) -> str:
        return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)

    def body_joints(b: int) -> list[str]:
        start, n = model.body_jntadr[b], model.body_jntnum[b]
        return [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, k) for k in range(start, start + n)
        ]

    def side_of_body(b: int) -> str | None:
        for j in body_joints(b):
            if j and _side_of(j):
                return _side_of(j)
        return _side_of(bname(b) or "")

    def side_of_joint(j: str) -> str | None:
        b = body_of(j)
        return _side_of(j) or (side_of_body(b) if b >= 0 else None)

    segs: dict[str, tuple[str, str]] = {}
    for side in ("left", "right"):
        elbows = [j for j in joint_names if _ELBOW.search(j) and side_of_joint(j) == side]
        if not elbows:
            continue
        elbow = body_of(elbows[0])
        if elbow < 0:
            continue
        # Climb while the parent still carries a same-side arm joint: the top is the shoulder.
        shoulder = elbow
        while True:
            parent = int(model.body_parentid[shoulder])
            if parent <= 0:
                break
            # A jointless (fixed) link named for this side still belongs to the arm.
            if side_of_body(parent) != side:
                break
            shoulder = parent
        if shoulder == elbow:
            continue
        segs[f"{side}_upper_arm"] = (bname(shoulder), bname(elbow))
        # Forearm: down the chain to the first body clear of the elbow (a forearm-yaw
        # joint often sits at the elbow itself); prefer one carrying a wrist joint.
        far = -1
        b = elbow
        while True:
            children = [c for c in range(model.nbody) if model.body_parentid[c] == b and c != b]
            if not children:
                break
            b = children[0]
            if np.linalg.norm(data.xpos[b] - data.xpos[elbow]) > 0.02:
                wristy = any(_WRIST.search(j or "") for j in body_joints(b))
                if wristy or far < 0:
                    far = b
                if wristy:
                    break
        if far >= 0:
            segs[f"{side}_forearm"] = (bname(elbow), bname(far))
    necks = [j for j in joint_names if re.search(r"neck|head", j, re.I)]
    if necks:
        nb = body_of(necks[0])
        root = nb
        while model.body_parentid[root] > 0:
            root = int(model.body_parentid[root])
        if nb > 0 and root != nb:
            segs["torso"] = (bname(root), bname(nb))
    # A segment runs between named bodies (an unnamed one cannot be looked up).
    return {k: (a, b) for k, (a, b) in segs.items() if a and b}
