"""Motion capture readers and Motion: checks against an independent reference.

The reference below is a deliberately plain transcription of the ASF/AMC and BVH
formats (string splitting, 3x3 matrices built from elementary rotations, one
frame at a time); it shares no code with retempo.
"""

from __future__ import annotations

import math
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import retempo
from retempo import Motion, RetempoError, RetempoWarning, _core, load_motion
from retempo import testing as rt

INCH = 0.0254

# -- independent reference implementation ----------------------------------------------------


def rot_axis(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    axis = axis.lower()
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def extrinsic(order: str, angles: list[float]) -> np.ndarray:
    """Rotations about fixed axes, first listed first: R = R_n ... R_1."""
    r = np.eye(3)
    for ax, ang in zip(order, angles, strict=True):
        r = rot_axis(ax, ang) @ r
    return r


def intrinsic(order: str, angles: list[float]) -> np.ndarray:
    """BVH: R = R_1 R_2 ... R_n in channel order."""
    r = np.eye(3)
    for ax, ang in zip(order, angles, strict=True):
        r = r @ rot_axis(ax, ang)
    return r


def quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def ref_asf(text: str) -> dict:
    sk: dict = {"units": {}, "bones": {}, "order": [], "parent": {}, "root_order": []}
    section = None
    cur: dict = {}
    for raw in text.splitlines():
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if s.startswith(":"):
            section = tok[0][1:]
            continue
        if section == "units":
            sk["units"][tok[0]] = tok[1]
        elif section == "root" and tok[0] == "order":
            sk["root_order"] = [t.lower() for t in tok[1:]]
        elif section == "root" and tok[0] == "axis":
            sk["root_axis"] = tok[1]
        elif section == "root" and tok[0] == "orientation":
            sk["root_orientation"] = [float(t) for t in tok[1:4]]
        elif section == "bonedata":
            if tok[0] == "begin":
                cur = {"dof": [], "axis": [0.0, 0.0, 0.0], "axis_order": "XYZ"}
            elif tok[0] == "end":
                sk["bones"][cur["name"]] = cur
                sk["order"].append(cur["name"])
            elif tok[0] == "name":
                cur["name"] = tok[1]
            elif tok[0] == "direction":
                cur["direction"] = np.array([float(t) for t in tok[1:4]])
            elif tok[0] == "length":
                cur["length"] = float(tok[1])
            elif tok[0] == "axis":
                cur["axis"] = [float(t) for t in tok[1:4]]
                cur["axis_order"] = tok[4]
            elif tok[0] == "dof":
                cur["dof"] = [t.lower() for t in tok[1:]]
        elif section == "hierarchy" and tok[0] not in ("begin", "end"):
            for child in tok[1:]:
                sk["parent"][child] = tok[0]
    return sk


def ref_amc(text: str, max_frames: int | None = None) -> list[dict[str, list[float]]]:
    frames: list[dict[str, list[float]]] = []
    for raw in text.splitlines():
        s = raw.strip()
        if not s or s[0] in "#:":
            continue
        tok = s.split()
        if len(tok) == 1 and tok[0].isdigit():
            if max_frames is not None and len(frames) == max_frames:
                break
            frames.append({})
        else:
            frames[-1][tok[0]] = [float(t) for t in tok[1:]]
    return frames


def ref_acclaim_fk(sk: dict, frame: dict[str, list[float]], amc_degrees: bool = True):
    """Per-bone local rotation, and joint (bone start) and bone end positions [m]."""
    metres = INCH / float(sk["units"]["length"])
    asf_deg = sk["units"].get("angle", "deg") == "deg"

    def deg(values: list[float], is_deg: bool) -> list[float]:
        return list(values) if is_deg else [math.degrees(v) for v in values]

    frame = {k: v if k == "root" else deg(v, amc_degrees) for k, v in frame.items()}
    root = dict(zip(sk["root_order"], frame["root"], strict=True))
    rdofs = [d for d in sk["root_order"] if d[0] == "r"]
    m_root = extrinsic("".join(d[1] for d in rdofs), deg([root[d] for d in rdofs], amc_degrees))
    c_root = extrinsic(
        sk.get("root_axis", "XYZ"), deg(sk.get("root_orientation", [0, 0, 0]), asf_deg)
    )
    local = {"root": c_root @ m_root @ c_root.T}
    world = {"root": local["root"]}
    end = {"root": np.array([root["tx"], root["ty"], root["tz"]]) * metres}
    start = {"root": end["root"]}
    for name in sk["order"]:
        b = sk["bones"][name]
        p = sk["parent"][name]
        c = extrinsic(b["axis_order"], deg(b["axis"], asf_deg))
        m = extrinsic("".join(d[1] for d in b["dof"]), frame.get(name, [0.0] * len(b["dof"])))
        local[name] = c @ m @ c.T
        world[name] = world[p] @ local[name]
        start[name] = end[p]
        end[name] = start[name] + world[name] @ (b["direction"] * b["length"] * metres)
    return local, start, end


def ref_bvh(text: str, max_frames: int | None = None) -> dict:
    tok = text.split()
    joints: list[dict] = []
    ends: list[dict] = []
    i = 0
    stack: list[int] = []

    def take() -> str:
        nonlocal i
        i += 1
        return tok[i - 1]

    assert take() == "HIERARCHY"
    while True:
        t = take()
        if t in ("ROOT", "JOINT"):
            joints.append({"name": take(), "parent": stack[-1] if stack else -1, "channels": []})
            take()  # {
            stack.append(len(joints) - 1)
        elif t == "End":
            take()  # Site
            take()  # {
            take()  # OFFSET
            ends.append({"parent": stack[-1], "offset": [float(take()) for _ in range(3)]})
            take()  # }
        elif t == "OFFSET":
            joints[stack[-1]]["offset"] = np.array([float(take()) for _ in range(3)])
        elif t == "CHANNELS":
            joints[stack[-1]]["channels"] = [take() for _ in range(int(take()))]
        elif t == "}":
            stack.pop()
        elif t == "MOTION":
            break
    take()  # Frames:
    n = int(take())
    take()  # Frame
    take()  # Time:
    frame_time = float(take())
    nch = sum(len(j["channels"]) for j in joints)
    if max_frames is not None:
        n = min(n, max_frames)
    data = np.array([float(t) for t in tok[i : i + n * nch]]).reshape(n, nch)
    return {"joints": joints, "ends": ends, "frame_time": frame_time, "data": data}


def ref_bvh_fk(b: dict, f: int, metres: float):
    row = list(b["data"][f])
    local, world, pos = [], [], []
    for j in b["joints"]:
        t = j["offset"].copy()
        order, angles = "", []
        for c in j["channels"]:
            v = row.pop(0)
            if c.endswith("position"):
                t["XYZ".index(c[0])] += v
            else:
                order += c[0]
                angles.append(v)
        r = intrinsic(order, angles)
        local.append(r)
        p = j["parent"]
        if p < 0:
            world.append(r)
            pos.append(t * metres)
        else:
            world.append(world[p] @ r)
            pos.append(pos[p] + world[p] @ (t * metres))
    end_pos = [
        pos[e["parent"]] + world[e["parent"]] @ (np.array(e["offset"]) * metres) for e in b["ends"]
    ]
    return local, pos, end_pos


# -- fixtures ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cmu(shared: Path) -> Path:
    return shared / "data" / "cmu"


@pytest.fixture(scope="module")
def bvh_dir(shared: Path) -> Path:
    return shared / "data" / "bvh"


@pytest.fixture(scope="module")
def take_05_09(cmu: Path) -> Motion:
    # No fps=: the CMU rate is assumed, with a warning (AMC files store no rate).
    with pytest.warns(RetempoWarning, match=r"05_09\.amc.*assuming 120 fps"):
        return load_motion(cmu / "05_09.amc", skeleton=cmu / "05.asf")


@pytest.fixture(scope="module")
def bvh_05_09(bvh_dir: Path) -> Motion:
    return load_motion(bvh_dir / "005_09.bvh")


def sample_frames(n: int, k: int = 8) -> list[int]:
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, k)})


