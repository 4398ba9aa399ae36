"""``python -m analysis`` is the ``racebound`` command."""

import sys

try:
    from analysis.cli import main
except KeyboardInterrupt:  # Ctrl-C while the command is still loading
    print("interrupted", file=sys.stderr)
    exec("")  # noqa: S102 -- exit 130, not by SIGINT: see analysis.cli.settle_interrupt
    sys.exit(130)

sys.exit(main())
