"""The Dask worker preload of racebound: ``dask worker ADDRESS --nthreads 1 --preload
racebound.server.runners.dask_preload``.

A Dask task runs in a thread of its worker and cannot be cancelled, and SIGALRM reaches
only a process's main thread: a race past its limit could hold a worker slot for ever.
So races do not run in the Dask worker itself. At start-up (:func:`dask_setup`, Dask's
preload convention) this module starts the local pool's runner on the worker's event
loop, one **race process** per worker thread
(:class:`~server.runners.pool.ProcessRunner`, its ``"subprocess"`` context: a Dask
worker may not fork multiprocessing children), warmed up (kernels loaded, a warm-up
race run) before the worker joins its scheduler. So a race on a cluster worker is a
race of the local pool, with its guarantees: its SIGALRM limit (``timeout``), the
backstop (a race process silent past ``limit + 5 s`` is killed and replaced, its race
answered ``timeout``), a race process that dies failing the race it ran (``crashed``)
and being replaced, the races it held going to the next one, and each race process
exiting once its Dask worker is gone (EOF on its socket, even after ``kill -9``).

Races reach the worker's pool in one of two ways: streamed straight from the driver
(:func:`open_stream`: a port of the worker's own, on its host and with its TLS
settings, where each race is answered as it ends: one hop, no scheduler, what the
driver uses for races) or in a batch as a Dask task (:func:`run_races`, through the
scheduler: the driver's fallback, and :func:`race_slot` for a whole unit of work).

It also publishes what the worker runs (:func:`identity`: racebound's version, the model
fingerprint of every rule set, the kernels, the extension modules, the stream's port),
so that a driver refuses a worker of another version or model instead of mixing its
races in (``racebound.server.runners.cluster``). Extension modules (scenarios, planners)
come from ``$RACEBOUND_EXTENSIONS`` (comma-separated), as for ``racebound serve``.

Imports nothing of Dask, and nothing of asyncio's runners, at module level: a driver
imports it for :func:`local_identity` and the task functions.
"""

from __future__ import annotations

import contextlib
import os
import pickle
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

from . import worker
from .worker import Reply, reply_of

if TYPE_CHECKING:
    import asyncio

    from .pool import ProcessRunner

#: Where the worker keeps this module's state (an attribute of the Dask worker).
ATTRIBUTE = "racebound"
#: A race process must be warm (kernels loaded, warm-up race run) within this.
READY_TIMEOUT_S = 120.0



def extensions() -> tuple[str, ...]:
    """The extension modules a worker loads: ``$RACEBOUND_EXTENSIONS``, comma-separated."""
    return tuple(m for m in os.environ.get("RACEBOUND_EXTENSIONS", "").split(",") if m)


def local_identity() -> dict[str, Any]:
    """What this process would race with: racebound's version, the model fingerprint of
    every rule set (default configuration), the kernels and the extension modules.
    A driver and its workers must agree on the version and the fingerprints."""
    from racebound import sim
    from racebound.sim import DEFAULT_CONFIG
    from racebound.sim.kernels import in_use

    return {"version": sim.__version__,
            "fingerprints": {name: DEFAULT_CONFIG.fingerprint(name) for name in sim.RULE_SETS},
            "kernels": in_use(), "extensions": list(extensions()), "pid": os.getpid()}


class Races:
    """A worker's race processes (a :class:`ProcessRunner` on the worker's loop) and
    what it publishes of itself."""

    def __init__(self, runner: ProcessRunner, loop: asyncio.AbstractEventLoop) -> None:
        self.runner, self.loop = runner, loop
        self.identity = local_identity()
        self.stream_server: Any = None  # the race stream's listener (open_stream)

    def race(self, cases: Sequence[Any], timeout_s: float | None, features: str
             ) -> list[Reply]:
        """From a thread other than the loop's (a Dask task): race ``cases`` on this
        worker's race processes and wait; one reply per case, in order."""
        import asyncio

        if not cases:
            return []

        async def answers() -> list[Reply]:
            futures = self.runner.submit(cases, timeout_s=timeout_s,
                                         features=features)  # type: ignore[arg-type]
            await asyncio.wait(futures)
            return [reply_of(f) for f in futures]

        return asyncio.run_coroutine_threadsafe(answers(), self.loop).result()


async def dask_setup(worker: Any) -> None:
    """Dask's preload hook: start and warm this worker's race processes (one per
    thread) and open its race stream's port (:func:`open_stream`), before the worker
    joins its scheduler."""
    import asyncio

    from .pool import ProcessRunner

    runner = ProcessRunner(max(1, int(worker.state.nthreads)), mp_context="subprocess",
                           ready_timeout_s=READY_TIMEOUT_S, extensions=extensions())
    await runner.start()
    races = Races(runner, asyncio.get_running_loop())
    setattr(worker, ATTRIBUTE, races)
    await open_stream(worker, races)


