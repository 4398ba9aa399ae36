"""The Dask worker preload of racebound: ``dask worker ADDRESS --nthreads 1 --preload
racebound.server.runners.dask_preload``.

A Dask task runs in a thread of its worker and cannot be cancelled, and SIGALRM reaches
only a process's main thread: a race past its limit could hold a worker slot for ever.
So races do not run in the Dask worker itself. At start-up (:func:`dask_setup`, Dask's
preload convention) this module starts one **race process** per worker thread: a child
process running :func:`racebound.server.runners.worker.serve` (the local pool's worker loop, on a
socketpair) with the simulator's kernels loaded and a warm-up race run, so the first
real race pays no start-up. Races reach a race process in one of two ways: streamed
straight from the driver (:func:`open_stream`: a port of the worker's own, on its host
and with its TLS settings, where each race is answered as it ends: one hop, no
scheduler, what the driver uses for races) or in a batch as a Dask task
(:func:`run_races`, through the scheduler: the driver's fallback, and
:func:`race_slot` for a whole unit of work). Either takes a free race process, sends it
the race or batch and waits: inside the race process each race has its SIGALRM
limit (``timeout``), and a race process silent past ``limit x races + backstop`` (stuck
in compiled code, say) is killed and replaced, its batch answered ``timeout``. A race
process that dies answers its batch ``crashed`` and is replaced. A race process exits by
itself when its Dask worker goes (EOF on its socket, even after ``kill -9``).

It also publishes what the worker runs (:func:`identity`: racebound's version, the model
fingerprint of every rule set, the kernels, the extension modules), so that a driver
refuses a worker of another version or model instead of mixing its races in
(``racebound.server.runners.cluster``). Extension modules (scenarios, planners) come from
``$RACEBOUND_EXTENSIONS`` (comma-separated), as for ``racebound serve``.

Imports nothing of Dask at module level: the race process runs this file too
(``python -m racebound.server.runners.dask_preload FD``).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import queue
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from . import worker

#: Where the worker keeps this module's state (an attribute of the Dask worker).
ATTRIBUTE = "racebound"
#: Extra seconds past a batch's race limits before its race process is killed.
BACKSTOP_S = 5.0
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


class NotStarted(OSError):
    """A race process was gone before a batch reached it: none of it ran."""


class RaceProcess:
    """One warmed-up race process and this side of its socket (used by one task at a
    time)."""

    def __init__(self) -> None:
        parent, child = socket.socketpair()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", __name__, str(child.fileno()), *extensions()],
                pass_fds=(child.fileno(),), stdin=subprocess.DEVNULL)
        except BaseException:
            parent.close()
            raise
        finally:
            child.close()
        self.sock = parent
        self.sock.settimeout(READY_TIMEOUT_S)
        try:
            kind, _pid = self._receive()
        except BaseException:
            self.kill()
            raise
        if kind != "ready":
            self.kill()
            raise RuntimeError(f"a race process sent {kind!r} instead of ready")

    def _receive(self) -> Any:
        header = self._exactly(worker.FRAME.size)
        return pickle.loads(self._exactly(worker.FRAME.unpack(header)[0]))

    def _exactly(self, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise EOFError("the race process closed its socket")
            buf += chunk
        return bytes(buf)

    def run(self, cases: tuple[Any, ...], timeout_s: float | None, features: str
            ) -> list[tuple[str, Any]]:
        """Race ``cases`` here; the replies of :func:`racebound.server.runners.worker.serve`.
        Raises NotStarted (it had died before: the batch never reached it),
        TimeoutError (silent past the backstop) or EOFError/OSError (died in it)."""
        data = pickle.dumps((cases, timeout_s, features), protocol=pickle.HIGHEST_PROTOCOL)
        self.sock.settimeout(None if timeout_s is None
                             else timeout_s * len(cases) + BACKSTOP_S)
        if self.proc.poll() is not None:  # died idle (killed, say): nothing started
            raise NotStarted(f"race process {self.pid} had exited")
        try:
            self.sock.sendall(worker.FRAME.pack(len(data)) + data)
        except OSError as exc:
            raise NotStarted(f"race process {self.pid} is gone ({exc})") from None
        kind, replies = self._receive()
        assert kind == "done"
        return replies  # type: ignore[no-any-return]

    @property
    def pid(self) -> int:
        return self.proc.pid

    def kill(self) -> None:
        self.sock.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()

    def close(self) -> None:
        """EOF: the race process exits after the race it runs, if any (killed after 5 s)."""
        self.sock.close()
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class Slots:
    """The race processes of one Dask worker, one per worker thread."""

    def __init__(self, count: int) -> None:
        self.free: queue.Queue[RaceProcess] = queue.Queue()
        self.all: list[RaceProcess] = []
        self.lock = threading.Lock()
        self.closed = False
        self.identity = local_identity()
        self.stream_server: Any = None  # the race stream's listener (open_stream)
        # the threads that wait on a race process for a driver's streamed race,
        # off the worker's event loop; as many as race processes (more races wait here,
        # in the order they came)
        self.callers = ThreadPoolExecutor(max(1, count), thread_name_prefix="racebound-call")
        for _ in range(count):
            self._add(RaceProcess())

    def take(self) -> RaceProcess:
        """A free race process, waiting for one; RuntimeError once closed (the worker is
        going: a call or task waiting here must not hold its thread for ever)."""
        while True:
            if self.closed:
                raise RuntimeError("the worker is closing")
            try:
                return self.free.get(timeout=0.5)
            except queue.Empty:
                continue

    def _add(self, rp: RaceProcess) -> None:
        with self.lock:
            self.all.append(rp)
        self.free.put(rp)

    def replace(self, rp: RaceProcess) -> None:
        """Kill ``rp`` and start a warm one in its place (none once closed: RuntimeError,
        as :meth:`take`)."""
        rp.kill()
        with self.lock:
            if rp in self.all:
                self.all.remove(rp)
        if self.closed:
            raise RuntimeError("the worker is closing")
        self._add(RaceProcess())

    def close(self) -> None:
        self.closed = True
        with self.lock:
            procs, self.all = self.all, []
        for rp in procs:
            rp.close()
        self.callers.shutdown(wait=False, cancel_futures=True)

    @property
    def pids(self) -> list[int]:
        with self.lock:
            return [rp.pid for rp in self.all]


async def dask_setup(worker: Any) -> None:
    """Dask's preload hook: start and warm this worker's race processes (one per
    thread) and open its race stream's port (:func:`open_stream`), before the worker
    joins its scheduler."""
    slots = Slots(max(1, int(worker.state.nthreads)))
    setattr(worker, ATTRIBUTE, slots)
    await open_stream(worker, slots)


async def open_stream(worker: Any, slots: Slots) -> None:
    """Listen for drivers' race streams on the worker's own host, port
    ``$RACEBOUND_STREAM_PORT`` (0, the default: any free one), with the worker's own
    TLS settings when it speaks ``tls://`` (so a driver needs the certificate Dask asks
    of it); the port goes into the worker's :func:`identity`. A port that cannot be
    opened leaves the worker without a stream (logged): drivers then send it Dask
    tasks. The framing is the race processes' own (:data:`worker.FRAME`, pickled).

    A driver sends ``[(id, case, timeout_s, features), ...]`` messages; each race runs
    on the next free race process, in the order received, and its reply ``(id,
    outcome, value)`` (as :func:`run_races` answers) goes back as soon as it ends, the
    replies that end together in one message. Races not started when the driver
    closes its stream are dropped; a worker closing answers no more (the driver runs
    what it held elsewhere)."""
    import asyncio
    import logging

    host = str(worker.ip)
    ssl = None
    if str(worker.address).startswith("tls://"):
        ssl = worker.security.get_listen_args("worker").get("ssl_context")
    try:
        port = int(os.environ.get("RACEBOUND_STREAM_PORT", "0") or 0)
        server = await asyncio.start_server(lambda r, w: _stream(slots, r, w), host, port,
                                            ssl=ssl)
    except (OSError, ValueError) as exc:
        logging.getLogger("racebound").error(
            "racebound: no race stream on %s (%s); drivers will send Dask tasks", host, exc)
        return
    slots.stream_server = server
    slots.identity["stream_port"] = server.sockets[0].getsockname()[1]


async def _stream(slots: Slots, reader: Any, writer: Any) -> None:
    """One driver's race stream (see :func:`open_stream`)."""
    import asyncio

    loop = asyncio.get_running_loop()
    gone = threading.Event()

    def post(reply: tuple[Any, ...]) -> None:  # on the loop
        if not writer.is_closing():
            data = pickle.dumps([reply], protocol=pickle.HIGHEST_PROTOCOL)
            writer.write(worker.FRAME.pack(len(data)) + data)

    def race(rid: int, case: Any, timeout_s: float | None, features: str) -> None:
        if gone.is_set():  # the driver closed the stream: not started, dropped
            return
        try:
            slot = _Slot(slots)
            try:
                (reply,) = slot((case,), timeout_s, features)
            finally:
                slot.release()
        except Exception:  # deliberate: a bug here is the race's answer, not lost
            reply = ("error", traceback.format_exc())
        if slots.closed:  # the worker is closing: its race processes were ended,
            return  # so no answer; the driver runs what this stream held elsewhere
        with contextlib.suppress(RuntimeError):  # the worker's loop is gone
            loop.call_soon_threadsafe(post, (rid, *reply))

    try:
        while True:
            try:
                header = await reader.readexactly(worker.FRAME.size)
                races = pickle.loads(await reader.readexactly(worker.FRAME.unpack(header)[0]))
            except (OSError, EOFError, asyncio.IncompleteReadError):  # the driver left
                break
            try:
                for rid, case, timeout_s, features in races:
                    slots.callers.submit(race, rid, case, timeout_s, features)
            except RuntimeError:  # the worker is closing (its callers shut down)
                break
    finally:
        gone.set()
        writer.close()


