"""Generate ``hrp2.xml`` (MJCF) from :mod:`retempo_hrp2.spec`.

Run ``python -m retempo_hrp2.build`` after editing the spec or the geometry
below; the test suite checks that the shipped XML is what this produces.

Everything here that is not in :mod:`retempo_hrp2.spec` is an assumption
(stated in the plugin README): link shapes (used for self-collision, rendering
and inertia), centre-of-mass offsets, rotor inertias, damping and servo gains.
Inertias are those of a uniform box of the given size around the CoM.
"""

from __future__ import annotations

import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from . import spec

__all__ = ["MJCF_PATH", "build_xml", "main"]

MJCF_PATH = Path(__file__).with_name("hrp2.xml")

Vec = tuple[float, float, float]


@dataclass
class Geom:
    kind: str  # "box" | "capsule" | "sphere"
    size: Sequence[float]  # box half-sizes, capsule/sphere radius
    pos: Vec = (0.0, 0.0, 0.0)
    fromto: Sequence[float] | None = None
    material: str = "shell"
    contact: str = "self"  # "self" (self-collision group), "foot" (floor contact)
    name: str | None = None


@dataclass
class Link:
    name: str
    parent: str
    pos: Vec
    joint: str | None
    mass: float
    com: Vec
    box: Vec  # [m] full size of the uniform box whose inertia the link gets
    geoms: list[Geom] = field(default_factory=list)
    full_inertia: Sequence[float] | None = None  # ixx iyy izz ixy ixz iyz (published)
    sites: list[tuple[str, Vec]] = field(default_factory=list)


# Servo/actuator classes (assumptions): kp [N·m/rad], kv [N·m·s/rad],
# armature = reflected rotor inertia [kg·m²] (harmonic drives, ratio ~100-200),
# damping [N·m·s/rad], effort limit [N·m].
CLASSES: dict[str, dict[str, float]] = {
    "leg": {"kp": 3000, "kv": 60, "armature": 0.2, "damping": 1.0, "effort": 300},
    "leg_yaw_roll": {"kp": 3000, "kv": 60, "armature": 0.2, "damping": 1.0, "effort": 200},
    "chest": {"kp": 3000, "kv": 60, "armature": 0.2, "damping": 1.0, "effort": 0},
    "arm": {"kp": 800, "kv": 20, "armature": 0.05, "damping": 0.5, "effort": 100},
    "wrist": {"kp": 200, "kv": 5, "armature": 0.02, "damping": 0.2, "effort": 30},
    "head": {"kp": 200, "kv": 5, "armature": 0.02, "damping": 0.2, "effort": 0},
    "hand": {"kp": 20, "kv": 0.5, "armature": 0.005, "damping": 0.05, "effort": 10},
}


def joint_class(name: str) -> str:
    if name.startswith(("RLEG", "LLEG")):
        return "leg_yaw_roll" if name[-1] in "015" else "leg"
    if name.startswith("CHEST"):
        return "chest"
    if name.startswith("HEAD"):
        return "head"
    i = int(name[-1])
    return "arm" if i <= 3 else ("wrist" if i <= 5 else "hand")


