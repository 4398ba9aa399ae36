"""The cluster runner: races on a Dask distributed cluster (``--cluster ADDRESS``).

:class:`DaskRunner` is a :class:`~server.runners.base.RaceRunner` over distributed's
asyncio ``Client``. ``ADDRESS`` is a scheduler, ``tcp://host:port`` or ``tls://host:port``,
or ``local:N``, a local cluster of N single-threaded worker processes started here (for
trying it on one machine). Workers run :mod:`racebound.server.runners.dask_preload` (``dask worker
ADDRESS --nthreads 1 --preload racebound.server.runners.dask_preload``), which gives every worker
thread a warmed-up race process: what makes a race's time limit hold on a cluster,
whose tasks run in threads and cannot be cancelled.

How races go out. Each verified worker (one that runs the preload, with this process's
version and model) gets a **race stream**: one connection from here, kept open, to a
port its preload opens on its own host (``dask_preload.open_stream``; with the
worker's TLS settings and this client's certificate on a ``tls://`` cluster). A race
goes to the stream of the least busy worker with room (at most :data:`STREAM_DEPTH`
races in flight per worker slot, a slot being a worker thread, each with its race
process); the worker runs the races it holds one after the other on its race
processes and sends each answer back as soon as it ends. One hop, no scheduler, no
batching: an exploration keeps only its look-ahead K races in flight and waits for
each answer before it asks the next, so what it pays per race is one round trip
(~0.1 ms of transport on 2 cores; a Dask message, even straight to the worker, costs
~0.45 ms, and a Dask task 15-30 ms: client -> scheduler -> worker -> scheduler ->
client, each process waking for its time slice). Races beyond what the workers have
room for wait here in the order submitted (fairness is the caller's: the service
core hands the runner no more than :attr:`~DaskRunner.capacity`).

The fallback is **Dask tasks** (``dask_preload.run_races``), in batches of up to
``batch`` races, which the scheduler places on a live worker and runs again if that
one dies too: for the races a stream held when it failed (its worker died, or its
port cannot be reached from here) or when its worker left the scheduler (a machine
lost without closing its connections); and for every race sent to a worker without a
stream (its port could not be opened, or its stream failed: it gets tasks only from
then on). Each of those is logged ``cluster_call_lost`` with the worker and the races
it held. While the scheduler does not answer, no race goes out (as no task could): a
scheduler gone ends the run as below. :meth:`~DaskRunner.run_task` runs a whole unit
of work (a campaign's exploration) as one Dask task.

Faults. A worker lost with races in its stream: they go again as tasks (above).
A worker lost with tasks is Dask's to handle: it runs them again on another
worker (``distributed.scheduler.allowed-failures`` times), so each race is answered once,
from one run. A task lost more often than that fails its races ``WorkerCrashed``. A
scheduler that stops answering for :data:`LOST_AFTER_S` ends the runner: every race it
holds and every later one fail :class:`ClusterLost` (code ``shutting_down``: a client
tries elsewhere, never counts it as the race's failure) and :attr:`~DaskRunner.on_lost`
is called. A worker whose racebound version or model fingerprints differ from this
process's, or that was started without the preload, is refused (logged, naming both)
and gets no races; :meth:`~DaskRunner.start` fails if no worker can be used.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import os
import pickle
import re
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from racebound.sim.case import RaceCase

from ..access import is_loopback
from ..errors import RaceError, ServerError, WorkerCrashed, WorkerError
from ..logs import log_event
from .base import FeatureForm, RaceAnswer, RaceRunner, check_feature_form
from .worker import FRAME, Reply, settle

#: The worker preload every worker must run (``dask worker --preload``).
PRELOAD = "racebound.server.runners.dask_preload"
#: Dask tasks out per worker slot at most: the one it runs and the next.
DEPTH = 2
#: Streamed races in flight per worker slot at most: the one its race process runs, the
#: next in its socket, and a round trip's worth on their way, with room for one
#: exploration's look-ahead (K global-search samples and K adherence paths, K = 8) on
#: two slots. More would only make a new client's races wait behind others' on the
#: worker, past the service core's fair queue; one exploration runs the same at 8 as at
#: 20 (on local:2, serve 1.08-1.33x the pool at either, the noise of a shared machine;
#: at 4 its look-ahead no longer fits: 1.36x), and bulk races too, within the noise.
STREAM_DEPTH = 8
#: Races per task at most, by default (see the module's docstring).
BATCH = 10
#: Bound on reaching the scheduler (s): an unreachable address fails within it.
CONNECT_TIMEOUT_S = 10.0
#: Bound on starting ``local:N`` and on the first usable worker joining (s).
READY_TIMEOUT_S = 120.0
#: Seconds between two looks at the scheduler's workers.
WATCH_S = 1.0
#: A scheduler silent for this long is gone (s).
LOST_AFTER_S = 10.0
#: ``local:N`` at most (a local cluster is for trying: as ``--workers``).
MAX_LOCAL = 64


class ClusterError(ServerError):
    """``--cluster``: a bad or unreachable address, or no usable worker (one line)."""


class ClusterLost(RaceError):
    """The cluster's scheduler is gone: nothing more can race there."""

    code = "shutting_down"

    def public_message(self) -> str:
        return str(self)


