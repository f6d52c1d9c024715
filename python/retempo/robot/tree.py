"""Joint roles of a humanoid found from its kinematic tree and its geometry in
the zero pose, not from names: the limbs, the chest both arms hang from, the
shoulder, elbow and wrist of each arm, the waist and neck joints.

The method (:func:`find_roles`):

1. **Limbs.** A body is *heavy* when its subtree holds at least
   :data:`LIMB_JOINTS` hinge joints and spans :data:`LIMB_REACH` of the
   robot's height (so a hand's fingers are no limbs). A body with two or more heavy children
   branches; the limbs are the heavy children of branching bodies with no
   branching below them. A humanoid has four or five: two legs on the pelvis,
   two arms (and sometimes a head with a jaw or eyes) on the chest.
2. **Legs, arms, head.** Positions are taken in the root body's frame, which
   URDF and MJCF humanoids set up as x forward, y left, z up (ROS REP 103).
   Legs are the limbs whose far end lies below the root. Of the rest, the arms
   are the pair furthest apart sideways, on opposite sides; a remaining limb
   on the chest is the head. Left and right come from the names when they say
   (``l_``, ``left``, ``L_``...), else from the side of y.
3. **One arm.** Its chain runs from the limb's first body to its deepest body,
   following the child with the most joints. A joint is a *twist* of a link
   when its axis runs within :data:`TWIST_DEG` of the link. The elbow is the
   joint, not a twist of either the upper arm or the forearm, that lies
   furthest from both ends of the arm (the larger of its two distances is
   the smaller one). The shoulder point is the last joint before the elbow,
   at least :data:`SAME_POINT` from it, that is not a twist of the upper arm
   (an upper-arm yaw half way down the arm is skipped, a clavicle joint before
   the shoulder is not used); the wrist is the first joint after the elbow,
   at least :data:`SAME_POINT` from it, that is not a twist of the forearm.
4. **Upper body.** The joints between the root and the chest (waist), on the
   chest's path to the head up to its first branching (neck), and along each
   arm's chain up to the wrist and within :data:`SAME_POINT` of it (so grippers
   and fingers beyond the wrist are left out).

Segments name the bodies whose origins the segment joins, as
:attr:`retempo.Robot.segments` does: ``*_upper_arm`` from the shoulder joint's
body to the elbow joint's body, ``*_forearm`` from the elbow's to the wrist's,
``torso`` from the root to the first neck joint's body (absent without a neck
joint: retargeting then takes the middle of the shoulders as the top of the
spine).
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._optional import import_mujoco
from ..errors import RetempoError
from .files import RobotWarning

LIMB_JOINTS = 3
"""Hinge joints a subtree needs to count as a limb (shoulder 2 + elbow)."""

LIMB_REACH = 0.1
"""Share of the robot's height a subtree must span to count as a limb (hands
and their fingers span less)."""

TWIST_DEG = 30.0
"""[deg] A joint whose axis runs within this of a link twists that link."""

SAME_POINT = 0.03
"""[m] Joints closer than this sit at the same place (one shoulder, one wrist)."""

_SIDE_NAMES = {
    "left": re.compile(r"(^|[._-])(l|left)([._-]|$)|^l(?=[A-Z_])|^L(?=ARM|LEG|_)|left", re.I),
    "right": re.compile(r"(^|[._-])(r|right)([._-]|$)|^r(?=[A-Z_])|^R(?=ARM|LEG|_)|right", re.I),
}


@dataclass
class ArmRoles:
    """One arm: the bodies and joints :func:`find_roles` found."""

    root: str
    """First body of the limb (below the chest)."""
    shoulder: str
    """Body of the shoulder joint (the upper arm starts at its origin)."""
    elbow: str
    """Body of the elbow joint."""
    wrist: str
    """Body of the wrist joint (or the arm's last body when it has none)."""
    joints: list[str]
    """Arm joints from the chest to the wrist, in chain order."""
    side_from: str
    """How left or right was told: ``"names"`` or ``"geometry"``."""


@dataclass
class Roles:
    """What :func:`find_roles` found in a humanoid's tree."""

    root: str
    chest: str
    """The lowest body both arms hang from."""
    arms: dict[str, ArmRoles]
    """``"left"`` and ``"right"``."""
    waist: list[str]
    """Joints between the root and the chest."""
    neck: list[str]
    """Joints from the chest up to the head."""
    legs: list[str] = field(default_factory=list)
    """First body of each leg."""
    neck_body: str | None = None
    """Body of the first neck joint, or None without one."""

    @property
    def upper_body(self) -> list[str]:
        """Waist, neck and arm joints: what the scaler drives."""
        return self.waist + self.neck + self.arms["left"].joints + self.arms["right"].joints

    @property
    def segments(self) -> dict[str, tuple[str, str]]:
        """``{segment: (proximal body, distal body)}`` as :attr:`retempo.Robot.segments`."""
        out: dict[str, tuple[str, str]] = {}
        for side, arm in self.arms.items():
            out[f"{side}_upper_arm"] = (arm.shoulder, arm.elbow)
            out[f"{side}_forearm"] = (arm.elbow, arm.wrist)
        if self.neck_body is not None:
            out["torso"] = (self.root, self.neck_body)
        return out


class _Tree:
    """The model's bodies and hinge joints in the zero pose, in the root body's frame."""

    def __init__(self, model: Any) -> None:
        mujoco = import_mujoco()
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        self.n = int(model.nbody)
        self.parent = [int(p) for p in model.body_parentid]
        self.children: list[list[int]] = [[] for _ in range(self.n)]
        for b in range(1, self.n):
            self.children[self.parent[b]].append(b)
        self.names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(self.n)
        ]
        free = [int(model.jnt_bodyid[j]) for j in range(model.njnt) if model.jnt_type[j] == 0]
        self.root = free[0] if free else (self.children[0][0] if self.children[0] else 0)
        rot = data.xmat[self.root].reshape(3, 3)
        origin = data.xpos[self.root]
        self.pos = (data.xpos - origin) @ rot
        hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
        # Per body: (joint name, anchor, axis) of its hinges, in the root frame.
        self.joints: list[list[tuple[str, Any, Any]]] = [[] for _ in range(self.n)]
        for j in range(model.njnt):
            if int(model.jnt_type[j]) != hinge:
                continue
            b = int(model.jnt_bodyid[j])
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or ""
            self.joints[b].append((name, (data.xanchor[j] - origin) @ rot, data.xaxis[j] @ rot))
        self.count = [0] * self.n  # hinges in each subtree
        self.reach = [0.0] * self.n  # furthest body origin in each subtree [m]
        for b in reversed(range(self.n)):
            self.count[b] += len(self.joints[b])
            for c in self.children[b]:
                far = float(np.linalg.norm(self.pos[c] - self.pos[b])) + self.reach[c]
                self.reach[b] = max(self.reach[b], far)
            if b > 0:
                self.count[self.parent[b]] += self.count[b]
        z = self.pos[1:, 2] if self.n > 1 else self.pos[:, 2]
        self.height = float(z.max() - z.min()) if z.size else 0.0

    def heavy(self, b: int) -> bool:
        return self.count[b] >= LIMB_JOINTS and self.reach[b] >= LIMB_REACH * self.height

    def branches(self, b: int) -> bool:
        return sum(self.heavy(c) for c in self.children[b]) >= 2

    def subtree(self, b: int) -> list[int]:
        out, stack = [], [b]
        while stack:
            x = stack.pop()
            out.append(x)
            stack.extend(self.children[x])
        return out

    def path(self, top: int, b: int) -> list[int]:
        """Bodies from below ``top`` down to ``b``."""
        out = []
        while b != top and b > 0:
            out.append(b)
            b = self.parent[b]
        return out[::-1]

    def chain(self, b: int) -> list[int]:
        """``b`` and its descendants along the child with the most joints (then
        the furthest one)."""
        out = [b]
        while self.children[b]:
            b = max(
                self.children[b],
                key=lambda c: (self.count[c], float(np.linalg.norm(self.pos[c] - self.pos[b]))),
            )
            out.append(b)
        return out


