"""Compiling MJCF with MuJoCo: its messages and warnings tied to the file and
the line of the element they name."""

from __future__ import annotations

import contextlib
import os
import re
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._optional import import_mujoco
from ..errors import RetempoError

if TYPE_CHECKING:
    pass

from .files import RobotWarning, check_mjcf_files, xml_elements


def mujoco_message(exc: Exception) -> tuple[str, int | None]:
    """MuJoCo's error without its ``Error:`` prefix, and the line it names."""
    text = str(exc).strip()
    found = re.search(r"\bline (\d+)", text)
    lines = [t.strip() for t in text.splitlines() if t.strip()]
    first = lines[0] if lines else type(exc).__name__
    first = re.sub(r"^(XML )?Error:\s*", "", first)
    where = " ".join(lines[1:])
    return (f"{first} ({where})" if where else first), (int(found.group(1)) if found else None)


_MJ_WARNINGS = threading.Lock()


@contextlib.contextmanager
def mujoco_warnings(source: str | Path) -> Iterator[None]:
    """MuJoCo's warnings while compiling a model from ``source`` become one
    :class:`RobotWarning` each (naming ``source``), instead of lines in a
    ``MUJOCO_LOG.TXT`` that MuJoCo would write into the current folder."""
    mujoco = import_mujoco()
    caught: list[str] = []
    with _MJ_WARNINGS:
        old = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(lambda message: caught.append(str(message).strip()))
        try:
            yield
        finally:
            mujoco.set_mju_user_warning(old)
    for message in dict.fromkeys(caught):
        warnings.warn(f"{source}: MuJoCo: {message}", RobotWarning, stacklevel=3)


def compile_mjcf(mujoco: Any, path: Path) -> Any:
    if not path.is_file():
        raise RetempoError(f"{path}: MJCF file not found")
    model_dir = path.resolve().parent
    check_mjcf_files(path, model_dir, model_dir)
    try:
        with mujoco_warnings(path):
            return mujoco.MjModel.from_xml_path(os.fspath(path))
    except Exception as exc:
        message, line = mujoco_message(exc)
        if line is None:
            line = _line_naming(path, message)
        at = f"{path}:{line}" if line else f"{path}"
        raise RetempoError(f"{at}: MuJoCo cannot load this MJCF: {message}") from None


def element_line(path: Path, *wanted: tuple[str, str | None, str | None]) -> int:
    """The line of the first element of ``path`` matching one of ``wanted``
    ``(tag, attribute, value)`` in turn (``None`` matches any), else that of
    the root element: where a value read from the model came from."""
    try:
        elements = xml_elements(path, path.read_bytes())
    except (OSError, RetempoError):
        return 1
    for tag, key, value in wanted:
        for t, attrs, line in elements:
            if t == tag and (key is None or (key in attrs and value in (None, attrs[key]))):
                return line
    return elements[0][2] if elements else 1


def _line_naming(path: Path, message: str) -> int | None:
    """The line of the first element of ``path`` with an attribute value that
    ``message`` quotes (MuJoCo names no line when, say, a mesh file is
    missing), else None."""
    quoted = re.findall(r"'([^']+)'", message)
    if not quoted:
        return None
    try:
        elements = xml_elements(path, path.read_bytes())
    except (OSError, RetempoError):
        return None
    for token in quoted:
        name = os.path.basename(token.strip())
        for _tag, attrs, line in elements:
            for key, v in attrs.items():
                # MuJoCo prefixes the asset folder and writes backslashes as slashes.
                tail = "/" + v.replace("\\", "/")
                named = v == token or (key.startswith("file") and token.endswith(tail))
                if named or (name and os.path.basename(v.strip()) == name):
                    return line
    return None
