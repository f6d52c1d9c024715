"""``python -m retempo.cli``."""

import sys

from . import main

sys.exit(main())