def _links() -> list[Link]:
    # Long: a table, one Link per body of the model in tree order, read top
    # to bottom like the MJCF it becomes.
    m = spec.LINK_MASSES
    links = [
        Link(
            "BODY",
            "world",
            (0.0, 0.0, spec.THIGH + spec.SHANK + spec.ANKLE_TO_SOLE + 0.001),
            None,
            m["BODY"],
            (0.0, 0.0, 0.0),  # z is solved for in build_xml (published CoM height)
            (0.20, 0.26, 0.40),
            [
                Geom("box", (0.09, 0.125, 0.075), (0.0, 0.0, 0.0)),
                Geom("box", (0.08, 0.10, 0.10), (0.0, 0.0, 0.2), material="trim"),
            ],
        ),
        Link(
            "CHEST_LINK0",
            "BODY",
            spec.BODY_TO_CHEST,
            "CHEST_JOINT0",
            m["CHEST_LINK0"],
            (0.0, 0.0, 0.0),
            (0.08, 0.08, 0.08),
        ),
        Link(
            "CHEST_LINK1",
            "CHEST_LINK0",
            (0.0, 0.0, 0.0),
            "CHEST_JOINT1",
            m["CHEST_LINK1"],
            (0.0, 0.0, 0.12),
            (0.22, 0.30, 0.28),
            [Geom("box", (0.11, 0.15, 0.135), (-0.01, 0.0, 0.135))],
        ),
        Link(
            "HEAD_LINK0",
            "CHEST_LINK1",
            spec.CHEST_TO_HEAD,
            "HEAD_JOINT0",
            m["HEAD_LINK0"],
            (-0.00087533, 0.00426199, -0.00802747),  # [B]
            (0.0, 0.0, 0.0),
            [Geom("capsule", (0.03,), fromto=(0, 0, -0.02, 0, 0, 0.02), material="trim")],
            full_inertia=(0.00039945, 0.00022558, 0.00036246, -0.00000099, 0.00000226, -0.00001181),
        ),
        Link(
            "HEAD_LINK1",
            "HEAD_LINK0",
            (0.0, 0.0, 0.0),
            "HEAD_JOINT1",
            m["HEAD_LINK1"],
            (0.01298846, 0.00008605, 0.07876058),  # [B]
            (0.0, 0.0, 0.0),
            [Geom("box", (0.085, 0.08, 0.093), (0.015, 0.0, 0.093))],
            full_inertia=(0.00539717, 0.00457493, 0.00590682, -0.00002165, 0.00069330, -0.00006372),
        ),
    ]
    for side, s in (("R", -1.0), ("L", 1.0)):
        a, lg = f"{side}ARM", f"{side}LEG"
        cx, cy, cz = spec.CHEST_TO_SHOULDER
        links += [
            Link(
                f"{a}_LINK0",
                "CHEST_LINK1",
                (cx, s * cy, cz),
                f"{a}_JOINT0",
                m[f"{a}_LINK0"],
                (0.0, 0.0, 0.0),
                (0.08, 0.08, 0.08),
                [Geom("sphere", (0.055,), material="trim")],
            ),
            Link(
                f"{a}_LINK1",
                f"{a}_LINK0",
                (0.0, 0.0, 0.0),
                f"{a}_JOINT1",
                m[f"{a}_LINK1"],
                (0.0, 0.0, -0.03),
                (0.08, 0.08, 0.10),
            ),
            Link(
                f"{a}_LINK2",
                f"{a}_LINK1",
                (0.0, 0.0, 0.0),
                f"{a}_JOINT2",
                m[f"{a}_LINK2"],
                (0.0, 0.0, -spec.UPPER_ARM / 2),
                (0.08, 0.08, spec.UPPER_ARM),
                [Geom("capsule", (0.045,), fromto=(0, 0, -0.05, 0, 0, -0.2))],
            ),
            Link(
                f"{a}_LINK3",
                f"{a}_LINK2",
                (0.0, 0.0, -spec.UPPER_ARM),
                f"{a}_JOINT3",
                m[f"{a}_LINK3"],
                (0.0, 0.0, -0.11),
                (0.07, 0.07, 0.22),
                [Geom("capsule", (0.04,), fromto=(0, 0, -0.03, 0, 0, -0.2))],
            ),
            Link(
                f"{a}_LINK4",
                f"{a}_LINK3",
                (0.0, 0.0, -spec.FOREARM),
                f"{a}_JOINT4",
                m[f"{a}_LINK4"],
                (0.0, 0.0, 0.0),
                (0.06, 0.06, 0.06),
            ),
            Link(
                f"{a}_LINK5",
                f"{a}_LINK4",
                (0.0, 0.0, 0.0),
                f"{a}_JOINT5",
                m[f"{a}_LINK5"],
                (0.0, 0.0, -0.05),
                (0.08, 0.04, 0.10),
                [Geom("box", (0.04, 0.02, 0.05), (0.0, 0.0, -0.06), material="trim")],
                sites=[(f"{a}_GRIP", (0.0, 0.0, -spec.WRIST_TO_GRIP))],
            ),
            Link(
                f"{a}_LINK6",
                f"{a}_LINK5",
                (0.0, -s * 0.03, -0.035),
                f"{a}_JOINT6",
                m[f"{a}_LINK6"] + spec.HAND_FINGER_MASS,
                (0.0, 0.0, -0.035),
                (0.04, 0.02, 0.07),
                [Geom("box", (0.015, 0.01, 0.035), (0.0, 0.0, -0.035))],
            ),
            Link(
                f"{lg}_LINK0",
                "BODY",
                (0.0, s * spec.WAIST_TO_HIP_Y, 0.0),
                f"{lg}_JOINT0",
                m[f"{lg}_LINK0"],
                (0.0, 0.0, 0.04),
                (0.08, 0.08, 0.10),
            ),
            Link(
                f"{lg}_LINK1",
                f"{lg}_LINK0",
                (0.0, s * spec.HIP_TO_LEG_Y, 0.0),
                f"{lg}_JOINT1",
                m[f"{lg}_LINK1"],
                (0.0, 0.0, 0.0),
                (0.08, 0.08, 0.08),
            ),
            Link(
                f"{lg}_LINK2",
                f"{lg}_LINK1",
                (0.0, 0.0, 0.0),
                f"{lg}_JOINT2",
                m[f"{lg}_LINK2"],
                (0.0, 0.0, -spec.THIGH / 2),
                (0.10, 0.10, spec.THIGH),
                [Geom("capsule", (0.06,), fromto=(0, 0, -0.06, 0, 0, -0.24))],
            ),
            Link(
                f"{lg}_LINK3",
                f"{lg}_LINK2",
                (0.0, 0.0, -spec.THIGH),
                f"{lg}_JOINT3",
                m[f"{lg}_LINK3"],
                (0.0, 0.0, -0.12),
                (0.09, 0.09, 0.28),
                [Geom("capsule", (0.055,), fromto=(0, 0, -0.04, 0, 0, -0.24), material="trim")],
            ),
            Link(
                f"{lg}_LINK4",
                f"{lg}_LINK3",
                (0.0, 0.0, -spec.SHANK),
                f"{lg}_JOINT4",
                m[f"{lg}_LINK4"],
                (0.0, 0.0, 0.0),
                (0.06, 0.06, 0.06),
            ),
            _foot(lg, m[f"{lg}_LINK5"]),
        ]
    # Body order fixes the qpos order: make it HRP-2's joint order (spec.JOINTS).
    order = [
        "BODY",
        *(f"{s}LEG_LINK{i}" for s in "RL" for i in range(6)),
        "CHEST_LINK0",
        "CHEST_LINK1",
        "HEAD_LINK0",
        "HEAD_LINK1",
        *(f"{s}ARM_LINK{i}" for s in "RL" for i in range(7)),
    ]
    return sorted(links, key=lambda lk: order.index(lk.name))


