"""Racing a list of cases from synchronous code (the grid, the volume check, the feature
recomputation of ``samples export``): :func:`run_cases` drives any
:class:`~server.runners.base.RaceRunner` on an event loop of its own, in a thread, and
hands the answers to the caller's thread as the races end (:func:`thread_stream`, which
the grid's driver of servers uses too)."""

from __future__ import annotations

import asyncio
import queue
import threading
from collections import deque
from collections.abc import Callable, Coroutine, Iterator, Sequence
from typing import Any

from racebound.sim.case import RaceCase

from ..errors import RaceError
from .base import FeatureForm, RaceAnswer, RaceRunner

#: Answers the caller has not taken yet, in multiples of the runner's capacity, beyond
#: which no more races are submitted (a slow consumer holds the runner back, not memory).
BACKLOG = 4

_END = object()


class _Failed:
    """The producer stopped with ``error``."""

    def __init__(self, error: BaseException) -> None:
        self.error = error


def thread_stream(produce: Callable[[Callable[[Any], None]], Coroutine[Any, Any, None]], *,
                  name: str = "racebound-loop",
                  taken: Callable[[asyncio.AbstractEventLoop, int], None] | None = None
                  ) -> Iterator[Any]:
    """Run the coroutine ``produce(put)`` on an event loop of its own, in a thread, and
    yield here every item it ``put``s, in order, until it returns. Its failure is raised
    here after the items it put before it; closing the iterator early (``break``, an
    exception or Ctrl-C in the caller) cancels it and waits for its clean-up.
    ``taken(loop, n)`` runs in this thread once the caller has taken ``n`` items and
    none is left waiting (to tell the producer, with ``loop.call_soon_threadsafe``: once
    per burst of items rather than once per item, since each call wakes the loop)."""
    items: queue.Queue[Any] = queue.Queue()
    loop = asyncio.new_event_loop()
    task = loop.create_task(produce(items.put))

    def main() -> None:
        try:
            loop.run_until_complete(task)
        except asyncio.CancelledError:
            pass
        except BaseException as exc:  # noqa: BLE001 -- surfaced in the caller's thread
            items.put(_Failed(exc))
        finally:
            items.put(_END)

    thread = threading.Thread(target=main, name=name, daemon=True)
    thread.start()
    count = 0
    try:
        while (item := items.get()) is not _END:
            if isinstance(item, _Failed):
                raise item.error
            count += 1
            if taken is not None and items.empty():
                taken(loop, count)
                count = 0
            yield item
    finally:
        if thread.is_alive():
            loop.call_soon_threadsafe(task.cancel)
            thread.join()
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()


class _Feeder:
    """On the driver's loop: keeps the runner fed up to its capacity, and at most
    :data:`BACKLOG` capacities of answers ahead of the caller."""

    def __init__(self, runner: RaceRunner, cases: Sequence[RaceCase],
                 put: Callable[[Any], None], timeout_s: float | None,
                 features: FeatureForm) -> None:
        self.runner, self.put = runner, put
        self.timeout_s, self.features = timeout_s, features
        self.todo = deque(enumerate(cases))
        self.running: dict[asyncio.Future[RaceAnswer], int] = {}
        self.untaken = 0  # answers put the caller has not taken
        self.finished = asyncio.Event()
        self.error: BaseException | None = None  # a runner that broke its promise
        self._due = False  # a submit is scheduled for this loop iteration

    def soon(self) -> None:
        """Submit once the answers arriving together are all counted, so the room they
        free goes out as one batch (a runner may send a batch to one worker)."""
        if not self._due:
            self._due = True
            asyncio.get_running_loop().call_soon(self._submit_now)

    def _submit_now(self) -> None:
        self._due = False
        self.submit()

    def taken(self, count: int) -> None:
        """The caller took ``count`` answers (called through ``call_soon_threadsafe``)."""
        self.untaken -= count
        self.soon()

    def submit(self) -> None:
        runner = self.runner
        room = min(runner.capacity - len(self.running),
                   BACKLOG * runner.capacity - len(self.running) - self.untaken)
        if not self.todo:
            if not self.running:
                self.finished.set()
            return
        if room <= 0:
            return
        batch = [self.todo.popleft() for _ in range(min(room, len(self.todo)))]
        futures = runner.submit([case for _, case in batch], timeout_s=self.timeout_s,
                                features=self.features)
        for (index, _), fut in zip(batch, futures):
            self.running[fut] = index
            fut.add_done_callback(self.done)

    def done(self, fut: asyncio.Future[RaceAnswer]) -> None:
        index = self.running.pop(fut)
        if fut.cancelled():
            return
        exc = fut.exception()
        if exc is not None and not isinstance(exc, RaceError):
            self.error = exc  # a runner broke its promise: stop
            self.finished.set()
            return
        self.put((index, exc if exc is not None else fut.result()))
        self.untaken += 1
        self.soon()


def run_cases(make_runner: Callable[[], RaceRunner], cases: Sequence[RaceCase], *,
              timeout_s: float | None = None, features: FeatureForm = "record"
              ) -> Iterator[tuple[int, RaceAnswer | RaceError]]:
    """Race every case on a runner made for the purpose: yields ``(index into cases,
    answer or failure)`` as races end, each case exactly once, in the order they end.

    ``make_runner`` is called on the driver's event loop (a runner is built inside the
    loop that drives it); the runner is started (warmed up) before the first race, is
    fed no more than its capacity, and is closed when the iterator is exhausted or
    closed early (``break``, an exception or Ctrl-C in the caller: races not started are
    dropped, the ones running get the runner's grace). A runner that cannot start
    raises its error here. ``timeout_s`` and ``features`` are :meth:`RaceRunner.submit`'s.
    """
    if not cases:
        return
    feeder: list[_Feeder] = []

    async def produce(put: Callable[[Any], None]) -> None:
        runner = make_runner()
        try:
            await runner.start()
            fed = _Feeder(runner, cases, put, timeout_s, features)
            feeder.append(fed)
            runner.on_capacity = fed.submit
            fed.submit()
            await fed.finished.wait()
            if fed.error is not None:
                raise fed.error
        finally:
            await runner.close()

    def taken(loop: asyncio.AbstractEventLoop, count: int) -> None:
        loop.call_soon_threadsafe(feeder[0].taken, count)  # an answer came: so the feeder

    yield from thread_stream(produce, name="racebound-runner", taken=taken)


__all__ = ["BACKLOG", "run_cases", "thread_stream"]