# -- ASF/AMC -----------------------------------------------------------------------------


def test_acclaim_metadata(take_05_09: Motion, cmu: Path) -> None:
    m = take_05_09
    sk = ref_asf((cmu / "05.asf").read_text())
    assert m.joint_names == ["root", *sk["order"]]
    assert m.fps == 120 and m.n_frames == 1143
    assert m.duration == pytest.approx(1143 / 120)
    assert np.allclose(m.times[:3], [0, 1 / 120, 2 / 120])
    for j, name in enumerate(m.joint_names[1:], start=1):
        assert m.joint_names[m.parents[j]] == sk["parent"][name]
    assert m.parents[0] == -1
    leaves = set(sk["order"]) - set(sk["parent"].values())
    assert set(m.end_site_names) == {f"{b}_end" for b in leaves}
    # CMU units: a thigh is about 0.37 m, the pelvis about 0.9 m above the floor.
    lfemur = m.joint_names.index("ltibia")
    assert np.linalg.norm(m.offsets[lfemur]) == pytest.approx(6.57749 / 0.45 * INCH)
    assert 0.7 < m.root_positions[:, 1].mean() < 1.1


def _compare_acclaim(m: Motion, sk: dict, frames: list, amc_degrees: bool = True) -> None:
    assert len(frames) == m.n_frames
    pos = m.positions()
    ends = m.end_site_positions()
    for f in sample_frames(m.n_frames):
        local, start, end = ref_acclaim_fk(sk, frames[f], amc_degrees)
        for j, name in enumerate(m.joint_names):
            np.testing.assert_allclose(quat_matrix(m.rotations[f, j]), local[name], atol=1e-6)
            np.testing.assert_allclose(pos[f, j], start[name], atol=1e-6)
        for e, name in enumerate(m.end_site_names):
            np.testing.assert_allclose(ends[f, e], end[name.removesuffix("_end")], atol=1e-6)