def _foot(lg: str, mass: float) -> Link:
    half_len, half_wid, half_th = spec.SOLE_LENGTH / 2, spec.SOLE_WIDTH / 2, 0.01
    # The ankle sits HEEL_TO_ANKLE in front of the heel edge [C]; centred sideways (assumption).
    cx = half_len - spec.HEEL_TO_ANKLE
    sole_z = -spec.ANKLE_TO_SOLE
    return Link(
        f"{lg}_LINK5",
        f"{lg}_LINK4",
        (0.0, 0.0, 0.0),
        f"{lg}_JOINT5",
        mass,
        (cx / 2, 0.0, -0.07),
        (spec.SOLE_LENGTH, spec.SOLE_WIDTH, 0.07),
        [
            Geom(
                "box",
                (half_len, half_wid, half_th),
                (cx, 0.0, sole_z + half_th),
                material="sole",
                contact="foot",
                name=f"{lg}_SOLE",
            ),
            Geom("box", (0.045, 0.05, 0.035), (0.0, 0.0, -0.05), material="trim"),
        ],
        # HRP-2's sole frame lies under the ankle [C, D]; its force sensor 8.5 cm below it [A].
        sites=[(f"{lg}_SOLE", (0.0, 0.0, sole_z)), (f"{lg}_FSENSOR", (0.0, 0.0, -0.085))],
    )


def _fmt(values: Sequence[float]) -> str:
    out = []
    for v in values:
        r = round(float(v), 9)
        out.append("0" if r == 0 else f"{r:.9g}")
    return " ".join(out)


def _box_inertia(mass: float, box: Vec) -> Vec:
    a, b, c = box
    k = mass / 12.0
    return (k * (b * b + c * c), k * (a * a + c * c), k * (a * a + b * b))


def _hops(links: list[Link]) -> dict[tuple[str, str], int]:
    parent = {lk.name: lk.parent for lk in links}

    def chain(n: str) -> list[str]:
        out = [n]
        while parent.get(out[-1], "world") != "world":
            out.append(parent[out[-1]])
        return out

    dist = {}
    names = [lk.name for lk in links]
    for i, a in enumerate(names):
        ca = chain(a)
        for b in names[i + 1 :]:
            cb = chain(b)
            common = next(x for x in ca if x in cb)
            dist[(a, b)] = ca.index(common) + cb.index(common)
    return dist


