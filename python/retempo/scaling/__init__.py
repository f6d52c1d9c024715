"""Temporal scaling: :func:`scale` (Sec. III of the paper), its result and
report, the baselines it is compared with, and :func:`compare`.

``retempo.scale`` is the function; this package holds the modules behind it:

- :mod:`.temporal`: :func:`scale`, the policies for what cannot be kept;
- :mod:`.decomposition`: the keypose-aware hierarchy and reference curve,
  shared by :func:`scale` and :class:`retempo.Performer`;
- :mod:`.plan`: the target beat times and limits of a run;
- :mod:`.result`: :class:`ScaleResult` and :class:`ScaleReport`;
- :mod:`.baselines`: Pollard's PD filter, clipping, uniform slow-down, TOPP;
- :mod:`.compare`: retempo and the baselines side by side.
"""

from . import baselines
from .compare import compare
from .decomposition import keypose_hierarchy
from .result import ScaleReport, ScaleResult
from .temporal import DEFAULT_POLICY, POLICIES, ROOM, scale

__all__ = [
    "DEFAULT_POLICY",
    "POLICIES",
    "ROOM",
    "ScaleReport",
    "ScaleResult",
    "baselines",
    "compare",
    "keypose_hierarchy",
    "scale",
]
