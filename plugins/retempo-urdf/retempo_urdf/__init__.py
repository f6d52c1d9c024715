"""retempo plugin: robots from any URDF file.

``retempo.load_robot("robot.urdf")`` comes here. :func:`load_urdf` reads the
joint limits exactly as the URDF states them and builds a MuJoCo model with
MuJoCo's own URDF compiler, after making the file something MuJoCo can load:

- ``fixed`` joints are not robot joints (their links stay as bodies);
- ``continuous`` joints get infinite position limits and the URDF's velocity limit;
- ``mimic`` joints are not independent: they are left out of ``joint_names``,
  listed in ``robot.metadata["mimic"]`` and tied to their master joint in the
  MuJoCo model by a joint equality constraint;
- collision meshes that are missing or in a format MuJoCo cannot read
  (``.dae``, ...) are converted to STL with ``trimesh`` when it is installed
  and can read them, else replaced by a box matching the link's inertia
  (:class:`retempo.robots.RobotWarning` says how many); visual elements are dropped;
- degenerate inertias (zero or slightly negative principal moments) are repaired.

A robot file is untrusted input. Every problem in it is a
:class:`retempo.RetempoError` whose message starts with ``file:line:`` (the line
of the element in the user's file) and names the link, joint and attribute;
errors MuJoCo itself raises are mapped back to the user's line the same way.
Meshes are read only from inside the robot file's folder or package (see the
README, "Untrusted robot files").

The plugin registers no robot name of its own; other plugins (e.g.
``retempo-jvrc1``) call :func:`load_urdf`.
"""

from __future__ import annotations

import functools
import importlib.util
import io
import keyword
import math
import os
import re
import stat
import warnings
import xml.etree.ElementTree as ET
import xml.parsers.expat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from retempo.errors import RetempoError
from retempo.hookspecs import hookimpl
from retempo.limits import JointLimits
from retempo.robots import (
    Robot,
    RobotWarning,
    UnsafePath,
    confined_file,
    guess_segments,
    guess_upper_body,
    mujoco_message,
    mujoco_warnings,
    read_confined,
)

__all__ = ["UrdfJoint", "UrdfModel", "build_mujoco_model", "load_urdf", "parse_urdf"]
__version__ = "0.1.0"

MUJOCO_MESH_FORMATS = (".stl", ".obj", ".msh")
DEFAULT_CONTROL_RATE = 200.0
"""[Hz] when the caller gives none: the 5 ms servo period of the HRP robot family."""
MAX_MAGNITUDE = 1e10
"""Largest absolute value accepted for a length [m], angle [rad], mass [kg], inertia
[kg·m²], damping or friction; larger ones are typing errors and overflow MuJoCo."""

_ACTUATED = ("revolute", "continuous", "prismatic")
_KNOWN_TYPES = (*_ACTUATED, "fixed", "floating", "planar")
_SHAPES = ("box", "cylinder", "sphere", "capsule", "mesh")
_INERTIA = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
_MAX_DEPTH = 64
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NONFINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_PACKAGE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_SCHEME = re.compile(r"([A-Za-z][A-Za-z0-9+.-]*)://")


@dataclass
class UrdfJoint:
    """One ``<joint>`` as written in the file (limits in rad, rad/s, or m, m/s)."""

    name: str
    type: str
    parent: str
    child: str
    lower: float
    upper: float
    velocity: float | None
    effort: float | None
    mimic: tuple[str, float, float] | None = None  # (master, multiplier, offset)
    line: int | None = None  # of the <joint> element in the file


@dataclass
class UrdfModel:
    name: str
    path: Path
    tree: Any  # xml.etree.ElementTree.ElementTree
    links: list[str]
    joints: list[UrdfJoint]
    root_link: str
    mimic: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    lines: dict[Any, int] = field(default_factory=dict)  # element of tree -> line in the file

    @property
    def actuated(self) -> list[UrdfJoint]:
        """Independent movable joints, in file order (mimic joints left out)."""
        return [j for j in self.joints if j.type in _ACTUATED and j.mimic is None]

    def at(self, element: Any) -> str:
        """``file:line`` of an element of ``tree`` (the file alone if its line is unknown)."""
        return _Src(self.path, self.lines).at(element)


