"""retempo plugin: the humanoids of ``example-robot-data`` by name.

``retempo.load_robot("talos")`` (and ``"g1"``, ``"romeo"``, ``"icub"``,
``"alex"``, ``"simple_humanoid"``) loads the URDF that the installed PyPI package
``example-robot-data`` ships, with :func:`retempo_urdf.load_urdf`:

- joint ranges and velocity limits exactly as the URDF states them;
- meshes resolved inside the installed package (its ``package://`` URIs);
- the upper body and the arm segments found from the kinematic tree
  (:func:`retempo.robot.find_roles`), with no table per robot;
- the rest pose from the package's SRDF ``half_sitting`` state where it has
  one the robot stands in (the legs bent as it stands), else the zero pose.

Nothing is downloaded: a missing package is a :class:`retempo.RetempoError`
that says what to install. Each robot keeps its own licence (listed in
:data:`ROBOTS` and the README); retempo reads the files where they are.
"""

from __future__ import annotations

import functools
import importlib.metadata
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from retempo.errors import RetempoError
from retempo.hookspecs import hookimpl
from retempo.robot import DEFAULT_VELOCITY_LIMIT, Robot

__all__ = ["ROBOTS", "Spec", "load", "rest_pose", "share_dir"]
__version__ = "0.1.0"

PACKAGE = "example-robot-data"


@dataclass(frozen=True)
class Spec:
    """One robot of the package."""

    urdf: str
    """Path of the URDF under the package's ``robots`` folder."""
    description: str
    licence: str
    """Licence of the robot's description, as the package's README for it says."""
    srdf: str | None = None
    """SRDF with a ``half_sitting`` group state, under ``robots``."""
    mounted: bool = False
    """An upper body on a fixed pedestal: loaded with ``floating_base=False``."""


ROBOTS: dict[str, Spec] = {
    "talos": Spec(
        "talos_data/robots/talos_reduced.urdf",
        "PAL Robotics TALOS (reduced: no finger joints), 32 joints",
        "Apache-2.0",
        "talos_data/srdf/talos.srdf",
    ),
    "g1": Spec(
        "g1_description/urdf/g1_29dof_rev_1_0.urdf",
        "Unitree G1, 29 joints",
        "BSD-3-Clause",
    ),
    "romeo": Spec(
        "romeo_description/urdf/romeo.urdf",
        "Aldebaran/SoftBank Romeo",
        "BSD",
        "romeo_description/srdf/romeo.srdf",
    ),
    "icub": Spec(
        # No SRDF rest pose: its half_sitting rolls both feet the same way
        # (ankle and hip roll -0.087 and +0.087 on both legs) and the robot
        # falls within 2 s in simulate; the zero pose stands.
        "icub_description/robots/icub_reduced.urdf",
        "IIT iCub (reduced: no hands or eyes)",
        "CC-BY-SA-4.0",
    ),
    "alex": Spec(
        "alex_description/urdf/alex_nub_hands.urdf",
        "Boardwalk Robotics Alex (upper body on a fixed pedestal, nub hands)",
        "CC-BY-NC-ND-4.0 (no commercial use)",
        mounted=True,
    ),
    "simple_humanoid": Spec(
        "simple_humanoid_description/urdf/simple_humanoid.urdf",
        "LAAS simple humanoid, 29 joints",
        "BSD-2-Clause",
        "simple_humanoid_description/srdf/simple_humanoid.srdf",
    ),
}
"""The humanoids registered by name. retempo reads the installed files and
ships none of them; ``alex``'s licence forbids commercial use of its model."""


@functools.cache
def share_dir() -> Path:
    """The installed package's ``share/example-robot-data`` folder (the root
    its ``package://example-robot-data/...`` URIs name)."""
    try:
        dist = importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        raise RetempoError(
            f"the robots of {PACKAGE} need it installed: pip install {PACKAGE}"
        ) from None
    root = Path(str(dist.locate_file(f"cmeel.prefix/share/{PACKAGE}")))
    if not (root / "robots").is_dir():
        raise RetempoError(f"{PACKAGE} {dist.version}: no robots folder at {root}")
    return root


def rest_pose(spec: Spec, state: str = "half_sitting") -> dict[str, float]:
    """``{joint: angle [rad]}`` of the SRDF group state ``state`` (one-value
    joints only: the floating base's 7 values are left out); empty without one."""
    if spec.srdf is None:
        return {}
    path = share_dir() / "robots" / spec.srdf
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise RetempoError(f"{path}: cannot read the SRDF ({exc})") from None
    pose: dict[str, float] = {}
    for group in root.iter("group_state"):
        if group.get("name") != state:
            continue
        for joint in group.iter("joint"):
            values = (joint.get("value") or "").split()
            if len(values) == 1:
                try:
                    value = float(values[0])
                except ValueError:
                    raise RetempoError(
                        f"{path}: joint {joint.get('name')!r} of {state!r} has value "
                        f"{values[0]!r}, not a number"
                    ) from None
                if math.isfinite(value):
                    pose[str(joint.get("name"))] = value
        break
    return pose


def load(name: str, **options: Any) -> Robot:
    """The robot ``name`` of :data:`ROBOTS`. ``options`` go to
    :func:`retempo_urdf.load_urdf` (e.g. ``floating_base=False``)."""
    from retempo_urdf import load_urdf, parse_urdf

    if name not in ROBOTS:
        raise RetempoError(f"{PACKAGE} has no robot {name!r} here (known: {', '.join(ROBOTS)})")
    spec = ROBOTS[name]
    share = share_dir()
    path = share / "robots" / spec.urdf
    settings: dict[str, Any] = {
        "name": name,
        "package_dirs": {PACKAGE: share},
        # Some hand joints state a velocity limit of 0 (Romeo): they are no
        # upper-body joints, so the default only keeps them loadable.
        "default_velocity": DEFAULT_VELOCITY_LIMIT,
        "metadata": {
            "description": spec.description,
            "licence": spec.licence,
            "sources": f"{PACKAGE} {importlib.metadata.version(PACKAGE)}: {spec.urdf}",
        },
    }
    if spec.mounted:
        settings["floating_base"] = False
    settings.update(options)
    if "rest_pose" not in settings:
        # The SRDF also names joints the reduced models fix or leave out.
        joints = {j.name for j in parse_urdf(path).actuated}
        pose = {j: v for j, v in rest_pose(spec).items() if j in joints}
        settings["rest_pose"] = pose or None
    return load_urdf(path, **settings)


@hookimpl
def register_robots(register: Any) -> None:
    for name in ROBOTS:
        register(name, functools.partial(load, name))