@pytest.mark.parametrize(("take", "asf"), [("05_09", "05"), ("60_01", "60"), ("61_02", "61")])
def test_acclaim_matches_reference(cmu: Path, take: str, asf: str) -> None:
    fps = 120 if asf == "05" else 60
    m = load_motion(cmu / f"{take}.amc", skeleton=cmu / f"{asf}.asf", fps=fps)
    sk = ref_asf((cmu / f"{asf}.asf").read_text())
    _compare_acclaim(m, sk, ref_amc((cmu / f"{take}.amc").read_text()))


def test_amc_without_a_frame_rate_warns(tmp_path: Path) -> None:
    (tmp_path / "s.asf").write_text(SYNTHETIC_ASF)
    frames = "".join(f"{f}\nroot 0 0 0 0 0 0\na 0 0\nb 0 0 0\n" for f in (1, 2, 3))
    amc = tmp_path / "m.amc"
    amc.write_text(":FULLY-SPECIFIED\n:RADIANS\n" + frames)
    with pytest.warns(RetempoWarning, match=r"m\.amc: no frame rate .* assuming 120 fps") as rec:
        m = load_motion(amc, skeleton=tmp_path / "s.asf")
    assert m.fps == 120 and len(rec) == 1
    assert issubclass(RetempoWarning, UserWarning)
    assert str(tmp_path / "s.asf") in str(rec[0].message)
    assert rec[0].filename == __file__  # points at the caller of load_motion
    # A rate from the caller or from the file: no warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_motion(amc, skeleton=tmp_path / "s.asf", fps=60).fps == 60
        amc.write_text(":FULLY-SPECIFIED\n:RADIANS\n:SAMPLES-PER-SECOND 30\n" + frames)
        assert load_motion(amc, skeleton=tmp_path / "s.asf").fps == 30


