"""Fuzzing the MJCF loader the way tests/test_urdf_fuzz.py fuzzes the URDF one:
every failure to load a damaged MJCF file is a RetempoError whose message
starts with the file and a line of that file, never another exception, and a
file it loads is a usable robot. The damage (values replaced by garbage,
attributes and elements dropped or duplicated, lines deleted, the file
truncated) can break the XML, MuJoCo's schema, the joint limits or the mesh
paths (which must stay inside the robot's folder).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import given
from test_urdf_fuzz import MUTATIONS, _tetra_stl, check_load, mutate

from retempo import RetempoError, load_robot
from retempo.robot import RobotWarning

pytest.importorskip("mujoco")

FUZZ_MJCF = """<mujoco model="fuzz">
  <compiler angle="radian" meshdir="meshes"/>
  <option timestep="0.005"/>
  <asset>
    <mesh name="tetra" file="tetra.stl"/>
  </asset>
  <custom>
    <numeric name="control_rate" data="200"/>
    <numeric name="velocity_limit:r_shoulder" data="3.0"/>
    <numeric name="velocity_limit:r_elbow" data="4.0"/>
    <numeric name="acceleration_limit:r_shoulder" data="30"/>
    <numeric name="acceleration_limit:r_elbow" data="40"/>
  </custom>
  <worldbody>
    <body name="torso" pos="0 0 1">
      <freejoint name="root"/>
      <geom type="box" size="0.1 0.1 0.2" mass="10"/>
      <body name="r_arm" pos="0 -0.15 0.15">
        <joint name="r_shoulder" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.25" size="0.03" mass="1"/>
        <body name="r_forearm" pos="0 0 -0.25">
          <joint name="r_elbow" type="hinge" axis="0 1 0" range="-2.0 0"/>
          <geom type="mesh" mesh="tetra" mass="0.5"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position joint="r_shoulder" kp="100"/>
    <position joint="r_elbow" kp="100"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 1 1 0 0 0 0.2 -0.5"/>
  </keyframe>
</mujoco>
"""


def _folder(d: str, text: str) -> Path:
    folder = Path(d) / "robot"
    (folder / "meshes").mkdir(parents=True)
    (folder / "meshes" / "tetra.stl").write_bytes(_tetra_stl())
    (Path(d) / "outside.stl").write_bytes(_tetra_stl())
    path = folder / "fuzz.xml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    return path


def test_the_unmutated_mjcf_loads():
    with tempfile.TemporaryDirectory() as d:
        path = _folder(d, FUZZ_MJCF)
        assert check_load(path) is None
        robot = load_robot(path)
        assert robot.joint_names == ("r_shoulder", "r_elbow")
        assert list(robot.limits.velocity) == [3.0, 4.0]


def test_a_mesh_outside_the_folder_is_refused_with_its_line():
    text = FUZZ_MJCF.replace('file="tetra.stl"', 'file="../../outside.stl"')
    with tempfile.TemporaryDirectory() as d:
        path = _folder(d, text)
        message = check_load(path)
        assert message is not None and f"{path}:5:" in message


@given(MUTATIONS)
def test_damaged_mjcf_fails_with_file_and_line(mutations):
    text = FUZZ_MJCF
    for kind, i, value in mutations:
        text = mutate(text, kind, i, value)
    with tempfile.TemporaryDirectory() as d:
        check_load(_folder(d, text))


def test_mujoco_warnings_are_warnings_not_a_log_file(tmp_path, monkeypatch):
    """MuJoCo writes its warnings to MUJOCO_LOG.TXT in the current folder
    unless told otherwise: loading a robot must not litter the user's folder."""
    monkeypatch.chdir(tmp_path)
    text = FUZZ_MJCF.replace('range="-2.0 0"', 'range="-2.0 0" damping="nan"')
    with tempfile.TemporaryDirectory() as d:
        path = _folder(d, text)
        with pytest.warns(RobotWarning, match=r"fuzz\.xml: MuJoCo: XML contains a 'NaN'"):
            try:
                load_robot(path)
            except RetempoError:
                pass
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
