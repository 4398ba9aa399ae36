"""The process runner: N warmed-up race processes on this machine, each connected to its
parent by a socketpair that the event loop itself reads and writes (asyncio transports),
so dispatching a race and receiving its answer costs no thread hand-off in the parent
(a ``ProcessPoolExecutor`` needs a manager thread and a feeder thread per request, and
the GIL hand-offs between them and the loop cost more than the IPC itself).

Guarantees (beyond :class:`~server.runners.base.RaceRunner`'s): every worker is warmed up
before :meth:`ProcessRunner.start` returns; a worker runs one race at a time and holds at
most :data:`DEPTH` - 1 more in its socket, so it starts the next as soon as it answers
one, without waiting for the parent to wake up and send it (a wake-up across processes
costs ~100 us of CPU on this kind of machine, and the bare races it is measured against
never wait): its :attr:`~ProcessRunner.capacity` is ``DEPTH`` races per worker; races
beyond it wait here in the order submitted (the caller decides fairness by what it
submits); a race over its limit is stopped by the worker itself (``timeout``) and, as a
backstop, a worker silent for ``limit + backstop_s`` after starting a race is killed; a
worker that dies (crash, kill -9) is detected by EOF on its socket or its process
sentinel, the race it was running fails with :class:`WorkerCrashed`, the races it held
but had not started go back first in line, and a replacement is started. Workers ignore
SIGINT and SIGTERM (a signal to the whole process group reaches them too): the owner of
the runner owns shutdown and ends them itself once in-flight races are done.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import pickle
import socket
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from racebound.sim.case import RaceCase

from . import worker
from ..errors import RaceTimeout, WorkerCrashed
from ..logs import log_event
from .base import FeatureForm, RaceAnswer, RaceRunner, check_feature_form

_FRAME = worker.FRAME
#: Races a worker holds at once: the one it runs and the ones queued in its socket.
DEPTH = 2
#: Default extra time past the race limit before the parent gives up on a silent worker
#: (the server passes ``Limits.worker_backstop_s``).
BACKSTOP_S = 5.0


class _Job:
    """Races sent to one worker in one message, answered in one message."""

    __slots__ = ("frame", "futures", "timeout_s", "timer")

    def __init__(self, frame: bytes, futures: list[asyncio.Future[RaceAnswer]],
                 timeout_s: float | None) -> None:
        self.frame, self.futures, self.timeout_s = frame, futures, timeout_s
        self.timer: asyncio.TimerHandle | None = None

    @property
    def wanted(self) -> bool:
        """Some of its races still have a caller (the others were cancelled)."""
        futures = self.futures
        if len(futures) == 1:  # a server's job: the common case, on every race
            return not futures[0].done()
        return not all(f.done() for f in futures)

    def fail(self, error: Callable[[], Exception]) -> None:
        """Fail every race of the job not settled yet with a fresh ``error()``."""
        for fut in self.futures:
            if not fut.done():
                fut.set_exception(error())


class _Worker(asyncio.Protocol):
    """One worker process and the parent's end of its socket."""

    def __init__(self, pool: "ProcessRunner", proc: Any) -> None:
        self.pool, self.proc = pool, proc
        self.pid: int | None = proc.pid
        self.transport: asyncio.Transport | None = None
        #: the races sent to it, in order: the first is running, the rest wait in its socket
        self.jobs: deque[_Job] = deque()
        self.alive = True
        self.ready: asyncio.Future[int] = pool._loop.create_future()
        self._buf = bytearray()

    # asyncio.Protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def data_received(self, data: bytes) -> None:
        buf = self._buf
        buf += data
        while len(buf) >= _FRAME.size:
            (n,) = _FRAME.unpack_from(buf)
            end = _FRAME.size + n
            if len(buf) < end:
                break
            msg = pickle.loads(bytes(buf[_FRAME.size:end]))
            del buf[:end]
            self.pool._on_message(self, msg)

    def eof_received(self) -> bool | None:
        return None  # close the transport -> connection_lost

    def connection_lost(self, exc: Exception | None) -> None:
        self.pool._on_lost(self)


#: The forkserver's preload: every worker is forked with the kernels loaded.
PRELOAD = "racebound.server.runners.warm"