SYNTHETIC_ASF = """:units
  length 0.5
  angle rad
:root
  order RY TX TY TZ RZ RX
  axis ZXY
  position 0 0 0
  orientation 0.3 -0.2 0.5
:bonedata
  begin
    name a
    direction 0 1 0
    length 2
    axis 0.1 0.7 -0.4 ZYX
    dof rz rx
  end
  begin
    name b
    direction 0.6 0 0.8
    length 1
    axis -1.2 0.3 0.9 YXZ
    dof ry rz rx
  end
  begin
    name c
    direction 0 0 -1
    length 0.5
    axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root a c
    a b
  end
"""


def test_acclaim_general_orders_and_radians(tmp_path: Path) -> None:
    # Non-XYZ axis and dof orders, a rotated root frame and radians in both files.
    rng = np.random.default_rng(3)
    lines = [":FULLY-SPECIFIED", ":RADIANS"]
    for f in range(1, 6):
        root = rng.uniform(-2, 2, 6)
        lines += [str(f), "root " + " ".join(f"{v!r}" for v in map(float, root))]
        lines += ["a " + " ".join(f"{v!r}" for v in map(float, rng.uniform(-3, 3, 2)))]
        lines += ["b " + " ".join(f"{v!r}" for v in map(float, rng.uniform(-3, 3, 3)))]
    amc_text = "\n".join(lines) + "\n"
    (tmp_path / "s.asf").write_text(SYNTHETIC_ASF)
    (tmp_path / "m.amc").write_text(amc_text)
    m = load_motion(tmp_path / "m.amc", skeleton=tmp_path / "s.asf", fps=30)
    assert m.joint_names == ["root", "a", "b", "c"] and list(m.parents) == [-1, 0, 1, 0]
    assert m.end_site_names == ["b_end", "c_end"]
    _compare_acclaim(m, ref_asf(SYNTHETIC_ASF), ref_amc(amc_text), amc_degrees=False)


def test_bone_lengths_are_constant_and_equal_asf(take_05_09: Motion, cmu: Path) -> None:
    m = take_05_09
    sk = ref_asf((cmu / "05.asf").read_text())
    metres = INCH / float(sk["units"]["length"])
    pos = m.positions(end_sites=True)
    parents = list(m.parents[1:]) + list(m.end_site_parents)
    children = list(range(1, m.n_joints)) + list(range(m.n_joints, pos.shape[1]))
    checked = set()
    for c, p in zip(children, parents, strict=True):
        # Joint c sits at the end of the bone of joint p (the root has no bone).
        bone = m.joint_names[p] if c < m.n_joints else m.end_site_names[c - m.n_joints][:-4]
        if c < m.n_joints and p == 0:
            expected = 0.0
        else:
            expected = sk["bones"][bone]["length"] * metres
            checked.add(bone)
        lengths = np.linalg.norm(pos[:, c] - pos[:, p], axis=-1)
        np.testing.assert_allclose(lengths, expected, atol=1e-6)
    assert checked == set(sk["order"])


@pytest.mark.parametrize(
    ("take", "asf", "fps"),
    [("05_01", "05", 120), ("05_09", "05", 120), ("05_14", "05", 120), ("60_01", "60", 60)],
)
def test_hands_and_feet_move_plausibly(cmu: Path, take: str, asf: str, fps: float) -> None:
    m = load_motion(cmu / f"{take}.amc", skeleton=cmu / f"{asf}.asf", fps=fps)
    assert m.fps == fps
    names = m.joint_names + m.end_site_names
    pos = m.positions(end_sites=True)
    tips = [names.index(n) for n in ("lhand", "rhand", "lfoot", "rfoot", "ltoes_end", "rtoes_end")]
    step = np.linalg.norm(np.diff(pos[:, tips], axis=0), axis=-1)
    # 0.2 m per frame at 120 fps is 24 m/s, far beyond any hand or foot.
    assert step.max() < 0.2 * 120 / fps
    assert step.max() > 1e-3  # and they do move
    # Feet near the floor, head well above them, at every frame.
    head = pos[:, names.index("head_end"), 1]
    feet = pos[:, [names.index("ltoes_end"), names.index("rtoes_end")], 1].min(axis=1)
    assert np.all(head - feet > 0.8)


