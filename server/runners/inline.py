"""The in-process runner: races run one at a time on a thread of this process.

For callers with one core's worth of work and no wish to start processes (``racebound
grid --workers 1``, the feature recomputation of ``samples export`` by default, tests).
It keeps :class:`~server.runners.base.RaceRunner`'s promises but one: a race past
``timeout_s`` is not stopped (a thread cannot be interrupted; SIGALRM reaches only the
main thread), so its future fails with ``RaceTimeout`` once it ends late, and a caller
that needs a hard bound uses the process runner.
"""

from __future__ import annotations

import asyncio
import time
import traceback
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from functools import partial

from racebound.sim.case import RaceCase

from ..errors import RaceError, RaceTimeout, WorkerCrashed, WorkerError
from .base import FeatureForm, RaceAnswer, RaceRunner, check_feature_form
from .worker import load_extensions, race


def _race(case: RaceCase, timeout_s: float | None, features: FeatureForm) -> RaceAnswer:
    start = time.perf_counter()
    try:
        answer = race(case, None, features)
    except RaceError:
        raise
    except Exception:  # deliberate: a bug in a race is that race's failure
        raise WorkerError(traceback.format_exc()) from None
    if timeout_s is not None and time.perf_counter() - start > timeout_s:
        raise RaceTimeout(timeout_s)
    return answer


class InlineRunner(RaceRunner):
    """Races on one thread of this process, in the order submitted.

    Args:
        extensions: modules imported first (see ``worker.load_extensions``).
        warm_up: races run by :meth:`start` (none by default: in this process the
            first race loads what it needs, as a warm-up would).
        capacity: races taken at once (the next is ready as soon as one ends).
    """

    def __init__(self, extensions: tuple[str, ...] = (),
                 warm_up: Sequence[RaceCase] = (), capacity: int = 2) -> None:
        self.extensions, self.warm_up, self._capacity = tuple(extensions), tuple(warm_up), capacity
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="racebound-race")
        self._loop = asyncio.get_running_loop()
        self._pending: dict[asyncio.Future[RaceAnswer], Future[RaceAnswer]] = {}
        self._closed = False

    @property
    def capacity(self) -> int:
        return self._capacity

    @property
    def workers(self) -> int:
        return 1

    async def start(self) -> None:
        await self._loop.run_in_executor(self._thread, load_extensions, self.extensions)
        for case in self.warm_up:
            await self._loop.run_in_executor(self._thread, race, case)

    def submit(self, cases: Sequence[RaceCase], *, timeout_s: float | None = None,
               features: FeatureForm = "blob") -> list[asyncio.Future[RaceAnswer]]:
        check_feature_form(features)
        futures: list[asyncio.Future[RaceAnswer]] = []
        for case in cases:
            fut: asyncio.Future[RaceAnswer] = self._loop.create_future()
            futures.append(fut)
            if self._closed:
                fut.set_exception(WorkerCrashed("the runner is closed"))
                continue
            job = self._thread.submit(_race, case, timeout_s, features)
            self._pending[fut] = job
            fut.add_done_callback(self._dropped)
            job.add_done_callback(partial(self._settle_soon, fut))
        return futures

    def _settle_soon(self, fut: asyncio.Future[RaceAnswer], job: Future[RaceAnswer]) -> None:
        """On the race thread: hand the finished job to the loop."""
        self._loop.call_soon_threadsafe(_settle, fut, job)

    def _dropped(self, fut: asyncio.Future[RaceAnswer]) -> None:
        job = self._pending.pop(fut, None)
        if job is not None and fut.cancelled():
            job.cancel()  # not started: never runs

    async def close(self, grace_s: float | None = None) -> None:
        if self._closed:
            return
        self._closed = True
        for fut in list(self._pending):  # not started: dropped (a running one ends)
            if not fut.done():
                fut.set_exception(WorkerCrashed("the runner is closed"))
        await self._loop.run_in_executor(None, partial(self._thread.shutdown, wait=True,
                                                       cancel_futures=True))


def _settle(fut: asyncio.Future[RaceAnswer], job: Future[RaceAnswer]) -> None:
    """On the loop: hand a finished race to its future, unless that is settled already
    (cancelled by its submitter, or failed by :meth:`InlineRunner.close`)."""
    if fut.done() or job.cancelled():
        return
    exc = job.exception()
    if exc is not None:
        fut.set_exception(exc)
    else:
        fut.set_result(job.result())


__all__ = ["InlineRunner"]
