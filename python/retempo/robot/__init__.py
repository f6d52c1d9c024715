"""Robots: joint names, limits, the upper-body joints the scaler drives, and a
MuJoCo model.

Robots come from plugins (hook ``register_robots``); :func:`load_robot` also
takes a path: ``.urdf`` files go to the ``retempo-urdf`` plugin's loader and
MJCF ``.xml`` files to :func:`load_mjcf`.

``retempo.robots`` is the function :func:`robots`; this package is
``retempo.robot``: :mod:`.model` (the :class:`Robot`), :mod:`.loading`
(:func:`load_robot`, :func:`robots`), :mod:`.mjcf`, :mod:`.files` (safe
reading), :mod:`.tree` (joint roles from the kinematic tree) and :mod:`.guess`
(the fallback from joint names).
"""

from .compile import mujoco_message, mujoco_warnings
from .files import RobotWarning, UnsafePath, confined_file, read_confined
from .guess import guess_segments, guess_upper_body
from .loading import load_robot, looks_like_path, robots
from .mjcf import load_mjcf
from .model import DEFAULT_VELOCITY_LIMIT, REQUIRED_SEGMENTS, Robot, default_rest_pose
from .tree import Roles, default_roles, find_roles

__all__ = [
    "DEFAULT_VELOCITY_LIMIT",
    "REQUIRED_SEGMENTS",
    "Robot",
    "RobotWarning",
    "Roles",
    "UnsafePath",
    "confined_file",
    "default_rest_pose",
    "default_roles",
    "find_roles",
    "guess_segments",
    "guess_upper_body",
    "load_mjcf",
    "load_robot",
    "looks_like_path",
    "mujoco_message",
    "mujoco_warnings",
    "read_confined",
    "robots",
]
