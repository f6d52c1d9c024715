"""retempo.render: headless .png contact sheets, .gif and .mp4 of HRP-2 that show the
robot (not a blank frame), move with the trajectory, and are written atomically."""

from __future__ import annotations

import numpy as np
import pytest

import retempo
from retempo import JointTrajectory, RetempoError
from retempo.physics.rendering import CONTACT_SHEET_GRID

mujoco = pytest.importorskip("mujoco", reason="MuJoCo is not installed (pip install mujoco)")
pytest.importorskip(
    "retempo_hrp2", reason="the retempo-hrp2 plugin is not installed (make install)"
)
Image = pytest.importorskip("PIL.Image", reason="Pillow is not installed (pip install pillow)")

W, H = 192, 144
RATE = 50.0


@pytest.fixture(scope="module")
def hrp2():
    robot = retempo.load_robot("hrp2")
    from retempo.physics.rendering import _gl_context, gl_backend

    try:
        _gl_context(16, 16).free()
    except RetempoError as exc:
        pytest.skip(f"no headless OpenGL backend (MUJOCO_GL={gl_backend()}): {exc}")
    return robot


def waving(robot, seconds: float = 2.0) -> JointTrajectory:
    """Right arm raised forward and lowered, torso turning: visible motion."""
    t = np.arange(int(round(seconds * RATE)) + 1) / RATE
    q = np.tile(robot.rest_pose, (t.size, 1))
    bump = (1 - np.cos(2 * np.pi * t / seconds)) / 2
    q[:, robot.joint_names.index("RARM_JOINT0")] += -1.5 * bump
    q[:, robot.joint_names.index("LARM_JOINT1")] += 1.2 * bump
    q[:, robot.joint_names.index("CHEST_JOINT0")] += 0.5 * bump
    return JointTrajectory(q, robot.joint_names, rate=RATE)