class ProcessRunner(RaceRunner):
    """``size`` warmed-up race processes, all driven on the loop (a :class:`RaceRunner`).

    Args:
        size: worker processes (>= 1).
        mp_context: ``"forkserver"`` (default on Linux), ``"spawn"``, or
            ``"subprocess"``: each worker a ``python -m racebound.server.runners.worker``
            child (:class:`_Child`), for a process that may not start multiprocessing
            children (a Dask worker, daemonic); it runs the default warm-up only.
        ready_timeout_s: a worker must warm up within this.
        backstop_s: a worker silent for ``race limit + backstop_s`` is killed.
        exit_grace_s: at :meth:`close`, a worker still in a race after this is killed.
        extensions: modules every worker imports first (see ``worker.load_extensions``).
        warm_up: the races each worker runs before it serves (the default case's).
        batch: races sent to a worker in one message and answered in one: 1 (the
            default) answers each race as it ends, as a server wants; more spares a bulk
            run (the grid) a wake-up and a thread hand-off per race, which cost about as
            much CPU as the IPC on a shared 2-core machine. A worker that dies fails its
            whole batch (``WorkerCrashed``).

    Must be constructed inside the running event loop that drives it.
    """

    def __init__(self, size: int, mp_context: str | None = None,
                 ready_timeout_s: float = 300.0, backstop_s: float = BACKSTOP_S,
                 exit_grace_s: float = 2.0, extensions: tuple[str, ...] = (),
                 warm_up: Sequence[RaceCase] = (worker.WARM_UP,), batch: int = 1) -> None:
        if size < 1 or batch < 1:
            raise ValueError(f"a process runner needs at least 1 worker and a batch of at "
                             f"least 1, got {size} and {batch}")
        self.batch = batch
        mp_context = mp_context or ("forkserver" if sys.platform == "linux" else "spawn")
        if mp_context == "subprocess" and tuple(warm_up) != (worker.WARM_UP,):
            raise ValueError("a subprocess worker runs the default warm-up only")
        self.size, self.context_name = size, mp_context
        self.ready_timeout_s, self.backstop_s = ready_timeout_s, backstop_s
        self.exit_grace_s, self.extensions = exit_grace_s, tuple(extensions)
        self.warm_up = tuple(warm_up)
        self._ctx: Any = None  # "subprocess": no multiprocessing context
        if mp_context != "subprocess":
            self._ctx = multiprocessing.get_context(mp_context)
        if mp_context == "forkserver":
            self._ctx.set_forkserver_preload([PRELOAD])
        self._loop = asyncio.get_running_loop()
        self._workers: set[_Worker] = set()
        self._serving: list[_Worker] = []  # warmed up and alive
        self._queue: deque[_Job] = deque()  # accepted, not sent to a worker yet
        self._closing = False
        self._started = False
        self._respawns: set[asyncio.Task[None]] = set()

    @property
    def capacity(self) -> int:
        """:data:`DEPTH` batches per worker (the one it runs and the next, in its
        socket)."""
        return self.size * DEPTH * self.batch

    @property
    def workers(self) -> int:
        return self.size

    @property
    def closing(self) -> bool:
        """:meth:`close` has begun (races failing WorkerCrashed now are its doing)."""
        return self._closing

    # --- lifecycle -----------------------------------------------------------------

    async def _spawn(self) -> _Worker:
        parent, child = socket.socketpair()
        try:
            proc: Any = (_Child(child, self.extensions) if self._ctx is None
                         else self._ctx.Process(target=worker.serve, daemon=True,
                                                args=(child, self.extensions, self.warm_up),
                                                name="racebound-worker"))
            # start() talks to the forkserver (or forks+execs): keep it off the loop.
            await self._loop.run_in_executor(None, proc.start)
        except BaseException:
            parent.close()
            raise
        finally:
            child.close()  # only the worker holds its end: its death is EOF here
        w = _Worker(self, proc)
        self._workers.add(w)
        try:
            await self._loop.connect_accepted_socket(lambda: w, parent)
        except BaseException:
            parent.close()
            self._workers.discard(w)
            proc.kill()
            raise
        # The sentinel turns readable when the process exits, however it exits.
        if proc.sentinel is not None:
            self._loop.add_reader(proc.sentinel, self._on_exit, w)
        return w

    async def start(self) -> None:
        """Start the workers and return once every one has warmed up (or raise)."""
        t0 = time.perf_counter()
        try:
            workers = [await self._spawn() for _ in range(self.size)]
            pids = await asyncio.wait_for(asyncio.gather(*(w.ready for w in workers)),
                                          self.ready_timeout_s)
        except asyncio.TimeoutError:
            await self.close()
            raise WorkerCrashed(f"the race workers did not warm up within "
                                f"{self.ready_timeout_s:g} s") from None
        except BaseException:
            await self.close()
            raise
        self._started = True
        log_event("workers_ready", workers=self.size, pids=sorted(pids),
                  context=self.context_name, startup_s=round(time.perf_counter() - t0, 3))

    async def close(self, grace_s: float | None = None) -> None:
        """Fail queued races (WorkerCrashed), tell every worker to exit (EOF), give a
        worker still in a race ``grace_s`` (default ``exit_grace_s``), then kill it."""
        grace_s = self.exit_grace_s if grace_s is None else grace_s
        self._closing = True
        for task in list(self._respawns):
            task.cancel()
        self._fail_waiting()
        workers = list(self._workers)
        for w in workers:
            if w.transport is not None:
                w.transport.close()
        for w in workers:
            await self._loop.run_in_executor(None, w.proc.join, grace_s)
            if w.proc.is_alive():
                w.proc.kill()
                await self._loop.run_in_executor(None, w.proc.join, grace_s)
            self._forget(w)
        for w in workers:  # what a worker held when it went: never answered now
            while w.jobs:
                job = w.jobs.popleft()
                self._finish(job)
                job.fail(lambda: WorkerCrashed("the runner closed"))
        self._fail_waiting()

    def _fail_waiting(self) -> None:
        while self._queue:
            self._queue.popleft().fail(lambda: WorkerCrashed("the runner is closed"))

    # --- work ----------------------------------------------------------------------

    def submit(self, cases: Sequence[RaceCase], *, timeout_s: float | None = None,
               features: FeatureForm = "blob") -> list[asyncio.Future[RaceAnswer]]:
        """Queue ``cases`` (see :meth:`RaceRunner.submit`)."""
        check_feature_form(features)
        futures: list[asyncio.Future[RaceAnswer]] = [self._loop.create_future()
                                                     for _ in cases]
        if self._closing:
            for fut in futures:
                fut.set_exception(WorkerCrashed("the runner is closed"))
            return futures
        step = self.batch
        for i in range(0, len(cases), step):
            chunk = (cases[i],) if step == 1 else tuple(cases[i:i + step])
            data = pickle.dumps((chunk, timeout_s, features), protocol=pickle.HIGHEST_PROTOCOL)
            self._queue.append(_Job(_FRAME.pack(len(data)) + data,
                                    [futures[i]] if step == 1 else futures[i:i + step],
                                    timeout_s))
        self._pump()
        return futures

    def _pump(self) -> None:
        """Send waiting races to workers with room, the emptiest first."""
        queue = self._queue
        while queue:
            w = min(self._serving, key=lambda x: len(x.jobs), default=None)
            if w is None or len(w.jobs) >= DEPTH:
                return
            if not w.jobs and not w.proc.is_alive():
                # died idle (killed, say) before its EOF reached the loop: its next race
                # would fail as a crash it never ran; replace it and send the race on
                self._on_lost(w)
                continue
            job = queue.popleft()
            if not job.wanted:  # cancelled while queued
                continue
            w.jobs.append(job)
            assert w.transport is not None
            w.transport.write(job.frame)
            if len(w.jobs) == 1:
                self._arm(w, job)

    def _arm(self, w: _Worker, job: _Job) -> None:
        """``job`` is the one ``w`` runs now: arm the backstop (none without a limit)."""
        if job.timeout_s is not None:
            budget = job.timeout_s * len(job.futures) + self.backstop_s
            job.timer = self._loop.call_later(budget, self._expire, w, job)

    @staticmethod
    def _finish(job: _Job) -> None:
        if job.timer is not None:
            job.timer.cancel()

    def _on_message(self, w: _Worker, msg: tuple[str, Any]) -> None:
        kind, value = msg
        if kind == "ready":
            w.pid = value
            if not w.ready.done():
                w.ready.set_result(value)
            if w.alive:
                self._serving.append(w)
                self._pump()
                if self._started and self.on_capacity is not None:
                    self.on_capacity()  # a replacement: room again
            return
        if w.jobs:
            job = w.jobs.popleft()
            if w.jobs:
                self._arm(w, w.jobs[0])
            self._finish(job)
            for fut, reply in zip(job.futures, value):
                worker.settle(fut, reply, job.timeout_s)
        if w.alive:
            self._pump()

    def _expire(self, w: _Worker, job: _Job) -> None:
        """Backstop: the worker did not answer within limit + backstop_s; kill it."""
        if not w.jobs or w.jobs[0] is not job:
            return
        log_event("worker_unresponsive", level=logging.ERROR, pid=w.pid,
                  limit_s=job.timeout_s)
        w.jobs.popleft()
        job.fail(lambda: RaceTimeout(job.timeout_s))  # the batch's races: none answered
        with contextlib.suppress(OSError):
            w.proc.kill()
        self._on_lost(w)

    def _on_exit(self, w: _Worker) -> None:
        self._on_lost(w)

    def _on_lost(self, w: _Worker) -> None:
        """The worker is gone (EOF, exited or killed): fail its race, replace it."""
        if not w.alive:
            return
        w.alive = False
        with contextlib.suppress(ValueError):
            self._serving.remove(w)
        if w.jobs:
            job = w.jobs.popleft()  # the races it was running
            self._finish(job)
            job.fail(lambda: WorkerCrashed(f"worker {w.pid} died"))
        while w.jobs:  # never started: back first in line, for another worker
            self._queue.appendleft(w.jobs.pop())
        self._pump()
        warmed = w.ready.done() and not w.ready.cancelled() and w.ready.exception() is None
        if not w.ready.done():
            w.ready.set_exception(WorkerCrashed(f"worker {w.pid} died while warming up"))
        self._forget(w)
        if self._closing:
            return  # close() joins (and if need be kills) every worker
        with contextlib.suppress(OSError):
            w.proc.kill()  # no-op if it already exited
        # Reap it off the loop (it has exited or was just killed).
        reap = self._loop.run_in_executor(None, w.proc.join, 5.0)
        reap.add_done_callback(_retrieve)
        if self._started:
            log_event("worker_lost", level=logging.ERROR, pid=w.pid,
                      exitcode=w.proc.exitcode, replacing=True)
            self._schedule_replace(warming_failed=not warmed)

    def _forget(self, w: _Worker) -> None:
        self._workers.discard(w)
        with contextlib.suppress(ValueError):  # the process object is already closed
            if w.proc.sentinel is not None:
                self._loop.remove_reader(w.proc.sentinel)
        if isinstance(w.proc, _Child):
            w.proc.release()
        if w.transport is not None:
            w.transport.close()

    async def _replace(self, warming_failed: bool) -> None:
        if warming_failed:
            await asyncio.sleep(1.0)  # a worker that cannot warm up: do not spin
        try:
            w = await self._spawn()
        except asyncio.CancelledError:
            raise
        except Exception:  # deliberate: whatever stops a start, keep trying (logged)
            log_event("worker_replace_failed", level=logging.ERROR, exc_info=True)
            self._schedule_replace(warming_failed=True)
            return
        try:
            pid = await asyncio.wait_for(asyncio.shield(w.ready), self.ready_timeout_s)
        except asyncio.CancelledError:
            raise
        except (WorkerCrashed, asyncio.TimeoutError):  # died (replaced by _on_lost) or slow
            if w.alive:
                with contextlib.suppress(OSError):
                    w.proc.kill()
                self._on_lost(w)  # schedules the next attempt
            return
        log_event("worker_replaced", pid=pid)

    def _schedule_replace(self, warming_failed: bool) -> None:
        if self._closing:
            return
        task = asyncio.ensure_future(self._replace(warming_failed))
        self._respawns.add(task)
        task.add_done_callback(self._respawns.discard)
        task.add_done_callback(_retrieve)

    # --- introspection -------------------------------------------------------------

    @property
    def waiting(self) -> int:
        """Races accepted here and not sent to a worker yet."""
        return len(self._queue)

    @property
    def pids(self) -> list[int]:
        return sorted(w.pid for w in self._workers if w.pid is not None)