@dataclass(frozen=True)
class ClusterAddress:
    """A parsed ``--cluster`` value: ``local:N`` (``workers`` set) or a scheduler URL."""

    text: str
    scheme: str  # "local", "tcp" or "tls"
    host: str = ""
    port: int = 0
    workers: int = 0

    @property
    def local(self) -> bool:
        return self.scheme == "local"

    @property
    def loopback(self) -> bool:
        return self.local or is_loopback(self.host)


_URL = re.compile(r"^(tcp|tls)://(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})$")


def parse_address(text: str, max_local: int = MAX_LOCAL) -> ClusterAddress:
    """``tcp://host:port``, ``tls://host:port`` or ``local:N`` (1 <= N <= ``max_local``);
    ValueError saying what is wrong otherwise."""
    text = text.strip()
    if text.startswith("local:"):
        n = text[len("local:"):]
        if not n.isdigit() or not 1 <= int(n) <= max_local:
            raise ValueError(f"{text!r}: local:N takes N from 1 to {max_local} worker "
                             "processes")
        return ClusterAddress(text, "local", workers=int(n))
    match = _URL.match(text)
    if match is None:
        raise ValueError(f"{text!r} is not a Dask scheduler address: use tcp://HOST:PORT, "
                         "tls://HOST:PORT or local:N")
    scheme, host, port = match.group(1), match.group(2), int(match.group(3))
    if not 1 <= port <= 65535:
        raise ValueError(f"{text!r}: port {port} is not in 1..65535")
    return ClusterAddress(text, scheme, host.strip("[]"), port)


def exposure_refusal(address: ClusterAddress, insecure: bool) -> str | None:
    """Why ``address`` is refused, or None. A Dask scheduler runs whatever code a client
    sends it, and a ``tcp://`` one sends it in the clear to whoever is on the path: one
    beyond loopback needs an explicit ``--insecure`` (``tls://`` does not)."""
    if address.scheme != "tcp" or address.loopback or insecure:
        return None
    return (f"--cluster {address.text}: a tcp:// scheduler beyond loopback is unencrypted "
            "and unauthenticated (anyone on the network could run code on its workers or "
            "read the races); use tls:// with certificates, or pass --insecure to allow it")


def dask_security(address: ClusterAddress) -> Any:
    """The TLS settings of a ``tls://`` scheduler: Dask's own configuration
    (``distributed.comm.tls.ca-file``, ``.client.cert``, ``.client.key``; environment
    ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``...); None for other addresses. ClusterError
    if the configuration names no CA or no client certificate."""
    if address.scheme != "tls":
        return None
    from distributed.security import Security

    security: Any = Security()  # reads dask.config
    if not security.tls_ca_file or not security.tls_client_cert:
        raise ClusterError(
            f"--cluster {address.text}: tls:// needs the CA and this client's certificate "
            "in Dask's settings: DASK_DISTRIBUTED__COMM__TLS__CA_FILE, "
            "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT and ..._CLIENT__KEY (or "
            "distributed.comm.tls in a Dask config file); see docs/cluster.md")
    for name in ("tls_ca_file", "tls_client_cert", "tls_client_key"):
        path = getattr(security, name)
        if path and not os.path.isfile(path):
            raise ClusterError(f"--cluster {address.text}: the TLS file {path} "
                               f"(Dask's {name.replace('tls_', '').replace('_', ' ')}) "
                               "does not exist")
    return security


def identity_mismatch(ours: dict[str, Any], theirs: dict[str, Any] | None) -> str | None:
    """Why a worker's identity (``dask_preload.identity``) is refused, or None."""
    if theirs is None:
        return f"it was started without --preload {PRELOAD}"
    said = []
    if theirs.get("version") != ours["version"]:
        said.append(f"racebound {theirs.get('version')} there, {ours['version']} here")
    fps = theirs.get("fingerprints") or {}
    differ = sorted(r for r in ours["fingerprints"] if fps.get(r) != ours["fingerprints"][r])
    if differ:
        said.append("model " + ", ".join(f"{r} {fps.get(r)} there, "
                                          f"{ours['fingerprints'][r]} here" for r in differ))
    missing = sorted(set(ours["extensions"]) - set(theirs.get("extensions") or ()))
    if missing:
        said.append(f"extension modules {', '.join(missing)} not loaded there "
                    "(set RACEBOUND_EXTENSIONS for the workers)")
    return "; ".join(said) or None


class _Race:
    __slots__ = ("case", "future", "timeout_s", "features")

    def __init__(self, case: RaceCase, future: asyncio.Future[RaceAnswer],
                 timeout_s: float | None, features: str) -> None:
        self.case, self.future, self.timeout_s, self.features = case, future, timeout_s, features