def test_salsa_partners_have_equal_frame_counts(cmu: Path) -> None:
    a = load_motion(cmu / "60_01.amc", skeleton=cmu / "60.asf", fps=60)
    b = load_motion(cmu / "61_01.amc", skeleton=cmu / "61.asf", fps=60)
    assert a.n_frames == b.n_frames
    assert a.duration == pytest.approx(a.n_frames / 60)


# -- BVH ---------------------------------------------------------------------------------


def test_bvh_metadata(bvh_05_09: Motion) -> None:
    b = bvh_05_09
    assert len(b.joint_names) == 100
    assert b.joint_names[0] == "CC_Base_Hip"
    assert b.fps == 60
    assert b.n_frames == 572
    # Centimetres guessed: a standing figure of about 1.6 m.
    pos = b.positions(end_sites=True)
    height = np.ptp(pos[0, :, 1])
    assert 1.3 < height < 2.0


def test_bvh_matches_reference(bvh_05_09: Motion, bvh_dir: Path) -> None:
    b = bvh_05_09
    ref = ref_bvh((bvh_dir / "005_09.bvh").read_text())
    assert [j["name"] for j in ref["joints"]] == b.joint_names
    assert [j["parent"] for j in ref["joints"]] == list(b.parents)
    assert 1 / ref["frame_time"] == pytest.approx(b.fps, rel=1e-4)
    pos = b.positions()
    ends = b.end_site_positions()
    for f in sample_frames(b.n_frames, 5):
        local, rpos, rend = ref_bvh_fk(ref, f, 0.01)
        for j in range(b.n_joints):
            np.testing.assert_allclose(quat_matrix(b.rotations[f, j]), local[j], atol=1e-6)
        np.testing.assert_allclose(pos[f], np.array(rpos), atol=1e-6)
        np.testing.assert_allclose(ends[f], np.array(rend), atol=1e-6)


def test_bvh_scale_override(bvh_dir: Path, bvh_05_09: Motion) -> None:
    inches = load_motion(bvh_dir / "005_09.bvh", scale=INCH)
    np.testing.assert_allclose(inches.positions()[::50], bvh_05_09.positions()[::50] * 2.54)


def test_bvh_and_acclaim_agree_on_the_same_take(take_05_09: Motion, bvh_05_09: Motion) -> None:
    # Different skeletons, but the same performance: hand paths relative to the
    # pelvis correlate strongly when both readers get their conventions right.
    a = take_05_09.resample(60)
    n = min(a.n_frames, bvh_05_09.n_frames)
    pa, pb = a.positions()[:n], bvh_05_09.positions()[:n]
    for ja, jb in (("lhand", "CC_Base_L_Hand"), ("rfoot", "CC_Base_R_Foot")):
        da = pa[:, a.index(ja)] - pa[:, 0]
        db = pb[:, bvh_05_09.index(jb)] - pb[:, 0]
        for k in range(3):
            assert np.corrcoef(da[:, k], db[:, k])[0, 1] > 0.9


# -- Motion ------------------------------------------------------------------------------


def test_log_angles_are_half_rotation_vectors(take_05_09: Motion) -> None:
    q = take_05_09.rotations[::37]
    log = take_05_09.log_angles()[::37]
    expected = Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(log.shape) / 2
    np.testing.assert_allclose(log, expected, atol=1e-9)
    assert np.linalg.norm(log, axis=-1).max() <= np.pi / 2 + 1e-12


def test_slice_keeps_times_and_frames(take_05_09: Motion) -> None:
    m = take_05_09
    s = m.slice(2.0, 3.0)
    assert s.n_frames == 120
    assert s.times[0] == pytest.approx(2.0)
    np.testing.assert_array_equal(s.rotations, m.rotations[240:360])
    np.testing.assert_array_equal(s.root_positions, m.root_positions[240:360])
    assert s.slice(2.5, None).n_frames == 60
    with pytest.raises(RetempoError, match="no frames"):
        m.slice(20.0, 30.0)