# ---------------------------------------------------------------------------------------------
# Reading the file: elements with their source lines, numbers checked


class _Src:
    """A parsed file: errors start with ``file:line:`` of the element concerned."""

    def __init__(self, path: Path, lines: Mapping[Any, int]) -> None:
        self.path = path
        self.lines = lines

    def at(self, element: Any) -> str:
        line = self.lines.get(element)
        return f"{self.path}:{line}" if line else str(self.path)

    def error(self, element: Any, message: str) -> RetempoError:
        return RetempoError(f"{self.at(element)}: {message}")


def _parse_xml(data: bytes, label: str) -> tuple[ET.Element, dict[ET.Element, int]]:
    """The root element and the line of every element's start tag (ElementTree keeps none).
    Entity declarations (billion laughs, external entities) are refused."""
    parser = xml.parsers.expat.ParserCreate()
    parser.buffer_text = True
    lines: dict[ET.Element, int] = {}
    stack: list[ET.Element] = []
    top: list[ET.Element] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        line = parser.CurrentLineNumber
        if len(stack) >= _MAX_DEPTH:
            raise RetempoError(f"{label}:{line}: elements nested more than {_MAX_DEPTH} deep")
        el = ET.Element(tag, attrs)
        lines[el] = line
        if stack:
            stack[-1].append(el)
        else:
            top.append(el)
        stack.append(el)

    def end(tag: str) -> None:
        stack.pop()

    def text(data: str) -> None:
        if not stack:
            return
        parent = stack[-1]
        if len(parent):
            parent[-1].tail = (parent[-1].tail or "") + data
        else:
            parent.text = (parent.text or "") + data

    def entity(*_: Any) -> None:
        line = parser.CurrentLineNumber
        raise RetempoError(f"{label}:{line}: XML entity declarations are not allowed")

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = text
    parser.EntityDeclHandler = entity
    try:
        parser.Parse(data, True)
    except xml.parsers.expat.ExpatError as exc:
        raise RetempoError(
            f"{label}:{exc.lineno}:{exc.offset + 1}: malformed XML"
            f" ({xml.parsers.expat.ErrorString(exc.code)})"
        ) from None
    return top[0], lines


def _read_xml(path: Path) -> tuple[ET.Element, dict[ET.Element, int]]:
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            raise RetempoError(f"{path}: not a regular file")
        data = path.read_bytes()
    except FileNotFoundError:
        raise RetempoError(f"{path}: URDF file not found") from None
    except OSError as exc:
        raise RetempoError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return _parse_xml(data, str(path))


def _number(
    src: _Src, el: Any, where: str, attr: str, part: str, text: str, allow_inf: bool, bound: bool
) -> float:
    shown = f"{where}: <{el.tag}> {attr}={text!r}"
    s = part.strip()
    if _NUMBER.fullmatch(s):
        v = float(s)
        if math.isinf(v) and not allow_inf:
            raise src.error(el, f"{shown} is out of range")
    elif _NONFINITE.fullmatch(s):
        v = float(s)
        if math.isnan(v) or not allow_inf:
            raise src.error(el, f"{shown} is not finite")
    else:
        raise src.error(el, f"{shown} is not a number")
    if bound and math.isfinite(v) and abs(v) > MAX_MAGNITUDE:
        raise src.error(el, f"{shown} is out of range (|value| > {MAX_MAGNITUDE:g})")
    return v


def _scalar(
    src: _Src,
    el: Any,
    where: str,
    attr: str,
    *,
    required: bool = False,
    minimum: float | None = None,
    positive: bool = False,
    allow_inf: bool = False,
    bound: bool = True,
) -> float | None:
    """The number in attribute ``attr`` (``None`` if absent), written back normalised so
    MuJoCo reads exactly the value checked here."""
    text = el.get(attr)
    if text is None:
        if required:
            raise src.error(el, f"{where}: <{el.tag}> has no {attr!r}")
        return None
    v = _number(src, el, where, attr, text, text, allow_inf, bound)
    if positive and not v > 0:
        raise src.error(el, f"{where}: <{el.tag}> {attr}={text!r} must be > 0")
    if minimum is not None and v < minimum:
        raise src.error(el, f"{where}: <{el.tag}> {attr}={text!r} must be >= {minimum:g}")
    el.set(attr, repr(v))
    return v