def _twist(axis: Any, link: Any) -> bool:
    length = float(np.linalg.norm(link))
    if length < SAME_POINT:
        return False
    return abs(float(np.dot(axis, link))) / length > math.cos(math.radians(TWIST_DEG))


def _side_by_name(tree: _Tree, bodies: list[int]) -> str | None:
    votes = {"left": 0, "right": 0}
    for b in bodies:
        for name in [tree.names[b]] + [j[0] for j in tree.joints[b]]:
            sides = [s for s, pat in _SIDE_NAMES.items() if pat.search(name)]
            if len(sides) == 1:
                votes[sides[0]] += 1
    if votes["left"] == votes["right"]:
        return None
    return "left" if votes["left"] > votes["right"] else "right"


def _arm(tree: _Tree, limb: int, where: str) -> tuple[int, int, int, list[str]]:
    """(shoulder body, elbow body, wrist body, joints) of the arm from ``limb``."""
    chain = tree.chain(limb)
    hinges = [(b, name, p, a) for b in chain for (name, p, a) in tree.joints[b]]
    if len(hinges) < 2:
        raise RetempoError(f"{where}: the arm from body {tree.names[limb]!r} has under 2 joints")
    start, tip = hinges[0][2], tree.pos[chain[-1]]
    best, elbow = -1.0, -1
    for k, (_, _, p, a) in enumerate(hinges):
        upper, fore = p - start, tip - p
        if _twist(a, upper) or _twist(a, fore):
            continue
        reach = min(float(np.linalg.norm(upper)), float(np.linalg.norm(fore)))
        if reach > best:
            best, elbow = reach, k
    if elbow < 0 or best < SAME_POINT:
        raise RetempoError(
            f"{where}: found no elbow on the arm from body {tree.names[limb]!r} (a joint away "
            "from both ends of the arm, across it); pass segments= or a robot spec"
        )
    pe = hinges[elbow][2]
    shoulder = next(
        (
            h
            for h in reversed(hinges[:elbow])
            if np.linalg.norm(pe - h[2]) >= SAME_POINT and not _twist(h[3], pe - h[2])
        ),
        hinges[0],
    )
    wrist = next(
        (
            h
            for h in hinges[elbow + 1 :]
            if np.linalg.norm(h[2] - pe) >= SAME_POINT and not _twist(h[3], h[2] - pe)
        ),
        None,
    )
    if wrist is None:
        wrist_body, last = chain[-1], len(hinges)
    else:
        wrist_body = wrist[0]
        # Joints right at the wrist belong to it; further ones (grippers) do not.
        last = hinges.index(wrist) + 1
        while last < len(hinges) and np.linalg.norm(hinges[last][2] - wrist[2]) < SAME_POINT:
            last += 1
    return shoulder[0], hinges[elbow][0], wrist_body, [h[1] for h in hinges[:last]]


