"""A MuJoCo model from a parsed URDF: meshes converted and found, inertias made
valid, and MuJoCo's errors mapped back to the URDF's lines."""

from __future__ import annotations

import math
import re
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from retempo.errors import RetempoError
from retempo.robot import (
    RobotWarning,
    UnsafePath,
    mujoco_message,
    read_confined,
)

from .meshes import MUJOCO_MESH_FORMATS, MeshFinder, convert_mesh
from .parse import INERTIA, Src, UrdfModel, parse_xml


def _principal(inertia: Any, mass: float) -> tuple[Any, Any, bool]:
    """(principal moments, rotation matrix, repaired?) with positive moments that
    satisfy the triangle inequality, as MuJoCo requires."""
    sym = 0.5 * (inertia + inertia.T)
    if not np.any(sym - np.diag(np.diag(sym))):
        # Already principal: keep the frame (eigh would permute the axes).
        w, v = np.diag(sym).copy(), np.eye(3)
    else:
        w, v = np.linalg.eigh(sym)
    if np.linalg.det(v) < 0:
        v[:, 0] = -v[:, 0]
    floor = max(1e-9, 1e-3 * float(np.max(np.abs(w))), 1e-6 * mass)
    fixed = np.maximum(w, floor)
    i = int(np.argmax(fixed))
    others = float(fixed.sum() - fixed[i])
    if fixed[i] > others:
        fixed[i] = others
    return fixed, v, bool(np.any(np.abs(fixed - w) > 1e-12 * max(1.0, float(np.abs(w).max()))))


def _binary_stl(data: bytes | None) -> bool:
    """Whether ``data`` has a binary STL's size: an 80-byte header, a triangle
    count and 50 bytes per triangle (an ASCII STL does not)."""
    if data is None or len(data) < 84:
        return False
    return len(data) == 84 + 50 * int.from_bytes(data[80:84], "little")


def _origin(el: ET.Element | None) -> tuple[Any, Any]:
    # Values were checked (and normalised) by parse_urdf.
    if el is None:
        return np.zeros(3), np.eye(3)
    xyz = np.array([float(x) for x in (el.get("xyz") or "0 0 0").split()])
    rpy = [float(x) for x in (el.get("rpy") or "0 0 0").split()]
    # URDF rpy: fixed-axis roll, pitch, yaw = extrinsic x-y-z.
    return xyz, Rotation.from_euler("xyz", rpy).as_matrix()


def _set_origin(parent: ET.Element, xyz: Any, rot: Any, lines: dict[Any, int]) -> None:
    for old in parent.findall("origin"):
        parent.remove(old)
    with warnings.catch_warnings():
        # At gimbal lock scipy still returns angles that give the same rotation.
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(rot).as_euler("xyz")
    el = ET.Element("origin", xyz=" ".join(repr(float(x)) for x in xyz))
    el.set("rpy", " ".join(repr(float(x)) for x in rpy))
    parent.insert(0, el)
    if parent in lines:
        lines[el] = lines[parent]


def _clone(el: Any, lines: Mapping[Any, int], out: dict[Any, int]) -> Any:
    """Deep copy of ``el`` whose elements keep their source lines (in ``out``)."""
    new = ET.Element(el.tag, dict(el.attrib))
    new.text, new.tail = el.text, el.tail
    if el in lines:
        out[new] = lines[el]
    for child in el:
        new.append(_clone(child, lines, out))
    return new


@dataclass
class _Prepared:
    xml: str
    assets: dict[str, bytes]
    replaced: list[str]
    converted: list[str]
    repaired: list[str]
    # For mapping MuJoCo's errors back to the user's file:
    xml_lines: dict[Any, int]  # (tag, line) or line in `xml` -> line in the user's file
    geom_lines: dict[str, list[int | None]]  # link -> lines of its collision geoms, in order
    mesh_lines: dict[str, int]  # asset name -> line of its <mesh>
    asset_names: dict[str, str]  # asset name -> filename as the URDF wrote it


