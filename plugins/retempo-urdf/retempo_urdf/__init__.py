"""retempo plugin: robots from any URDF file.

``retempo.load_robot("robot.urdf")`` comes here. :func:`load_urdf` reads the
joint limits exactly as the URDF states them and builds a MuJoCo model with
MuJoCo's own URDF compiler, after making the file something MuJoCo can load:

- ``fixed`` joints are not robot joints (their links stay as bodies);
- ``continuous`` joints get infinite position limits and the URDF's velocity limit;
- ``mimic`` joints are not independent: they are left out of ``joint_names``,
  listed in ``robot.metadata["mimic"]`` and tied to their master joint in the
  MuJoCo model by a joint equality constraint;
- collision meshes that are missing or in a format MuJoCo cannot read
  (``.dae``, ...) are converted to STL with ``trimesh`` when it is installed
  and can read them, else replaced by a box matching the link's inertia
  (:class:`retempo.robot.RobotWarning` says how many); visual elements are dropped;
- degenerate inertias (zero or slightly negative principal moments) are repaired.

A robot file is untrusted input. Every problem in it is a
:class:`retempo.RetempoError` whose message starts with ``file:line:`` (the line
of the element in the user's file) and names the link, joint and attribute;
errors MuJoCo itself raises are mapped back to the user's line the same way.
Meshes are read only from inside the robot file's folder or package (see the
README, "Untrusted robot files").

The plugin registers no robot name of its own; other plugins (e.g.
``retempo-jvrc1``) call :func:`load_urdf`.
"""

from .build import build_mujoco_model
from .load import DEFAULT_CONTROL_RATE, load_urdf, register_robot_loaders
from .meshes import MUJOCO_MESH_FORMATS
from .parse import MAX_MAGNITUDE, UrdfJoint, UrdfModel, parse_urdf

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_CONTROL_RATE",
    "MAX_MAGNITUDE",
    "MUJOCO_MESH_FORMATS",
    "UrdfJoint",
    "UrdfModel",
    "__version__",
    "build_mujoco_model",
    "load_urdf",
    "parse_urdf",
    "register_robot_loaders",
]
