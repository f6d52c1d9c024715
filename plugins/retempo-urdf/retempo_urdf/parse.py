"""Reading a URDF: links, joints, limits and origins, every value checked and
every error naming its file and line."""

from __future__ import annotations

import math
import os
import re
import stat
import xml.etree.ElementTree as ET
import xml.parsers.expat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from retempo.errors import RetempoError

MAX_MAGNITUDE = 1e10
"""Largest absolute value accepted for a length [m], angle [rad], mass [kg], inertia
[kg·m²], damping or friction; larger ones are typing errors and overflow MuJoCo."""


_ACTUATED = ("revolute", "continuous", "prismatic")


_KNOWN_TYPES = (*_ACTUATED, "fixed", "floating", "planar")


_SHAPES = ("box", "cylinder", "sphere", "capsule", "mesh")


INERTIA = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


_MAX_DEPTH = 64


_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


_NONFINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


PACKAGE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


SCHEME = re.compile(r"([A-Za-z][A-Za-z0-9+.-]*)://")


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
        return Src(self.path, self.lines).at(element)


class Src:
    """A parsed file: errors start with ``file:line:`` of the element concerned."""

    def __init__(self, path: Path, lines: Mapping[Any, int]) -> None:
        self.path = path
        self.lines = lines

    def at(self, element: Any) -> str:
        line = self.lines.get(element)
        return f"{self.path}:{line}" if line else str(self.path)

    def error(self, element: Any, message: str) -> RetempoError:
        return RetempoError(f"{self.at(element)}: {message}")


def parse_xml(data: bytes, label: str) -> tuple[ET.Element, dict[ET.Element, int]]:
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
    return parse_xml(data, str(path))


def _number(
    src: Src, el: Any, where: str, attr: str, part: str, text: str, allow_inf: bool, bound: bool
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
    src: Src,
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
    src: Src,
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


def _child(src: Src, parent: Any, tag: str, where: str) -> Any:
    found = parent.findall(tag)
    if not found:
        raise src.error(parent, f"{where}: <{parent.tag}> has no <{tag}>")
    if len(found) > 1:
        raise src.error(found[1], f"{where}: <{parent.tag}> has more than one <{tag}>")
    return found[0]


def _check_origins(src: Src, parent: Any, where: str) -> None:
    for origin in parent.findall("origin"):
        _vector(src, origin, where, "xyz", (0.0, 0.0, 0.0))
        _vector(src, origin, where, "rpy", (0.0, 0.0, 0.0))


def _check_link(src: Src, link: Any, where: str) -> None:
    """Inertial and collision elements: the parts MuJoCo reads (visuals are dropped)."""
    inertials = link.findall("inertial")
    if len(inertials) > 1:
        raise src.error(inertials[1], f"{where} has more than one <inertial>")
    for inertial in inertials:
        _check_origins(src, inertial, where)
        _scalar(src, _child(src, inertial, "mass", where), where, "value", required=True, minimum=0)
        el = _child(src, inertial, "inertia", where)
        written = dict(el.attrib)
        g = {k: _scalar(src, el, where, k, required=True) for k in INERTIA}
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
            if g[k] < -1e-9 * size - 1e-15:  # type: ignore[operator]
                raise src.error(
                    el,
                    f"{where}: <inertia> {k}={written[k]!r} is negative"
                    " (a moment of inertia is >= 0)",
                )
        w = np.linalg.eigvalsh(tensor)
        # CAD exports are often slightly indefinite (HRP-4C: -0.23 of the largest moment);
        # those are repaired later. Far from positive definite is not a body's inertia.
        # A tensor of round-off around zero (iCub: ±2e-35) is a zero inertia, repaired too.
        if w[0] < -0.5 * w[2] - 1e-12:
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


def _check_joint(src: Src, el: Any, where: str, jtype: str) -> tuple[float, float, Any, Any]:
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


def _one_tree(
    src: Src,
    root: Any,
    links: list[str],
    link_el: dict[str, Any],
    parent_of: dict[str, str],
    parent_joint: dict[str, Any],
) -> str:
    """The root link, after checking that the links form one tree (one link
    without a parent, every link reachable from it); errors name the element."""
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
    return roots[0]


def _mimics(path: Path, joints: list[UrdfJoint]) -> dict[str, tuple[str, float, float]]:
    """``{joint: (leader, multiplier, offset)}`` of the mimic joints, each
    leader a movable joint that mimics no other."""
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
    return mimic_map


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
    src = Src(path, lines)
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
    root_link = _one_tree(src, root, links, link_el, parent_of, parent_joint)
    mimic_map = _mimics(path, joints)
    return UrdfModel(
        name=root.get("name") or path.stem,
        path=path,
        tree=ET.ElementTree(root),
        links=links,
        joints=joints,
        root_link=root_link,
        mimic=mimic_map,
        lines=lines,
    )
