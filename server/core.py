"""The service core: every decision the server makes, as a plain object with no I/O.

Events go in as method calls, each with the monotonic clock value ``now`` passed in: a
frame arrived, a cache look-up ended, a race ended, a commit ended, a reply left, a
connection opened or closed, the runner's capacity changed, shutdown began.
Decisions come out as :data:`Action` values the transport drains with
:meth:`ServiceCore.actions` and carries out: send this frame, look this key up, race
these runs, commit this sample, write this log line. :mod:`racebound.server.app` is that
transport (asyncio, websockets, the runner, the store); ``tests/test_server_core.py``
drives the core with plain calls.

What a run request goes through (:class:`Run`): admitted (or refused with one error
frame) → looked up in the sample log (``no_cache`` skips it) → a cached answer, or
waiting for a runner slot in a :class:`~server.connections.FairQueue` (the next free
slot takes the oldest run of the connection with the fewest races running) → raced →
its sample committed → its result sent. The result frame is built (and so checked)
before the commit and sent only after it: a result a client receives is always in the
log, and a row whose answer cannot be written is never logged. Every admitted run is
answered exactly once, by its result or one error frame, unless its connection closed
first (then nothing is sent, and a race still running is left to end and dropped);
each run's sample is committed at most once. The core hands the runner no more races
than its capacity, and lets a result wait up to ``Limits.group_commit_s`` for others to
share its commit only while runs are queued for every worker.
"""

from __future__ import annotations

import enum
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from http import HTTPStatus
from typing import Any, Generic, TypeVar, Union

from racebound.sim import wire
from racebound.sim.case import RaceCase

from . import protocol as P
from .connections import Connection, Connections, FairQueue, Handshake
from .errors import ProtocolError, RaceError, WorkerCrashed, WorkerError
from .limits import Limits
from .runners.base import RaceAnswer
from .store import Sample

H = TypeVar("H")


# --- actions ---------------------------------------------------------------------

@dataclass(frozen=True)
class Send(Generic[H]):
    """Send ``frame`` (one JSON text frame) on ``conn``; then report :meth:`~ServiceCore.sent`
    (a connection already gone is no error: the client left)."""

    conn: Connection[H]
    frame: str


@dataclass(frozen=True)
class Lookup(Generic[H]):
    """Look ``run.key`` up in the sample log; report :meth:`~ServiceCore.looked_up`
    (or :meth:`~ServiceCore.failed`)."""

    run: Run[H]


@dataclass(frozen=True)
class StartRaces(Generic[H]):
    """Submit these runs' cases to the runner as one batch (``Limits.race_timeout_s``
    each, features as blobs); report each :meth:`~ServiceCore.raced` or
    :meth:`~ServiceCore.race_failed`."""

    runs: tuple[Run[H], ...]


@dataclass(frozen=True)
class Commit(Generic[H]):
    """Commit ``run.sample`` to the log, waiting up to ``linger_s`` for others to share
    the transaction; report :meth:`~ServiceCore.committed` (or :meth:`~ServiceCore.failed`)."""

    run: Run[H]
    linger_s: float


@dataclass(frozen=True)
class Log:
    """Write one structured log line (``exc_info``: an exception whose traceback goes
    with it, for the log only)."""

    event: str
    level: int = logging.INFO
    fields: Mapping[str, Any] = field(default_factory=dict)
    exc_info: BaseException | None = None


Action = Union[Send[H], Lookup[H], StartRaces[H], Commit[H], Log]


# --- runs --------------------------------------------------------------------------

class RunState(enum.Enum):
    """Where an admitted run is."""

    LOOKUP = "lookup"          # its key is being looked up in the sample log
    WAITING = "waiting"        # queued for a runner slot
    RACING = "racing"          # submitted to the runner
    COMMITTING = "committing"  # its sample is being committed
    DONE = "done"              # answered (or abandoned: its connection closed)


@dataclass(eq=False)
class Run(Generic[H]):
    """One admitted ``run`` request, from admission to its answer."""

    conn: Connection[H]
    request: wire.RunRequest
    case: RaceCase
    fingerprint: str
    key: str
    admitted_at: float
    state: RunState = RunState.LOOKUP
    #: the sample to commit and the result frame to send after it
    sample: Sample | None = None
    frame: str | None = None
    #: its connection closed: events about it only settle the books, nothing is sent
    abandoned: bool = False
    #: its race holds a runner slot (submitted, not answered)
    racing: bool = False
    #: out of flight (``Connections.done`` called), once
    released: bool = False

    @property
    def id(self) -> str:
        return self.request.id