def _principal_inertial(
    inertial: Any, lname: str, repaired: list[str], lines: dict[Any, int]
) -> tuple[Any, Any, Any] | None:
    """Rewrites a link's ``<inertial>`` in its principal frame (always valid
    for MuJoCo; a repaired tensor adds the link to ``repaired``). Returns the
    ``(xyz, axes, size)`` of the box of uniform density with those moments,
    which stands in for a collision mesh that cannot be read, or None."""
    box: tuple[Any, Any, Any] | None = None
    if inertial is None:
        return None
    mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
    mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
    if inertia_el is not None:
        g = {k: float(inertia_el.get(k, "0")) for k in INERTIA}
        tensor = np.array(
            [
                [g["ixx"], g["ixy"], g["ixz"]],
                [g["ixy"], g["iyy"], g["iyz"]],
                [g["ixz"], g["iyz"], g["izz"]],
            ]
        )
        xyz, rot = _origin(inertial.find("origin"))
        tensor = rot @ tensor @ rot.T
        moments, axes, was_repaired = _principal(tensor, mass)
        if was_repaired and mass > 0:
            repaired.append(lname)
        # Write the inertia in its principal frame: always valid for MuJoCo.
        _set_origin(inertial, xyz, axes, lines)
        inertia_el.attrib = {
            "ixx": repr(float(moments[0])),
            "iyy": repr(float(moments[1])),
            "izz": repr(float(moments[2])),
            "ixy": "0",
            "ixz": "0",
            "iyz": "0",
        }
        if mass > 0:
            # Box of uniform density with these moments: a² = 6 (Ib + Ic - Ia) / m.
            # Repaired (degenerate) inertias give needles; cap each side at three
            # times the size of a water-dense cube of the same mass.
            with np.errstate(over="ignore", invalid="ignore"):
                sq = 6.0 / mass * (moments.sum() - 2.0 * moments)
                cap = max(0.02, 3.0 * (mass / 1000.0) ** (1.0 / 3.0))
                size = np.clip(np.sqrt(np.nan_to_num(np.maximum(sq, 0.0))), 0.01, cap)
            box = (xyz, axes, size)
    return box


def _prepare(model: UrdfModel, meshes: MeshFinder) -> _Prepared:
    lines: dict[Any, int] = {}
    root = _clone(model.tree.getroot(), model.lines, lines)
    src = Src(model.path, lines)
    for el in list(root):
        if el.tag in ("gazebo", "transmission", "mujoco"):
            root.remove(el)
    # MuJoCo reads every <material> (colours only); visuals are dropped anyway.
    for parent in list(root.iter()):
        for el in parent.findall("material"):
            parent.remove(el)
    for joint in root.findall("joint"):
        jname = joint.get("name")
        if joint.get("type") == "floating":
            raise src.error(
                joint,
                f"joint {jname!r} is floating: MuJoCo allows a free joint only on the root"
                " link (load_urdf(floating_base=True) adds one)",
            )
        if joint.get("type") == "continuous":
            # MuJoCo would turn lower/upper into a joint range.
            for lim in joint.findall("limit"):
                lim.attrib.pop("lower", None)
                lim.attrib.pop("upper", None)
    assets: dict[str, bytes] = {}
    keys: dict[tuple[str, tuple[float, ...]], str] = {}
    replaced: list[str] = []
    converted: list[str] = []
    repaired: list[str] = []
    mesh_lines: dict[str, int] = {}
    asset_names: dict[str, str] = {}
    geom_lines: dict[str, list[int | None]] = {}
    for link in root.findall("link"):
        lname = link.get("name", "")
        for vis in link.findall("visual"):
            link.remove(vis)
        box = _principal_inertial(link.find("inertial"), lname, repaired, lines)
        for col in link.findall("collision"):
            geom = col.find("geometry")
            mesh = None if geom is None else geom.find("mesh")
            if mesh is None:
                continue
            filename = mesh.get("filename", "")
            where = f"link {lname!r}: <mesh> filename={filename!r}"
            scale = np.array([float(x) for x in (mesh.get("scale") or "1 1 1").split()])
            data: bytes | None = None
            direct = False
            try:
                found = meshes.find(filename)
                if found is not None:
                    direct = found.suffix.lower() in MUJOCO_MESH_FORMATS
                    try:
                        data = read_confined(found) if direct else None
                        if direct and found.suffix.lower() == ".stl" and not _binary_stl(data):
                            direct, data = False, None  # MuJoCo reads binary STL only
                        if not direct:
                            data = convert_mesh(found, scale)
                    except OSError:
                        data = None
            except UnsafePath as exc:
                raise src.error(mesh, f"{where} refused: {exc}") from None
            if found is not None and data is not None:
                ext = found.suffix.lower() if direct else ".stl"
                ident = (str(found), () if direct else tuple(scale))
                key = keys.setdefault(ident, f"retempo_mesh_{len(keys)}{ext}")
                assets[key] = data
                mesh.set("filename", key)
                if not direct:
                    mesh.attrib.pop("scale", None)  # applied by the conversion
                    converted.append(filename)
                if mesh in lines:
                    mesh_lines[key] = lines[mesh]
                asset_names[key] = filename
                continue
            assert geom is not None
            if box is None or any(c.tag == "collision" and c.get("retempo") for c in link):
                link.remove(col)
                replaced.append(filename)
                continue
            xyz, axes, size = box
            geom.remove(mesh)
            new = ET.SubElement(geom, "box", size=" ".join(repr(float(s)) for s in size))
            if geom in lines:
                lines[new] = lines[geom]
            _set_origin(col, xyz, axes, lines)
            col.set("retempo", "primitive")
            replaced.append(filename)
        geom_lines[lname] = [lines.get(c) for c in link.findall("collision")]
    for col in root.iter("collision"):
        col.attrib.pop("retempo", None)
    compiler = ET.Element(
        "compiler",
        discardvisual="true",
        fusestatic="false",
        strippath="false",
        balanceinertia="true",
        boundmass="1e-4",
        boundinertia="1e-9",
        angle="radian",
    )
    mj = ET.Element("mujoco")
    mj.append(compiler)
    root.insert(0, mj)
    xml = ET.tostring(root, encoding="unicode")
    # Lines of the rewritten XML (MuJoCo's parser quotes them) -> lines of the user's file.
    copy, copy_lines = parse_xml(xml.encode(), "<rewritten URDF>")
    xml_lines: dict[Any, int] = {}
    for ours, theirs in zip(root.iter(), copy.iter(), strict=True):
        if ours in lines:
            xml_lines.setdefault((theirs.tag, copy_lines[theirs]), lines[ours])
            xml_lines.setdefault(copy_lines[theirs], lines[ours])
    return _Prepared(
        xml, assets, replaced, converted, repaired, xml_lines, geom_lines, mesh_lines, asset_names
    )


