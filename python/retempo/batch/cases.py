"""The cases of a corpus: takes x robots x speeds x beat sources, and the
default corpus of the shared data folder."""

from __future__ import annotations

import fnmatch
import os
from collections.abc import Sequence
from pathlib import Path

from ..errors import RetempoError
from .pipeline import Case, default_policy
from .rows import robot_label

HRP4C_URDF = Path("robots") / "hrp4c" / "HRP4Cmain.urdf"
"""The HRP-4C model beside the data folder (``<shared>/robots/...``)."""


SPEEDS = (0.5, 1.0, 1.2, 1.5, 2.0)


BEAT_SOURCES = ("motion", "120bpm")


SUBJECT_FPS = {"05": 120.0, "60": 60.0, "61": 60.0}
"""Frame rates of the CMU subjects in the shared data (AMC files do not store it)."""


def corpus_cases(
    data_dir: str | os.PathLike[str],
    robots: Sequence[str] | None = None,
    speeds: Sequence[float] = SPEEDS,
    beat_sources: Sequence[str] = BEAT_SOURCES,
    simulate: bool = False,
    *,
    policy: str | None = None,
    take: str | Sequence[str] | None = None,
    perform: bool = False,
    compare: bool = False,
) -> list[Case]:
    """Every take of the shared data folder x ``robots`` x ``speeds`` x ``beat_sources``.

    Takes: ``cmu/SS_NN.amc`` with skeleton ``cmu/SS.asf`` at the subject's
    frame rate (:data:`SUBJECT_FPS`: 05 at 120 fps, the salsa 60 and 61 at
    60 fps), and ``bvh/*.bvh`` at their own rate. ``robots`` default:
    ``("hrp2", "jvrc1", <data_dir>/../robots/hrp4c/HRP4Cmain.urdf)``.
    ``policy``: default :func:`default_policy`. ``take``: a glob (or several) on
    the file name or stem (``"05_*"``, ``"*.bvh"``) keeps only the takes matched.
    ``perform``: also measure the live performer (:attr:`Case.perform`);
    ``compare``: also measure against the baselines (:attr:`Case.compare`).
    """
    root = Path(os.path.abspath(os.fspath(data_dir)))
    if not root.is_dir():
        raise RetempoError(f"data_dir: {root} is not a folder")
    if robots is None:
        robots = ("hrp2", "jvrc1", str(root.parent / HRP4C_URDF))
    specs = [os.path.abspath(r) if robot_label(r) != r else str(r) for r in robots]
    policy = default_policy() if policy is None else str(policy)
    takes: list[tuple[str, str | None, float | None]] = []
    for amc in sorted((root / "cmu").glob("*.amc")):
        subject = amc.stem.split("_")[0]
        takes.append((str(amc), str(amc.with_name(f"{subject}.asf")), SUBJECT_FPS.get(subject)))
    for bvh in sorted((root / "bvh").glob("*.bvh")):
        takes.append((str(bvh), None, None))
    if take is not None:
        globs = [take] if isinstance(take, str) else list(take)
        takes = [
            t
            for t in takes
            if any(
                fnmatch.fnmatch(Path(t[0]).name, g) or fnmatch.fnmatch(Path(t[0]).stem, g)
                for g in globs
            )
        ]
    return [
        Case(
            path,
            skel,
            fps,
            robot,
            float(speed),
            str(beats),
            policy,
            bool(simulate),
            perform,
            bool(compare),
        )  # fmt: skip
        for path, skel, fps in takes
        for robot in specs
        for speed in speeds
        for beats in beat_sources
    ]


def default_data() -> str | None:
    p = Path("..") / "shared" / "data"
    return str(p) if p.is_dir() else None