def _vector(
    src: _Src,
    el: Any,
    where: str,
    attr: str,
    default: Sequence[float] | None,
    *,
    n: int = 3,
    positive: bool = False,
    nonzero: bool = False,
) -> Any:
    text = el.get(attr)
    if text is None:
        if default is None:
            raise src.error(el, f"{where}: <{el.tag}> has no {attr!r}")
        return np.array(default, dtype=float)
    parts = text.split()
    if len(parts) != n:
        raise src.error(el, f"{where}: <{el.tag}> {attr}={text!r} needs {n} numbers")
    v = np.array([_number(src, el, where, attr, p, text, False, True) for p in parts])
    if positive and not np.all(v > 0):
        raise src.error(el, f"{where}: <{el.tag}> {attr}={text!r} must be > 0")
    if nonzero and not np.all(v != 0):
        raise src.error(el, f"{where}: <{el.tag}> {attr}={text!r} has a zero")
    el.set(attr, " ".join(repr(float(x)) for x in v))
    return v


def _child(src: _Src, parent: Any, tag: str, where: str) -> Any:
    found = parent.findall(tag)
    if not found:
        raise src.error(parent, f"{where}: <{parent.tag}> has no <{tag}>")
    if len(found) > 1:
        raise src.error(found[1], f"{where}: <{parent.tag}> has more than one <{tag}>")
    return found[0]


def _check_origins(src: _Src, parent: Any, where: str) -> None:
    for origin in parent.findall("origin"):
        _vector(src, origin, where, "xyz", (0.0, 0.0, 0.0))
        _vector(src, origin, where, "rpy", (0.0, 0.0, 0.0))


def _check_link(src: _Src, link: Any, where: str) -> None:
    """Inertial and collision elements: the parts MuJoCo reads (visuals are dropped)."""
    inertials = link.findall("inertial")
    if len(inertials) > 1:
        raise src.error(inertials[1], f"{where} has more than one <inertial>")
    for inertial in inertials:
        _check_origins(src, inertial, where)
        _scalar(src, _child(src, inertial, "mass", where), where, "value", required=True, minimum=0)
        el = _child(src, inertial, "inertia", where)
        written = dict(el.attrib)
        g = {k: _scalar(src, el, where, k, required=True) for k in _INERTIA}
        tensor = np.array(
            [
                [g["ixx"], g["ixy"], g["ixz"]],
                [g["ixy"], g["iyy"], g["iyz"]],
                [g["ixz"], g["iyz"], g["izz"]],
            ],
            dtype=float,
        )
        size = float(np.abs(tensor).max())
        for k in ("ixx", "iyy", "izz"):
            if g[k] < -1e-9 * size:  # type: ignore[operator]
                raise src.error(
                    el,
                    f"{where}: <inertia> {k}={written[k]!r} is negative"
                    " (a moment of inertia is >= 0)",
                )
        w = np.linalg.eigvalsh(tensor)
        # CAD exports are often slightly indefinite (HRP-4C: -0.23 of the largest moment);
        # those are repaired later. Far from positive definite is not a body's inertia.
        if w[0] < -0.5 * w[2]:
            raise src.error(
                el,
                f"{where}: <inertia> is not positive definite (principal moments"
                f" {', '.join(f'{x:.3g}' for x in w)} kg·m²)",
            )
    for col in link.findall("collision"):
        _check_origins(src, col, where)
        geom = _child(src, col, "geometry", where)
        shapes = [c for c in geom if c.tag in _SHAPES]
        if not shapes:
            raise src.error(geom, f"{where}: <geometry> has no {', '.join(_SHAPES)}")
        if len(shapes) > 1:
            raise src.error(shapes[1], f"{where}: <geometry> has more than one shape")
        shape = shapes[0]
        if shape.tag == "box":
            _vector(src, shape, where, "size", None, positive=True)
        elif shape.tag in ("cylinder", "capsule"):
            _scalar(src, shape, where, "radius", required=True, positive=True)
            _scalar(src, shape, where, "length", required=True, positive=True)
        elif shape.tag == "sphere":
            _scalar(src, shape, where, "radius", required=True, positive=True)
        else:
            if not (shape.get("filename") or "").strip():
                raise src.error(shape, f"{where}: <mesh> has no 'filename'")
            _vector(src, shape, where, "scale", (1.0, 1.0, 1.0), nonzero=True)


