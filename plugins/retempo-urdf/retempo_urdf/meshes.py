"""Finding a URDF's meshes (``package://`` URIs, paths next to the file) and
converting them to formats MuJoCo reads."""

from __future__ import annotations

import functools
import importlib.util
import io
import keyword
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from retempo.robot import (
    UnsafePath,
    confined_file,
    read_confined,
)

from .parse import PACKAGE, SCHEME

MUJOCO_MESH_FORMATS = (".stl", ".obj", ".msh")


def _local_root(urdf_dir: Path) -> Path:
    """The folder relative mesh paths must stay in: the robot file's folder, or the ROS
    package (a folder with ``package.xml``, up to 3 levels up) the file lies in, so that
    ``pkg/urdf/robot.urdf`` can name ``../meshes/arm.stl``."""
    for d in [urdf_dir, *list(urdf_dir.parents)[:3]]:
        if (d / "package.xml").is_file():
            return d
    return urdf_dir


def _python_package_dirs(name: str) -> list[Path]:
    """Folders of an installed Python package ``name`` (found, not imported)."""
    if not name.isidentifier() or keyword.iskeyword(name):
        return []
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return []
    locations = None if spec is None else spec.submodule_search_locations
    return [Path(p) for p in locations or []]


class MeshFinder:
    """Resolves mesh filenames the way the README's "Untrusted robot files" says."""

    def __init__(
        self,
        urdf_path: Path,
        package_dirs: Mapping[str, str | Path],
        package_path: Sequence[str | Path],
    ) -> None:
        self.urdf_dir = Path(os.path.realpath(urdf_path)).parent
        self.root = _local_root(self.urdf_dir)
        self.package_dirs = {str(k): Path(v) for k, v in package_dirs.items()}
        self.package_path = [Path(p) for p in package_path]
        self._roots: dict[str, list[str]] = {}

    def package_roots(self, pkg: str) -> list[str]:
        if pkg in self._roots:
            return self._roots[pkg]
        candidates: list[Path] = []
        if pkg in self.package_dirs:
            candidates.append(self.package_dirs[pkg])
        ros = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
        for base in [*self.package_path, *ros]:
            candidates += [base, base / pkg] if base.name == pkg else [base / pkg]
        for d in [self.urdf_dir, *list(self.urdf_dir.parents)[:3]]:
            if d.name == pkg:
                candidates.append(d)
            candidates.append(d / pkg)
        candidates += _python_package_dirs(pkg)
        roots: list[str] = []
        for c in candidates:
            real = os.path.realpath(c)
            if os.path.isdir(real) and real not in roots:
                roots.append(real)
        self._roots[pkg] = roots
        return roots

    def find(self, filename: str) -> Path | None:
        """The mesh file, or ``None`` if it is missing; :class:`UnsafePath` if the
        name points outside the allowed folders or at something not a regular file."""
        if filename.startswith("package://"):
            pkg, _, rel = filename[len("package://") :].partition("/")
            if not PACKAGE.fullmatch(pkg) or pkg in (".", ".."):
                raise UnsafePath(f"{pkg!r} is not a package name")
            if not rel.strip("/"):
                raise UnsafePath("it names no file inside the package")
            inside = os.path.normpath(rel)
            if os.path.isabs(inside) or inside == ".." or inside.startswith(".." + os.sep):
                raise UnsafePath(f"{rel!r} leaves the package folder")
            for root in self.package_roots(pkg):
                found = confined_file(rel, root, root)
                if found is not None:
                    return found
            return None
        scheme = SCHEME.match(filename)
        if scheme is not None:
            if scheme.group(1).lower() == "file":
                raise UnsafePath(
                    "file:// URIs are not allowed; name the mesh relative to the robot file"
                    " or with package://"
                )
            return None  # other URI schemes (model://, http://, ...) are not resolved
        return confined_file(filename, self.urdf_dir, self.root)


def convert_mesh(path: Path, scale: Any) -> bytes | None:
    """STL bytes of a mesh MuJoCo cannot read, if trimesh is installed and can."""
    info = os.stat(path)
    return _convert_cached(
        str(path),
        info.st_ino,
        info.st_mtime_ns,
        info.st_size,
        tuple(float(x) for x in scale),
    )


@functools.lru_cache(maxsize=512)
def _convert_cached(
    name: str, ino: int, mtime_ns: int, size: int, scale: tuple[float, ...]
) -> bytes | None:
    # Keyed on inode, mtime and size so an edited mesh is converted again.
    try:
        import trimesh
    except ImportError:
        return None
    # Read here, through a file object without a resolver: trimesh opens no other file
    # (textures, buffers) the mesh names.
    data = read_confined(Path(name))
    try:
        mesh = trimesh.load(
            io.BytesIO(data), file_type=Path(name).suffix.lower().lstrip("."), force="mesh"
        )
        if mesh.is_empty:
            return None
        mesh.apply_scale(scale)
        out = mesh.export(file_obj=None, file_type="stl")
    except Exception:
        return None
    return out if isinstance(out, bytes) else None
