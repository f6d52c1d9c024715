"""Headless rendering of a joint trajectory to ``.mp4``, ``.gif`` or a ``.png``
contact sheet, with MuJoCo's offscreen renderer.

OpenGL backend: ``MUJOCO_GL`` when the user sets it (``egl``, ``osmesa``,
``glfw``); otherwise EGL when ``libEGL`` is installed, else OSMesa. When
:func:`render` runs before MuJoCo is imported and ``MUJOCO_GL`` is unset, it sets
``MUJOCO_GL`` to that choice, so that MuJoCo's own ``mujoco.Renderer`` is headless
too. (retempo creates its GL context itself, so the choice also holds when
MuJoCo was imported first.) On Debian, EGL needs the packages ``libegl1
libegl-mesa0 libgl1-mesa-dri libgbm1`` and OSMesa needs ``libosmesa6``.

``.mp4`` is written by the ffmpeg binary that the ``imageio-ffmpeg`` wheel ships
(which also muxes in a song, see ``audio`` in :func:`render`); ``.gif`` and
``.png`` by Pillow.
"""

from __future__ import annotations

import ctypes.util
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import _progress
from .._validate import finite_scalar, positive_scalar
from ..errors import RetempoError

if TYPE_CHECKING:
    from ..robot import Robot
    from ..trajectory import JointTrajectory
    from .simulation import SimulationResult

__all__ = [
    "AUDIO_SUFFIXES",
    "CONTACT_SHEET_GRID",
    "VIDEO_SUFFIXES",
    "gl_backend",
    "render",
    "render_frames",
]

CONTACT_SHEET_GRID = (4, 3)
"""(columns, rows) of the ``.png`` contact sheet."""

CAMERA_AZIMUTH = 150.0
"""[deg] Free-camera azimuth: in front of the robot (which faces +x), to its right."""

CAMERA_ELEVATION = -12.0
"""[deg] Free-camera elevation (negative: looking down)."""

MAX_SHADOW_SIZE = 2048
"""[pixels] Cap on the model's shadow-map size (``visual/quality/shadowsize``)."""

MAX_SAMPLES = 2
"""Cap on the model's multisampling (``visual/quality/offsamples``)."""

VIDEO_SUFFIXES = (".mp4", ".gif", ".png")

HEADLIGHT = (0.35, 0.5)
"""(ambient, diffuse) of the headlight for models that keep MuJoCo's default."""

AUDIO_SUFFIXES = (".mp4",)
"""Output formats that can carry an audio track (``audio`` in :func:`render`)."""

AUDIO_BITRATE = "192k"
"""AAC bit rate of the audio track."""