def build_xml(body_com_z: float | None = None) -> str:
    """The MJCF text. ``body_com_z`` [m] is BODY's CoM height above the waist;
    by default it is solved so the half-sitting CoM is at the published height."""
    if body_com_z is None:
        body_com_z = _solve_body_com_z()
    links = _links()
    root = ET.Element("mujoco", model="hrp2")
    _options(root)
    _assets_and_defaults(root)
    world = _world(root)
    _bodies(world, links, body_com_z)
    _contacts_actuators_sensors(root, links)
    ET.indent(root, space="  ")
    header = (
        "<!-- HRP-2 for retempo, generated by `python -m retempo_hrp2.build` from\n"
        "     retempo_hrp2/spec.py: do not edit by hand. Sources and assumptions:\n"
        "     plugins/retempo-hrp2/README.md. Keyframe 'home' = half-sitting. -->\n"
    )
    return header + ET.tostring(root, encoding="unicode") + "\n"


def _options(root: ET.Element) -> None:
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", timestep="0.002", integrator="implicitfast")
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="960")
    ET.SubElement(visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.5 0.5 0.5")
    ET.SubElement(visual, "quality", shadowsize="4096")

    custom = ET.SubElement(root, "custom")
    ET.SubElement(custom, "numeric", name="control_rate", data=_fmt([spec.CONTROL_RATE]))
    for j in spec.JOINTS:
        ET.SubElement(custom, "numeric", name=f"velocity_limit:{j.name}", data=_fmt([j.velocity]))


def _assets_and_defaults(root: ET.Element) -> None:
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset,
        "texture",
        name="sky",
        type="skybox",
        builtin="gradient",
        rgb1="0.55 0.65 0.8",
        rgb2="0.08 0.08 0.12",
        width="256",
        height="256",
    )
    ET.SubElement(
        asset,
        "texture",
        name="grid",
        type="2d",
        builtin="checker",
        rgb1="0.82 0.84 0.86",
        rgb2="0.62 0.65 0.68",
        width="512",
        height="512",
    )
    ET.SubElement(asset, "material", name="floor", texture="grid", texrepeat="8 8")
    ET.SubElement(asset, "material", name="shell", rgba="0.86 0.87 0.9 1")
    ET.SubElement(asset, "material", name="trim", rgba="0.16 0.32 0.62 1")
    ET.SubElement(asset, "material", name="sole", rgba="0.15 0.15 0.15 1")

    default = ET.SubElement(root, "default")
    ET.SubElement(
        default, "geom", contype="2", conaffinity="2", condim="3", friction="1 0.005 0.0001"
    )
    for cls, p in CLASSES.items():
        d = ET.SubElement(default, "default", {"class": cls})
        ET.SubElement(d, "joint", armature=_fmt([p["armature"]]), damping=_fmt([p["damping"]]))
        ET.SubElement(d, "position", kp=_fmt([p["kp"]]), kv=_fmt([p["kv"]]))


def _world(root: ET.Element) -> ET.Element:
    world = ET.SubElement(root, "worldbody")
    # The floor collides with everything (conaffinity 1|2); feet (1) only touch the floor
    # and each other, the other links (2) touch each other and the floor.
    ET.SubElement(
        world,
        "geom",
        name="floor",
        type="plane",
        size="0 0 0.05",
        material="floor",
        contype="1",
        conaffinity="3",
    )
    ET.SubElement(
        world,
        "light",
        name="fill",
        directional="true",
        castshadow="false",
        pos="0 0 4",
        dir="0.15 0.1 -1",
        diffuse="0.4 0.4 0.4",
    )
    return world


