"""Progress bars for the command line.

Long steps (retargeting, scaling, rendering frames, performing) report through
:func:`step` and :func:`track`. Both do nothing unless a caller has turned
reporting on with :func:`reporting`, which the ``retempo`` command does, and
then only when its stream (stderr) is a terminal: library callers and
redirected runs stay quiet.

A step's bar (tqdm) appears once the step has run for :data:`DELAY` seconds,
so quick steps print nothing; a bar that did appear stays as a line saying how
long the step took. When a step fails, its bar is finished with ``failed`` and
a newline before the exception propagates, so an error message never lands on
the bar's line. Warnings raised while a bar is shown are printed above it.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
import warnings
from collections.abc import Iterable, Iterator
from typing import IO, Any, TypeVar

__all__ = ["DELAY", "Step", "active", "finish", "reporting", "step", "track"]

DELAY = 1.0
"""[s] A step shows its bar only after running this long."""

REFRESH = 0.5
"""[s] How often a shown bar is redrawn (so the elapsed time moves)."""

_UNKNOWN_FORMAT = "{desc}: {elapsed}{postfix}"
_KNOWN_FORMAT = (
    "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}]{postfix}"
)

_stream: IO[str] | None = None
"""Where bars go while :func:`reporting` is on (a terminal), else None."""

_lock = threading.RLock()

_open: list[Step] = []
"""Steps started while reporting and not yet closed."""

T = TypeVar("T")


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def _columns(stream: Any) -> int:
    import os

    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, ValueError, OSError, io.UnsupportedOperation):
        return 0


def active() -> bool:
    """Whether steps currently draw bars."""
    return _stream is not None


@contextlib.contextmanager
def reporting(stream: IO[str] | None = None) -> Iterator[bool]:
    """Draw the bars of the steps run in this block on ``stream`` (default
    ``sys.stderr``) if it is a terminal. Yields whether bars are on."""
    global _stream
    import sys

    out = sys.stderr if stream is None else stream
    if not _is_terminal(out):
        yield False
        return
    try:
        import tqdm as _tqdm  # noqa: F401
    except ImportError:  # optional: no bars without it
        yield False
        return
    previous, previous_warning = _stream, warnings.showwarning

    def show_warning(message: Any, category: Any, filename: str, lineno: int, *a: Any) -> None:
        from tqdm import tqdm

        text = warnings.formatwarning(message, category, filename, lineno).rstrip("\n")
        with _lock:
            tqdm.write(text, file=out)

    with _lock:
        _stream = out
    warnings.showwarning = show_warning
    try:
        yield True
    finally:
        finish()
        warnings.showwarning = previous_warning
        with _lock:
            _stream = previous


def finish() -> None:
    """Close every step still open (as failed), e.g. one whose generator an
    exception left suspended, so that what is printed next gets its own line."""
    with _lock:
        steps = list(_open)
    for s in steps:
        s.close(failed=True)


class Step:
    """One step's progress: :meth:`advance` by units of work done (when the
    total is known). Quiet unless :func:`reporting` is on."""

    def __init__(self, label: str, total: float | None = None, unit: str = "") -> None:
        self.label = label
        self.total = total
        self.unit = unit
        self.n: float = 0
        self._start = time.monotonic()
        self._bar: Any = None
        self._stream = _stream
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        if self._stream is not None:
            with _lock:
                _open.append(self)
            self._ticker = threading.Thread(
                target=self._tick, name=f"retempo-progress-{label}", daemon=True
            )
            self._ticker.start()

    @property
    def shown(self) -> bool:
        """Whether the bar has appeared."""
        return self._bar is not None

    def _tick(self) -> None:
        if self._stop.wait(DELAY):
            return
        with _lock:
            if self._stop.is_set():
                return
            self._show()
        while not self._stop.wait(REFRESH):
            with _lock:
                if self._bar is not None and not self._stop.is_set():
                    self._bar.refresh()

    def _show(self) -> None:
        from tqdm import tqdm

        known = self.total is not None
        # Follow the terminal's size; one that reports none (0 x 0) counts as 80 x 24.
        sized = _columns(self._stream) > 0
        self._bar = tqdm(
            total=self.total,
            initial=self.n,
            desc=self.label,
            unit=self.unit or "it",
            file=self._stream,
            leave=True,
            dynamic_ncols=sized,
            ncols=None if sized else 80,
            nrows=None if sized else 24,
            bar_format=_KNOWN_FORMAT if known else _UNKNOWN_FORMAT,
            delay=3600.0,  # no drawing before the start time is set below
        )
        # The step began before the bar did: count its elapsed time from the start.
        bar = self._bar
        now = bar._time()
        bar.start_t = now - (time.monotonic() - self._start)
        bar.last_print_t = now
        bar.delay = 0
        bar.refresh()

    def advance(self, n: float = 1) -> None:
        """``n`` more units of work done."""
        self.n += n
        if self._bar is not None:
            with _lock:
                if self._bar is not None:
                    self._bar.update(n)

    def close(self, failed: bool = False) -> None:
        """End the step; a shown bar stays on its own line, ending in
        ``done`` (or ``failed``)."""
        self._stop.set()
        with _lock:
            if self in _open:
                _open.remove(self)
            bar, self._bar = self._bar, None
            if bar is not None:
                if not failed and self.total is not None and bar.n < self.total:
                    bar.update(self.total - bar.n)
                bar.set_postfix_str("failed" if failed else "done", refresh=False)
                bar.close()
        if self._ticker is not None and self._ticker is not threading.current_thread():
            self._ticker.join()
            self._ticker = None


@contextlib.contextmanager
def step(label: str, total: float | None = None, unit: str = "") -> Iterator[Step]:
    """A step of work; see :class:`Step`. Its bar is finished (``failed`` on
    an exception) before the block is left."""
    s = Step(label, total, unit)
    try:
        yield s
    except BaseException:
        s.close(failed=True)
        raise
    s.close()


def track(
    items: Iterable[T], label: str, total: float | None = None, unit: str = ""
) -> Iterator[T]:
    """Yield from ``items``, advancing a :func:`step` by one per item.
    Without :func:`reporting`, just the items."""
    if _stream is None:
        yield from items
        return
    if total is None:
        try:
            total = len(items)  # type: ignore[arg-type]
        except TypeError:
            total = None
    with step(label, total, unit) as s:
        for item in items:
            yield item
            s.advance()