def _element_lines(urdf: UrdfModel) -> dict[str, int]:
    """Line of each named link, joint and collision: what MuJoCo's errors name."""
    out: dict[str, int] = {}
    root = urdf.tree.getroot()
    for el in [*root.findall("link"), *root.findall("joint"), *root.iter("collision")]:
        name, line = el.get("name"), urdf.lines.get(el)
        if name and line:
            out.setdefault(name, line)
    return out


def _annotate(spec: Any, urdf: UrdfModel, prep: _Prepared) -> None:
    """Give MuJoCo's elements the user's line (``info``), which its errors then quote."""
    root = urdf.tree.getroot()
    link_lines = {el.get("name"): urdf.lines.get(el) for el in root.findall("link")}
    joint_lines = {j.name: j.line for j in urdf.joints}
    for body in spec.bodies:
        line = link_lines.get(body.name)
        if line:
            body.info = f"line {line}"
        geoms = list(body.geoms)
        kept = prep.geom_lines.get(body.name, [])
        if len(geoms) == len(kept):
            for geom, gline in zip(geoms, kept, strict=True):
                if gline:
                    geom.info = f"line {gline}"
    for joint in spec.joints:
        # A planar joint becomes <name>_TX, <name>_TY, <name>_RZ.
        line = joint_lines.get(joint.name) or joint_lines.get(
            re.sub(r"_(TX|TY|RZ)$", "", joint.name)
        )
        if line:
            joint.info = f"line {line}"
    for mesh in spec.meshes:
        line = prep.mesh_lines.get(mesh.file)
        if line:
            mesh.info = f"line {line}"


def _mujoco_error(urdf: UrdfModel, prep: _Prepared, exc: Exception, parsing: bool) -> RetempoError:
    """MuJoCo's error, located in the user's file.

    While parsing, MuJoCo quotes lines of the rewritten XML ("Element 'box', line 8"):
    those are mapped through ``prep.xml_lines``. While compiling it quotes the ``info``
    that :func:`_annotate` set (the user's line), else only the element's name.
    """
    message, line = mujoco_message(exc)
    for key, original in prep.asset_names.items():
        # MuJoCo names the mesh after the asset: the file name without its extension.
        message = message.replace(key, original).replace(key.rsplit(".", 1)[0], original)
    if parsing:
        found = re.search(r"Element '([^']*)', line (\d+)", str(exc))
        line = None
        if found is not None:
            ours = int(found.group(2))
            line = prep.xml_lines.get((found.group(1), ours)) or prep.xml_lines.get(ours)
        # The rewritten XML's line means nothing to the user: quote theirs, or none.
        message = re.sub(r",? line \d+", f", line {line}" if line else "", message)
    elif line is None:
        named = re.search(r"Element name '([^']+)'", str(exc))
        if named is not None:
            line = _element_lines(urdf).get(named.group(1))
    at = f"{urdf.path}:{line}" if line else str(urdf.path)
    verb = "parse" if parsing else "compile"
    return RetempoError(f"{at}: MuJoCo cannot {verb} this URDF: {message}")