def _check_joint(src: _Src, el: Any, where: str, jtype: str) -> tuple[float, float, Any, Any]:
    """Origin, axis, dynamics and limits; returns (lower, upper, velocity, effort)."""
    _check_origins(src, el, where)
    for axis in el.findall("axis"):
        text = axis.get("xyz")
        xyz = _vector(src, axis, where, "xyz", None)
        if jtype in (*_ACTUATED, "planar") and not np.any(xyz):
            raise src.error(axis, f"{where}: <axis> xyz={text!r} is zero")
    for dyn in el.findall("dynamics"):
        _scalar(src, dyn, where, "damping", minimum=0)
        _scalar(src, dyn, where, "friction", minimum=0)
    lims = el.findall("limit")
    if len(lims) > 1:
        raise src.error(lims[1], f"{where} has more than one <limit>")
    lim = lims[0] if lims else None
    lower, upper, velocity, effort = 0.0, 0.0, None, None
    lo = hi = None
    if lim is not None:
        lo = _scalar(src, lim, where, "lower")
        hi = _scalar(src, lim, where, "upper")
        velocity = _scalar(src, lim, where, "velocity", minimum=0, allow_inf=True, bound=False)
        effort = _scalar(src, lim, where, "effort", bound=False)
    if jtype in ("revolute", "prismatic"):
        if lim is None:
            raise src.error(el, f"{where} ({jtype}) has no <limit>")
        # URDF spec: lower/upper default to 0.
        lower = 0.0 if lo is None else lo
        upper = 0.0 if hi is None else hi
        if lower > upper:
            raise src.error(lim, f"{where}: lower limit {lower} > upper limit {upper}")
    elif jtype == "continuous":
        lower, upper = -math.inf, math.inf
    return lower, upper, velocity, effort


