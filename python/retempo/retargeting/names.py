"""Human joint roles and the name maps that find them in CMU ASF, Character
Creator, Mixamo and generic BVH skeletons."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from ..errors import RetempoError

if TYPE_CHECKING:
    from ..motion import Motion


ROLES = (
    "hips",
    "neck",
    "head",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
)
"""Human joints retargeting needs. ``hips``: pelvis joint (its rotation is the
pelvis frame, its position the bottom of the spine); ``neck``: base of the neck;
``head``: the head joint (its rotation is the head frame); ``*_shoulder``,
``*_elbow``, ``*_wrist``: the joints at the shoulder, elbow and wrist (the
upper arm runs from shoulder to elbow, the forearm from elbow to wrist)."""


def _bvh_map(prefix: str, hips: str, neck: str, arm: str, fore: str, hand: str) -> dict[str, str]:
    m = {"hips": f"{prefix}{hips}", "neck": f"{prefix}{neck}", "head": f"{prefix}Head"}
    for side, s in (("left", "Left"), ("right", "Right")):
        m[f"{side}_shoulder"] = f"{prefix}{s}{arm}"
        m[f"{side}_elbow"] = f"{prefix}{s}{fore}"
        m[f"{side}_wrist"] = f"{prefix}{s}{hand}"
    return m


DEFAULT_NAME_MAPS: Mapping[str, Mapping[str, str]] = {
    # CMU ASF: a joint sits at the start of its bone (lhumerus at the shoulder,
    # lradius at the elbow, lwrist at the wrist, lowerneck at the neck base).
    "cmu": {
        "hips": "root",
        "neck": "lowerneck",
        "head": "head",
        "left_shoulder": "lhumerus",
        "left_elbow": "lradius",
        "left_wrist": "lwrist",
        "right_shoulder": "rhumerus",
        "right_elbow": "rradius",
        "right_wrist": "rwrist",
    },
    "character_creator": {
        "hips": "CC_Base_Pelvis",
        "neck": "CC_Base_NeckTwist01",
        "head": "CC_Base_Head",
        "left_shoulder": "CC_Base_L_Upperarm",
        "left_elbow": "CC_Base_L_Forearm",
        "left_wrist": "CC_Base_L_Hand",
        "right_shoulder": "CC_Base_R_Upperarm",
        "right_elbow": "CC_Base_R_Forearm",
        "right_wrist": "CC_Base_R_Hand",
    },
    "mixamo": _bvh_map("mixamorig:", "Hips", "Neck", "Arm", "ForeArm", "Hand"),
    "generic": _bvh_map("", "Hips", "Neck", "Arm", "ForeArm", "Hand"),
}
"""Name maps tried, in order, by :func:`detect_name_map`."""


def detect_name_map(motion: Motion) -> dict[str, str]:
    """The first map of :data:`DEFAULT_NAME_MAPS` whose joints are all in ``motion``
    (exact names, then case-insensitive).

    Raises:
        RetempoError: no default map fits; names the joints missing from the
            closest map and how to pass ``name_map=``.
    """
    names = motion.joint_names
    lower = {n.lower(): n for n in names}
    best: tuple[int, str, list[str]] | None = None
    for key, nmap in DEFAULT_NAME_MAPS.items():
        resolved: dict[str, str] = {}
        missing: list[str] = []
        for role, joint in nmap.items():
            if joint in names:
                resolved[role] = joint
            elif joint.lower() in lower:
                resolved[role] = lower[joint.lower()]
            else:
                missing.append(f"{role} -> '{joint}'")
        if not missing:
            return resolved
        if best is None or len(missing) < best[0]:
            best = (len(missing), key, missing)
    assert best is not None
    _, key, missing = best
    raise RetempoError(
        f"retarget: the skeleton has no joint {missing[0].split(' -> ')[1]} (role "
        f"'{missing[0].split(' -> ')[0]}' of the closest default name map '{key}'; also missing: "
        f"{', '.join(missing[1:]) or 'none'}); pass name_map={{role: joint name}} with the roles "
        f"{', '.join(ROLES)}"
    )


def resolve_name_map(motion: Motion, name_map: Mapping[str, str] | None) -> dict[str, int]:
    if name_map is None:
        nmap = detect_name_map(motion)
    else:
        if not isinstance(name_map, Mapping):
            raise RetempoError("name_map: expected a mapping {role: joint name}")
        unknown = sorted(set(name_map) - set(ROLES))
        if unknown:
            raise RetempoError(f"name_map: unknown role '{unknown[0]}' (roles: {', '.join(ROLES)})")
        nmap = {}
        lower = {n.lower(): n for n in motion.joint_names}
        for role in ROLES:
            if role in name_map:
                nmap[role] = str(name_map[role])
                continue
            # Roles left out: the first default map's name found in the skeleton.
            tried = [m[role] for m in DEFAULT_NAME_MAPS.values()]
            found = [lower[t.lower()] for t in tried if t.lower() in lower]
            if not found:
                raise RetempoError(
                    f"retarget: the skeleton has no joint for role '{role}' (tried "
                    f"{', '.join(repr(t) for t in tried)}); add '{role}' to name_map="
                )
            nmap[role] = found[0]
    out: dict[str, int] = {}
    names = motion.joint_names
    for role in ROLES:
        joint = nmap[role]
        if joint not in names:
            raise RetempoError(
                f"retarget: the skeleton has no joint '{joint}' (role '{role}'); pass "
                f"name_map={{'{role}': '<joint name>', ...}} (roles: {', '.join(ROLES)})"
            )
        out[role] = names.index(joint)
    return out