async def dask_teardown(worker: Any) -> None:
    races: Races | None = getattr(worker, ATTRIBUTE, None)
    if races is not None:
        if races.stream_server is not None:
            races.stream_server.close()
        await races.runner.close()


async def open_stream(worker: Any, races: Races) -> None:
    """Listen for drivers' race streams on the worker's own host, port
    ``$RACEBOUND_STREAM_PORT`` (0, the default: any free one), with the worker's own
    TLS settings when it speaks ``tls://`` (so a driver needs the certificate Dask asks
    of it); the port goes into the worker's :func:`identity`. A port that cannot be
    opened leaves the worker without a stream (logged): drivers then send it Dask
    tasks. The framing is the race processes' own (:data:`worker.FRAME`, pickled).

    A driver sends ``[(id, case, timeout_s, features), ...]`` messages; each race goes
    to the worker's race processes in the order received, and its reply ``(id,
    outcome, value)`` (``worker.reply_of``) goes back as soon as it ends, the replies that
    end together in one message. Races not started when the driver closes its stream
    are dropped; a worker closing answers no more (the driver runs what it held
    elsewhere)."""
    import asyncio
    import logging

    host = str(worker.ip)
    ssl = None
    if str(worker.address).startswith("tls://"):
        ssl = worker.security.get_listen_args("worker").get("ssl_context")
    try:
        port = int(os.environ.get("RACEBOUND_STREAM_PORT", "0") or 0)
        server = await asyncio.start_server(lambda r, w: _stream(races.runner, r, w),
                                            host, port, ssl=ssl)
    except (OSError, ValueError) as exc:
        logging.getLogger("racebound").error(
            "racebound: no race stream on %s (%s); drivers will send Dask tasks", host, exc)
        return
    races.stream_server = server
    races.identity["stream_port"] = server.sockets[0].getsockname()[1]


async def _stream(runner: ProcessRunner, reader: asyncio.StreamReader,
                  writer: asyncio.StreamWriter) -> None:
    """One driver's race stream (see :func:`open_stream`)."""
    import asyncio

    from ..errors import WorkerCrashed

    loop = asyncio.get_running_loop()
    outbox: list[tuple[Any, ...]] = []
    sent: set[asyncio.Future[Any]] = set()

    def flush() -> None:
        if outbox and not writer.is_closing():
            data = pickle.dumps(outbox, protocol=pickle.HIGHEST_PROTOCOL)
            writer.write(worker.FRAME.pack(len(data)) + data)
        outbox.clear()

    def answered(rid: int) -> Callable[[asyncio.Future[Any]], None]:
        def done(fut: asyncio.Future[Any]) -> None:
            sent.discard(fut)
            if fut.cancelled():  # the driver left: nobody to answer
                return
            exc = fut.exception()
            if isinstance(exc, WorkerCrashed) and runner.closing:
                return  # the worker is closing: the driver runs it elsewhere
            if not outbox:  # the replies that end together go in one message
                loop.call_soon(flush)
            outbox.append((rid, *reply_of(fut)))
        return done

    try:
        while True:
            try:
                header = await reader.readexactly(worker.FRAME.size)
                body = await reader.readexactly(worker.FRAME.unpack(header)[0])
            except (OSError, asyncio.IncompleteReadError):  # the driver left
                break
            for rid, case, timeout_s, features in pickle.loads(body):
                (fut,) = runner.submit([case], timeout_s=timeout_s, features=features)
                sent.add(fut)
                fut.add_done_callback(answered(rid))
    finally:
        for fut in list(sent):
            fut.cancel()  # not started: dropped (a running one ends in its process)
        writer.close()


def identity(dask_worker: Any) -> dict[str, Any] | None:
    """What the worker races with (see :func:`local_identity`, plus its race processes'
    pids and its stream's port), or None if it was started without this preload.
    Called by ``Client.run``, which passes the worker as ``dask_worker``."""
    races: Races | None = getattr(dask_worker, ATTRIBUTE, None)
    if races is None:
        return None
    return {**races.identity, "race_pids": races.runner.pids}


def run_races(cases: tuple[Any, ...], timeout_s: float | None, features: str
              ) -> list[Reply]:
    """A Dask task: race ``cases`` (``racebound.sim.case.RaceCase``) on this worker's race
    processes; one reply per case, in order (see ``worker.Reply``)."""
    with race_slot() as race:
        return race(cases, timeout_s, features)


@contextlib.contextmanager
def race_slot() -> Iterator[Callable[[Sequence[Any], float | None, str], list[Reply]]]:
    """Inside a Dask task: a function that races a batch on this worker's race
    processes and returns its replies (as :func:`run_races`), for the task's whole
    length. RuntimeError on a worker started without this preload."""
    from distributed import get_worker

    races: Races | None = getattr(get_worker(), ATTRIBUTE, None)
    if races is None:
        raise RuntimeError("this Dask worker was started without --preload "
                           "racebound.server.runners.dask_preload")
    yield races.race