def parse_urdf(path: str | Path) -> UrdfModel:
    """Read and check a URDF file.

    Every number MuJoCo reads is checked (a finite number, the right count, within
    :data:`MAX_MAGNITUDE`, positive or non-negative where it has to be), as are masses
    and inertias, limits, joint types, parent and child links and the tree. Errors are
    :class:`retempo.RetempoError` starting with ``file:line:`` and naming the link or
    joint, element and attribute.
    """
    path = Path(path)
    root, lines = _read_xml(path)
    src = _Src(path, lines)
    if root.tag != "robot":
        raise src.error(root, f"root element is <{root.tag}>, a URDF needs <robot>")
    links: list[str] = []
    link_el: dict[str, Any] = {}
    for i, el in enumerate(root.findall("link")):
        name = el.get("name")
        if not name:
            raise src.error(el, f"<link> #{i + 1} has no name")
        if name in link_el:
            first = lines.get(link_el[name])
            raise src.error(el, f"link {name!r} is defined twice (first at line {first})")
        link_el[name] = el
        links.append(name)
        _check_link(src, el, f"link {name!r}")
    if not links:
        raise src.error(root, "no <link> elements")
    joints: list[UrdfJoint] = []
    joint_el: dict[str, Any] = {}
    parent_of: dict[str, str] = {}
    parent_joint: dict[str, Any] = {}
    for i, el in enumerate(root.findall("joint")):
        name = el.get("name")
        if not name:
            raise src.error(el, f"<joint> #{i + 1} has no name")
        where = f"joint {name!r}"
        if name in joint_el:
            first = lines.get(joint_el[name])
            raise src.error(el, f"{where} is defined twice (first at line {first})")
        joint_el[name] = el
        jtype = el.get("type")
        if jtype is None:
            raise src.error(el, f"{where} has no type")
        if jtype not in _KNOWN_TYPES:
            raise src.error(el, f"{where} has unknown type {jtype!r}")
        ends: dict[str, str] = {}
        for role in ("parent", "child"):
            found = el.findall(role)
            if len(found) > 1:
                raise src.error(found[1], f"{where} has more than one <{role}>")
            link = found[0].get("link") if found else None
            if not link:
                raise src.error(found[0] if found else el, f"{where} has no <{role} link=...>")
            if link not in link_el:
                raise src.error(found[0], f"{where}: {role} link {link!r} is not defined")
            ends[role] = link
        parent, child = ends["parent"], ends["child"]
        if parent == child:
            raise src.error(el, f"{where}: link {child!r} is its own parent")
        if child in parent_of:
            other = parent_joint[child]
            raise src.error(
                el,
                f"{where}: link {child!r} already has a parent joint"
                f" ({other.get('name')!r}, line {lines.get(other)})",
            )
        parent_of[child] = parent
        parent_joint[child] = el
        lower, upper, velocity, effort = _check_joint(src, el, where, jtype)
        mimic = None
        m = el.find("mimic")
        if m is not None and jtype in _ACTUATED:
            master = m.get("joint")
            if not master:
                raise src.error(m, f"{where}: <mimic> has no joint")
            mult = _scalar(src, m, where, "multiplier")
            offset = _scalar(src, m, where, "offset")
            mimic = (master, 1.0 if mult is None else mult, 0.0 if offset is None else offset)
        joints.append(
            UrdfJoint(
                name, jtype, parent, child, lower, upper, velocity, effort, mimic, lines.get(el)
            )
        )
    roots = [link for link in links if link not in parent_of]
    if len(roots) != 1:
        if roots:
            raise src.error(
                link_el[roots[1]],
                f"the links must form one tree; links without a parent joint: {', '.join(roots)}",
            )
        raise src.error(root, "the links must form one tree; every link has a parent (a cycle)")
    # A cycle somewhere below the root would leave links unreachable.
    children: dict[str, list[str]] = {}
    for child, parent in parent_of.items():
        children.setdefault(parent, []).append(child)
    reach, stack = set(), [roots[0]]
    while stack:
        link = stack.pop()
        reach.add(link)
        stack.extend(children.get(link, []))
    if len(reach) != len(links):
        lost = next(link for link in links if link not in reach)
        raise src.error(
            parent_joint[lost],
            f"link {lost!r} is not connected to root {roots[0]!r} (its joints form a cycle)",
        )
    by_name = {j.name: j for j in joints}
    mimic_map: dict[str, tuple[str, float, float]] = {}
    for j in joints:
        if j.mimic is None:
            continue
        leader = by_name.get(j.mimic[0])
        where = f"{path}:{j.line}" if j.line else str(path)
        if leader is None or leader.type not in _ACTUATED:
            raise RetempoError(
                f"{where}: joint {j.name!r} mimics {j.mimic[0]!r}, not a movable joint"
            )
        if leader.mimic is not None:
            raise RetempoError(
                f"{where}: joint {j.name!r} mimics {leader.name!r}, itself a mimic joint"
            )
        mimic_map[j.name] = j.mimic
    return UrdfModel(
        name=root.get("name") or path.stem,
        path=path,
        tree=ET.ElementTree(root),
        links=links,
        joints=joints,
        root_link=roots[0],
        mimic=mimic_map,
        lines=lines,
    )


# ---------------------------------------------------------------------------------------------
# Meshes: read only from inside the robot's folder or package


