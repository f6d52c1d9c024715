"""The ``retempo`` command line.

Bad input exits with status 1 and a one-line message on stderr, never a
traceback; ``--debug`` shows the traceback. Every argument is checked before
any work is done (loading, retargeting, scaling, rendering), so bad input
writes nothing. Steps that take longer than a second show a progress bar when
stderr is a terminal. A run ends by listing the files it wrote, one per line.
"""

from ..batch import batch_command
from . import other_commands, perform_command, scale_commands  # noqa: F401 (they register their commands)
from .app import cli_text, main, summary_text

main.add_command(batch_command)

__all__ = ["cli_text", "main", "summary_text"]
