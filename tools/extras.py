"""Print the requirements of one of pyproject.toml's extras, with the extras it
names expanded (``retempo[a,b]``), one per line (a requirements file): the
Makefile installs them from the one list in pyproject.toml."""

from __future__ import annotations

import re
import sys
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def expand(extras: dict[str, list[str]], name: str, seen: set[str]) -> list[str]:
    out: list[str] = []
    for req in extras[name]:
        m = re.fullmatch(r"retempo\[([^\]]+)\]", req.strip())
        if m is None:
            out.append(req)
            continue
        for sub in m.group(1).split(","):
            sub = sub.strip()
            if sub not in seen:
                seen.add(sub)
                out += expand(extras, sub, seen)
    return out


def main() -> None:
    root = Path(__file__).resolve().parent.parent
    data = tomllib.loads((root / "pyproject.toml").read_text())
    project = data["project"]
    extras = project["optional-dependencies"]
    reqs = list(project["dependencies"]) + expand(extras, sys.argv[1], {sys.argv[1]})
    seen: set[str] = set()
    for r in reqs:
        if r not in seen:
            seen.add(r)
            print(r)


if __name__ == "__main__":
    main()
