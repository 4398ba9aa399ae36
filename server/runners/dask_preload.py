"""The Dask worker preload of racebound: ``dask worker ADDRESS --nthreads 1 --preload
racebound.server.runners.dask_preload``.

A Dask task runs in a thread of its worker and cannot be cancelled, and SIGALRM reaches
only a process's main thread: a race past its limit could hold a worker slot for ever.
So races do not run in the Dask worker itself. At start-up (:func:`dask_setup`, Dask's
preload convention) this module starts one **race process** per worker thread: a child
process running :func:`racebound.server.runners.worker.serve` (the local pool's worker loop, on a
socketpair) with the simulator's kernels loaded and a warm-up race run, so the first
real race pays no start-up. A batch of races reaches a race process in one of two ways:
as a call straight from the driver (:data:`HANDLER`, a handler of the worker's own
server: one hop, no scheduler, what the driver uses for races) or as a Dask task
(:func:`run_races`, through the scheduler: the driver's fallback, and
:func:`race_slot` for a whole unit of work). Either takes a free race process, sends it
the batch and waits: inside the race process each race has its SIGALRM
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
#: The worker's handler (``op``) that races a batch sent straight from a driver.
HANDLER = "racebound_races"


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
        Raises TimeoutError (silent past the backstop) or EOFError/OSError (died)."""
        data = pickle.dumps((cases, timeout_s, features), protocol=pickle.HIGHEST_PROTOCOL)
        self.sock.settimeout(None if timeout_s is None
                             else timeout_s * len(cases) + BACKSTOP_S)
        self.sock.sendall(worker.FRAME.pack(len(data)) + data)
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
        # the threads that wait on a race process for a driver's call (HANDLER), off
        # the worker's event loop; as many as race processes (more calls wait here)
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
        """Kill ``rp`` and start a warm one in its place."""
        rp.kill()
        with self.lock:
            self.all.remove(rp)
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


def dask_setup(worker: Any) -> None:
    """Dask's preload hook: start and warm this worker's race processes (one per
    thread) before the worker joins its scheduler, and add :data:`HANDLER` to the
    worker's server."""
    slots = Slots(max(1, int(worker.state.nthreads)))
    setattr(worker, ATTRIBUTE, slots)

    async def races(cases: tuple[Any, ...], timeout_s: float | None, features: str
                    ) -> dict[str, Any]:
        """``HANDLER``: race ``cases`` on a free race process (waiting for one); the
        replies of :func:`run_races`, as ``{"replies": ...}``."""
        import asyncio

        from distributed.protocol import to_serialize

        def run() -> list[tuple[str, Any]]:
            slot = _Slot(slots)
            try:
                return slot(cases, timeout_s, features)
            finally:
                slot.release()

        replies = await asyncio.get_running_loop().run_in_executor(slots.callers, run)
        return {"replies": to_serialize(replies)}

    worker.handlers[HANDLER] = races


def dask_teardown(worker: Any) -> None:
    slots = getattr(worker, ATTRIBUTE, None)
    if slots is not None:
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