def build_mujoco_model(
    urdf: UrdfModel,
    *,
    package_dirs: Mapping[str, str | Path] | None = None,
    package_path: Sequence[str | Path] | None = None,
    floating_base: bool = True,
    floor: bool = True,
    armature: float = 0.01,
    home: Mapping[str, float] | None = None,
    warn: bool = True,
    stats: dict[str, Any] | None = None,
) -> Any:
    """A ``mujoco.MjModel`` of the URDF: a free joint ``"root"`` on the root link
    when ``floating_base`` (not when the root link is ``world``: the robot is then
    fixed to the world), a floor plane at z = 0 with the lowest geometry resting on
    it (in the zero pose) when ``floor``, and ``armature`` [kg·m²] on every joint
    (a stand-in for rotor inertia, which URDF does not describe; it keeps PD servos
    stable on light links).

    Meshes are looked up as the README says: relative paths inside the URDF's folder
    (or the ROS package it lies in); ``package://pkg/...`` in ``package_dirs[pkg]``,
    in ``<dir>/pkg`` for each ``<dir>`` of ``package_path`` and of ``$ROS_PACKAGE_PATH``,
    next to the URDF, or in an installed Python package ``pkg``. A mesh name that
    leaves those folders, a ``file://`` URI, or one naming a special file is a
    :class:`retempo.RetempoError`; the file is never opened.

    ``home`` ({joint: position [rad]}) adds a keyframe named ``"home"`` with
    those joint positions (mimic joints following) and, with a floating base
    and a floor, the root moved so the lowest geometry touches z = 0.
    ``stats``, if given, receives the meshes converted and replaced.
    """
    import mujoco

    world_root = urdf.root_link == "world"  # MuJoCo merges that link into its world body
    floating_base = floating_base and not world_root
    # Names this function adds to the model.
    reserved = [("joint", "root", floating_base), ("collision", "floor", floor)]
    for tag, taken, used in reserved:
        for el in urdf.tree.getroot().iter(tag):
            if used and el.get("name") == taken:
                raise RetempoError(
                    f"{urdf.at(el)}: <{tag}> name {taken!r} is the name retempo gives its"
                    f" {'free joint' if tag == 'joint' else 'floor plane'}; rename it"
                    f" (or pass {'floating_base' if tag == 'joint' else 'floor'}=False)"
                )
    prep = _prepare(urdf, MeshFinder(urdf.path, package_dirs or {}, package_path or ()))
    if stats is not None:
        stats.update(converted_meshes=list(prep.converted), replaced_meshes=list(prep.replaced))
    if warn and prep.replaced:
        warnings.warn(
            f"{urdf.path}: {len(prep.replaced)} collision mesh(es) missing or unreadable by"
            f" MuJoCo (e.g. {prep.replaced[0]}); replaced by boxes matching the link inertia",
            RobotWarning,
            stacklevel=3,
        )
    if warn and prep.repaired:
        warnings.warn(
            f"{urdf.path}: repaired degenerate inertia of link(s) {', '.join(prep.repaired[:4])}"
            f"{', ...' if len(prep.repaired) > 4 else ''}",
            RobotWarning,
            stacklevel=3,
        )

    for shell in (False, True):
        try:
            spec = mujoco.MjSpec.from_string(prep.xml, assets=prep.assets)
        except Exception as exc:
            raise _mujoco_error(urdf, prep, exc, parsing=True) from None
        _annotate(spec, urdf, prep)
        if shell:
            for mesh in spec.meshes:
                mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        try:
            return _finish(mujoco, spec, urdf, floating_base, world_root, floor, armature, home)
        except RetempoError:
            raise
        except Exception as exc:  # MuJoCo's compiler, or its spec editing (repeated names, ...)
            # A flat or open collision mesh has no solid volume, though the URDF
            # states the link's inertia: compile its meshes as shells instead.
            if not shell and "mesh volume is too small" in str(exc):
                if warn:
                    warnings.warn(
                        f"{urdf.path}: a collision mesh has no solid volume ({exc}); the"
                        " meshes' own inertia is computed as a shell's",
                        RobotWarning,
                        stacklevel=3,
                    )
                continue
            raise _mujoco_error(urdf, prep, exc, parsing=False) from None
    raise AssertionError("unreachable")