def _local_root(urdf_dir: Path) -> Path:
    """The folder relative mesh paths must stay in: the robot file's folder, or the ROS
    package (a folder with ``package.xml``, up to 3 levels up) the file lies in, so that
    ``pkg/urdf/robot.urdf`` can name ``../meshes/arm.stl``."""
    for d in [urdf_dir, *list(urdf_dir.parents)[:3]]:
        if (d / "package.xml").is_file():
            return d
    return urdf_dir


def _python_package_dirs(name: str) -> list[Path]:
    """Folders of an installed Python package ``name`` (found, not imported)."""
    if not name.isidentifier() or keyword.iskeyword(name):
        return []
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return []
    locations = None if spec is None else spec.submodule_search_locations
    return [Path(p) for p in locations or []]


class _MeshFinder:
    """Resolves mesh filenames the way the README's "Untrusted robot files" says."""

    def __init__(
        self,
        urdf_path: Path,
        package_dirs: Mapping[str, str | Path],
        package_path: Sequence[str | Path],
    ) -> None:
        self.urdf_dir = Path(os.path.realpath(urdf_path)).parent
        self.root = _local_root(self.urdf_dir)
        self.package_dirs = {str(k): Path(v) for k, v in package_dirs.items()}
        self.package_path = [Path(p) for p in package_path]
        self._roots: dict[str, list[str]] = {}

    def package_roots(self, pkg: str) -> list[str]:
        if pkg in self._roots:
            return self._roots[pkg]
        candidates: list[Path] = []
        if pkg in self.package_dirs:
            candidates.append(self.package_dirs[pkg])
        ros = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
        for base in [*self.package_path, *ros]:
            candidates += [base, base / pkg] if base.name == pkg else [base / pkg]
        for d in [self.urdf_dir, *list(self.urdf_dir.parents)[:3]]:
            if d.name == pkg:
                candidates.append(d)
            candidates.append(d / pkg)
        candidates += _python_package_dirs(pkg)
        roots: list[str] = []
        for c in candidates:
            real = os.path.realpath(c)
            if os.path.isdir(real) and real not in roots:
                roots.append(real)
        self._roots[pkg] = roots
        return roots

    def find(self, filename: str) -> Path | None:
        """The mesh file, or ``None`` if it is missing; :class:`UnsafePath` if the
        name points outside the allowed folders or at something not a regular file."""
        if filename.startswith("package://"):
            pkg, _, rel = filename[len("package://") :].partition("/")
            if not _PACKAGE.fullmatch(pkg) or pkg in (".", ".."):
                raise UnsafePath(f"{pkg!r} is not a package name")
            if not rel.strip("/"):
                raise UnsafePath("it names no file inside the package")
            inside = os.path.normpath(rel)
            if os.path.isabs(inside) or inside == ".." or inside.startswith(".." + os.sep):
                raise UnsafePath(f"{rel!r} leaves the package folder")
            for root in self.package_roots(pkg):
                found = confined_file(rel, root, root)
                if found is not None:
                    return found
            return None
        scheme = _SCHEME.match(filename)
        if scheme is not None:
            if scheme.group(1).lower() == "file":
                raise UnsafePath(
                    "file:// URIs are not allowed; name the mesh relative to the robot file"
                    " or with package://"
                )
            return None  # other URI schemes (model://, http://, ...) are not resolved
        return confined_file(filename, self.urdf_dir, self.root)


def _convert_mesh(path: Path, scale: Any) -> bytes | None:
    """STL bytes of a mesh MuJoCo cannot read, if trimesh is installed and can."""
    info = os.stat(path)
    return _convert_cached(
        str(path),
        info.st_ino,
        info.st_mtime_ns,
        info.st_size,
        tuple(float(x) for x in scale),
    )


@functools.lru_cache(maxsize=512)
def _convert_cached(
    name: str, ino: int, mtime_ns: int, size: int, scale: tuple[float, ...]
) -> bytes | None:
    # Keyed on inode, mtime and size so an edited mesh is converted again.
    try:
        import trimesh
    except ImportError:
        return None
    # Read here, through a file object without a resolver: trimesh opens no other file
    # (textures, buffers) the mesh names.
    data = read_confined(Path(name))
    try:
        mesh = trimesh.load(
            io.BytesIO(data), file_type=Path(name).suffix.lower().lstrip("."), force="mesh"
        )
        if mesh.is_empty:
            return None
        mesh.apply_scale(scale)
        out = mesh.export(file_obj=None, file_type="stl")
    except Exception:
        return None
    return out if isinstance(out, bytes) else None


