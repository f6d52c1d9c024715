"""Arrows run down (issue 17, item 2), checked on the source itself.

- No module of the package imports the command line (:mod:`retempo.cli`).
- The API never imports a plugin package (``retempo_*``); plugins register
  through entry points.
- No ``_private`` name is imported from another module, in the package or
  in the bundled plugins (private *modules* such as ``_io`` are shared on
  purpose, through public names).
- The modules import each other without a cycle, lazy imports inside
  functions included (``TYPE_CHECKING`` imports are not arrows at run time).
- The Rust core does not depend on the bindings or on PyO3.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "python" / "retempo"
PLUGINS = ROOT / "plugins"


def _module(path: Path) -> str:
    """Dotted name inside the package; a subpackage is its ``__init__``, the
    package itself is ``""``."""
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _runtime_nodes(tree: ast.AST):
    """Every node except those under ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        yield node
        stack.extend(ast.iter_child_nodes(node))


def _imports(path: Path):
    """``(absolute target module, names)`` of every import; relative imports
    are resolved against the importing module's package."""
    tree = ast.parse(path.read_text(), filename=str(path))
    inside = PACKAGE in path.parents or path.parent == PACKAGE
    here = ["retempo", *_module(path).split(".")] if inside and _module(path) else ["retempo"]
    package = here if path.name == "__init__.py" else here[:-1]
    for node in _runtime_nodes(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, ()
        elif isinstance(node, ast.ImportFrom):
            names = tuple(a.name for a in node.names)
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                yield ".".join([*base, *([node.module] if node.module else [])]), names
            else:
                yield node.module or "", names


def _package_deps(path: Path) -> set[str]:
    """The package's modules that importing ``path`` runs: each target, the
    packages above it (their ``__init__`` runs first) and any imported
    submodule, less the importing module's own packages (already running)."""
    me = _module(path)
    own = {".".join(me.split(".")[:k]) for k in range(len(me.split(".")) + 1)}
    out = set()
    for target, names in _imports(path):
        if target != "retempo" and not target.startswith("retempo."):
            continue
        parts = target.split(".")[1:]
        found = [".".join(parts[:k]) for k in range(1, len(parts) + 1)]
        found += [".".join([*parts, n]) for n in names]
        out.update(m for m in found if m in MODULES and m not in own)
    return out


def test_the_checks_see_the_package():
    assert {"scaling.temporal", "perform.performer", "cli", "beats", "_beatgrid"} <= set(MODULES)
    assert "scaling.temporal" in _package_deps(MODULES["perform.planning"]) or (
        "scaling.decomposition" in _package_deps(MODULES["perform.planning"])
    )


@pytest.mark.parametrize("name", [m for m in MODULES if m != "cli"])
def test_no_module_imports_the_command_line(name):
    assert "cli" not in _package_deps(MODULES[name])


@pytest.mark.parametrize("name", list(MODULES))
def test_the_api_never_imports_a_plugin(name):
    for target, _ in _imports(MODULES[name]):
        assert not target.startswith("retempo_"), f"{name} imports the plugin {target}"


def _sources():
    yield from MODULES.values()
    yield from sorted(PLUGINS.glob("*/*/*.py"))


@pytest.mark.parametrize("path", list(_sources()), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_crosses_a_module(path):
    for target, names in _imports(path):
        if not (target.startswith("retempo") or target == ""):
            continue
        for n in names:
            private = n.startswith("_") and not n.startswith("__")
            # A private module (``from . import _io``) is shared through public names.
            module = (target.removeprefix("retempo").lstrip(".") + "." + n).lstrip(".") in MODULES
            assert not private or module or n == "_core", f"{path.name}: {n} from {target}"


def test_no_import_cycles():
    graph = {m: _package_deps(p) - {m} for m, p in MODULES.items() if m}
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycle = path[path.index(d) :] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def test_the_rust_core_does_not_know_python():
    manifest = (ROOT / "rust" / "core" / "Cargo.toml").read_text()
    assert not re.search(r"^\s*(pyo3|numpy)\s*=", manifest, re.M)
    for src in (ROOT / "rust" / "core" / "src").rglob("*.rs"):
        text = src.read_text()
        assert not re.search(r"\b(pyo3|numpy|retempo_py)::", text), src