def _finish(
    mujoco: Any,
    spec: Any,
    urdf: UrdfModel,
    floating_base: bool,
    world_root: bool,
    floor: bool,
    armature: float,
    home: Mapping[str, float] | None,
) -> Any:
    """The rest of :func:`build_mujoco_model` (its errors are mapped by the caller)."""

    spec.modelname = urdf.name
    base = spec.worldbody.first_body()
    for j in spec.joints:
        j.armature = max(j.armature, armature)
    if floating_base and base is not None:
        base.add_freejoint(name="root")
    m0 = spec.compile()
    # Recent MuJoCo turns <mimic> into joint equalities itself; add the missing ones.
    have_eq = {
        mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_JOINT, m0.eq_obj1id[e])
        for e in range(m0.neq)
        if m0.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT
    }
    joint_lines = {j.name: j.line for j in urdf.joints}
    for name, (master, mult, offset) in urdf.mimic.items():
        if name in have_eq:
            continue
        eq = spec.add_equality()
        eq.type = mujoco.mjtEq.mjEQ_JOINT
        eq.objtype = mujoco.mjtObj.mjOBJ_JOINT
        eq.name1 = name
        eq.name2 = master
        eq.data[:5] = [offset, mult, 0.0, 0.0, 0.0]
        if joint_lines.get(name):
            eq.info = f"line {joint_lines[name]}"
    if floor:
        m0 = spec.compile()
        d0 = mujoco.MjData(m0)
        mujoco.mj_kinematics(m0, d0)
        lowest = lowest_point(m0, d0)
        if not world_root and base is not None and math.isfinite(lowest):
            base.pos = [base.pos[0], base.pos[1], base.pos[2] - lowest]
        spec.worldbody.add_geom(
            name="floor",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0.0, 0.0, 0.05],
            rgba=[0.8, 0.8, 0.8, 1.0],
        )
        spec.worldbody.add_light(name="top", pos=[0.0, 0.0, 4.0], dir=[0.0, 0.0, -1.0])
    model = spec.compile()
    if home is None:
        return model

    def adr(jname: str) -> int:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, jname)
        if jid < 0:
            raise RetempoError(f"{urdf.path}: home pose names unknown joint {jname!r}")
        return int(model.jnt_qposadr[jid])

    qpos = model.qpos0.copy()
    for jname, value in home.items():
        qpos[adr(jname)] = value
    for name, (master, mult, offset) in urdf.mimic.items():
        qpos[adr(name)] = offset + mult * qpos[adr(master)]
    if floor and floating_base and base is not None:
        d = mujoco.MjData(model)
        d.qpos[:] = qpos
        mujoco.mj_kinematics(model, d)
        floor_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        lowest = lowest_point(model, d, skip=floor_id)
        if math.isfinite(lowest):
            qpos[adr("root") + 2] -= lowest
    spec.add_key(name="home", qpos=qpos.tolist())
    model = spec.compile()
    # Link geometry that already overlaps at rest (boxes from inertias, coarse meshes) is
    # not a collision the motion causes: exclude those body pairs.
    pairs = overlapping_bodies(mujoco, model, [model.qpos0, qpos])
    if not pairs:
        return model
    for b1, b2 in sorted(pairs):
        spec.add_exclude(bodyname1=b1, bodyname2=b2)
    return spec.compile()


def overlapping_bodies(mujoco: Any, model: Any, poses: Sequence[Any]) -> set[tuple[str, str]]:
    data = mujoco.MjData(model)
    found: set[tuple[str, str]] = set()
    for q in poses:
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        for c in data.contact[: data.ncon]:
            b1, b2 = int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])
            if b1 == 0 or b2 == 0:
                continue  # the floor belongs to the world body
            n1 = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b1)
            n2 = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b2)
            found.add((min(n1, n2), max(n1, n2)))
    return found


def lowest_point(m: Any, d: Any, skip: int = -1) -> float:
    """Lowest z [m] of the robot's geometry (but geom ``skip``): mesh vertices for
    meshes, bounding-box corners for primitives (exact for boxes)."""
    import mujoco

    lowest = math.inf
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for g in range(m.ngeom):
        if g == skip or m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        mesh = int(m.geom_dataid[g])
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and mesh >= 0:
            adr, num = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            local = m.mesh_vert[adr : adr + num]
        else:
            local = m.geom_aabb[g, :3] + signs * m.geom_aabb[g, 3:]
        world = d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T
        lowest = min(lowest, float(world[:, 2].min()))
    return lowest
