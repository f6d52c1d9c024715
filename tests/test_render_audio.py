"""retempo.render(..., audio=SONG): the .mp4 carries the song as an audio track on
the trajectory's time axis (song time s plays with trajectory time s + audio_offset),
cut or padded to the video's length; bad songs fail clearly; the song is only read.
And `retempo perform --audio SONG --render OUT.mp4` puts the song in the video."""

from __future__ import annotations

import hashlib
import importlib
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import retempo
from retempo import JointTrajectory, RetempoError

pytest.importorskip("mujoco", reason="MuJoCo is not installed (pip install mujoco)")
pytest.importorskip(
    "retempo_hrp2", reason="the retempo-hrp2 plugin is not installed (make install)"
)
imageio_ffmpeg = pytest.importorskip(
    "imageio_ffmpeg", reason="imageio-ffmpeg is not installed (pip install imageio-ffmpeg)"
)
soundfile = pytest.importorskip("soundfile", reason="soundfile is not installed")

W, H, FPS = 160, 120, 10
SR = 16000
render_module = importlib.import_module(
    "retempo.physics.rendering"
)  # `retempo.render` is the function


@pytest.fixture(scope="module")
def robot():
    return retempo.load_robot("hrp2")


@pytest.fixture(scope="module")
def hrp2(robot):
    from retempo.physics.rendering import _gl_context, gl_backend

    try:
        _gl_context(16, 16).free()
    except RetempoError as exc:
        pytest.skip(f"no headless OpenGL backend (MUJOCO_GL={gl_backend()}): {exc}")
    return robot


def trajectory(robot, start: float, seconds: float) -> JointTrajectory:
    """An arm wave on the time axis [start, start + seconds] (not starting at 0)."""
    t = start + np.arange(int(round(seconds * 50)) + 1) / 50
    q = np.tile(robot.rest_pose, (t.size, 1))
    q[:, robot.joint_names.index("RARM_JOINT0")] -= np.sin(np.pi * (t - start) / seconds)
    return JointTrajectory(q, robot.joint_names, times=t)


def tone_song(path: Path, seconds: float, burst: tuple[float, float]) -> str:
    """Silence with a 440 Hz burst over ``burst`` [s] of song time, stereo; returns its hash."""
    n = int(round(seconds * SR))
    y = np.zeros((n, 2), np.float32)
    a, b = (int(round(x * SR)) for x in burst)
    y[a:b] = 0.5 * np.sin(2 * np.pi * 440 * np.arange(b - a) / SR)[:, None]
    soundfile.write(str(path), y, SR)
    return sha256(path)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def ffmpeg(*args: str) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-nostdin", *args],
        capture_output=True,
        check=False,
    )


def stream_kinds(path: Path) -> list[str]:
    """The kinds of the streams ffmpeg finds in ``path`` ("Video", "Audio")."""
    info = ffmpeg("-i", str(path)).stderr.decode()
    return re.findall(r"Stream #\d+:\d+\S*: (\w+):", info)


def decoded_audio(path: Path, sr: int = SR) -> np.ndarray:
    """The audio track of ``path`` as mono float samples at ``sr`` Hz."""
    proc = ffmpeg("-v", "error", "-i", str(path), "-map", "0:a:0", "-ac", "1", "-ar", str(sr),
                  "-f", "f32le", "-")  # fmt: skip
    assert proc.returncode == 0, proc.stderr.decode()
    return np.frombuffer(proc.stdout, np.float32)


def loud(a: np.ndarray, sr: int = SR) -> tuple[float, float]:
    """First and last time [s] the signal is loud."""
    idx = np.flatnonzero(np.abs(a) > 0.1)
    return idx[0] / sr, idx[-1] / sr


def n_video_frames(path: Path) -> int:
    return imageio_ffmpeg.count_frames_and_secs(str(path))[0]


def test_song_on_the_trajectory_time_axis(hrp2, tmp_path):
    # The trajectory runs over [0.5, 2.0] s of song time; the song is longer (3 s).
    traj = trajectory(hrp2, 0.5, 1.5)
    song = tmp_path / "song.wav"
    digest = tone_song(song, 3.0, (1.0, 1.2))
    out = tmp_path / "dance.mp4"
    assert retempo.render(traj, hrp2, out, fps=FPS, width=W, height=H, audio=song) == out
    assert stream_kinds(out) == ["Video", "Audio"]
    frames = n_video_frames(out)
    assert frames == int(traj.duration * FPS) + 1
    audio = decoded_audio(out)
    # The audio lasts as long as the video (cut at its end), within a frame.
    assert audio.size / SR == pytest.approx(frames / FPS, abs=1 / FPS)
    # The burst at song time 1.0 s plays 0.5 s into the video, with the frame
    # at trajectory time 1.0 s.
    on, off = loud(audio)
    assert on == pytest.approx(0.5, abs=0.005)
    assert off == pytest.approx(0.7, abs=0.005)
    assert sha256(song) == digest  # the song is only read
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dance.mp4", "song.wav"]


