"""Loading a robot by name: the first load in a process and a load again.

For every installed robot, ``retempo.load_robot(name).model()`` is timed
twice in one process: the first load reads and checks the file, converts
the meshes MuJoCo cannot read and compiles; the second finds the converted
meshes in the process's cache. The alternative is MuJoCo compiling the same
model alone: for a URDF, the XML and mesh assets retempo prepares (MuJoCo
cannot read these files as they are: ``package://`` meshes, ``.dae``); for
an MJCF, the file. The ratio is retempo's second load over that compile:
the price of retempo's checks, joint roles and model edits.

Run: ``.venv/bin/python benches/bench_robots.py``.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import retempo


def _timed(func: Any) -> float:
    start = time.perf_counter()
    func()
    return time.perf_counter() - start


def _mujoco_alone(robot: Any) -> float:
    import mujoco

    if robot.mjcf_path is not None:
        return _timed(lambda: mujoco.MjModel.from_xml_path(str(robot.mjcf_path)))
    from retempo_urdf.build import _prepare
    from retempo_urdf.meshes import MeshFinder
    from retempo_urdf.parse import parse_urdf

    source = robot.metadata["source"]
    urdf = parse_urdf(source)
    # The package folders the plugin passed are not kept; the ones it uses
    # are found again the same way (installed packages, the file's folders).
    share = robot.metadata.get("package_dirs", {})
    prep = _prepare(urdf, MeshFinder(urdf.path, share, ()))
    return _timed(lambda: mujoco.MjModel.from_xml_string(prep.xml, prep.assets))


def main() -> None:
    warnings.simplefilter("ignore")
    print(f"{'robot':16s} {'first [s]':>10s} {'again [s]':>10s} {'mujoco [s]':>15s} {'ratio':>6s}")
    for name in retempo.robots():
        first = _timed(lambda n=name: retempo.load_robot(n).model())
        again = _timed(lambda n=name: retempo.load_robot(n).model())
        try:
            alone: float | None = _mujoco_alone(retempo.load_robot(name))
        except Exception:  # a model MuJoCo cannot compile without retempo's edits
            alone = None
        ratio = f"{again / alone:6.1f}" if alone else "     -"
        shown = f"{alone:15.3f}" if alone else f"{'-':>15s}"
        print(f"{name:16s} {first:10.3f} {again:10.3f} {shown} {ratio}")


if __name__ == "__main__":
    main()