def test_resample(take_05_09: Motion) -> None:
    m = take_05_09.slice(1.0, 2.0)
    half = m.resample(60)
    assert half.fps == 60 and half.n_frames == 60
    np.testing.assert_allclose(half.rotations, m.rotations[::2], atol=1e-12)
    np.testing.assert_allclose(half.root_positions, m.root_positions[::2], atol=1e-12)
    double = m.resample(240)
    assert double.n_frames == 2 * m.n_frames - 1
    np.testing.assert_allclose(double.rotations[::2], m.rotations, atol=1e-12)
    # Midpoints: halfway along the shortest arc, and the root halfway in between.
    r0 = Rotation.from_quat(m.rotations[:-1].reshape(-1, 4))
    r1 = Rotation.from_quat(m.rotations[1:].reshape(-1, 4))
    mid = Rotation.from_quat(double.rotations[1::2].reshape(-1, 4))
    np.testing.assert_allclose(
        (r0.inv() * mid).magnitude(), (r0.inv() * r1).magnitude() / 2, atol=1e-9
    )
    np.testing.assert_allclose(
        (mid.inv() * r1).magnitude(), (r0.inv() * r1).magnitude() / 2, atol=1e-9
    )
    np.testing.assert_allclose(
        double.root_positions[1::2], (m.root_positions[:-1] + m.root_positions[1:]) / 2
    )


motions = rt.motions


@given(motions())
def test_forward_kinematics_matches_scipy(m: Motion) -> None:
    pos = m.positions(end_sites=True)
    world: list[Rotation] = []
    for f in range(m.n_frames):
        world = []
        for j in range(m.n_joints):
            r = Rotation.from_quat(m.rotations[f, j])
            p = m.parents[j]
            world.append(r if p < 0 else world[p] * r)
            expected = m.root_positions[f] if p < 0 else pos[f, p] + world[p].apply(m.offsets[j])
            np.testing.assert_allclose(pos[f, j], expected, atol=1e-9)
            if p >= 0:
                assert np.linalg.norm(pos[f, j] - pos[f, p]) == pytest.approx(
                    np.linalg.norm(m.offsets[j]), abs=1e-9
                )
        tip = pos[f, m.n_joints - 1] + world[-1].apply([0.0, 0.1, 0.0])
        np.testing.assert_allclose(pos[f, -1], tip, atol=1e-9)


def test_constructor_validates() -> None:
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 2, 1))
    ok = dict(
        joint_names=["a", "b"],
        parents=[-1, 0],
        offsets=np.zeros((2, 3)),
        rotations=q,
        root_positions=np.zeros((2, 3)),
        fps=30.0,
    )
    assert Motion(**ok).n_frames == 2
    bad = [
        ({"parents": [0, 0]}, "parents\\[0\\]"),
        ({"parents": [-1, 1]}, "parents\\[1\\]"),
        ({"joint_names": ["a", "a"]}, "twice"),
        ({"offsets": np.zeros((3, 3))}, "offsets"),
        ({"rotations": q * 2}, "unit quaternion"),
        ({"rotations": q[:, :, :3]}, "rotations"),
        ({"root_positions": np.full((2, 3), np.nan)}, "not finite"),
        ({"fps": 0.0}, "fps"),
    ]
    for change, msg in bad:
        with pytest.raises(RetempoError, match=msg):
            Motion(**{**ok, **change})


# -- malformed input ---------------------------------------------------------------------


def _lines(path: Path, n: int) -> list[str]:
    with path.open() as fh:
        return [next(fh) for _ in range(n)]


def _amc_error(tmp_path: Path, cmu: Path, text: str) -> str:
    bad = tmp_path / "bad.amc"
    bad.write_text(text)
    with pytest.raises(RetempoError) as info:
        load_motion(bad, skeleton=cmu / "05.asf")
    msg = str(info.value)
    assert str(bad) in msg
    return msg