def _bodies(world: ET.Element, links: list[Link], body_com_z: float) -> None:
    """The kinematic tree: one body per link, with its inertia, joint, geoms
    and sites (and the free joint, lights and cameras on BODY)."""
    joints = {j.name: j for j in spec.JOINTS}
    elements = {"world": world}
    for lk in links:
        attrs = {"name": lk.name, "pos": _fmt(lk.pos)}
        body = ET.SubElement(elements[lk.parent], "body", attrs)
        elements[lk.name] = body
        com = lk.com if lk.name != "BODY" else (lk.com[0], lk.com[1], body_com_z)
        if lk.full_inertia is not None:
            ET.SubElement(
                body,
                "inertial",
                pos=_fmt(com),
                mass=_fmt([lk.mass]),
                fullinertia=_fmt(lk.full_inertia),
            )
        else:
            ET.SubElement(
                body,
                "inertial",
                pos=_fmt(com),
                mass=_fmt([lk.mass]),
                diaginertia=_fmt(_box_inertia(lk.mass, lk.box)),
            )
        if lk.name == "BODY":
            ET.SubElement(body, "freejoint", name="WAIST")
            ET.SubElement(
                body,
                "light",
                name="key",
                mode="trackcom",
                pos="0.6 -0.6 3.5",
                dir="-0.17 0.17 -1",
                cutoff="35",
                diffuse="0.6 0.6 0.6",
            )
            ET.SubElement(
                body,
                "camera",
                name="front",
                mode="trackcom",
                pos="3.2 0 0.35",
                xyaxes="0 1 0 -0.1 0 1",
            )
            ET.SubElement(
                body,
                "camera",
                name="side",
                mode="trackcom",
                pos="0 -3.2 0.35",
                xyaxes="1 0 0 0 0.1 1",
            )
        if lk.joint is not None:
            j = joints[lk.joint]
            ET.SubElement(
                body,
                "joint",
                {
                    "name": j.name,
                    "class": joint_class(j.name),
                    "axis": _fmt(j.axis),
                    "range": _fmt((j.lower, j.upper)),
                },
            )
        for k, g in enumerate(lk.geoms):
            gattrs = {"name": g.name or f"{lk.name}_geom{k}", "type": g.kind}
            gattrs["size"] = _fmt(g.size)
            if g.fromto is not None:
                gattrs["fromto"] = _fmt(g.fromto)
            else:
                gattrs["pos"] = _fmt(g.pos)
            gattrs["material"] = g.material
            if g.contact == "foot":
                gattrs.update(contype="1", conaffinity="1", friction="1 0.02 0.001")
            ET.SubElement(body, "geom", gattrs)
        for sname, spos in lk.sites:
            ET.SubElement(body, "site", name=sname, pos=_fmt(spos), size="0.01")


def _contacts_actuators_sensors(root: ET.Element, links: list[Link]) -> None:
    # Links within three joints of each other overlap by construction (joint housings):
    # their contacts are not self-collisions.
    contact = ET.SubElement(root, "contact")
    with_geoms = {lk.name for lk in links if lk.geoms}
    for (a, b), d in sorted(_hops(links).items()):
        if 1 < d <= 3 and a in with_geoms and b in with_geoms:
            ET.SubElement(contact, "exclude", name=f"{a}:{b}", body1=a, body2=b)

    act = ET.SubElement(root, "actuator")
    for j in spec.JOINTS:
        cls = joint_class(j.name)
        effort = spec.EFFORT.get(j.name, CLASSES[cls]["effort"])
        ET.SubElement(
            act,
            "position",
            {
                "name": j.name,
                "joint": j.name,
                "class": cls,
                "ctrlrange": _fmt((j.lower, j.upper)),
                "forcerange": _fmt((-effort, effort)),
            },
        )

    sensor = ET.SubElement(root, "sensor")
    for lg in ("RLEG", "LLEG"):
        ET.SubElement(sensor, "force", name=f"{lg}_force", site=f"{lg}_FSENSOR")
        ET.SubElement(sensor, "torque", name=f"{lg}_torque", site=f"{lg}_FSENSOR")

    keyframe = ET.SubElement(root, "keyframe")
    qpos = [0.0, 0.0, spec.HALF_SITTING_WAIST_Z, 1.0, 0.0, 0.0, 0.0, *spec.REST_POSE]
    ET.SubElement(keyframe, "key", name="home", qpos=_fmt(qpos), ctrl=_fmt(spec.REST_POSE))


def _solve_body_com_z() -> float:
    """BODY's CoM height above the waist that puts the whole-body CoM at the
    published half-sitting height (the BODY's own CoM is unpublished)."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(build_xml(body_com_z=0.0))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    total = float(model.body_subtreemass[1])
    com_z = float(data.subtree_com[1][2])
    body_mass = spec.LINK_MASSES["BODY"]
    # rounded so that the generated text does not depend on the last bits of float arithmetic
    return round((spec.HALF_SITTING_COM_Z - com_z) * total / body_mass, 6)


def main(argv: Sequence[str] | None = None) -> int:
    """Write ``hrp2.xml`` next to this module (atomically)."""
    args = list(sys.argv[1:] if argv is None else argv)
    target = Path(args[0]) if args else MJCF_PATH
    text = build_xml()
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".hrp2-", suffix=".xml")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; the XML is package data
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
