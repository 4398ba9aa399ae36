"""Where races run: the :class:`~.base.RaceRunner` interface and its implementations.

:mod:`.base` holds the interface and :class:`~.base.RaceAnswer`; :mod:`.pool` the process
runner (warmed-up worker processes on this machine), :mod:`.inline` the in-process
runner; :mod:`.worker` what runs inside a worker (also the one race function every
runner calls), :mod:`.warm` the fork server's preload; :mod:`.batch` drives a runner
from synchronous code. Import from the submodules: this package imports nothing, so a
race worker, which needs only :mod:`.worker`, loads no asyncio runner code.
"""