def test_malformed_amc(tmp_path: Path, cmu: Path) -> None:
    head = _lines(cmu / "05_09.amc", 3 + 2 * 30)  # header + two frames
    assert head[3].strip() == "1" and head[33].strip() == "2"
    # Truncated in the middle of frame 2 (whole lines missing).
    assert "line 34:" in _amc_error(tmp_path, cmu, "".join(head[:40]))
    # Unknown bone.
    lines = head.copy()
    lines[10] = "lfoo 1 2 3\n"
    msg = _amc_error(tmp_path, cmu, "".join(lines))
    assert "line 11:" in msg and "'lfoo' is not in the skeleton" in msg
    # Wrong number of values.
    lines = head.copy()
    lines[6] = "upperback 1 2\n"
    assert "line 7:" in _amc_error(tmp_path, cmu, "".join(lines))
    # Bad number.
    lines = head.copy()
    lines[8] = lines[8].replace(" ", " 1.2.3 ", 1)
    msg = _amc_error(tmp_path, cmu, "".join(lines))
    assert "line 9:" in msg and "1.2.3" in msg
    # No frames at all.
    assert "no frames" in _amc_error(tmp_path, cmu, "".join(head[:3]))


def test_missing_or_wrong_skeleton(tmp_path: Path, cmu: Path) -> None:
    with pytest.raises(RetempoError, match=r"05_09\.amc.*skeleton="):
        load_motion(cmu / "05_09.amc")
    asf = (cmu / "05.asf").read_text().replace("length 7.94618", "length 7.9x4618")
    bad = tmp_path / "bad.asf"
    bad.write_text(asf)
    with pytest.raises(RetempoError, match=r"bad\.asf: line 40: .*7\.9x4618"):
        load_motion(cmu / "05_09.amc", skeleton=bad)
    with pytest.raises(RetempoError, match="unknown motion format"):
        load_motion(tmp_path / "x.fbx")
    with pytest.raises(FileNotFoundError):
        load_motion(tmp_path / "missing.bvh")


def test_malformed_bvh(tmp_path: Path, bvh_dir: Path) -> None:
    text = (bvh_dir / "005_09.bvh").read_text()
    lines = text.splitlines(keepends=True)
    motion = lines.index("MOTION\n")
    bad = tmp_path / "bad.bvh"

    def error(t: str) -> str:
        bad.write_text(t)
        with pytest.raises(RetempoError) as info:
            load_motion(bad)
        assert str(bad) in str(info.value)
        return str(info.value)

    empty = "".join(lines[: motion + 1]) + "Frames: 0\nFrame Time: 0.016667\n"
    msg = error(empty)
    assert f"line {motion + 2}:" in msg and "empty MOTION" in msg
    assert "truncated" in error("".join(lines[: motion + 10]))
    assert "truncated" in error("".join(lines[:100]))
    row = lines[motion + 5].split()
    assert "expected 303 values, got 302" in error(
        "".join(lines[: motion + 5]) + " ".join(row[:-1]) + "\n" + "".join(lines[motion + 6 :])
    )
    assert f"line {motion + 6}:" in error(
        "".join(lines[: motion + 5])
        + " ".join(["abc", *row[1:]])
        + "\n"
        + "".join(lines[motion + 6 :])
    )


def test_bvh_non_root_translation_is_rejected(tmp_path: Path) -> None:
    text = (
        "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n"
        "JOINT b\n{\nOFFSET 0 1 0\nCHANNELS 4 Xposition Xrotation Yrotation Zrotation\n"
        "End Site\n{\nOFFSET 0 1 0\n}\n}\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n"
        "0 0 0 0 90 0 0\n0 0 0 1 0 0 0\n"
    )
    p = tmp_path / "t.bvh"
    p.write_text(text)
    with pytest.raises(RetempoError, match="only supported on the root"):
        load_motion(p)
    p.write_text(text.replace("0 0 0 1 0 0 0", "0 0 0 0 0 0 0"))
    m = load_motion(p, scale=1.0)
    assert m.fps == 2
    # Joint b: a constant X translation folds into its offset; b's 90 deg about X
    # turns its end site from +Y to +Z.
    np.testing.assert_allclose(
        m.positions(end_sites=True)[0], [[0, 0, 0], [0, 1, 0], [0, 1, 1]], atol=1e-12
    )


