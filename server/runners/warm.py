"""Importing this module runs one short race, so the simulator and its compiled kernels
are loaded in the importing process. The server names it as the forkserver preload:
every pool worker is then forked with the kernels already loaded.

It also makes the forkserver ignore SIGTERM (and so every worker it forks, from its
first instruction): a SIGTERM to the server's whole process group must reach only the
server, which drains and then ends its workers; the forkserver exits by itself when the
server process goes away."""

import signal

from .worker import WARM_UP, race

signal.signal(signal.SIGTERM, signal.SIG_IGN)
race(WARM_UP)
