"""``python -m sim`` is ``racebound race``."""

import sys

from .cli import main

sys.exit(main())