class _Stream:
    """The race stream to one verified worker: its races in flight by id, the ones not
    written yet, and the task that keeps it (:meth:`DaskRunner._streaming`)."""

    def __init__(self, runner: DaskRunner, addr: str, port: int) -> None:
        from distributed.comm import get_address_host

        self.addr, self.host, self.port = addr, get_address_host(addr), port
        self.inflight: dict[int, _Race] = {}
        self.outbox: list[tuple[int, RaceCase, float | None, str]] = []
        self.wake = asyncio.Event()
        self.left: asyncio.Future[None] = runner._loop.create_future()
        self.task = asyncio.ensure_future(runner._streaming(self))

    def send(self, rid: int, r: _Race) -> None:
        self.inflight[rid] = r
        self.outbox.append((rid, r.case, r.timeout_s, r.features))
        self.wake.set()

    def leave(self) -> None:
        """Its worker left the scheduler: the stream ends (see ``_streaming``)."""
        if not self.left.done():
            self.left.set_result(None)

    def take(self) -> list[_Race]:
        """Its races in flight not answered yet, in the order sent; none left here."""
        races = [r for r in self.inflight.values() if not r.future.done()]
        self.inflight.clear()
        self.outbox.clear()
        return races


class DaskRunner(RaceRunner):
    """Races on a Dask cluster (see the module's docstring).

    Args:
        address: the ``--cluster`` value (parsed by :func:`parse_address`).
        insecure: allow a ``tcp://`` scheduler beyond loopback.
        batch: races per Dask task at most (the fallback; with :data:`DEPTH`, a
            task-only worker's share of the :attr:`capacity`).
        connect_timeout_s: bound on reaching the scheduler.
        ready_timeout_s: bound on starting ``local:N`` and on a first usable worker.
        extensions: modules this process loaded (workers must have loaded them too).
        announce: told one line once connected (scheduler, workers, dashboard).
        direct: races are streamed to the workers (see the module's docstring);
            False: every batch is a Dask task (the fallback path; for measuring it).

    Must be constructed inside the running event loop that drives it.
    """

    def __init__(self, address: str | ClusterAddress, *, insecure: bool = False,
                 batch: int = BATCH, connect_timeout_s: float = CONNECT_TIMEOUT_S,
                 ready_timeout_s: float = READY_TIMEOUT_S,
                 extensions: Sequence[str] = (),
                 announce: Callable[[str], None] | None = None,
                 direct: bool = True) -> None:
        if batch < 1:
            raise ValueError(f"a task takes at least 1 race, got {batch}")
        self.address = address if isinstance(address, ClusterAddress) else parse_address(address)
        refused = exposure_refusal(self.address, insecure)
        if refused:
            raise ClusterError(refused)
        self.batch = batch
        self.connect_timeout_s, self.ready_timeout_s = connect_timeout_s, ready_timeout_s
        self.extensions = tuple(extensions)
        self.announce = announce
        self._loop = asyncio.get_running_loop()
        self._client: Any = None
        self._cluster: Any = None
        self._queue: deque[_Race] = deque()
        self._tasks: set[asyncio.Task[None]] = set()
        self._slots: dict[str, int] = {}  # verified worker address -> threads
        self._refused: dict[str, str] = {}  # worker address -> why
        self._closing = False
        self._lost: ClusterLost | None = None
        self._gone = asyncio.Event()  # set with _lost
        self._watch: asyncio.Task[None] | None = None
        self._due = False
        self.direct = direct
        self._streams: dict[str, _Stream] = {}  # verified worker address -> its stream
        self._ids = itertools.count()  # a streamed race's id
        self._indirect: set[str] = set()  # workers a stream failed on: tasks only
        self._silent = False  # the scheduler did not answer the last look
        self._identity: dict[str, Any] = {}
        self.dashboard: str | None = None
        #: the scheduler's address (``local:N``: the local cluster's)
        self.scheduler: str | None = None

    # --- the interface ---------------------------------------------------------------

    @property
    def capacity(self) -> int:
        """Races out at most: :data:`STREAM_DEPTH` per slot of a worker with a stream,
        :data:`DEPTH` tasks of ``batch`` races per slot of one without."""
        if self._lost is not None:
            return 0
        return sum(n * (STREAM_DEPTH if self._streamed(a) else DEPTH * self.batch)
                   for a, n in self._slots.items())

    def _streamed(self, addr: str) -> bool:
        return addr in self._streams and addr not in self._indirect

    @property
    def workers(self) -> int:
        return sum(self._slots.values())

    @property
    def lost(self) -> ClusterLost | None:
        """Why the runner can race no more (its scheduler is gone), or None."""
        return self._lost

    async def start(self) -> None:
        from .dask_preload import local_identity

        self._identity = {**local_identity(), "extensions": list(self.extensions)}
        t0 = time.perf_counter()
        try:
            await self._connect()
            await self._first_workers()
        except BaseException:
            await self.close()
            raise
        self._watch = asyncio.ensure_future(self._watching())
        log_event("cluster_ready", scheduler=self.scheduler, workers=len(self._slots),
                  slots=self.workers, refused=len(self._refused), dashboard=self.dashboard,
                  startup_s=round(time.perf_counter() - t0, 3))
        if self.announce is not None:
            self.announce(self.summary())

    def summary(self) -> str:
        """``cluster tcp://...: 2 workers (2 race slots); dashboard http://...``."""
        n = len(self._slots)
        text = (f"cluster {self.scheduler}: {n} worker{'s' if n != 1 else ''} "
                f"({self.workers} race slot{'s' if self.workers != 1 else ''})")
        if self._refused:
            addr, why = next(iter(self._refused.items()))
            text += f", {len(self._refused)} refused (worker {addr}: {why})"
        return text + (f"; dashboard {self.dashboard}" if self.dashboard else "")

    async def _connect(self) -> None:
        import dask
        from distributed import Client

        # Dask's own log lines (tracebacks of lost connections...) stay off the
        # terminal: what matters is said once, by this runner (log_event, announce).
        for name in [n for n in logging.root.manager.loggerDict if n.startswith("distributed")]:
            logging.getLogger(name).setLevel(logging.CRITICAL)
        logging.getLogger("distributed").setLevel(logging.CRITICAL)

        address = self.address
        # Dask's own connect timeout, also for the comms to workers the client opens.
        dask.config.set({"distributed.comm.timeouts.connect": f"{self.connect_timeout_s}s"})
        if address.local:
            env = {"RACEBOUND_EXTENSIONS": ",".join(self.extensions)}
            self._cluster = await _bounded(
                _local_cluster(address.workers, env), self.ready_timeout_s,
                f"--cluster {address.text}: the local cluster did not start within "
                f"{self.ready_timeout_s:g} s",
                f"--cluster {address.text}: the local cluster did not start: {{reason}}")
            target: Any = self._cluster
            self.scheduler = self._cluster.scheduler_address
        else:
            target = address.text
            self.scheduler = address.text
        security = dask_security(address)
        self._client = await _bounded(
            Client(target, asynchronous=True, timeout=self.connect_timeout_s,
                   security=security, set_as_default=False, direct_to_workers=False),
            self.connect_timeout_s + 2.0,
            f"--cluster {address.text}: no Dask scheduler answered within "
            f"{self.connect_timeout_s:g} s",
            f"--cluster {address.text}: cannot reach the Dask scheduler ({{reason}})")

    async def _scheduler_identity(self) -> dict[str, Any]:
        return await asyncio.wait_for(  # type: ignore[no-any-return]
            self._client.scheduler.identity(n_workers=-1), self.connect_timeout_s)

    async def _answers(self) -> bool:
        """Whether the scheduler answers now (within the connect bound)."""
        try:
            await self._scheduler_identity()
        except Exception:  # deliberate: any way of not answering
            return False
        return True

    async def _first_workers(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        while True:
            info = await self._scheduler_identity()
            port = (info.get("services") or {}).get("dashboard")
            if port and self.scheduler and self.dashboard is None:
                host = re.sub(r"^\w+://", "", self.scheduler).rsplit(":", 1)[0]
                link = f"http://{host}:{port}/status"
                # a scheduler without bokeh names a dashboard port that serves no page
                if await self._loop.run_in_executor(None, _serves, link):
                    self.dashboard = link
            await self._verify(info.get("workers") or {})
            if self._slots:
                return
            if time.monotonic() >= deadline:
                if self._refused:
                    addr, why = next(iter(self._refused.items()))
                    raise ClusterError(f"--cluster {self.address.text}: every worker was "
                                       f"refused; worker {addr}: {why}")
                raise ClusterError(f"--cluster {self.address.text}: no worker joined the "
                                   f"scheduler within {self.ready_timeout_s:g} s (start "
                                   f"workers with: dask worker {self.scheduler} --nthreads 1 "
                                   f"--preload {PRELOAD})")
            await asyncio.sleep(0.2)

    async def _verify(self, workers: dict[str, Any]) -> bool:
        """Take the workers the scheduler has now: check the new ones, forget the gone;
        True if the usable slots changed."""
        from .dask_preload import identity

        gone = [a for a in self._slots if a not in workers]
        for a in gone:
            del self._slots[a]
        for a in [a for a in self._indirect if a not in workers]:
            self._indirect.discard(a)
        for a in [a for a in self._streams if a not in workers]:
            self._streams[a].leave()  # its races in flight go again as tasks
        for a in [a for a in self._refused if a not in workers]:
            del self._refused[a]
        new = [a for a in workers if a not in self._slots and a not in self._refused]
        if new:
            answers = await asyncio.wait_for(
                self._client.run(identity, workers=new, on_error="return"),
                self.ready_timeout_s)
            for a in new:
                theirs = answers.get(a)
                if a not in answers:
                    continue  # left meanwhile
                if isinstance(theirs, BaseException):
                    why: str | None = (f"it cannot load racebound "
                                       f"({type(theirs).__name__}: {theirs})")
                else:
                    why = identity_mismatch(self._identity, theirs)
                if why is None:
                    self._slots[a] = int(workers[a].get("nthreads", 1)) or 1
                    port = theirs.get("stream_port")
                    if self.direct and port and a not in self._streams:
                        self._streams[a] = _Stream(self, a, int(port))
                    elif self.direct and not port:
                        self._indirect.add(a)  # no stream there: tasks only
                else:
                    self._refused[a] = why
                    log_event("cluster_worker_refused", level=logging.ERROR, worker=a,
                              reason=why)
                    if self.announce is not None and self._watch is not None:
                        self.announce(f"worker {a} refused: {why}")
        return bool(gone or new)

    async def _watching(self) -> None:
        """Follow the scheduler's workers; declare the cluster lost when it goes silent."""
        silent_since: float | None = None
        while not self._closing:
            await asyncio.sleep(WATCH_S)
            try:
                info = await self._scheduler_identity()
                changed = await self._verify(info.get("workers") or {})
            except asyncio.CancelledError:
                raise
            except Exception:  # deliberate: a scheduler that does not answer, by any way
                now = time.monotonic()
                silent_since = silent_since or now
                # no new races go out while it is silent, as no task could: a
                # scheduler gone ends the run, whether or not the workers still answer
                self._silent = True
                if now - silent_since >= LOST_AFTER_S:
                    self._declare_lost()
                    return
                continue
            silent_since = None
            if self._silent:
                self._silent = False
                self._pump()
            if changed:
                log_event("cluster_workers", workers=len(self._slots), slots=self.workers,
                          refused=len(self._refused))
                self._pump()
                if self.on_capacity is not None:
                    self.on_capacity()

    def _declare_lost(self) -> None:
        if self._lost is not None or self._closing:
            return
        self._lost = ClusterLost(f"the Dask scheduler {self.scheduler} is gone (no answer "
                                 f"for {LOST_AFTER_S:g} s)")
        log_event("cluster_lost", level=logging.ERROR, scheduler=self.scheduler)
        self._gone.set()
        self._fail_all(self._lost)
        if self.on_capacity is not None:
            self.on_capacity()
        if self.on_lost is not None:
            self.on_lost(self._lost)

    def _fail_all(self, error: RaceError) -> None:
        while self._queue:
            r = self._queue.popleft()
            if not r.future.done():
                r.future.set_exception(_copy(error))
        for task in list(self._tasks):
            task.cancel()  # its races fail with ``error`` (see _run_task)
        for stream in list(self._streams.values()):
            stream.task.cancel()  # its races in flight fail with ``error`` (_streaming)

    def submit(self, cases: Sequence[RaceCase], *, timeout_s: float | None = None,
               features: FeatureForm = "blob") -> list[asyncio.Future[RaceAnswer]]:
        check_feature_form(features)
        futures: list[asyncio.Future[RaceAnswer]] = [self._loop.create_future()
                                                     for _ in cases]
        if self._closing or self._lost is not None:
            for fut in futures:
                fut.set_exception(_copy(self._lost) if self._lost is not None
                                  else WorkerCrashed("the runner is closed"))
            return futures
        self._queue.extend(_Race(c, f, timeout_s, features) for c, f in zip(cases, futures))
        self._soon()  # once the races submitted together are all in
        return futures

    def _pump(self) -> None:
        """Send waiting races out while workers have room: each to the stream of the
        least busy worker, or (direct streams off, or failed on every worker with room)
        in batches as Dask tasks."""
        self._due = False
        queue = self._queue
        while queue and queue[0].future.done():
            queue.popleft()  # cancelled while waiting
        if self._silent or self._closing:
            return  # held until the scheduler answers again, or fails them as lost
        while queue:
            stream = self._stream_target()
            if stream is None:
                break
            r = queue.popleft()
            if not r.future.done():
                stream.send(next(self._ids), r)
        # The task path. A slot without a task gets one at once, of a share of what
        # waits; a second, queued behind it (DEPTH), only when a full batch waits. So
        # bulk work keeps every slot fed across the round trips, while a trickle (an
        # exploration's look-ahead K, answered and asked again one by one) gathers into
        # fewer and bigger tasks instead of one task per race: on 2 shared cores the
        # per-task CPU of the client, the scheduler and the worker is what it costs.
        slots = (self.workers if not self.direct
                 else sum(n for a, n in self._slots.items() if a in self._indirect))
        free = slots - len(self._tasks)
        room = slots * DEPTH - len(self._tasks)
        while queue and room > 0:
            if free > 0:
                size = min(self.batch, math.ceil(len(queue) / free))
                free -= 1
            elif len(queue) >= self.batch:
                size = self.batch
            else:
                break
            first = queue.popleft()
            chunk = [first]
            while queue and len(chunk) < size and (queue[0].timeout_s, queue[0].features) \
                    == (first.timeout_s, first.features):
                r = queue.popleft()
                if not r.future.done():
                    chunk.append(r)
            self._start_task(chunk)
            room -= 1

    def _start_task(self, chunk: list[_Race]) -> None:
        task = asyncio.ensure_future(self._run_task(chunk))
        self._tasks.add(task)
        task.add_done_callback(self._task_done)

    def _soon(self) -> None:
        """Pump once this turn of the loop is over (the answers arriving together all
        counted first, so the room they free goes out together)."""
        if not self._due:
            self._due = True
            self._loop.call_soon(self._pump)

    def _requeue(self, chunk: list[_Race]) -> None:
        def back() -> None:
            if self._lost is not None or self._closing:
                for r in chunk:
                    if not r.future.done():
                        r.future.set_exception(_copy(self._lost) if self._lost is not None
                                               else WorkerCrashed("the runner is closed"))
                return
            self._queue.extendleft(reversed(chunk))
            self._pump()

        self._loop.call_later(WATCH_S, back)

    def _task_done(self, task: asyncio.Task[None]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log_event("background_failed", level=logging.ERROR,
                      exc_info=task.exception())
        self._pump()

    def _stream_target(self) -> _Stream | None:
        """The stream the next race goes to: the least busy verified worker's, among
        those with room (fewer than STREAM_DEPTH races in flight per slot); None if
        none has room (or streams are off)."""
        best, least = None, math.inf
        for addr, stream in self._streams.items():
            slots = self._slots.get(addr)
            if slots is None or addr in self._indirect:
                continue
            busy = len(stream.inflight) / slots
            if busy < STREAM_DEPTH and busy < least:
                best, least = stream, busy
        return best

    async def _streaming(self, stream: _Stream) -> None:
        """Keep ``stream`` open: connect to its worker's race stream (``dask_preload.
        open_stream``; over TLS with the client's certificate when the scheduler is
        ``tls://``), write its races, settle their replies as they come. It ends when
        the connection fails or the worker leaves the scheduler (:meth:`_Stream.leave`;
        a machine lost without closing its connections): its races in flight go
        again as Dask tasks, which the scheduler places on live workers, and a worker
        whose connection failed gets tasks only from then on."""
        writer: Any = None
        parts: list[asyncio.Future[Any]] = []
        try:
            ssl = None
            if stream.addr.startswith("tls://"):
                ssl = self._client.security.get_connection_args("client")["ssl_context"]
            reader, writer = await asyncio.wait_for(asyncio.open_connection(
                stream.host, stream.port, ssl=ssl,
                server_hostname=stream.host if ssl is not None else None),
                self.connect_timeout_s)
            log_event("cluster_stream_open", worker=stream.addr, port=stream.port)
            parts = [asyncio.ensure_future(self._writing(stream, writer)),
                     asyncio.ensure_future(self._reading(stream, reader)), stream.left]
            await asyncio.wait(parts, return_when=asyncio.FIRST_COMPLETED)
            if stream.left.done():
                why, failed = "it left the scheduler", False
            else:
                exc = next(p.exception() for p in parts if p.done())
                why, failed = (_reason(exc) if exc else "the worker closed it"), True
        except asyncio.CancelledError:  # the runner closed, or lost its scheduler
            self._fail_cancelled(stream.take())
            raise
        except Exception as exc:  # deliberate: any way of not reaching the worker
            why, failed = _reason(exc), True
        finally:
            for part in parts[:2]:
                part.cancel()
            if writer is not None:
                writer.transport.abort()
        if self._streams.get(stream.addr) is stream:
            del self._streams[stream.addr]
        if failed and stream.addr in self._slots:
            self._indirect.add(stream.addr)
            if self.on_capacity is not None:
                self.on_capacity()  # tasks only there now: its share changed
        races = stream.take()
        log_event("cluster_call_lost", level=logging.WARNING, worker=stream.addr,
                  races=len(races), reason=why)
        if self._lost is not None or self._closing:
            self._fail_cancelled(races)
            return
        alike: dict[tuple[float | None, str], list[_Race]] = {}
        for r in races:  # a task's races share their limit and feature form
            alike.setdefault((r.timeout_s, r.features), []).append(r)
        for group in alike.values():
            for i in range(0, len(group), self.batch):
                self._start_task(group[i:i + self.batch])
        self._pump()

    @staticmethod
    async def _writing(stream: _Stream, writer: asyncio.StreamWriter) -> None:
        while True:
            await stream.wake.wait()
            stream.wake.clear()
            races, stream.outbox = stream.outbox, []
            data = pickle.dumps(races, protocol=pickle.HIGHEST_PROTOCOL)
            writer.write(FRAME.pack(len(data)) + data)
            await writer.drain()

    async def _reading(self, stream: _Stream, reader: asyncio.StreamReader) -> None:
        while True:
            header = await reader.readexactly(FRAME.size)
            replies = pickle.loads(await reader.readexactly(FRAME.unpack(header)[0]))
            for rid, outcome, value in replies:
                r = stream.inflight.pop(rid, None)
                if r is not None:
                    settle(r.future, (outcome, value), r.timeout_s)
            self._soon()

    def _fail_cancelled(self, chunk: list[_Race]) -> None:
        """A stream or task was cancelled: the runner closed or lost its
        scheduler, so its races fail here, with that."""
        error: RaceError = (self._lost if self._lost is not None
                            else WorkerCrashed("the runner closed"))
        for r in chunk:
            if not r.future.done():
                r.future.set_exception(_copy(error))

    def _restriction(self) -> dict[str, Any]:
        """Tasks go to verified workers only when some worker is refused (restricting
        them always would strand a task whose worker was replaced under a new address)."""
        if not self._refused:
            return {}
        return {"workers": list(self._slots), "allow_other_workers": False}

    async def _run_task(self, chunk: list[_Race]) -> None:
        from .dask_preload import run_races

        first = chunk[0]
        cases = tuple(r.case for r in chunk)
        try:
            dfut = self._client.submit(run_races, cases, first.timeout_s, first.features,
                                       pure=False, **self._restriction())
            replies = await dfut
        except asyncio.CancelledError:
            self._fail_cancelled(chunk)
            raise
        except Exception as exc:  # deliberate: how a task fails decides its races' error
            from concurrent.futures import CancelledError

            from distributed.scheduler import KilledWorker

            if isinstance(exc, (CancelledError, OSError, TimeoutError)) \
                    and self._lost is None and not self._closing:
                # The client cancels its futures (or its comms fail) when it loses the
                # scheduler: the races go back first in line, out again once it answers
                # (or fail when the watch declares it gone). A task's own failure is
                # never one of these: run_races answers every race it can race.
                self._requeue(chunk)
                return
            if self._lost is None and not self._closing and not await self._answers():
                self._requeue(chunk)  # failed because the scheduler went: as above
                return
            if isinstance(exc, KilledWorker):
                failure: RaceError = WorkerCrashed(f"the workers running its task died "
                                                   f"({exc})")
            elif self._lost is not None:
                failure = self._lost
            else:
                failure = WorkerError("".join(traceback.format_exception(exc)))
            for r in chunk:
                if not r.future.done():
                    r.future.set_exception(_copy(failure))
            return
        self._settle(chunk, replies)

    @staticmethod
    def _settle(chunk: list[_Race], replies: list[Reply]) -> None:
        """Answer each race of ``chunk`` from its reply (see ``dask_preload.run_races``)."""
        for r, reply in zip(chunk, replies):
            settle(r.future, reply, r.timeout_s)

    async def run_task(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run ``fn(*args)`` as one Dask task on a verified worker (a lost worker's task
        runs again elsewhere, as a batch of races does) and return its result; it may
        take a race process with :func:`~racebound.server.runners.dask_preload.race_slot`.
        Raises :class:`ClusterLost` once the scheduler is gone (waiting meanwhile while
        it does not answer), WorkerCrashed if the task was lost with workers more often
        than Dask allows, and whatever ``fn`` raised."""
        from concurrent.futures import CancelledError

        from distributed.scheduler import KilledWorker

        while True:
            if self._lost is not None:
                raise _copy(self._lost)
            if self._closing:
                raise WorkerCrashed("the runner is closed")
            try:
                return await self._until_lost(self._client.submit(fn, *args, pure=False,
                                                                  **self._restriction()))
            except KilledWorker as exc:
                raise WorkerCrashed(f"the workers running its task died ({exc})") from None
            except (CancelledError, OSError, TimeoutError) as exc:
                # the client lost the scheduler (it cancels its futures, its comms fail):
                # again once it answers, or ClusterLost; an OSError of ``fn``'s own, with
                # the scheduler answering, is ``fn``'s
                if self._lost is None and await self._answers() \
                        and not isinstance(exc, CancelledError):
                    raise
                await asyncio.sleep(WATCH_S)

    async def _until_lost(self, dfut: Any) -> Any:
        """``dfut``'s result, or ClusterLost as soon as the watch declares the scheduler
        gone (whether or not the client has cancelled the future by then)."""
        waiting = asyncio.ensure_future(dfut)
        lost = asyncio.ensure_future(self._gone.wait())
        try:
            await asyncio.wait({waiting, lost}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            lost.cancel()
        if not waiting.done():
            waiting.cancel()
            with contextlib.suppress(BaseException):
                await waiting
            assert self._lost is not None
            raise _copy(self._lost)
        return waiting.result()

    async def close(self, grace_s: float | None = None) -> None:
        if self._closing:
            return
        self._closing = True
        if self._watch is not None:
            self._watch.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watch
        while self._queue:
            r = self._queue.popleft()
            if not r.future.done():
                r.future.set_exception(WorkerCrashed("the runner is closed"))
        tasks = list(self._tasks)
        out: list[asyncio.Future[Any]] = [*tasks, *(
            r.future for st in self._streams.values() for r in st.inflight.values())]
        if out and grace_s:  # races already out get the grace to end
            await asyncio.wait(out, timeout=grace_s)
        tasks += [st.task for st in self._streams.values()]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if self._client is not None:
            with contextlib.suppress(Exception):  # best effort: the scheduler may be gone
                await asyncio.wait_for(self._client.close(), 5.0)
        if self._cluster is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._cluster.close(), 30.0)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "scheduler": self.scheduler,
                "dashboard": self.dashboard, "refused": dict(self._refused),
                "streams": {a: len(st.inflight) for a, st in self._streams.items()},
                "tasks_only": sorted(self._indirect)}


def _local_cluster(workers: int, env: dict[str, str]) -> Any:
    """``local:N``: a scheduler and N single-threaded workers (under nannies, with the
    preload), each in a process of its own: the scheduler's CPU per task stays off this
    process, which is the gateway (with the scheduler in this process and event loop,
    the serve path's CPU per sample was 5x the local pool's on 2 cores). None of them
    outlives this process, even killed with ``kill -9`` (see :class:`_Spec`)."""
    from distributed.deploy.spec import SpecCluster

    scheduler = {"cls": _Spec, "options": {"cls": "distributed.Scheduler", "opts": {
        "host": "127.0.0.1", "port": 0, "dashboard": True,
        "dashboard_address": "127.0.0.1:0"}}}
    worker = {"cls": _Spec, "options": {"cls": "distributed.Nanny", "opts": {
        "host": "127.0.0.1", "nthreads": 1, "preload": [PRELOAD], "env": env,
        "silence_logs": logging.ERROR}}}
    return SpecCluster(workers={i: worker for i in range(workers)}, scheduler=scheduler,
                       asynchronous=True, silence_logs=logging.ERROR,
                       name="racebound local")


def _spec_process_class() -> Any:
    from distributed.deploy.spec import ProcessInterface

    class Spec(ProcessInterface):  # type: ignore[misc]
        """A Dask scheduler or nanny (``cls``, ``opts``) in a process of its own
        (``python -m dask spec``), its output discarded (Dask's log lines stay off the
        terminal), killed by the kernel when this process dies (Linux's
        ``PR_SET_PDEATHSIG``, set between fork and exec)."""

        def __init__(self, scheduler: str | None = None, name: Any = None, *,
                     cls: str, opts: dict[str, Any]) -> None:
            super().__init__()
            self.scheduler, self.name, self.cls, self.opts = scheduler, name, cls, opts
            self.process: Any = None
            self._folder: Any = None

        async def start(self) -> None:
            import json
            import subprocess
            import tempfile
            from pathlib import Path

            self._folder = tempfile.TemporaryDirectory(prefix="racebound-local-")
            opts = dict(self.opts)
            info = Path(self._folder.name) / "scheduler.json"
            if self.scheduler is None:
                opts["scheduler_file"] = str(info)
            elif self.name is not None:
                opts["name"] = self.name
            cmd = [sys.executable, "-m", "dask", "spec",
                   *([] if self.scheduler is None else [self.scheduler]),
                   "--spec", json.dumps({"cls": self.cls, "opts": opts})]
            self.process = await asyncio.create_subprocess_exec(
                *cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, preexec_fn=_die_with_parent)
            if self.scheduler is None:
                while self.process.returncode is None:
                    try:
                        self.address = json.loads(info.read_text())["address"]
                        break
                    except (OSError, ValueError, KeyError):  # not written (fully) yet
                        await asyncio.sleep(0.05)
                else:
                    raise RuntimeError(f"the local scheduler exited with code "
                                       f"{self.process.returncode}")
            await super().start()

        async def close(self) -> None:
            if self.process is not None and self.process.returncode is None:
                import psutil

                with contextlib.suppress(psutil.Error):
                    for child in psutil.Process(self.process.pid).children(recursive=True):
                        child.kill()
                self.process.kill()
                await self.process.wait()
            if self._folder is not None:
                self._folder.cleanup()
            await super().close()

    return Spec


def _die_with_parent() -> None:
    """In a child between fork and exec: SIGKILL when the parent dies (Linux)."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class _SpecProxy:
    """:func:`_local_cluster`'s process class, built on first use (Dask imported late)."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return _spec_process_class()(*args, **kwargs)


_Spec = _SpecProxy()


def _copy(error: RaceError) -> RaceError:
    """A fresh exception of the same kind and message (one instance per future: a
    traceback is attached to the instance each time it is raised)."""
    fresh = type(error).__new__(type(error))
    fresh.args = error.args
    fresh.__dict__.update(error.__dict__)
    return fresh


def _serves(url: str) -> bool:
    """Whether ``url`` answers 200 within 2 s."""
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=2.0) as resp:
            return bool(resp.status == 200)
    except Exception:  # deliberate: any failure means no page to point to
        return False


async def _bounded(step: Any, timeout_s: float, late: str, failed: str) -> Any:
    """Await ``step`` for at most ``timeout_s``: its result, or ClusterError with one line,
    ``late`` past the bound, ``failed`` (its ``{reason}`` filled in) whatever it raised."""
    try:
        return await asyncio.wait_for(step, timeout_s)
    except asyncio.TimeoutError:
        raise ClusterError(late) from None
    except Exception as exc:  # deliberate: whatever stops it, one line
        raise ClusterError(failed.replace("{reason}", _reason(exc))) from None


def _reason(exc: BaseException) -> str:
    """One line of what went wrong."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


__all__ = ["BATCH", "ClusterAddress", "ClusterError", "ClusterLost", "DEPTH", "DaskRunner",
           "PRELOAD", "exposure_refusal", "identity_mismatch", "parse_address"]
