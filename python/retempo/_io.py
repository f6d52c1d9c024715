"""Atomic file writes that leave no temporary files behind.

Every file retempo writes goes through :func:`atomic_write` (a callback that
writes to an open binary file) or :func:`atomic_write_path` (a callback that
writes to a path, for libraries that open the file themselves). The data goes
to a temporary file next to the target, which is then renamed over it, so
readers never see a half-written file. Rules:

* The temporary file is created with mode ``0o666`` filtered by the umask,
  so the result has the permissions of any normal new file (not mkstemp's 0600).
* It is removed when the write fails for any reason, including
  ``KeyboardInterrupt``.
* SIGTERM: while a write runs in the main thread and SIGTERM has its default
  action, a handler is installed that removes the temporary file and then
  terminates the process by SIGTERM as before (the previous handler is restored
  first). A Python SIGTERM handler set by the application is left alone: the
  exception it raises, if any, removes the file like any other. No handler is
  installed from other threads (Python only allows it in the main one).
* Temporary files still registered when the interpreter exits are removed by
  an ``atexit`` hook.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import secrets
import signal
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_write", "atomic_write_path", "atomic_write_text"]

_pending: set[str] = set()
"""Temporary files that exist (or are being created) and are not yet renamed."""
_pending_lock = threading.Lock()


def _discard(tmp: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(tmp)
    with _pending_lock:
        _pending.discard(tmp)


def _discard_all() -> None:
    with _pending_lock:
        names = list(_pending)
    for tmp in names:
        _discard(tmp)


atexit.register(_discard_all)


class _Terminated(BaseException):
    """Raised in the main thread by the temporary SIGTERM handler."""


class _SigtermGuard:
    """Nesting count and state of the SIGTERM handler of the main thread."""

    depth = 0
    previous: Any = None
    installed = False
    received = False


def _on_sigterm(signum: int, frame: Any) -> None:
    first = not _SigtermGuard.received
    _SigtermGuard.received = True
    if first:  # a second SIGTERM must not interrupt the clean-up
        raise _Terminated


@contextlib.contextmanager
def _sigterm_cleanup() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _SigtermGuard.depth += 1
    try:
        if _SigtermGuard.depth == 1:
            try:
                previous = signal.getsignal(signal.SIGTERM)
                if previous == signal.SIG_DFL:
                    _SigtermGuard.previous = previous
                    _SigtermGuard.received = False
                    _SigtermGuard.installed = True
                    signal.signal(signal.SIGTERM, _on_sigterm)
            except (ValueError, OSError, AttributeError):  # embedded interpreter, no SIGTERM
                _SigtermGuard.installed = False
        yield
    finally:
        _SigtermGuard.depth -= 1
        if _SigtermGuard.depth == 0 and _SigtermGuard.installed:
            received = _SigtermGuard.received
            if received:
                _discard_all()
            signal.signal(signal.SIGTERM, _SigtermGuard.previous)
            _SigtermGuard.installed = False
            _SigtermGuard.received = False
            if received:
                # Terminate the way SIGTERM would have without us.
                signal.raise_signal(signal.SIGTERM)
                raise SystemExit(128 + signal.SIGTERM)  # only if the signal did not kill us


def _create(directory: Path, prefix: str, suffix: str) -> tuple[int, str]:
    """A new file ``directory/prefix<random>suffix`` with mode 0o666 & ~umask."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = os.path.join(directory, f"{prefix}{secrets.token_hex(6)}{suffix}")
        with _pending_lock:
            _pending.add(tmp)  # before the file exists, so no interruption can orphan it
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            with _pending_lock:
                _pending.discard(tmp)  # somebody else's file
        except BaseException:
            _discard(tmp)
            raise
    raise FileExistsError(f"{directory}: could not create a temporary file for {prefix!r}")


def _replace_via_temporary(
    path: str | Path, fill: Callable[[int, str], None], prefix: str, suffix: str
) -> None:
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    with _sigterm_cleanup():
        tmp = ""
        try:
            fd, tmp = _create(directory, prefix, suffix)
            fill(fd, tmp)
            os.replace(tmp, path)
        except BaseException:
            if tmp:
                _discard(tmp)
            raise
        with _pending_lock:
            _pending.discard(tmp)


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> None:
    """Call ``write(file)`` on a temporary file next to ``path``, then rename it
    over ``path``, so readers never see a half-written file."""
    name = Path(path).name

    def fill(fd: int, tmp: str) -> None:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())

    _replace_via_temporary(path, fill, f".{name}.", ".tmp")


def atomic_write_text(path: str | Path, text: str) -> None:
    """:func:`atomic_write` of ``text`` in UTF-8."""
    data = text.encode("utf-8")
    atomic_write(path, lambda fh: fh.write(data))


def atomic_write_path(path: str | Path, write: Callable[[str], None]) -> None:
    """Call ``write(temporary path)`` (a file next to ``path`` with the same
    suffix, for writers that choose the format by it), then rename it over ``path``."""
    p = Path(path)

    def fill(fd: int, tmp: str) -> None:
        os.close(fd)
        write(tmp)
        with contextlib.suppress(OSError):  # flush what the writer wrote, if it still exists
            rd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(rd)
            finally:
                os.close(rd)

    _replace_via_temporary(path, fill, f".{p.stem}.", p.suffix)


def plain(value: Any) -> Any:
    """``value`` with numpy arrays and scalars made plain Python (lists,
    floats, ints) and non-finite floats made ``None``, for JSON."""
    import math

    import numpy as np

    if isinstance(value, np.ndarray):
        return [plain(x) for x in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [plain(x) for x in value]
    if isinstance(value, Mapping):
        return {k: plain(x) for k, x in value.items()}
    return value


def write_json(path: str | Path, data: Any) -> None:
    """``data`` (see :func:`plain`) as indented JSON, written atomically."""
    import json

    atomic_write_text(path, json.dumps(plain(data), indent=2) + "\n")