# ---------------------------------------------------------------------------------------------
# Making the URDF loadable by MuJoCo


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


def _prepare(model: UrdfModel, meshes: _MeshFinder) -> _Prepared:
    lines: dict[Any, int] = {}
    root = _clone(model.tree.getroot(), model.lines, lines)
    src = _Src(model.path, lines)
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
        inertial = link.find("inertial")
        box: tuple[Any, Any, Any] | None = None
        if inertial is not None:
            mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
            mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
            if inertia_el is not None:
                g = {k: float(inertia_el.get(k, "0")) for k in _INERTIA}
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
                        data = read_confined(found) if direct else _convert_mesh(found, scale)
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
    copy, copy_lines = _parse_xml(xml.encode(), "<rewritten URDF>")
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
    prep = _prepare(urdf, _MeshFinder(urdf.path, package_dirs or {}, package_path or ()))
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

    try:
        spec = mujoco.MjSpec.from_string(prep.xml, assets=prep.assets)
    except Exception as exc:
        raise _mujoco_error(urdf, prep, exc, parsing=True) from None
    _annotate(spec, urdf, prep)
    try:
        return _finish(mujoco, spec, urdf, floating_base, world_root, floor, armature, home)
    except RetempoError:
        raise
    except Exception as exc:  # MuJoCo's compiler, or its spec editing (repeated names, ...)
        raise _mujoco_error(urdf, prep, exc, parsing=False) from None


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
        lowest = _lowest_point(m0, d0)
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
        lowest = _lowest_point(model, d, skip=floor_id)
        if math.isfinite(lowest):
            qpos[adr("root") + 2] -= lowest
    spec.add_key(name="home", qpos=qpos.tolist())
    model = spec.compile()
    # Link geometry that already overlaps at rest (boxes from inertias, coarse meshes) is
    # not a collision the motion causes: exclude those body pairs.
    pairs = _overlapping_bodies(mujoco, model, [model.qpos0, qpos])
    if not pairs:
        return model
    for b1, b2 in sorted(pairs):
        spec.add_exclude(bodyname1=b1, bodyname2=b2)
    return spec.compile()


def _overlapping_bodies(mujoco: Any, model: Any, poses: Sequence[Any]) -> set[tuple[str, str]]:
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


def _lowest_point(m: Any, d: Any, skip: int = -1) -> float:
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