# -- garbage never crashes ---------------------------------------------------------------


@pytest.fixture(scope="module")
def snippets(shared: Path) -> dict[str, str]:
    cmu, bvh = shared / "data" / "cmu", shared / "data" / "bvh"
    bvh_lines = (bvh / "005_10.bvh").read_text().splitlines(keepends=True)
    motion = bvh_lines.index("MOTION\n")
    bvh_text = "".join(bvh_lines[: motion + 1]) + "Frames: 3\nFrame Time: 0.016667\n"
    bvh_text += "".join(bvh_lines[motion + 3 : motion + 6])
    return {
        "asf": (cmu / "05.asf").read_text(),
        "amc": "".join(_lines(cmu / "05_10.amc", 3 + 30 * 3)),
        "bvh": bvh_text,
    }


def _mutate(text: str, data: st.DataObject) -> str:
    lines = text.splitlines(keepends=True)
    for _ in range(data.draw(st.integers(1, 4))):
        if not lines:
            break
        k = data.draw(st.integers(0, len(lines) - 1))
        op = data.draw(st.sampled_from(["delete", "duplicate", "token", "insert", "truncate"]))
        if op == "delete":
            del lines[k]
        elif op == "duplicate":
            lines.insert(k, lines[k])
        elif op == "token":
            tok = lines[k].split()
            if tok:
                i = data.draw(st.integers(0, len(tok) - 1))
                tok[i] = data.draw(
                    st.sampled_from(
                        [
                            "",
                            "nan",
                            "1e999",
                            "-",
                            "{",
                            "}",
                            "x",
                            "0",
                            "99999999999999999999",
                            "root",
                            "End",
                        ]
                    )
                )
                lines[k] = " ".join(tok) + "\n"
        elif op == "insert":
            lines.insert(k, data.draw(st.text(max_size=30)) + "\n")
        else:
            cut = data.draw(st.integers(0, len(lines[k])))
            lines = lines[:k] + [lines[k][:cut]]
    return "".join(lines)


_settings = settings(suppress_health_check=[HealthCheck.too_slow])


@_settings
@given(blob=st.binary(max_size=2000), kind=st.sampled_from([".amc", ".bvh", ".asf"]))
def test_random_bytes_only_raise_retempo_error(blob: bytes, kind: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"x{kind}"
        p.write_bytes(blob)
        with pytest.raises(RetempoError):
            load_motion(p, skeleton=p if kind == ".amc" else None)
    for fn in (_core.read_asf, _core.read_bvh):
        try:
            fn(blob)
        except RetempoError:
            pass


@_settings
@given(data=st.data())
@pytest.mark.filterwarnings("ignore::retempo.RetempoWarning")
def test_mutated_real_files_only_raise_retempo_error(
    snippets: dict[str, str], data: st.DataObject
) -> None:
    which = data.draw(st.sampled_from(["asf", "amc", "bvh"]))
    text = _mutate(snippets[which], data)
    with tempfile.TemporaryDirectory() as d:
        asf, amc, bvh = Path(d) / "s.asf", Path(d) / "m.amc", Path(d) / "m.bvh"
        asf.write_text(text if which == "asf" else snippets["asf"])
        amc.write_text(text if which == "amc" else snippets["amc"])
        bvh.write_text(text if which == "bvh" else snippets["bvh"])
        try:
            m = load_motion(bvh) if which == "bvh" else load_motion(amc, skeleton=asf)
        except RetempoError as exc:
            assert str(Path(d)) in str(exc)
        else:
            assert np.isfinite(m.positions()).all()


def test_public_names() -> None:
    assert retempo.Motion is Motion and retempo.load_motion is load_motion
