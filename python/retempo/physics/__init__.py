"""Physics: the MuJoCo scene (:mod:`.scene`), simulating a trajectory on it
(:mod:`.simulation`, :func:`simulate`) and rendering it to video or a contact
sheet (:mod:`.rendering`, :func:`render`). ``retempo.render`` and
``retempo.simulate`` are the functions; these are the modules behind them.
MuJoCo is imported only when a function needs it (the ``sim`` extra).
"""

from .rendering import render
from .simulation import SimulationResult, simulate

__all__ = ["SimulationResult", "render", "simulate"]
