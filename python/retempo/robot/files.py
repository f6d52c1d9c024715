"""Reading robot files safely: paths confined to the model's folder, and the
XML elements with their lines."""

from __future__ import annotations

import os
import re
import stat
import xml.parsers.expat
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import RetempoError

if TYPE_CHECKING:
    pass


class RobotWarning(UserWarning):
    """A robot model was loaded with a substitution (default limit, primitive geometry, ...)."""


_SYSTEM_DIRS = ("/proc", "/sys", "/dev")


_URI = re.compile(r"[A-Za-z][A-Za-z0-9+.-]+:")


class UnsafePath(Exception):
    """A robot file names a file it may not read (the reason is the message)."""


def _within(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def confined_file(
    reference: str, base: str | Path, root: str | Path, *, directory: bool = False
) -> Path | None:
    """The regular file that ``reference`` (relative to ``base``) names, if it stays in ``root``.

    ``None`` if there is no such file. Raises :class:`UnsafePath` if the reference
    leaves ``root`` (absolute path, ``..``), resolves through a symbolic link to a file
    outside it, lies under /proc, /sys or /dev, or is not a regular file (FIFO, device,
    socket, directory). With ``directory`` it must be a directory instead (an MJCF
    ``meshdir``, say). Nothing is opened: only ``stat`` is called.
    """
    if "\x00" in reference:
        raise UnsafePath("the path contains a NUL byte")
    root = os.path.realpath(root)
    candidate = os.path.normpath(os.path.join(os.path.realpath(base), reference))
    if not _within(candidate, root):
        raise UnsafePath(f"it resolves to {candidate}, outside {root}")
    real = os.path.realpath(candidate)
    for system in _SYSTEM_DIRS:
        if _within(candidate, system) or _within(real, system):
            raise UnsafePath(f"it resolves to {real}, under {system}")
    if not _within(real, root):
        raise UnsafePath(f"{candidate} is a symbolic link to {real}, outside {root}")
    try:
        info = os.stat(real)
    except OSError:
        return None
    if directory:
        if not stat.S_ISDIR(info.st_mode):
            raise UnsafePath(f"{real} is not a directory")
    elif not stat.S_ISREG(info.st_mode):
        raise UnsafePath(f"{real} is not a regular file")
    return Path(real)


def read_confined(path: Path) -> bytes:
    """Bytes of a file :func:`confined_file` returned, refusing a symbolic link or
    special file swapped in since (no link is followed, no FIFO waited on)."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    fd = os.open(path, flags | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise UnsafePath(f"{path} is not a regular file")
        return f.read()


def xml_elements(path: Path, data: bytes) -> list[tuple[str, dict[str, str], int]]:
    """(tag, attributes, line) of every element of an XML file, in document order."""
    parser = xml.parsers.expat.ParserCreate()
    found: list[tuple[str, dict[str, str], int]] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        found.append((tag, attrs, parser.CurrentLineNumber))

    def entity(*_: Any) -> None:
        raise RetempoError(
            f"{path}:{parser.CurrentLineNumber}: XML entity declarations are not allowed"
        )

    parser.StartElementHandler = start
    parser.EntityDeclHandler = entity
    try:
        parser.Parse(data, True)
    except xml.parsers.expat.ExpatError as exc:
        raise RetempoError(
            f"{path}:{exc.lineno}:{exc.offset + 1}: malformed XML"
            f" ({xml.parsers.expat.ErrorString(exc.code)})"
        ) from None
    return found


def check_mjcf_files(path: Path, model_dir: Path, root: Path, depth: int = 0) -> None:
    """Refuse MJCF files (``path`` and its includes) that name files outside ``root``."""
    try:
        elements = xml_elements(path, read_confined(Path(os.path.realpath(path))))
    except (OSError, UnsafePath) as exc:
        raise RetempoError(
            f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})"
        ) from None
    dirs = {"meshdir": "", "texturedir": "", "assetdir": ""}
    for tag, attrs, line in elements:
        if tag != "compiler":
            continue
        for key in dirs:
            if key in attrs:
                try:
                    if _URI.match(attrs[key]):
                        raise UnsafePath("resource URIs are not allowed")
                    confined_file(attrs[key], model_dir, root, directory=True)
                except UnsafePath as exc:
                    raise RetempoError(
                        f"{path}:{line}: <compiler> {key}={attrs[key]!r} refused: {exc}"
                    ) from None
                dirs[key] = attrs[key]
    for tag, attrs, line in elements:
        for key, value in attrs.items():
            if not key.startswith("file") or tag == "compiler":
                continue
            sub = dirs["meshdir"] if tag in ("mesh", "skin") else ""
            if tag in ("texture", "hfield"):
                sub = dirs["texturedir"]
            base = model_dir / (sub or dirs["assetdir"]) if tag != "include" else model_dir
            try:
                if _URI.match(value):
                    raise UnsafePath("resource URIs are not allowed")
                found = confined_file(value, base, root)
            except UnsafePath as exc:
                raise RetempoError(
                    f"{path}:{line}: <{tag}> {key}={value!r} refused: {exc}"
                ) from None
            if tag == "include" and found is not None:
                if depth >= 16:
                    raise RetempoError(f"{path}:{line}: <include> nested too deeply")
                check_mjcf_files(found, model_dir, root, depth + 1)
