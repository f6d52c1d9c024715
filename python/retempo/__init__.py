"""retempo: make humanoid robots dance to music at any tempo.

The numerical kernels live in the Rust extension :mod:`retempo._core`; this
package is the public Python API around them.
"""

import logging as _logging

from . import analysis, batch, beats, bspline, examples, keyposes, plugins
from ._core import __version__
from ._moved import install as _install_moved
from .beats import BeatGrid
from .bspline import Hierarchy, UniformBSpline, fit, fit_hierarchy, quintic_alpha
from .errors import InfeasibleError, Problem, RetempoError, RetempoWarning
from .hookspecs import hookimpl
from .keyposes import Keyposes
from .limits import JointLimits, limits_for
from .motion import Motion, load_motion
from .perform import Performer
from .physics import SimulationResult, render, simulate
from .retargeting import RetargetReport, balance_legs, retarget
from .robot import Robot, load_robot, robots
from .scaling import ScaleReport, ScaleResult, baselines, scale
from .trajectory import JointTrajectory

# Libraries log; applications decide where it goes.
_logging.getLogger("retempo").addHandler(_logging.NullHandler())
_install_moved()

__all__ = [
    "BeatGrid",
    "Hierarchy",
    "InfeasibleError",
    "JointLimits",
    "JointTrajectory",
    "Keyposes",
    "Motion",
    "Performer",
    "Problem",
    "Robot",
    "RetargetReport",
    "RetempoError",
    "RetempoWarning",
    "ScaleReport",
    "ScaleResult",
    "SimulationResult",
    "UniformBSpline",
    "__version__",
    "analysis",
    "balance_legs",
    "baselines",
    "batch",
    "beats",
    "bspline",
    "examples",
    "fit",
    "fit_hierarchy",
    "hookimpl",
    "keyposes",
    "limits_for",
    "load_motion",
    "load_robot",
    "plugins",
    "quintic_alpha",
    "render",
    "retarget",
    "robots",
    "scale",
    "simulate",
]
