"""Fuzzing the URDF loader: every failure on a damaged URDF is a RetempoError whose
message starts with the file and the line, never another exception (issue 19).

The damage is done to the text, so it can also break the XML itself: values replaced
by garbage (not numbers, NaN, inf, overflow, wrong counts, negative, unsafe paths),
attributes removed, elements deleted or duplicated, limits swapped, parents and
children swapped (cycles, two parents), joint types changed, lines deleted, the file
truncated. Examples per test follow the hypothesis profile (tests/conftest.py).
"""

from __future__ import annotations

import re
import struct
import tempfile
import warnings
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from retempo import RetempoError, Robot, load_robot
from retempo.robot import RobotWarning

pytest.importorskip("mujoco")
retempo_urdf = pytest.importorskip("retempo_urdf")

HRP4C = (
    Path(__file__).resolve().parents[1].parent / "shared" / "robots" / "hrp4c" / "HRP4Cmain.urdf"
)

FUZZ_URDF = """<?xml version="1.0"?>
<robot name="fuzz">
  <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="5"/>
      <inertia ixx="0.1" ixy="0.001" ixz="0" iyy="0.1" iyz="0" izz="0.1"/>
    </inertial>
    <visual><geometry><mesh filename="package://fuzz/meshes/base.dae"/></geometry></visual>
    <collision><geometry><mesh filename="package://fuzz/meshes/base.dae"/></geometry></collision>
  </link>
  <link name="arm">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0.1 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.001"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.2"/></geometry>
    </collision>
  </link>
  <link name="forearm">
    <inertial>
      <mass value="0.5"/>
      <inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/>
    </inertial>
    <collision><geometry><mesh filename="meshes/tetra.stl" scale="1 1 1"/></geometry></collision>
    <collision><geometry><cylinder radius="0.02" length="0.2"/></geometry></collision>
  </link>
  <link name="slider">
    <inertial>
      <mass value="0.2"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>
    <collision><geometry><sphere radius="0.03"/></geometry></collision>
  </link>
  <link name="finger_a">
    <inertial><mass value="0.05"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <link name="finger_b">
    <inertial><mass value="0.05"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <link name="sensor"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="arm"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.25" upper="0.75" velocity="2.0" effort="30"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 -0.2"/>
    <axis xyz="0 0 1"/>
    <limit velocity="6.5" effort="1"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="forearm"/>
    <child link="slider"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.1" velocity="0.5" effort="10"/>
  </joint>
  <joint name="grip" type="revolute">
    <parent link="slider"/>
    <child link="finger_a"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.5" velocity="1" effort="1"/>
  </joint>
  <joint name="grip_mirror" type="revolute">
    <parent link="slider"/>
    <child link="finger_b"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0" velocity="1" effort="1"/>
    <mimic joint="grip" multiplier="-1" offset="0"/>
  </joint>
  <joint name="sensor_mount" type="fixed">
    <parent link="base"/>
    <child link="sensor"/>
    <origin xyz="0.1 0 0" rpy="0 0 1.57"/>
  </joint>
</robot>
"""

GARBAGE = [
    "", " ", "abc", "1 2", "1 2 3 4", "nan", "NaN", "-nan", "inf", "-inf", "Infinity",
    "1e400", "-1e400", "1e308", "1e-320", "-1", "-0.5", "0", "-0", "1e11", "0x1A", "1,5",
    "1_0", "1e", ".", "--1", "1.2.3", "\u0661", "1\u00a00", "revolute", "fixed", "floating",
    "planar", "ball", "base", "arm", "sensor", "grip", "nope", "/etc/passwd", "../../x.stl",
    "file:///etc/passwd", "package://fuzz/../../x.stl", "package://../x.stl", "/dev/zero",
    "/proc/self/environ", "meshes/../../outside.stl", "meshes", "model://m/x.stl",
]  # fmt: skip
"""Values that break a number, a vector, a name, a joint type or a mesh path."""

VALUES = st.one_of(
    st.sampled_from(GARBAGE),
    st.floats().map(repr),
    st.text(max_size=6),
)
KINDS = (
    "value", "value", "value", "drop_attribute", "drop_element", "duplicate_element",
    "swap_limits", "swap_parent_child", "drop_line", "truncate",
)  # fmt: skip
MUTATIONS = st.lists(
    st.tuples(st.sampled_from(KINDS), st.integers(0, 2**16), VALUES), min_size=1, max_size=3
)

_ATTRIBUTE = re.compile(r'\s([A-Za-z_][\w:.-]*)="([^"]*)"')
_TAGS = "link|joint|inertial|collision|visual|geometry|limit|origin|mass|inertia|parent|child|axis|mimic|dynamics|material|box|mesh|cylinder|sphere"  # noqa: E501
_ELEMENT = re.compile(rf"<({_TAGS})\b[^<>]*?(?:/>|>.*?</\1>)", re.DOTALL)
_JOINT = re.compile(r"<joint\b.*?</joint>", re.DOTALL)


def _escape(value: str) -> str:
    return value.replace("&", "&amp;").replace("<", "&lt;").replace('"', "&quot;")