@dataclass
class Counters:
    """What the server has done since it started (``stats`` and the log lines)."""

    requests: int = 0
    results: int = 0
    cached_results: int = 0
    errors: int = 0
    internal_errors: int = 0


@dataclass(frozen=True)
class HttpAnswer:
    """An HTTP answer to a handshake request instead of the websocket upgrade: status,
    JSON body, and why (for a log line; None for an answer that is no refusal)."""

    status: HTTPStatus
    body: dict[str, Any]
    refused: str | None = None


@dataclass
class StoreRetry:
    """When to try an unreachable sample store again at start-up: 0.25 s, doubling, at
    most 5 s apart, for up to ``wait_s`` in all (``Limits.store_wait_s``)."""

    wait_s: float
    started: float
    delay_s: float = 0.25
    attempts: int = 0

    def failed(self, now: float) -> float | None:
        """An attempt failed at ``now``: seconds to wait before the next, or None when
        the time is up."""
        self.attempts += 1
        remaining = self.started + self.wait_s - now
        if remaining <= 0:
            return None
        pause = min(self.delay_s, remaining)
        self.delay_s = min(self.delay_s * 2, 5.0)
        return pause


# --- the core ----------------------------------------------------------------------

class ServiceCore(Generic[H]):
    """The server's policy, sans I/O (see the module notes).

    Args:
        limits: every bound the server enforces.
        catalog: what the server offers (validates run requests, answers describe).
        fingerprints: rule set -> model fingerprint of the races this server runs.
        version: the code version, for describe.
        now: the monotonic clock at construction (uptime counts from it).
        kernels: package -> the kernels the races run on (``c`` or ``reference``), for
            describe.
        wall_clock: seconds since the epoch, for the samples' ``created_at``.
        new_id: a fresh sample id.
        log_enabled: whether a log level is on (the per-sample DEBUG line is only built
            when it is).
    """

    def __init__(self, limits: Limits, catalog: P.Catalog, fingerprints: Mapping[str, str],
                 *, version: str, now: float, kernels: Mapping[str, str] | None = None,
                 wall_clock: Callable[[], float] = time.time,
                 new_id: Callable[[], str] = Sample.new_id,
                 log_enabled: Callable[[int], bool] = lambda level: level >= logging.INFO
                 ) -> None:
        self.limits, self.catalog, self.version = limits, catalog, version
        self.kernels = dict(kernels or {})
        self.fingerprints = dict(fingerprints)
        self.fingerprint = self.fingerprints.get(wire.DEFAULT_RULES,
                                                 next(iter(self.fingerprints.values())))
        self._wall, self._new_id, self._log_enabled = wall_clock, new_id, log_enabled
        #: every connection and its runs in flight (admission, duplicates, eviction)
        self.connections: Connections[H] = Connections(limits)
        self.counters = Counters()
        self.stage = "created"
        self._started = now
        self._stored_at_start = 0
        self._capacity = self._workers = 0
        self._racing = 0  # races submitted to the runner and not answered
        self._queue: FairQueue[Run[H]] = FairQueue()
        self._runs: dict[tuple[Connection[H], str], Run[H]] = {}
        self._actions: list[Action[H]] = []
        self._progress = (now, 0)  # when the last progress line was, results then

    # --- what the transport reads -------------------------------------------------

    def actions(self) -> list[Action[H]]:
        """The actions decided since the last call, in order (the caller carries them
        out, and reports back as each says)."""
        out, self._actions = self._actions, []
        return out

    @property
    def closing(self) -> bool:
        return self.connections.closing

    @property
    def ready(self) -> bool:
        """Accepting connections and work: started and not shutting down."""
        return self.stage == "ready" and not self.closing

    @property
    def in_flight(self) -> int:
        """Admitted runs not answered yet (0: idle, shutdown may proceed)."""
        return self.connections.in_flight

    @property
    def waiting(self) -> int:
        """Runs queued for a runner slot."""
        return len(self._queue)

    @property
    def racing(self) -> int:
        """Races submitted to the runner and not answered."""
        return self._racing

    def run(self, conn: Connection[H], rid: str) -> Run[H] | None:
        """The run ``rid`` in flight on ``conn``, if any."""
        return self._runs.get((conn, rid))

    # --- lifecycle ------------------------------------------------------------------

    def starting(self, stage: str) -> None:
        """Start-up reached ``stage`` (``listening``, ``store``, ``workers``)."""
        self.stage = stage

    def started(self, stored: int, capacity: int, workers: int, now: float) -> None:
        """Start-up is over: the store holds ``stored`` samples and the runner takes
        ``capacity`` races at once on ``workers`` slots."""
        self._stored_at_start = stored
        self.stage = "ready"
        self.capacity_changed(capacity, workers, now)

    def capacity_changed(self, capacity: int, workers: int, now: float) -> None:
        """The runner now takes ``capacity`` races at once on ``workers`` slots."""
        self._capacity, self._workers = capacity, workers
        self._pump()

    def begin_shutdown(self, now: float) -> None:
        """Refuse new connections and runs (``shutting_down``) from now on; what is in
        flight goes on (the transport waits for :attr:`in_flight` to reach 0)."""
        self.connections.closing = True

    def abandon_all(self, now: float) -> int:
        """Shutdown ran out of time: every run not committing yet is answered
        ``shutting_down`` now (its race, if running, is dropped; nothing of it is
        stored); runs committing keep their commit and their answer. Returns how many
        were ended."""
        ended = 0
        for run in list(self._runs.values()):
            if run.state in (RunState.LOOKUP, RunState.WAITING, RunState.RACING):
                self._refuse_run(run, ProtocolError(
                    "shutting_down", "the server is shutting down; this request was not "
                                     "finished in time (send it elsewhere)", run.id))
                ended += 1
        return ended

    # --- connections -----------------------------------------------------------------

    def handshake(self, handle: H, address: str, now: float) -> Handshake[H]:
        """May a connection from ``address`` open now (see :meth:`Connections.handshake`)."""
        return self.connections.handshake(handle, address, now)

    def opened(self, handle: H, client: str, address: str, now: float) -> Connection[H]:
        return self.connections.opened(handle, client, address, now)

    def closed(self, conn: Connection[H], now: float) -> int:
        """``conn`` is gone: its runs are abandoned (nothing is sent; waiting ones are
        dropped, a race already running is left to end). Returns how many."""
        rids = self.connections.closed(conn)
        for rid in rids:
            run = self._runs.get((conn, rid))
            if run is None:
                continue
            run.abandoned = True
            if run.state is RunState.COMMITTING:
                self._release(run)  # its commit goes on, and is counted, unanswered
            else:
                self._end(run)
        return len(rids)

    def sent(self, conn: Connection[H], now: float) -> None:
        """A reply left on ``conn``: it is not idle."""
        self.connections.sent(conn, now)

    # --- frames --------------------------------------------------------------------

    def receive(self, conn: Connection[H], frame: str | bytes, now: float) -> None:
        """One frame arrived on ``conn``: answer it, or admit the run it asks for."""
        self.connections.received(conn, now)
        self.counters.requests += 1
        rid: str | None = None
        try:
            msg = P.parse_message(frame, self.limits)
            rid = msg.id
            if isinstance(msg, wire.RunRequest):
                self._admit(conn, msg, now)
            elif isinstance(msg, wire.DescribeRequest):
                self._send(conn, wire.encode(self.describe(msg.id)))
            elif isinstance(msg, wire.StatsRequest):
                self._send(conn, wire.encode(self.stats(msg.id, now)))
            else:
                self._send(conn, wire.encode(wire.Pong(id=msg.id)))
        except ProtocolError as exc:
            self._refuse(conn, exc)
        except Exception as exc:  # deliberate: an unexpected failure is internal_error
            self.internal_error(conn, rid, "dispatch", exc)

    def _admit(self, conn: Connection[H], req: wire.RunRequest, now: float) -> None:
        case = self.connections.admit(conn, req.id,
                                      lambda: P.check_run(req, self.catalog, self.limits))
        try:
            fingerprint = self.fingerprints[case.rules]
            run = Run(conn, req, case, fingerprint, case.key(fingerprint), now)
        except BaseException:
            self.connections.done(conn, req.id)  # admitted, never started: not in flight
            raise
        self._runs[conn, req.id] = run
        if req.no_cache:
            self._wait(run)
        else:
            self._actions.append(Lookup(run))

    # --- what the transport reports ---------------------------------------------------

    def looked_up(self, run: Run[H], hit: Sample | None, now: float) -> None:
        """The log's answer to ``run``'s key: a sample whose race answers it, or None."""
        if run.abandoned or run.state is not RunState.LOOKUP:
            return
        if hit is None:
            self._wait(run)
            return
        self._to_commit(run, cached_sample(run, hit, self._new_id(), self._wall()))

    def raced(self, run: Run[H], answer: RaceAnswer, now: float) -> None:
        """``run``'s race ended with ``answer``."""
        self._race_ended(run)
        self._pump()  # the slot first: the runner stays fed, and the linger sees it
        if run.state is RunState.RACING:
            if answer.fingerprint != run.fingerprint:  # a worker of another model
                self._fail(run, RuntimeError(
                    f"a worker answered with model {answer.fingerprint}, the server runs "
                    f"{run.fingerprint} under rule set {run.case.rules!r}"), "worker")
            else:
                self._to_commit(run, new_sample(run, answer, self._new_id(), self._wall()))

    def race_failed(self, run: Run[H], error: BaseException, now: float) -> None:
        """``run``'s race could not be answered: ``error`` is a
        :class:`~server.errors.RaceError` (anything else is a bug, answered
        ``internal_error``)."""
        self._race_ended(run)
        if run.state is RunState.RACING:
            if isinstance(error, RaceError):
                if isinstance(error, WorkerCrashed):
                    self._log("worker_crashed", logging.ERROR, id=run.id, error=str(error))
                elif isinstance(error, WorkerError):
                    self.counters.internal_errors += 1
                    self._log("internal_error", logging.ERROR, where="worker", id=run.id,
                              exc=str(error))
                self._refuse_run(run, ProtocolError(error.code, error.public_message(),
                                                    run.id))
            else:
                self._fail(run, error, "race")
        self._pump()

    def committed(self, run: Run[H], now: float) -> None:
        """``run``'s sample is in the log: its result goes out."""
        if run.state is not RunState.COMMITTING:
            return
        sample, frame = run.sample, run.frame
        assert sample is not None and frame is not None
        self.counters.results += 1
        self.counters.cached_results += sample.cached_from is not None
        if not run.abandoned:
            self._send(run.conn, frame)
        self._end(run)
        if self._log_enabled(logging.DEBUG):  # the fields cost more than the check
            case = run.case
            self._log("sample", logging.DEBUG, id=sample.id, client=run.conn.client,
                      request_id=run.id, exploration=run.request.exploration,
                      phase=run.request.phase, scenario=case.scenario, planner=case.planner,
                      solver=case.solver, cost_structure=case.cost_structure,
                      rules=case.rules, weights=list(case.weights), metrics=list(case.metrics),
                      classifications=sample.classifications, cached_from=sample.cached_from,
                      race_ms=round(sample.duration_ms, 3),
                      total_ms=round((now - run.admitted_at) * 1e3, 3))
        if now >= self._progress[0] + self.limits.progress_log_s:
            self._log_progress(now)

    def failed(self, run: Run[H], error: BaseException, where: str, now: float) -> None:
        """Carrying out an action for ``run`` raised ``error`` (the store could not look
        up or commit, submit the race...): answered ``internal_error``, logged with its
        traceback."""
        self._race_ended(run)
        if run.state is not RunState.DONE:
            self._fail(run, error, where)
        self._pump()

    def internal_error(self, conn: Connection[H], rid: str | None, where: str,
                       error: BaseException) -> None:
        """An unexpected failure handling a frame of ``conn``: logged with its
        traceback, answered ``internal_error`` (``rid``: the request's id, if known)."""
        self.counters.internal_errors += 1
        self._log("internal_error", logging.ERROR, exc_info=error, where=where,
                  client=conn.client, id=rid)
        self._refuse(conn, ProtocolError(
            "internal_error", "the server failed while handling this request (logged); "
                              "retry once", rid))

    # --- replies ----------------------------------------------------------------------

    def describe(self, rid: str | None = None) -> wire.DescribeReply:
        return self.catalog.describe(rid, limits=self.limits, version=self.version,
                                     fingerprint=self.fingerprint,
                                     fingerprints=self.fingerprints, kernels=self.kernels)

    def stats(self, rid: str | None, now: float) -> wire.StatsReply:
        c = self.counters
        return wire.StatsReply(id=rid, uptime_s=round(now - self._started, 3),
                               connections=len(self.connections), in_flight=self.in_flight,
                               workers=self._workers, requests=c.requests, results=c.results,
                               cached_results=c.cached_results, errors=c.errors,
                               samples_stored=self._stored_at_start + c.results)

    def route(self, path: str, authorized: bool, upgrade: bool = True) -> HttpAnswer | None:
        """The HTTP side of a handshake request for ``path`` (query string included):
        an answer instead of the upgrade, or None to open the websocket (the
        connection limits are :meth:`handshake`'s). ``authorized``: the request carries
        the right token, or none is required; ``upgrade``: it asks for a websocket (a
        plain GET of the websocket path is answered in JSON, as everything else)."""
        path, has_query, _ = path.partition("?")
        if has_query:
            return HttpAnswer(HTTPStatus.BAD_REQUEST, {
                "error": "bad_request",
                "message": f"no endpoint takes a query string; use {wire.PATH} or /healthz"})
        if path == "/healthz":
            return HttpAnswer(HTTPStatus.OK if self.ready else HTTPStatus.SERVICE_UNAVAILABLE,
                              self.health())
        if path != wire.PATH:
            return HttpAnswer(HTTPStatus.NOT_FOUND, {
                "error": "not_found", "message": f"websocket path is {wire.PATH}"})
        if not upgrade:
            return HttpAnswer(HTTPStatus.UPGRADE_REQUIRED, {
                "error": "upgrade_required",
                "message": f"{wire.PATH} is a websocket endpoint: open it with a websocket "
                           "client (health: GET /healthz)"})
        if not authorized:
            return HttpAnswer(HTTPStatus.UNAUTHORIZED, {
                "error": "unauthorized", "message": "missing or wrong token"}, "unauthorized")
        if not self.ready:
            return HttpAnswer(HTTPStatus.SERVICE_UNAVAILABLE, {
                "error": "shutting_down" if self.closing else "starting",
                "message": "not accepting connections"})
        return None

    def health(self) -> dict[str, Any]:
        """The ``/healthz`` body: ``ok``, ``starting`` (and what it waits for) or
        ``stopping``, with the connection and work counts."""
        state = "ok" if self.ready else ("stopping" if self.closing else "starting")
        body: dict[str, Any] = {"status": state, "workers": self._workers,
                                "connections": len(self.connections),
                                "in_flight": self.in_flight,
                                "protocol": wire.PROTOCOL_VERSION}
        if state == "starting":
            body["waiting_for"] = {"store": "store", "workers": "workers"}.get(
                self.stage, "start-up")
        return body

    # --- inside ----------------------------------------------------------------------

    def _send(self, conn: Connection[H], frame: str) -> None:
        self._actions.append(Send(conn, frame))

    def _log(self, event: str, level: int = logging.INFO,
             exc_info: BaseException | None = None, **fields: Any) -> None:
        self._actions.append(Log(event, level, fields, exc_info))

    def _wait(self, run: Run[H]) -> None:
        run.state = RunState.WAITING
        self._queue.push(run.conn, run)
        self._pump()

    def _pump(self) -> None:
        """Hand the runner the next waiting runs, fairly, up to its capacity."""
        room = self._capacity - self._racing
        if room <= 0 or not self._queue:
            return
        batch = []
        while room > 0:
            nxt = self._queue.pop()
            if nxt is None:
                break
            run = nxt[1]
            run.state, run.racing = RunState.RACING, True
            batch.append(run)
            room -= 1
        self._racing += len(batch)
        self._actions.append(StartRaces(tuple(batch)))

    def _race_ended(self, run: Run[H]) -> None:
        """A race the runner held is over (answered or failed): its slot and its
        owner's share are free again. Once per race; nothing for a run not racing."""
        if run.racing:
            run.racing = False
            self._racing -= 1
            self._queue.finished(run.conn)

    def _to_commit(self, run: Run[H], sample: Sample) -> None:
        try:
            frame = wire.encode(result_message(run.id, sample))
            frame.encode("utf-8")  # a frame that cannot be sent is never committed
        except Exception as exc:  # deliberate: a bug answers internal_error
            self._fail(run, exc, "result frame")
            return
        run.sample, run.frame, run.state = sample, frame, RunState.COMMITTING
        linger = self.limits.group_commit_s if len(self._queue) >= max(self._workers, 1) else 0.0
        self._actions.append(Commit(run, linger))

    def _fail(self, run: Run[H], error: BaseException, where: str) -> None:
        self.counters.internal_errors += 1
        self._log("internal_error", logging.ERROR, exc_info=error, where=where,
                  client=run.conn.client, id=run.id)
        self._refuse_run(run, ProtocolError(
            "internal_error", "the server failed while handling this request (logged); "
                              "retry once", run.id))

    def _refuse_run(self, run: Run[H], exc: ProtocolError) -> None:
        if not run.abandoned:
            self._refuse(run.conn, exc)
        self._end(run)

    def _refuse(self, conn: Connection[H], exc: ProtocolError) -> None:
        self.counters.errors += 1
        self._log("request_refused", client=conn.client, id=exc.request_id, code=exc.code)
        self._send(conn, P.error_frame(exc))

    def _end(self, run: Run[H]) -> None:
        """``run``'s story is over (answered, refused or abandoned): nothing more is
        done for it but settling its race's slot when that race ends."""
        if run.state is RunState.WAITING:
            self._queue.remove(run.conn, run)
        run.state = RunState.DONE
        self._release(run)

    def _release(self, run: Run[H]) -> None:
        """``run`` is out of flight (its connection may take another with its id)."""
        if not run.released:
            run.released = True
            self._runs.pop((run.conn, run.id), None)
            self.connections.done(run.conn, run.id)

    def _log_progress(self, now: float) -> None:
        """The ``progress`` line: totals so far and the rate since the previous line."""
        since, results_then = self._progress
        c = self.counters
        self._progress = (now, c.results)
        self._log("progress", results=c.results, cached_results=c.cached_results,
                  errors=c.errors, in_flight=self.in_flight, connections=len(self.connections),
                  results_per_s=round((c.results - results_then) / max(now - since, 1e-9), 1))