def test_audio_offset_delays_the_song_and_pads_it(hrp2, tmp_path):
    # The song starts at trajectory time 1.0 s, i.e. 0.5 s into the video that
    # starts at 0.5 s, and ends (0.8 s long) before the video does.
    traj = trajectory(hrp2, 0.5, 1.5)
    song = tmp_path / "short.flac"
    tone_song(song, 0.8, (0.2, 0.3))
    out = tmp_path / "late.mp4"
    retempo.render(traj, hrp2, out, fps=FPS, width=W, height=H, audio=str(song),
                   audio_offset=1.0)  # fmt: skip
    assert stream_kinds(out) == ["Video", "Audio"]
    audio = decoded_audio(out)
    assert audio.size / SR == pytest.approx(n_video_frames(out) / FPS, abs=1 / FPS)
    on, off = loud(audio)
    assert on == pytest.approx(0.5 + 0.2, abs=0.005)
    assert off == pytest.approx(0.5 + 0.3, abs=0.005)
    assert np.abs(audio[int(0.9 * SR) :]).max() < 0.01  # silence after the song


def test_bad_songs_fail_before_rendering(robot, tmp_path):
    traj = trajectory(robot, 0.0, 0.5)
    out = tmp_path / "x.mp4"
    out.write_bytes(b"old")
    missing = tmp_path / "missing.wav"
    with pytest.raises(RetempoError, match=r"audio: .*missing\.wav: no such file"):
        retempo.render(traj, robot, out, audio=missing)
    text = tmp_path / "notes.wav"
    text.write_text("not audio\n")
    with pytest.raises(RetempoError, match=r"notes\.wav: ffmpeg cannot read .*: \S"):
        retempo.render(traj, robot, out, audio=text)
    with pytest.raises(RetempoError, match=r"\.gif has no audio track.*needs \.mp4"):
        retempo.render(traj, robot, tmp_path / "x.gif", audio=text)
    with pytest.raises(RetempoError, match="audio_offset"):
        retempo.render(traj, robot, tmp_path / "y.mp4", audio=text, audio_offset=float("nan"))
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.wav", "x.mp4"]


def test_ffmpeg_failure_names_the_file_and_keeps_the_old_one(hrp2, tmp_path, monkeypatch):
    traj = trajectory(hrp2, 0.0, 0.3)
    song = tmp_path / "song.wav"
    tone_song(song, 1.0, (0.1, 0.2))
    out = tmp_path / "x.mp4"
    out.write_bytes(b"old")
    monkeypatch.setattr(render_module, "AUDIO_BITRATE", "not-a-bitrate")
    with pytest.raises(
        RetempoError, match=r"x\.mp4: ffmpeg failed to add the audio of .*song\.wav: \S"
    ):
        retempo.render(traj, hrp2, out, fps=FPS, width=W, height=H, audio=song)
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["song.wav", "x.mp4"]


def test_perform_cli_renders_the_song(hrp2, tmp_path, monkeypatch):
    pytest.importorskip("librosa", reason="beat tracking needs librosa")
    from click.testing import CliRunner

    from retempo.cli import main
    from retempo.examples import click_track, robot_dance

    def perform(render_to):
        res = CliRunner().invoke(
            main,
            ["perform", str(motion), "--robot", "hrp2", "--audio", str(song), "-o", str(out),
             "--render", str(render_to)],
        )  # fmt: skip
        assert res.exit_code == 0, res.output

    traj, dance = robot_dance(hrp2)
    motion = tmp_path / "dance.npz"
    traj.save(motion)
    song = tmp_path / "drums.wav"
    click_track(song, 1.0 + np.arange(dance.beats.n_beats + 2) * 60 / 150)
    digest = sha256(song)
    # The CLI renders at 640x480, 30 fps: keep the test fast.
    real = render_module.render
    monkeypatch.setattr(
        render_module,
        "render",
        lambda *a, **k: real(*a, **{**k, "fps": 5, "width": W, "height": H}),
    )
    out, video = tmp_path / "o.npz", tmp_path / "o.mp4"
    perform(video)
    played = JointTrajectory.load(out)
    assert stream_kinds(video) == ["Video", "Audio"]
    frames = n_video_frames(video)
    assert frames == int(played.duration * 5) + 1
    sr = soundfile.info(str(song)).samplerate
    audio = decoded_audio(video, sr)
    assert audio.size / sr == pytest.approx(frames / 5, abs=1 / 5)
    # The video's audio is the song from the performance's first time on (music
    # time = trajectory time): find the lag by cross-correlation.
    y = soundfile.read(str(song), dtype="float32")[0]
    y = y.mean(axis=1) if y.ndim == 2 else y
    n = int(4 * sr)
    from scipy.signal import correlate

    c = correlate(y[: n + int(2 * sr)], audio[:n], mode="valid", method="fft")
    assert np.argmax(c) / sr == pytest.approx(played.times[0], abs=0.002)
    assert sha256(song) == digest
    # A .gif of the same performance stays silent, without an error.
    gif = tmp_path / "o.gif"
    perform(gif)
    assert gif.stat().st_size > 0