def mutate(text: str, kind: str, i: int, value: str) -> str:
    """``text`` with one piece of damage (``i`` picks where, ``value`` what)."""
    if not text.strip():
        return text
    if kind in ("value", "drop_attribute"):
        found = list(_ATTRIBUTE.finditer(text))
        if not found:
            return text
        m = found[i % len(found)]
        if kind == "drop_attribute":
            return text[: m.start()] + text[m.end() :]
        return text[: m.start(2)] + _escape(value) + text[m.end(2) :]
    if kind in ("drop_element", "duplicate_element"):
        found = list(_ELEMENT.finditer(text))
        if not found:
            return text
        m = found[i % len(found)]
        twice = m.group(0) * 2 if kind == "duplicate_element" else ""
        return text[: m.start()] + twice + text[m.end() :]
    if kind == "swap_limits":
        found = [m for m in re.finditer(r"<limit\b[^>]*>", text) if "lower" in m.group(0)]
        if not found:
            return text
        m = found[i % len(found)]
        tag = m.group(0)
        lo = re.search(r'lower="([^"]*)"', tag)
        hi = re.search(r'upper="([^"]*)"', tag)
        if lo is None or hi is None:
            return text
        swapped = tag.replace(lo.group(0), "\0").replace(hi.group(0), f'lower="{hi.group(1)}"')
        return text[: m.start()] + swapped.replace("\0", f'upper="{lo.group(1)}"') + text[m.end() :]
    if kind == "swap_parent_child":
        found = list(_JOINT.finditer(text))
        if not found:
            return text
        m = found[i % len(found)]
        joint = m.group(0)
        p = re.search(r'<parent link="([^"]*)"', joint)
        c = re.search(r'<child link="([^"]*)"', joint)
        if p is None or c is None:
            return text
        joint = joint.replace(p.group(0), '<parent link="\0"').replace(
            c.group(0), f'<child link="{p.group(1)}"'
        )
        return text[: m.start()] + joint.replace("\0", c.group(1)) + text[m.end() :]
    if kind == "drop_line":
        lines = text.splitlines(keepends=True)
        del lines[i % len(lines)]
        return "".join(lines)
    assert kind == "truncate"
    return text[: i % len(text)]


def _tetra_stl() -> bytes:
    """A binary STL tetrahedron (MuJoCo reads binary STL)."""
    v = [(0, 0, 0), (0.05, 0, 0), (0, 0.05, 0), (0, 0, 0.05)]
    faces = [(v[0], v[2], v[1]), (v[0], v[1], v[3]), (v[0], v[3], v[2]), (v[1], v[2], v[3])]
    body = b"".join(struct.pack("<12fH", 0, 0, 0, *a, *b, *c, 0) for a, b, c in faces)
    return b"\0" * 80 + struct.pack("<I", len(faces)) + body


def check_load(path: Path) -> str | None:
    """Load ``path``: a Robot, or a RetempoError starting ``path:line:`` with a
    line of the file (returned).
    Any other exception, or a numpy RuntimeWarning, fails the test."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RobotWarning)
            warnings.simplefilter("error", RuntimeWarning)
            robot = load_robot(path)
    except RetempoError as exc:
        message = str(exc)
        m = re.match(rf"{re.escape(str(path))}:(\d+):", message)
        assert m, message
        # The line is one of the user's file.
        assert 1 <= int(m.group(1)) <= path.read_bytes().count(b"\n") + 1, message
        return message
    assert isinstance(robot, Robot)
    assert robot.model().njnt >= len(robot.joint_names)
    return None


def test_the_unmutated_urdf_loads(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "tetra.stl").write_bytes(_tetra_stl())
    path = tmp_path / "fuzz.urdf"
    path.write_text(FUZZ_URDF)
    assert check_load(path) is None


def test_mutate_makes_each_kind_of_damage():
    for kind in KINDS:
        for i in range(5):
            assert mutate(FUZZ_URDF, kind, i, "garbage") != FUZZ_URDF or kind == "swap_limits"


@given(MUTATIONS)
def test_damaged_urdf_fails_with_file_and_line(mutations):
    text = FUZZ_URDF
    for kind, i, value in mutations:
        text = mutate(text, kind, i, value)
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "robot"
        (folder / "meshes").mkdir(parents=True)
        (folder / "meshes" / "tetra.stl").write_bytes(_tetra_stl())
        (Path(d) / "outside.stl").write_bytes(_tetra_stl())
        path = folder / "fuzz.urdf"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        check_load(path)


@pytest.fixture(scope="module")
def hrp4c_text() -> str:
    if not HRP4C.is_file():
        pytest.skip(f"HRP-4C URDF not available at {HRP4C}")
    return HRP4C.read_text()


@given(mutations=MUTATIONS)
def test_damaged_hrp4c_parses_or_fails_with_file_and_line(hrp4c_text, mutations):
    # The real robot (42 joints, CAD inertias): parsing and checking only, which is where
    # the bare ValueError / LinAlgError of issue 19 came from; the MuJoCo side is fuzzed
    # on the small model above (a full HRP-4C build takes about a second).
    text = hrp4c_text
    for kind, i, value in mutations:
        text = mutate(text, kind, i, value)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "HRP4Cmain.urdf"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            retempo_urdf.parse_urdf(path)
        except RetempoError as exc:
            assert re.match(rf"{re.escape(str(path))}:\d+:", str(exc)), str(exc)