def find_roles(model: Any, name: str = "robot") -> Roles:
    """The joint roles of the humanoid MuJoCo ``model`` (see the module's
    docstring for the method).

    Raises:
        RetempoError: the tree has no two arms (naming what it found), or an
            arm has no elbow; pass ``segments=`` and ``upper_body=`` (or a
            robot spec) instead.
    """
    tree = _Tree(model)
    where = f"robot {name!r}"
    limbs = [
        c
        for b in range(tree.n)
        if tree.branches(b)
        for c in tree.children[b]
        if tree.heavy(c) and not any(tree.branches(x) for x in tree.subtree(c))
    ]

    def lowest(c: int) -> float:
        return min(float(tree.pos[x][2]) for x in tree.subtree(c))

    # Legs: the two limbs whose ends lie lowest, clearly below every other
    # limb's (hands hang higher than feet); an upper body has none.
    ordered = sorted(limbs, key=lowest)
    legs: list[int] = []
    if len(ordered) >= 3:
        gap = lowest(ordered[2]) - lowest(ordered[1])
        if gap >= LIMB_REACH * tree.height:
            legs = ordered[:2]
    others = [c for c in limbs if c not in legs]
    pairs = [
        (abs(float(tree.pos[a][1] - tree.pos[b][1])), a, b)
        for i, a in enumerate(others)
        for b in others[i + 1 :]
    ]
    if not pairs:
        found = ", ".join(repr(tree.names[c]) for c in limbs) or "none"
        raise RetempoError(
            f"{where}: found no two arms in the kinematic tree (limbs: {found}); pass "
            "segments= and upper_body= or a robot spec"
        )
    _, a, b = max(pairs)
    named = {c: _side_by_name(tree, tree.subtree(c)) for c in (a, b)}
    side_a, side_b = named[a], named[b]
    sides: dict[str, int]
    if side_a and side_b and side_a != side_b:
        sides = {side_a: a, side_b: b}
        told = "names"
    else:
        left, right = (a, b) if tree.pos[a][1] > tree.pos[b][1] else (b, a)
        sides = {"left": left, "right": right}
        told = "geometry"
        if named[a] and named[a] == named[b]:
            warnings.warn(
                f"{where}: both arms ({tree.names[a]!r}, {tree.names[b]!r}) are named "
                f"{named[a]}; telling them apart by the side of y (left is +y)",
                RobotWarning,
                stacklevel=2,
            )
    arm_tops = [tree.path(0, sides[s]) for s in ("left", "right")]
    common = [x for x in arm_tops[0] if x in arm_tops[1]]
    chest = common[-1] if common else tree.root
    arms = {}
    for side, limb in sides.items():
        shoulder, elbow, wrist, joints = _arm(tree, limb, f"{where} {side} arm")
        between = [j[0] for x in tree.path(chest, limb)[:-1] for j in tree.joints[x]]
        arms[side] = ArmRoles(
            root=tree.names[limb],
            shoulder=tree.names[shoulder],
            elbow=tree.names[elbow],
            wrist=tree.names[wrist],
            joints=between + joints,
            side_from=told,
        )
    waist = [j[0] for x in tree.path(tree.root, chest) for j in tree.joints[x]]
    # Neck: from the chest up the child that is no arm, to the first branching.
    neck: list[str] = []
    neck_body = None
    heads = [c for c in tree.children[chest] if c not in (sides["left"], sides["right"])]
    heads = [c for c in heads if tree.count[c] > 0 and c not in legs]
    if heads:
        x = max(heads, key=lambda c: max(float(tree.pos[y][2]) for y in tree.subtree(c)))
        while True:
            for j in tree.joints[x]:
                neck.append(j[0])
                if neck_body is None:
                    neck_body = tree.names[x]
            kids = [c for c in tree.children[x] if tree.count[c] > 0]
            if len(kids) != 1:
                break
            x = kids[0]
    return Roles(
        root=tree.names[tree.root],
        chest=tree.names[chest],
        arms=arms,
        waist=waist,
        neck=neck,
        legs=[tree.names[c] for c in legs],
        neck_body=neck_body,
    )


def default_roles(
    model: Any, joint_names: list[str], name: str
) -> tuple[list[str], dict[str, tuple[str, str]], str]:
    """``(upper_body, segments, how)`` for a robot file that states neither:
    from :func:`find_roles` (``how`` = ``"tree"``) or, where the tree shows no
    two arms with elbows (a single arm, a toy model), from the joint names
    (:mod:`.guess`; ``how`` is then ``"names: "`` and why the tree did not do)."""
    from .guess import guess_segments, guess_upper_body

    try:
        roles = find_roles(model, name)
    except RetempoError as exc:
        return guess_upper_body(joint_names), guess_segments(model, joint_names), f"names: {exc}"
    known = set(joint_names)
    return [j for j in roles.upper_body if j in known], roles.segments, "tree"
