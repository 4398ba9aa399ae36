"""Start the race processes' fork server before anything else is imported.

An embedded server's race workers are forked from a multiprocessing fork server that
preloads :mod:`server.runners.warm` (the simulator imported, its compiled kernels loaded and a
short race run). Starting that process first thing lets it warm up while the
command imports its own modules and reads its files; the worker pool then finds it
ready. Light on purpose: only the standard library is imported here.
"""

from __future__ import annotations

import sys

#: The process runner's preload (server.runners.pool.PRELOAD): the runner finds the fork
#: server running and uses it.
PRELOAD = ["server.runners.warm"]


def start_race_processes() -> bool:
    """Start the fork server in the background (returns at once); False where the pool
    does not use one (not Linux) or it cannot start (the pool then reports why)."""
    if sys.platform != "linux":
        return False
    import signal

    try:
        import multiprocessing
        from multiprocessing import forkserver

        multiprocessing.get_context("forkserver").set_forkserver_preload(PRELOAD)
        # Started with Ctrl-C ignored (inherited through exec): a terminal's Ctrl-C
        # reaches the whole process group, and the fork server would die of it with a
        # traceback while still importing. The command handles Ctrl-C and stops it.
        # Blocked meanwhile too, so a Ctrl-C in that moment stays pending (a blocked
        # signal is never discarded as ignored) and interrupts the command once its
        # handler is back, instead of being lost.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            forkserver.ensure_running()
        finally:
            signal.signal(signal.SIGINT, previous)
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    # Deliberately broad: warming up is an optimisation; whatever failed, the pool
    # starts the fork server itself and reports a failure there.
    except Exception:
        return False
    return True