def new_sample(run: Run[Any], answer: RaceAnswer, sample_id: str, created_at: float
               ) -> Sample:
    """The log row of ``run`` answered by its race's ``answer`` (``created_at``: seconds
    since the epoch)."""
    req = run.request
    return Sample(id=sample_id, created_at=created_at, cache_key=run.key,
                  fingerprint=run.fingerprint, client=run.conn.client, request_id=req.id,
                  exploration=req.exploration, phase=req.phase, case=run.case,
                  decided=answer.decided, stopped_early=answer.stopped_early,
                  outcome=answer.outcome, duration_ms=answer.duration_ms, cached_from=None,
                  features=answer.feature_blob())


def cached_sample(run: Run[Any], hit: Sample, sample_id: str, created_at: float) -> Sample:
    """The log row of ``run`` answered from the log by ``hit`` (a row whose race ran):
    the same race and outcome, this request's labels, pointing at ``hit``."""
    req = run.request
    return replace(hit, id=sample_id, created_at=created_at, client=run.conn.client,
                   request_id=req.id, exploration=req.exploration, phase=req.phase,
                   cached_from=hit.id, features=None)


def result_message(rid: str, sample: Sample) -> wire.ResultMessage:
    """The ``result`` answering request ``rid`` with ``sample`` (a race that ran, or a
    cached answer when ``sample.cached_from`` is set): the one schema,
    :class:`racebound.sim.wire.ResultMessage`, validated."""
    return wire.ResultMessage(
        id=rid, classifications=wire.Classifications(**sample.outcome.classifications()),
        decided=list(sample.decided),  # type: ignore[arg-type]  # metric names, checked
        stopped_early=sample.stopped_early,
        outcome=sample.outcome, elapsed_ms=round(sample.duration_ms, 4),
        cached=sample.cached_from is not None, sample_id=sample.id,
        cached_from=sample.cached_from, fingerprint=sample.fingerprint,
        rules=sample.case.rules)


__all__ = ["Action", "Commit", "Counters", "HttpAnswer", "Log", "Lookup", "Run", "RunState",
           "Send", "ServiceCore", "StartRaces", "StoreRetry", "cached_sample", "new_sample",
           "result_message"]