class _Child:
    """A worker started as ``python -m racebound.server.runners.worker FD [EXTENSION...]``
    on the child's end of its socketpair (``mp_context="subprocess"``), with what
    :class:`ProcessRunner` uses of ``multiprocessing.Process``. Its sentinel is a pidfd
    (Linux; elsewhere None: its death is seen as EOF on its socket alone). It exits by
    itself once this process is gone, even mid-race (``worker.main``)."""

    def __init__(self, sock: socket.socket, extensions: tuple[str, ...]) -> None:
        self._sock, self._extensions = sock, extensions
        self._popen: subprocess.Popen[bytes] | None = None
        self.sentinel: int | None = None

    def start(self) -> None:
        fd = self._sock.fileno()
        self._popen = subprocess.Popen(
            [sys.executable, "-m", worker.__name__, str(fd), *self._extensions],
            pass_fds=(fd,), stdin=subprocess.DEVNULL)
        if hasattr(os, "pidfd_open"):
            self.sentinel = os.pidfd_open(self._popen.pid)

    @property
    def pid(self) -> int | None:
        return None if self._popen is None else self._popen.pid

    @property
    def exitcode(self) -> int | None:
        return None if self._popen is None else self._popen.poll()

    def is_alive(self) -> bool:
        return self._popen is not None and self._popen.poll() is None

    def join(self, timeout: float | None = None) -> None:
        if self._popen is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._popen.wait(timeout)

    def kill(self) -> None:
        if self.is_alive():
            assert self._popen is not None
            self._popen.kill()

    def release(self) -> None:
        """Close the pidfd (once it is no longer watched)."""
        if self.sentinel is not None:
            os.close(self.sentinel)
            self.sentinel = None


def _retrieve(fut: "asyncio.Future[Any]") -> None:
    """Done callback of a fire-and-forget future: its failure is logged, never dropped."""
    exc = None if fut.cancelled() else fut.exception()
    if exc is not None:
        log_event("background_failed", level=logging.ERROR,
                  exc_info=(type(exc), exc, exc.__traceback__))


__all__ = ["BACKSTOP_S", "DEPTH", "PRELOAD", "ProcessRunner"]