def dask_teardown(worker: Any) -> None:
    slots = getattr(worker, ATTRIBUTE, None)
    if slots is not None:
        if slots.stream_server is not None:
            slots.stream_server.close()
        slots.close()


def identity(dask_worker: Any) -> dict[str, Any] | None:
    """What the worker races with (see :func:`local_identity`, plus its race processes'
    pids), or None if it was started without this preload. Called by
    ``Client.run``, which passes the worker as ``dask_worker``."""
    slots = getattr(dask_worker, ATTRIBUTE, None)
    if slots is None:
        return None
    return {**slots.identity, "race_pids": slots.pids}


def run_races(cases: tuple[Any, ...], timeout_s: float | None, features: str
              ) -> list[tuple[str, Any]]:
    """A Dask task: race ``cases`` (``racebound.sim.case.RaceCase``) on a free race process of this
    worker; one reply per case, in order: ``("ok", RaceAnswer)``, ``("rejected",
    message)``, ``("timeout", None)``, ``("error", traceback)`` or ``("crashed",
    message)`` (the race process died; it is replaced)."""
    with race_slot() as race:
        return race(cases, timeout_s, features)


class _Slot:
    """A race process held by one task: :meth:`__call__` races a batch on it (see
    :func:`run_races` for the replies), replacing it when it dies or hangs."""

    def __init__(self, slots: Slots) -> None:
        self.slots = slots
        self.rp: RaceProcess | None = slots.take()

    def __call__(self, cases: tuple[Any, ...], timeout_s: float | None, features: str
                 ) -> list[tuple[str, Any]]:
        rp = self.rp
        if rp is None:  # the last replacement failed to start
            return [("crashed", "no race process")] * len(cases)
        try:
            try:
                return rp.run(cases, timeout_s, features)
            except NotStarted:  # died idle: its replacement runs the batch
                self._replace(rp)
                if self.rp is None:
                    return [("crashed", "no race process")] * len(cases)
                rp = self.rp
                return rp.run(cases, timeout_s, features)
        except TimeoutError:  # silent past the backstop: killed, its batch over its limit
            self._replace(rp)
            return [("timeout", None)] * len(cases)
        except (EOFError, OSError) as exc:
            pid = rp.pid
            self._replace(rp)
            return [("crashed", f"race process {pid} died ({exc})")] * len(cases)

    def _replace(self, rp: RaceProcess) -> None:
        self.rp = None
        self.slots.replace(rp)  # the new one goes to the free queue: take it back
        self.rp = self.slots.take()

    def release(self) -> None:
        if self.rp is not None:
            self.slots.free.put(self.rp)
            self.rp = None


@contextlib.contextmanager
def race_slot() -> Iterator[_Slot]:
    """Inside a Dask task: a free race process of this worker for the task's whole
    length (called with a batch: its replies, as :func:`run_races`'), given back after.
    RuntimeError on a worker started without this preload."""
    from distributed import get_worker

    slots: Slots | None = getattr(get_worker(), ATTRIBUTE, None)
    if slots is None:
        raise RuntimeError("this Dask worker was started without --preload "
                           "racebound.server.runners.dask_preload")
    slot = _Slot(slots)
    try:
        yield slot
    finally:
        slot.release()


def _child(argv: list[str]) -> None:
    """Main of a race process: ``python -m racebound.server.runners.dask_preload FD [EXTENSION...]``."""
    sock = socket.socket(fileno=int(argv[0]))
    parent = os.getppid()

    def orphaned() -> None:  # the Dask worker died (kill -9): stop, even mid-race
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=orphaned, daemon=True, name="racebound-orphan-watch").start()
    worker.serve(sock, tuple(argv[1:]))


if __name__ == "__main__":
    _child(sys.argv[1:])