def robot_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of HRP-2's blue trim (rgba 0.16 0.32 0.62): much bluer than the grey
    floor and the grey-blue sky."""
    rgb = img[..., :3].astype(int)
    r, b = rgb[..., 0], rgb[..., 2]
    return (b > 1.8 * r) & (b > 90) & (b - r > 60)


def assert_shows_robot(img: np.ndarray) -> None:
    assert img.shape[:2] == (H, W)
    assert img[..., :3].std() > 20, "blank frame"
    mask = robot_mask(img)
    assert mask.mean() > 0.005, "no robot pixels"
    # The whole robot is in view: its pixels do not touch the border.
    ys, xs = np.nonzero(mask)
    assert ys.min() > 0 and xs.min() > 0 and ys.max() < H - 1 and xs.max() < W - 1
    # And they stand out from the background around them.
    rest = img[..., :3][~mask].mean(axis=0)
    assert np.abs(img[..., :3][mask].mean(axis=0) - rest).max() > 40


def frame_change(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a[..., :3].astype(float) - b[..., :3].astype(float)).mean())


def test_png_contact_sheet(hrp2, tmp_path):
    out = tmp_path / "sheet.png"
    traj = waving(hrp2)
    assert retempo.render(traj, hrp2, out, width=W, height=H) == out
    sheet = np.asarray(Image.open(out).convert("RGB"))
    cols, rows = CONTACT_SHEET_GRID
    assert sheet.shape == (rows * H, cols * W, 3)
    tiles = [
        sheet[r * H : (r + 1) * H, c * W : (c + 1) * W] for r in range(rows) for c in range(cols)
    ]
    for tile in tiles:
        assert_shows_robot(tile)
    # Tiles are evenly spaced in time: the first and last show the rest pose, the
    # middle ones the raised arm.
    assert frame_change(tiles[0], tiles[len(tiles) // 2]) > 3 * frame_change(tiles[0], tiles[-1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sheet.png"]  # no temp files left


def test_gif_animation(hrp2, tmp_path):
    out = tmp_path / "wave.gif"
    fps = 10
    traj = waving(hrp2)
    retempo.render(traj, hrp2, out, fps=fps, width=W, height=H)
    with Image.open(out) as gif:
        assert gif.n_frames == int(traj.duration * fps) + 1
        assert gif.info["duration"] == 100
        frames = []
        for i in range(gif.n_frames):
            gif.seek(i)
            frames.append(np.asarray(gif.convert("RGB")))
    for img in (frames[0], frames[len(frames) // 2]):
        assert_shows_robot(img)
    changes = [frame_change(frames[0], f) for f in frames]
    assert changes[len(frames) // 2] > 2.0  # the arm is up
    assert changes[-1] < changes[len(frames) // 2] / 3  # and down again


def test_mp4_video(hrp2, tmp_path):
    imageio_ffmpeg = pytest.importorskip(
        "imageio_ffmpeg", reason="imageio-ffmpeg is not installed (pip install imageio-ffmpeg)"
    )
    out = tmp_path / "wave.mp4"
    fps = 10
    traj = waving(hrp2)
    retempo.render(traj, hrp2, out, fps=fps, width=W, height=H)
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = reader.__next__()
    assert tuple(meta["size"]) == (W, H)
    assert meta["fps"] == pytest.approx(fps)
    frames = [np.frombuffer(buf, np.uint8).reshape(H, W, 3) for buf in reader]
    assert len(frames) == int(traj.duration * fps) + 1
    assert_shows_robot(frames[0])
    assert frame_change(frames[0], frames[len(frames) // 2]) > 2.0


def test_render_replaces_an_existing_file_atomically(hrp2, tmp_path):
    out = tmp_path / "still.png"
    out.write_bytes(b"old")
    still = JointTrajectory(np.tile(hrp2.rest_pose, (2, 1)), hrp2.joint_names, rate=1.0)
    retempo.render(still, hrp2, out, width=W, height=H)
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (H, 2 * W, 3)  # a two-frame trajectory gives two tiles
    assert_shows_robot(img[:, :W])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["still.png"]


def test_render_a_simulation(hrp2, tmp_path):
    # A robot thrown off its feet: playback of the simulated states shows it down.
    t = np.arange(int(1.5 * RATE) + 1) / RATE
    q = np.tile(hrp2.rest_pose, (t.size, 1))
    for j, a in {"RLEG_JOINT2": -1.6, "LLEG_JOINT2": -1.6}.items():
        q[:, hrp2.joint_names.index(j)] = np.where(t > 0.2, a, q[:, hrp2.joint_names.index(j)])
    traj = JointTrajectory(q, hrp2.joint_names, rate=RATE)
    sim = retempo.simulate(traj, hrp2)
    assert sim.fell
    kin, phys = tmp_path / "kinematic.png", tmp_path / "simulated.png"
    retempo.render(traj, hrp2, kin, width=W, height=H)
    retempo.render(traj, hrp2, phys, width=W, height=H, simulation=sim)

    def drop(path) -> float:
        """How far the robot's highest trim pixel sinks from the first to the last
        tile, as a fraction of the tile height (the camera is fixed within a file)."""
        sheet = np.asarray(Image.open(path).convert("RGB"))
        first, last = sheet[:H, :W], sheet[2 * H :, 3 * W :]
        top = [np.nonzero(robot_mask(tile))[0].min() for tile in (first, last)]
        return (top[1] - top[0]) / H

    # Kinematically the robot "sits" in the air with its shoulders high; simulated,
    # it falls over.
    assert drop(phys) > drop(kin) + 0.12


def test_bad_arguments(hrp2, tmp_path):
    traj = waving(hrp2, 0.2)
    with pytest.raises(RetempoError, match="can render to"):
        retempo.render(traj, hrp2, tmp_path / "x.avi")
    with pytest.raises(RetempoError, match="width"):
        retempo.render(traj, hrp2, tmp_path / "x.png", width=0)
    with pytest.raises(RetempoError, match="fps"):
        retempo.render(traj, hrp2, tmp_path / "x.gif", fps=-1)
    with pytest.raises(RetempoError, match="does not exist"):
        retempo.render(traj, hrp2, tmp_path / "missing" / "x.png")
    with pytest.raises(RetempoError, match="trajectory"):
        retempo.render(traj.positions, hrp2, tmp_path / "x.png")
    assert list(tmp_path.iterdir()) == []
