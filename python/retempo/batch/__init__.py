"""Corpus runner: every take x robot x speed x beat source through :func:`retempo.scale`.

Each :class:`Case` runs the whole pipeline (load the motion, load the robot,
:func:`retempo.retarget`, a beat grid, :func:`retempo.scale`, optionally
:func:`retempo.simulate`) and becomes one flat row (a ``dict``): what was
asked, whether it worked, and what came out, measured here independently of
the scaler's own report (limits on a grid 16x denser than the output,
keypose timing, posture and velocity, detail kept). A failing case, a bad
file, even a worker process that dies, becomes an error row; the batch goes on.

:func:`run` runs cases on a local process pool (or a Dask cluster), writes
the rows to CSV and/or JSON after each case (atomically) and, with
``resume=True``, skips cases already written there. :func:`corpus_cases`
enumerates the shared data folder, :func:`summary` tabulates rows per robot
and speed, and :data:`batch_command` is the ``retempo batch`` command line.

Column names carry their units (``_s``, ``_ms``, ``_deg``, ``_rad``); ratios
and fractions are plain numbers.
"""

from .cases import corpus_cases
from .command import batch_command
from .measure import keypose_stats, longest_hold, measure_limits, perform_stats
from .pipeline import Case, default_policy, run_case
from .rows import COLUMNS, KEY_COLUMNS, read_rows
from .runner import run, summary

__all__ = [
    "COLUMNS",
    "Case",
    "KEY_COLUMNS",
    "batch_command",
    "corpus_cases",
    "default_policy",
    "keypose_stats",
    "longest_hold",
    "measure_limits",
    "perform_stats",
    "read_rows",
    "run",
    "run_case",
    "summary",
]
