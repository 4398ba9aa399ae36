"""Start the race processes' fork server before anything else is imported.

An embedded server's race workers are forked from a multiprocessing fork server that
preloads :mod:`server.warm` (the simulator imported and its compiled kernels loaded
from numba's disk cache). Starting that process first thing lets it warm up while the
command imports its own modules and reads its files; the worker pool then finds it
ready. Light on purpose: only the standard library is imported here.
"""

from __future__ import annotations

import sys

#: Must match the pool's preload (server.pool.WorkerPool), or the pool restarts nothing
#: but gets workers without the kernels.
PRELOAD = ["server.warm"]


def start_race_processes() -> bool:
    """Start the fork server in the background (returns at once); False where the pool
    does not use one (not Linux) or it cannot start (the pool then reports why)."""
    if sys.platform != "linux":
        return False
    try:
        import multiprocessing
        from multiprocessing import forkserver

        multiprocessing.get_context("forkserver").set_forkserver_preload(PRELOAD)
        forkserver.ensure_running()
    except Exception:  # the pool will start it (and report a failure) itself
        return False
    return True
