"""Atomic writes leave no temporary files and give normal permissions (issue 19)."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest

from retempo import JointTrajectory, _io
from retempo.physics.rendering import _write_atomically
from retempo.trajectory import atomic_write, atomic_write_text

posix_only = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and modes")


@pytest.fixture
def umask():
    """Set the umask for the test; restore it afterwards."""
    saved = os.umask(0o022)
    os.umask(saved)
    yield lambda value: os.umask(value)
    os.umask(saved)


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "out.json"
    atomic_write_text(path, "old\n")

    def interrupted(fh):
        fh.write(b"half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, interrupted)
    assert path.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    assert not _io._pending


def test_interrupted_path_write_leaves_no_temporary(tmp_path):
    out = tmp_path / "sheet.png"

    def interrupted(tmp):
        assert tmp.endswith(".png")  # writers that pick the format by suffix still can
        with open(tmp, "wb") as fh:
            fh.write(b"half a png")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _write_atomically(out, interrupted)
    assert list(tmp_path.iterdir()) == []
    _write_atomically(out, lambda tmp: open(tmp, "wb").write(b"png"))
    assert out.read_bytes() == b"png"
    assert [p.name for p in tmp_path.iterdir()] == ["sheet.png"]


def test_trajectory_save_interrupted_leaves_no_temporary(tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", interrupted)
    with pytest.raises(KeyboardInterrupt):
        JointTrajectory(np.zeros((2, 1)), ["a"], rate=10).save(tmp_path / "t.npz")
    assert list(tmp_path.iterdir()) == []


@posix_only
@pytest.mark.parametrize("value", [0o022, 0o027, 0o077, 0o002])
def test_written_files_follow_the_umask(tmp_path, umask, value):
    umask(value)
    expected = 0o666 & ~value
    atomic_write_text(tmp_path / "a.txt", "x")
    atomic_write(tmp_path / "b.bin", lambda fh: fh.write(b"x"))
    _write_atomically(tmp_path / "c.png", lambda tmp: open(tmp, "wb").write(b"x"))
    JointTrajectory(np.zeros((2, 1)), ["a"], rate=10).save(tmp_path / "d.npz")
    JointTrajectory(np.zeros((2, 1)), ["a"], rate=10).save(tmp_path / "e.csv")
    for p in sorted(tmp_path.iterdir()):
        assert mode(p) == expected, (p.name, oct(mode(p)))


@posix_only
def test_sigterm_handler_is_only_there_while_writing(tmp_path):
    seen = []
    atomic_write(tmp_path / "x", lambda fh: seen.append(signal.getsignal(signal.SIGTERM)))
    assert seen == [_io._on_sigterm]
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL

    def mine(signum, frame):
        pass

    previous = signal.signal(signal.SIGTERM, mine)
    try:
        seen.clear()
        atomic_write(tmp_path / "x", lambda fh: seen.append(signal.getsignal(signal.SIGTERM)))
        assert seen == [mine]  # an application's own handler is left alone
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_writes_from_another_thread_leave_signals_alone(tmp_path):
    errors: list[BaseException] = []

    def work():
        try:
            atomic_write_text(tmp_path / "t.txt", "from a thread")
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    worker = threading.Thread(target=work)
    worker.start()
    worker.join()
    assert not errors
    assert (tmp_path / "t.txt").read_text() == "from a thread"
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def run_python(code: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


@posix_only
def test_sigterm_during_a_save_removes_the_temporary_and_still_terminates(tmp_path):
    done = run_python(
        """
        import os, signal, time
        from retempo.trajectory import atomic_write, atomic_write_text

        atomic_write_text("out.txt", "old")

        def slow(fh):
            fh.write(b"half")
            fh.flush()
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(30)

        atomic_write("out.txt", slow)
        print("survived")
        """,
        tmp_path,
    )
    assert done.returncode == -signal.SIGTERM, done.stderr
    assert "survived" not in done.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    assert (tmp_path / "out.txt").read_text() == "old"


@posix_only
def test_sigterm_with_an_application_handler_that_exits(tmp_path):
    done = run_python(
        """
        import os, signal, sys, time
        from retempo.trajectory import atomic_write

        signal.signal(signal.SIGTERM, lambda *_: sys.exit(7))

        def slow(fh):
            fh.write(b"half")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(30)

        atomic_write("out.txt", slow)
        """,
        tmp_path,
    )
    assert done.returncode == 7, done.stderr
    assert list(tmp_path.iterdir()) == []


def test_temporaries_of_unfinished_writes_are_removed_at_exit(tmp_path):
    done = run_python(
        """
        import os, threading
        from retempo.trajectory import atomic_write

        started = threading.Event()

        def stuck(fh):
            fh.write(b"half")
            fh.flush()
            started.set()
            threading.Event().wait()  # never returns

        threading.Thread(target=atomic_write, args=("out.txt", stuck), daemon=True).start()
        started.wait(30)
        print(sorted(os.listdir(".")))
        """,
        tmp_path,
    )
    assert done.returncode == 0, done.stderr
    assert ".out.txt." in done.stdout  # the temporary existed while writing
    assert list(tmp_path.iterdir()) == []