def load_urdf(
    path: str | Path,
    *,
    name: str | None = None,
    upper_body: Sequence[str] | None = None,
    control_rate: float | None = None,
    segments: Mapping[str, tuple[str, str]] | None = None,
    rest_pose: Any = None,
    package_dirs: Mapping[str, str | Path] | None = None,
    package_path: Sequence[str | Path] | None = None,
    default_velocity: float | None = None,
    floating_base: bool = True,
    floor: bool = True,
    armature: float = 0.01,
    metadata: Mapping[str, Any] | None = None,
) -> Robot:
    """A :class:`retempo.Robot` from a URDF file.

    Args:
        path: The ``.urdf`` file.
        name: Robot name (default: the URDF's ``<robot name>``).
        upper_body: Joints the scaler drives (default: guessed from joint names,
            see :func:`retempo.robots.guess_upper_body`).
        control_rate: [Hz]; default 200.
        segments: ``{segment: (proximal body, distal body)}`` (link names);
            default: guessed from the kinematic tree.
        rest_pose: [rad] over ``joint_names``, or ``{joint: value}`` (others 0);
            default 0. Clipped into the limits; also the model's ``"home"`` keyframe.
        package_dirs: ``{package: directory}`` for ``package://`` mesh paths.
        package_path: Directories holding packages (ROS style: ``<dir>/<package>``),
            searched for ``package://`` mesh paths after ``package_dirs``.
        default_velocity: [rad/s] for joints whose ``<limit>`` has no positive
            velocity; ``None`` (default) makes that an error.
        floating_base, floor, armature: see :func:`build_mujoco_model`.

    Joint order is file order, skipping fixed and mimic joints. Limits are the
    URDF's values unchanged (``lower``/``upper`` in rad, or m for prismatic
    joints; ``velocity`` in rad/s or m/s). Continuous joints get ``±inf``.

    Raises:
        RetempoError: for anything wrong in the file, starting with ``file:line:``
            (see :func:`parse_urdf`), including MuJoCo's own errors and refused
            mesh paths.
    """
    urdf = parse_urdf(path)
    joints = urdf.actuated
    if not joints:
        raise RetempoError(
            f"{urdf.at(urdf.tree.getroot())}: no revolute, continuous or prismatic joints"
        )
    velocity = []
    defaulted = []
    for j in joints:
        v = j.velocity
        if v is None or not (v > 0) or math.isinf(v):
            if default_velocity is None:
                at = f"{urdf.path}:{j.line}" if j.line else str(urdf.path)
                raise RetempoError(
                    f"{at}: joint {j.name!r} has no positive finite velocity limit"
                    f" ({v!r}); pass default_velocity= [rad/s] to use a stated value"
                )
            v = float(default_velocity)
            defaulted.append(j.name)
        velocity.append(v)
    if defaulted:
        warnings.warn(
            f"{urdf.path}: {len(defaulted)} joint(s) without a velocity limit"
            f" ({', '.join(defaulted[:4])}); using {default_velocity} rad/s",
            RobotWarning,
            stacklevel=2,
        )
    names = [j.name for j in joints]
    try:
        limits = JointLimits(names, [j.lower for j in joints], [j.upper for j in joints], velocity)
    except RetempoError as exc:
        raise RetempoError(f"{urdf.path}: {exc}") from None
    if rest_pose is None or isinstance(rest_pose, Mapping):
        given = dict(rest_pose or {})
        unknown = [j for j in given if j not in limits]
        if unknown:
            raise RetempoError(f"{urdf.path}: rest_pose names unknown joint {unknown[0]!r}")
        rest = np.array([float(given.get(j, 0.0)) for j in names])
        rest = np.clip(rest, limits.lower, limits.upper)
    else:
        rest = np.asarray(rest_pose, dtype=float)
        if rest.shape != (len(names),):
            raise RetempoError(
                f"{urdf.path}: rest_pose has shape {rest.shape}, expected ({len(names)},)"
            )
    stats: dict[str, Any] = {}
    with mujoco_warnings(urdf.path):
        model = build_mujoco_model(
            urdf,
            package_dirs=package_dirs,
            package_path=package_path,
            floating_base=floating_base,
            floor=floor,
            armature=armature,
            home=dict(zip(names, (float(v) for v in rest), strict=True)),
            stats=stats,
        )
    info: dict[str, Any] = {
        "source": str(urdf.path),
        "urdf_name": urdf.name,
        "root_link": urdf.root_link,
        "mimic": dict(urdf.mimic),
        "effort": {j.name: j.effort for j in joints},
        "floating_base": floating_base and urdf.root_link != "world",
        "home_keyframe": "home",
        **stats,
    }
    info.update(metadata or {})
    try:
        return Robot(
            name or urdf.name,
            names,
            limits,
            upper_body=guess_upper_body(names) if upper_body is None else upper_body,
            control_rate=DEFAULT_CONTROL_RATE if control_rate is None else control_rate,
            segments=guess_segments(model, names) if segments is None else segments,
            rest_pose=rest,
            model_factory=lambda: model,
            metadata=info,
        )
    except RetempoError as exc:
        raise RetempoError(f"{urdf.path}: {exc}") from None


@hookimpl
def register_robot_loaders(register: Any) -> None:
    """``.urdf`` files, by path through :func:`retempo.load_robot`."""
    register(".urdf", load_urdf)