def gl_backend() -> str:
    """The OpenGL backend used for offscreen rendering (``MUJOCO_GL`` if set)."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return chosen
    if ctypes.util.find_library("EGL"):
        return "egl"
    if ctypes.util.find_library("OSMesa"):
        return "osmesa"
    return "egl"


def _ensure_headless() -> None:
    """Set ``MUJOCO_GL`` to a headless backend if the user has not chosen one and
    MuJoCo, which reads it on import, is not imported yet."""
    if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = gl_backend()


def _gl_context(width: int, height: int) -> Any:
    backend = gl_backend()
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend in ("glfw", "glx", "1", "on", "true", "enable", "enabled"):
            from mujoco.glfw import GLContext
        else:
            raise RetempoError(f"MUJOCO_GL={backend!r} is not a backend retempo can render with")
        ctx = GLContext(width, height)
        ctx.make_current()
    except RetempoError:
        raise
    except Exception as exc:
        hint = {
            "egl": "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1",
            "osmesa": "apt-get install libosmesa6",
        }.get(backend, "set MUJOCO_GL=egl or MUJOCO_GL=osmesa for headless rendering")
        raise RetempoError(
            f"cannot create an OpenGL context with MUJOCO_GL={backend!r} ({exc}); {hint}"
        ) from exc
    return ctx


class _Playback:
    """Poses to render: kinematic playback of a trajectory (base placed so the
    feet rest on the floor) or the recorded states of a simulation."""

    def __init__(
        self,
        trajectory: JointTrajectory,
        robot: Robot,
        simulation: SimulationResult | None,
    ) -> None:
        import mujoco

        from .scene import Scene, place_on_floor

        self.mujoco = mujoco
        self.model = robot.model()
        self.data = mujoco.MjData(self.model)
        self.setup = Scene(mujoco, self.model, robot, trajectory.joint_names)
        self.times = np.asarray(trajectory.times, dtype=np.float64)
        full = np.tile(np.asarray(robot.rest_pose, dtype=np.float64), (self.times.shape[0], 1))
        idx = np.array([trajectory.joint_names.index(j) for j in self.setup.tracked])
        full[:, self.setup.tracked_robot_idx] = np.asarray(trajectory.positions)[:, idx]
        self.q = full
        self.simulation = simulation
        if simulation is not None:
            sim_q = np.asarray(simulation.qpos)
            if sim_q.ndim != 2 or sim_q.shape[1] != self.model.nq:
                raise RetempoError(
                    f"simulation: its qpos has shape {sim_q.shape}, the model of robot"
                    f" {robot.name!r} has nq = {self.model.nq}"
                )
            self.sim_times = np.asarray(simulation.times, dtype=np.float64)
        self._place = place_on_floor
        self.pose_at(float(self.times[0]))
        self.setup.find_feet(self.data)

    def pose_at(self, t: float) -> None:
        """Set ``data`` to the pose at trajectory time ``t`` [s] and run kinematics."""
        mujoco, model, data = self.mujoco, self.model, self.data
        if self.simulation is not None:
            i = int(np.clip(np.searchsorted(self.sim_times, t), 0, self.sim_times.shape[0] - 1))
            if i > 0 and t - self.sim_times[i - 1] < self.sim_times[i] - t:
                i -= 1
            data.qpos[:] = self.simulation.qpos[i]
            mujoco.mj_forward(model, data)
            return
        from .._interp import interp_row

        data.qpos[:] = model.qpos0
        data.qpos[self.setup.qadr] = interp_row(self.times, self.q, t)
        self._place(self.setup, data)
        mujoco.mj_forward(model, data)


def _frame_times(trajectory: JointTrajectory, fps: float) -> np.ndarray:
    t0, dur = float(trajectory.times[0]), trajectory.duration
    n = int(math.floor(dur * fps + 1e-9)) + 1
    return t0 + np.arange(n) / fps


def _camera(play: _Playback, times: np.ndarray, width: int, height: int) -> tuple[Any, Any]:
    """A free camera that keeps the whole robot in view over ``times``, and the
    horizontal offset [m] from the base to the look-at point."""
    mujoco, model, data, setup = play.mujoco, play.model, play.data, play.setup
    from .scene import geom_corners

    geoms = np.flatnonzero(setup.robot_geom)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    base0 = None
    # A subset of frames is enough to bound the motion.
    for t in times[np.unique(np.linspace(0, times.shape[0] - 1, 25).round().astype(int))]:
        play.pose_at(float(t))
        base = data.xpos[setup.root_body].copy()
        if base0 is None:
            base0 = base
        for g in geoms:
            pts = geom_corners(mujoco, model, data, int(g)) - (base - base0) * [1, 1, 0]
            lo = np.minimum(lo, pts.min(axis=0))
            hi = np.maximum(hi, pts.max(axis=0))
    if base0 is None or not np.isfinite(lo).all():
        base0 = np.zeros(3)
        lo, hi = -np.full(3, 0.5), np.full(3, 0.5)
    lo[2] = min(lo[2], setup.floor_height(data))
    centre = (lo + hi) / 2
    half = (hi - lo) / 2
    tan_v = math.tan(math.radians(float(model.vis.global_.fovy)) / 2)
    tan_h = tan_v * width / height
    reach = float(np.hypot(half[0], half[1]))
    # Fit the bounding box in both directions; its near side is closer than the centre.
    distance = 1.1 * max(half[2] / tan_v, reach / tan_h) + 0.5 * reach
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.azimuth = CAMERA_AZIMUTH
    cam.elevation = CAMERA_ELEVATION
    cam.distance = distance
    cam.lookat[:] = centre
    return cam, (centre - base0)[:2]


def render_frames(
    trajectory: JointTrajectory,
    robot: Robot,
    times: Any,
    *,
    width: int = 640,
    height: int = 480,
    simulation: SimulationResult | None = None,
) -> Iterator[np.ndarray]:
    """Yield one (height, width, 3) ``uint8`` RGB image per time in ``times`` [s].

    The camera tracks the base horizontally at a fixed distance that keeps the
    robot (over the whole trajectory) in view, from the front-right side.
    """
    from .._optional import import_mujoco

    _ensure_headless()
    mujoco = import_mujoco()
    play = _Playback(trajectory, robot, simulation)
    model, data = play.model, play.data
    g = model.vis.global_
    g.offwidth = max(int(g.offwidth), width)
    g.offheight = max(int(g.offheight), height)
    # Headless GL is usually software rendering: cap the costliest quality settings.
    quality = model.vis.quality
    quality.shadowsize = min(int(quality.shadowsize), MAX_SHADOW_SIZE)
    quality.offsamples = min(int(quality.offsamples), MAX_SAMPLES)
    # Models that leave the headlight at MuJoCo's default (e.g. built from a
    # URDF) render their grey links nearly black under one spotlight.
    head = model.vis.headlight
    if np.allclose(head.ambient, 0.1) and np.allclose(head.diffuse, 0.4):
        head.ambient[:] = HEADLIGHT[0]
        head.diffuse[:] = HEADLIGHT[1]
    ts = np.asarray(times, dtype=np.float64).reshape(-1)
    cam, offset = _camera(play, ts, width, height)
    ctx = _gl_context(width, height)
    try:
        scene = mujoco.MjvScene(model, maxgeom=10000)
        opt = mujoco.MjvOption()
        con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        try:
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
            rect = mujoco.MjrRect(0, 0, width, height)
            rgb = np.empty((height, width, 3), dtype=np.uint8)
            for t in ts:
                play.pose_at(float(t))
                base = data.xpos[play.setup.root_body]
                # Follow the base horizontally; keep the height so the floor stays put.
                cam.lookat[:2] = base[:2] + offset
                mujoco.mjv_updateScene(
                    model, data, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scene
                )
                mujoco.mjr_render(rect, scene, con)
                mujoco.mjr_readPixels(rgb, None, rect, con)
                yield np.flipud(rgb).copy()
        finally:
            con.free()
    finally:
        ctx.free()


def _write_atomically(path: Path, write: Any) -> None:
    """``write(temporary path)`` next to ``path``, then rename it over ``path``
    (:func:`retempo._io.atomic_write_path`: mode 0o666 & ~umask, no temporary
    file left when the write fails or is interrupted)."""
    from .._io import atomic_write_path

    atomic_write_path(path, write)


def _ffmpeg(args: list[str]) -> tuple[int, str]:
    """Run imageio-ffmpeg's ffmpeg with ``args`` (no shell); return its exit
    status and the last line it wrote to stderr."""
    import imageio_ffmpeg

    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-nostdin", "-loglevel", "error"]
    try:
        proc = subprocess.run(
            [*cmd, *args], stdin=subprocess.DEVNULL, capture_output=True, check=False
        )
    except OSError as exc:
        return -1, f"cannot run {cmd[0]}: {exc}"
    lines = [ln.strip() for ln in proc.stderr.decode(errors="replace").splitlines()]
    lines = [ln for ln in lines if ln]
    return proc.returncode, lines[-1] if lines else f"exit status {proc.returncode}"


def _ffmpeg_path(path: Path) -> str:
    # "file:" keeps ffmpeg from reading a name such as "a:b.wav" as a protocol.
    return "file:" + str(path.resolve())


def _check_audio(audio: Path) -> None:
    """Fail early, before rendering, if ffmpeg cannot decode an audio stream of ``audio``."""
    if not audio.is_file():
        raise RetempoError(f"audio: {audio}: no such file")
    status, last = _ffmpeg(
        ["-i", _ffmpeg_path(audio), "-map", "0:a:0", "-t", "0.1", "-f", "null", "-"]
    )
    if status != 0:
        raise RetempoError(f"audio: {audio}: ffmpeg cannot read an audio stream from it: {last}")


def _mux_audio(
    video: str, audio: Path, out: str, start: float, duration: float, name: Path
) -> None:
    """Write ``video`` (copied as is) with the song ``audio`` from song time
    ``start`` [s] (negative: after ``-start`` s of silence) for ``duration`` [s]
    (padded with silence if the song ends first) to ``out``."""
    filters = []
    if start > 0:
        filters += [f"atrim=start={start:.6f}", "asetpts=PTS-STARTPTS"]
    elif start < 0:
        # In milliseconds: this ffmpeg misreads the "s" (seconds) suffix of adelay.
        filters.append(f"adelay=delays={-start * 1000:.6f}:all=1")
    filters += [f"apad=whole_dur={duration:.6f}", f"atrim=end={duration:.6f}"]
    status, last = _ffmpeg(
        [
            "-i", _ffmpeg_path(Path(video)),
            "-i", _ffmpeg_path(audio),
            "-map", "0:v:0",
            "-map", "1:a:0",
            "-c:v", "copy",
            "-af", ",".join(filters),
            "-c:a", "aac",
            "-b:a", AUDIO_BITRATE,
            "-movflags", "+faststart",
            "-f", "mp4",
            "-y", _ffmpeg_path(Path(out)),
        ]
    )  # fmt: skip
    if status != 0:
        raise RetempoError(f"{name}: ffmpeg failed to add the audio of {audio}: {last}")


def _contact_sheet(frames: list[np.ndarray], times: np.ndarray) -> Any:
    from PIL import Image, ImageDraw, ImageFont

    cols, rows = CONTACT_SHEET_GRID
    h, w = frames[0].shape[:2]
    cols = min(cols, len(frames))
    rows = int(math.ceil(len(frames) / cols))
    sheet = Image.new("RGB", (cols * w, rows * h), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    try:
        font: Any = ImageFont.load_default(size=max(12, h // 24))
    except TypeError:  # Pillow < 10.1: fixed-size bitmap font
        font = ImageFont.load_default()
    for i, (img, t) in enumerate(zip(frames, times, strict=True)):
        x, y = (i % cols) * w, (i // cols) * h
        sheet.paste(Image.fromarray(img), (x, y))
        # White on a dark outline: readable on light and dark backgrounds.
        draw.text(
            (x + 8, y + 6),
            f"t = {t:.2f} s",
            fill=(255, 255, 255),
            font=font,
            stroke_width=2,
            stroke_fill=(0, 0, 0),
        )
    return sheet


def _checked(
    trajectory: Any,
    robot: Any,
    path: str | os.PathLike[str],
    fps: float,
    width: Any,
    height: Any,
    audio: str | os.PathLike[str] | None,
    audio_offset: float,
) -> tuple[Path, str, float, int, int, Path | None, float]:
    """:func:`render`'s arguments checked before any work: ``(path, suffix,
    fps, width, height, song or None, audio offset)``."""
    from ..robot import Robot
    from ..trajectory import JointTrajectory

    if not isinstance(trajectory, JointTrajectory):
        raise RetempoError(
            f"trajectory: expected a JointTrajectory, got {type(trajectory).__name__}"
        )
    if not isinstance(robot, Robot):
        raise RetempoError(f"robot: expected a Robot, got {type(robot).__name__}")
    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise RetempoError(f"{out}: can render to {', '.join(VIDEO_SUFFIXES)}, not {suffix!r}")
    fps = positive_scalar("fps", fps)
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 16 <= v <= 8192:
            raise RetempoError(
                f"{name}: must be an integer number of pixels in 16..8192, got {v!r}"
            )
    width, height = int(width), int(height)
    if not out.parent.is_dir():
        raise RetempoError(f"{out}: directory {out.parent} does not exist")
    song = None
    if audio is not None:
        if suffix not in AUDIO_SUFFIXES:
            raise RetempoError(
                f"{out}: {suffix} has no audio track; audio={os.fspath(audio)!r} needs"
                f" {' or '.join(AUDIO_SUFFIXES)}"
            )
        song = Path(audio)
        audio_offset = finite_scalar("audio_offset", audio_offset)

    return out, suffix, fps, width, height, song, audio_offset


def _write_mp4(
    out: Path,
    frames: Iterator[np.ndarray],
    times: np.ndarray,
    fps: float,
    width: int,
    height: int,
    song: Path | None,
    audio_offset: float,
) -> None:
    """Encodes ``frames`` as H.264 into ``out`` (atomically), with ``song``
    muxed in as its audio track when given."""
    import imageio_ffmpeg

    def write_video(tmp: str) -> None:
        writer = imageio_ffmpeg.write_frames(
            tmp,
            (width, height),
            fps=fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=2,
            quality=7,
            ffmpeg_log_level="error",
            output_params=["-movflags", "+faststart"],
        )
        writer.send(None)
        try:
            for img in frames:
                writer.send(np.ascontiguousarray(img))
        finally:
            writer.close()

    def write_mp4(tmp: str) -> None:
        if song is None:
            write_video(tmp)
            return
        fd, silent = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=".mp4", dir=out.parent)
        os.close(fd)
        try:
            write_video(silent)
            start = float(times[0]) - audio_offset
            _mux_audio(silent, song, tmp, start, times.shape[0] / fps, out)
        finally:
            os.unlink(silent)

    _write_atomically(out, write_mp4)


def render(
    trajectory: JointTrajectory,
    robot: Robot,
    path: str | os.PathLike[str],
    *,
    fps: float = 30,
    width: int = 640,
    height: int = 480,
    simulation: SimulationResult | None = None,
    audio: str | os.PathLike[str] | None = None,
    audio_offset: float = 0.0,
) -> Path:
    """Render ``trajectory`` on ``robot`` to ``path``, headless.

    Args:
        trajectory: Joint positions [rad] over time [s]; robot joints it lacks
            hold ``robot.rest_pose``.
        robot: A robot with a MuJoCo model.
        path: ``.mp4`` (H.264 video), ``.gif`` (animation) or ``.png`` (a
            contact sheet: a grid of :data:`CONTACT_SHEET_GRID` frames evenly
            spaced in time, each ``width`` x ``height``, labelled with its time).
        fps: Frames per second [Hz] of the video or animation.
        width, height: Frame size [pixels].
        simulation: Play back the states of this :func:`retempo.simulate` result
            instead of the kinematic playback (in which the joints follow the
            trajectory exactly and the base stands so that the lowest foot point
            touches the floor).
        audio: A song (any format ffmpeg reads: .wav, .flac, .mp3, ...) to put
            in the ``.mp4`` as its audio track (AAC), on the trajectory's time
            axis: song time ``s`` plays with the frame at trajectory time
            ``s + audio_offset``. The video starts at ``trajectory.times[0]``,
            so the song is cut before that (or preceded by silence if the song
            starts later), and it is cut or padded with silence to the video's
            length. The song file is only read. Only ``.mp4`` carries audio
            (:data:`AUDIO_SUFFIXES`): ``audio`` with ``.gif`` or ``.png`` is an
            error.
        audio_offset: Trajectory time [s] at which the song starts (used only
            with ``audio``).

    The file is written atomically (temporary file in the same directory, then
    renamed). Returns the path.

    Raises:
        RetempoError: unknown suffix, bad size or fps, no OpenGL backend, a
            missing writer package (Pillow, imageio-ffmpeg), ``audio`` with a
            format that has no audio track, or an ``audio`` file that is missing
            or that ffmpeg cannot read (the message names the file and gives
            ffmpeg's last error line).
    """
    out, suffix, fps, width, height, song, audio_offset = _checked(
        trajectory, robot, path, fps, width, height, audio, audio_offset
    )
    if suffix == ".png":
        cols, rows = CONTACT_SHEET_GRID
        n = min(cols * rows, trajectory.n_frames)
        t0, t1 = float(trajectory.times[0]), float(trajectory.times[-1])
        times = np.linspace(t0, t1, n)
    else:
        times = _frame_times(trajectory, fps)

    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401 (checked before rendering; _write_mp4 uses it)
        except ImportError:
            raise RetempoError(
                f"{out}: writing .mp4 needs imageio-ffmpeg (pip install 'retempo[render]')"
            ) from None
        if song is not None:
            # Before the (slow) rendering, so that a bad song fails fast.
            _check_audio(song)
        frames = _progress.track(
            render_frames(
                trajectory, robot, times, width=width, height=height, simulation=simulation
            ),
            "rendering frames",
            total=times.shape[0],
            unit="frames",
        )

        _write_mp4(out, frames, times, fps, width, height, song, audio_offset)
        return out

    try:
        from PIL import Image
    except ImportError:
        raise RetempoError(f"{out}: writing {suffix} needs Pillow (pip install pillow)") from None
    images = list(
        _progress.track(
            render_frames(
                trajectory, robot, times, width=width, height=height, simulation=simulation
            ),
            "rendering frames",
            total=times.shape[0],
            unit="frames",
        )
    )
    if suffix == ".png":
        sheet = _contact_sheet(images, times)
        _write_atomically(out, lambda tmp: sheet.save(tmp, format="PNG", optimize=True))
    else:
        pil = [Image.fromarray(img) for img in images]
        # GIF timing is in whole 10 ms units.
        duration = max(20, int(round(1000.0 / fps / 10)) * 10)
        _write_atomically(
            out,
            lambda tmp: pil[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=pil[1:],
                duration=duration,
                loop=0,
                optimize=False,
            ),
        )
    return out
