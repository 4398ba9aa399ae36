"""``python -m analysis`` is the ``racebound`` command."""

import sys

from .cli import main

sys.exit(main())
