"""JointTrajectory: construction, finite differences, files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import retempo.trajectory as trajectory_module
from retempo import JointTrajectory, RetempoError

NAMES = ["j0", "j1", "j2"]


def test_rate_gives_regular_times():
    traj = JointTrajectory(np.zeros((5, 3)), NAMES, rate=4.0)
    np.testing.assert_allclose(traj.times, [0, 0.25, 0.5, 0.75, 1.0])
    assert traj.rate == 4.0
    assert traj.duration == pytest.approx(1.0)
    assert (traj.n_frames, traj.n_joints) == (5, 3)
    assert traj.joint_names == tuple(NAMES)
    with pytest.raises(ValueError):
        traj.positions[0, 0] = 1.0  # read-only


def test_times_give_irregular_trajectory():
    traj = JointTrajectory(np.zeros((3, 1)), ["a"], times=[0.1, 0.2, 0.5])
    assert traj.rate is None
    assert traj.duration == pytest.approx(0.4)


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        ((np.zeros((3, 2)), ["a", "b"]), {}, "exactly one of rate"),
        ((np.zeros((3, 2)), ["a", "b"]), {"rate": 10, "times": [0, 1, 2]}, "exactly one"),
        ((np.zeros((3, 2)), ["a"]), {"rate": 10}, "2 columns but 1 joint_names"),
        ((np.zeros((3, 2)), ["a", "a"]), {"rate": 10}, "'a' appears twice"),
        ((np.zeros(3), ["a"]), {"rate": 10}, "positions: expected a 2-D"),
        ((np.zeros((3, 1)), ["a"]), {"rate": 0}, "rate"),
        ((np.zeros((3, 1)), ["a"]), {"times": [0, 1]}, "times: has 2 values for 3"),
        ((np.zeros((3, 1)), ["a"]), {"times": [0, 1, 1]}, r"times\[2\] = 1.0 <= times\[1\]"),
        ((np.array([[0.0], [np.nan]]), ["a"]), {"rate": 10}, r"positions\[1, 0\]"),
        ((np.zeros((0, 1)), ["a"]), {"rate": 10}, "at least one frame"),
    ],
)
def test_bad_input(args, kwargs, message):
    with pytest.raises(RetempoError, match=message):
        JointTrajectory(*args, **kwargs)


def test_derivatives_of_a_quadratic_are_exact_inside():
    # np.gradient is second-order accurate, hence exact for quadratics at interior
    # points, also on an irregular grid.
    t = np.cumsum(np.r_[0.0, np.random.default_rng(0).uniform(0.01, 0.05, 40)])
    q = np.stack([3 * t**2 - t, -0.5 * t**2], axis=1)
    traj = JointTrajectory(q, ["a", "b"], times=t)
    v = traj.velocities()
    np.testing.assert_allclose(v[1:-1, 0], 6 * t[1:-1] - 1, atol=1e-9)
    np.testing.assert_allclose(v[1:-1, 1], -t[1:-1], atol=1e-9)
    regular = JointTrajectory(q[:, :1], ["a"], rate=100.0)
    tt = regular.times
    regular = JointTrajectory(3 * tt[:, None] ** 2, ["a"], rate=100.0)
    np.testing.assert_allclose(regular.accelerations()[2:-2, 0], 6.0, atol=1e-8)


def test_velocity_of_a_sine_matches_analytic():
    rate = 500.0
    t = np.arange(1000) / rate
    traj = JointTrajectory(np.sin(2 * np.pi * t)[:, None], ["a"], rate=rate)
    np.testing.assert_allclose(
        traj.velocities()[:, 0], 2 * np.pi * np.cos(2 * np.pi * t), atol=1e-3
    )


def test_single_frame_has_zero_derivatives():
    traj = JointTrajectory([[1.0, 2.0]], ["a", "b"], rate=10)
    np.testing.assert_array_equal(traj.velocities(), 0)
    np.testing.assert_array_equal(traj.accelerations(), 0)


def test_subset_and_column():
    q = np.arange(12.0).reshape(4, 3)
    traj = JointTrajectory(q, NAMES, times=[0, 1, 3, 4])
    sub = traj.subset(["j2", "j0"])
    np.testing.assert_array_equal(sub.positions, q[:, [2, 0]])
    np.testing.assert_array_equal(sub.times, traj.times)
    np.testing.assert_array_equal(traj.column("j1"), q[:, 1])
    with pytest.raises(RetempoError, match="no joint 'x'"):
        traj.subset(["x"])


positions = hnp.arrays(
    np.float64,
    st.tuples(st.integers(1, 30), st.integers(1, 4)),
    elements=st.floats(-1e6, 1e6, allow_nan=False),
)


@given(
    q=positions,
    rate=st.sampled_from([30.0, 100.0, 120.0, 500.0]),
    suffix=st.sampled_from([".npz", ".csv"]),
)
def test_round_trip_regular(tmp_path_factory, q, rate, suffix):
    names = [f"J{i}" for i in range(q.shape[1])]
    traj = JointTrajectory(q, names, rate=rate)
    path = tmp_path_factory.mktemp("traj") / f"t{suffix}"
    traj.save(path)
    back = JointTrajectory.load(path)
    np.testing.assert_array_equal(back.positions, traj.positions)
    assert back.joint_names == traj.joint_names
    if q.shape[0] > 1:
        assert back.rate == pytest.approx(rate)
    np.testing.assert_allclose(back.times, traj.times, atol=1e-12)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip_irregular(tmp_path, suffix):
    t = np.array([0.0, 0.1, 0.25, 0.7])
    q = np.random.default_rng(1).normal(size=(4, 2))
    traj = JointTrajectory(q, ["a", "b"], times=t)
    traj.save(tmp_path / f"x{suffix}")
    back = JointTrajectory.load(tmp_path / f"x{suffix}")
    assert back == traj
    assert back.rate is None


def test_csv_layout(tmp_path):
    traj = JointTrajectory([[0.5, -1.0], [0.25, 2.0]], ["hip", "knee"], rate=2)
    traj.save(tmp_path / "t.csv")
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == "time,hip,knee"
    assert [float(x) for x in lines[2].split(",")] == [0.5, 0.25, 2.0]


def test_save_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "t.npz"
    first = JointTrajectory(np.ones((3, 1)), ["a"], rate=10)
    first.save(path)

    def explode(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(trajectory_module.np, "savez", explode)
    with pytest.raises(OSError, match="disk full"):
        JointTrajectory(np.zeros((3, 1)), ["a"], rate=10).save(path)
    monkeypatch.undo()
    assert JointTrajectory.load(path) == first
    assert [p.name for p in tmp_path.iterdir()] == ["t.npz"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty file"),
        ("t,a\n0,1\n", ":1: header must start with 'time'"),
        ("time\n0\n", ":1: header has no joint"),
        ("time,a\n", "no data rows"),
        ("time,a,b\n0,1,2\n0.1,1\n", ":3: expected 3 values, got 2"),
        ("time,a\n0,1\n0.1,abc\n", ":3: column 'a': 'abc' is not a number"),
        ("time,a\n0,1\n0.1,nan\n", ":3: column 'a' is not finite"),
        ("time,a\n0,1\n0,2\n", r"times\[1\]"),
    ],
)
def test_bad_csv_names_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(RetempoError, match=message) as info:
        JointTrajectory.load(path)
    assert str(path) in str(info.value)


def test_bad_npz_and_suffix(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(RetempoError, match="junk.npz: not a readable"):
        JointTrajectory.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", positions=np.zeros((2, 1)))
    with pytest.raises(RetempoError, match=r"partial.npz: missing arrays \['joint_names'\]"):
        JointTrajectory.load(tmp_path / "partial.npz")
    with pytest.raises(RetempoError, match="file not found"):
        JointTrajectory.load(tmp_path / "none.csv")
    with pytest.raises(RetempoError, match=".npz or .csv"):
        JointTrajectory(np.zeros((1, 1)), ["a"], rate=1).save(tmp_path / "x.txt")


# -- untrusted .npz (issue 19) --------------------------------------------------------------------


def _npy(header_shape, dtype="<f8", data=b"") -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": dtype, "fortran_order": False, "shape": header_shape}
    )
    return buf.getvalue() + data


def _write_npz(path, members: dict[str, bytes], compression=None) -> None:
    import zipfile

    with zipfile.ZipFile(path, "w", compression=compression or zipfile.ZIP_STORED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)


def _npy_of(array) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


GOOD_MEMBERS = {
    "joint_names.npy": _npy_of(np.array(["a"])),
    "rate.npy": _npy_of(np.float64(10.0)),
}


def test_npz_with_a_lying_header_is_refused_before_reading(tmp_path):
    path = tmp_path / "liar.npz"
    # Claims 10^13 float64 values (80 TB) but holds 16 bytes.
    _write_npz(path, {"positions.npy": _npy((10**12, 10), data=b"\0" * 16), **GOOD_MEMBERS})
    with pytest.raises(RetempoError, match=r"header claims shape \(1000000000000, 10\)") as info:
        JointTrajectory.load(path)
    assert str(path) in str(info.value) and "'positions.npy'" in str(info.value)


def test_npz_zip_bomb_is_refused_by_the_size_cap(tmp_path, monkeypatch):
    import zipfile

    path = tmp_path / "bomb.npz"
    zeros = _npy_of(np.zeros((1 << 20, 1)))  # 8 MiB of zeros, a few kB compressed
    _write_npz(path, {"positions.npy": zeros, **GOOD_MEMBERS}, zipfile.ZIP_DEFLATED)
    assert path.stat().st_size < 100_000
    with pytest.raises(RetempoError, match=r"bomb.npz: member 'positions.npy': \d+ bytes") as info:
        JointTrajectory.load(path, max_bytes=1 << 20)
    assert "max_bytes" in str(info.value)
    monkeypatch.setattr(trajectory_module, "NPZ_MAX_BYTES", 1 << 20)
    with pytest.raises(RetempoError, match="positions.npy"):
        JointTrajectory.load(path)
    monkeypatch.undo()
    assert JointTrajectory.load(path).n_frames == 1 << 20


@pytest.mark.parametrize(
    ("members", "message"),
    [
        ({"positions.npy": _npy_of(np.zeros(3))}, r"'positions.npy': expected a 2-D array"),
        (
            {"positions.npy": _npy_of(np.zeros((2, 1), dtype="<U3"))},
            r"'positions.npy': expected numbers, got dtype <U3",
        ),
        ({"positions.npy": b"\x93NUMPY garbage"}, r"'positions.npy': not a readable .npy"),
        ({"positions.npy": _npy((2, 1), data=b"\0" * 15)}, r"holds 15 bytes"),
    ],
)
def test_npz_bad_members_name_the_file_and_member(tmp_path, members, message):
    path = tmp_path / "bad.npz"
    _write_npz(path, {**GOOD_MEMBERS, **members})
    with pytest.raises(RetempoError, match=message) as info:
        JointTrajectory.load(path)
    assert str(path) in str(info.value)


def test_npz_bad_names_and_rate(tmp_path):
    path = tmp_path / "names.npz"
    _write_npz(
        path,
        {"positions.npy": _npy_of(np.zeros((2, 1))), "joint_names.npy": _npy_of(np.arange(1))},
    )
    with pytest.raises(RetempoError, match="'joint_names.npy': expected strings"):
        JointTrajectory.load(path)
    _write_npz(
        path,
        {
            "positions.npy": _npy_of(np.zeros((2, 1))),
            "joint_names.npy": _npy_of(np.array(["a"])),
            "rate.npy": _npy_of(np.ones(2)),
        },
    )
    with pytest.raises(RetempoError, match="'rate.npy': expected a single value"):
        JointTrajectory.load(path)
    with pytest.raises(RetempoError, match="max_bytes"):
        JointTrajectory.load(path, max_bytes=0)
