"""The asyncio transport: websocket connections, the worker pool and the store thread.

Glue only: frames go to :mod:`server.protocol` for parsing and validation, races go to
:mod:`server.worker` processes of a :class:`~server.pool.WorkerPool` (driven from the
event loop, no executor threads), rows go to a :class:`~server.store.SampleStore` on one
store thread (SQLite cache look-ups read through a second connection on the loop).
Every bound comes from the frozen :class:`~server.limits.Limits`.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import os
import signal
import sqlite3
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any, AsyncIterator, Callable

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from . import protocol as P
from . import worker
from .errors import ProtocolError, ServerError
from .limits import DEFAULT_LIMITS, Limits
from .logs import log_event
from .pool import WorkerCrashed, WorkerError, WorkerPool
from .store import _NAMES, Sample, SampleStore, SQLiteStore, SQLStore, cache_key, open_store

TOKEN_ENV = "RACEBOUND_TOKEN"
# websockets' own messages (handshake failures...) go through the JSON log; its routine
# "connection open" lines are left out, the server logs its own structured events.
_WEBSOCKETS_LOGGER = logging.getLogger("racebound.server.websockets")
_WEBSOCKETS_LOGGER.setLevel(logging.WARNING)


class AsyncStore:
    """Runs store calls on one dedicated thread, so the event loop never blocks on
    SQLite. Concurrent :meth:`record` calls are group-committed: whatever queued while
    a commit ran goes into the next transaction, and each caller resumes only after its
    row is committed.

    On SQLite, :meth:`lookup` reads through a second, read-only connection on the loop
    itself (WAL readers never wait for the writer; an indexed look-up takes tens of
    microseconds, less than a thread hand-off); should that reader ever be busy, the
    look-up goes to the store thread as on other backends."""

    def __init__(self, store: SampleStore) -> None:
        self.store = store
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="racebound-store")
        self._pending: list[tuple[Sample, asyncio.Future[None]]] = []
        self._flusher: asyncio.Task[None] | None = None
        self._reader = _sqlite_reader(store)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self._thread, fn, *args)

    async def lookup(self, key: str) -> Sample | None:
        if self._reader is not None:
            try:
                return self._reader.lookup(key)
            except sqlite3.Error:
                pass  # busy (e.g. WAL recovery by another process): use the store thread
        return await self.call(self.store.lookup, key)

    async def record(self, sample: Sample) -> None:
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._pending.append((sample, fut))
        if self._flusher is None:
            self._flusher = asyncio.create_task(self._flush())
        await asyncio.shield(fut)  # a cancelled caller does not cancel the commit

    async def _flush(self) -> None:
        try:
            while self._pending:
                batch, self._pending = self._pending, []
                try:
                    await self.call(self.store.record, [s for s, _ in batch])
                except Exception as exc:
                    for _, fut in batch:
                        if not fut.done():
                            fut.set_exception(exc)
                else:
                    for _, fut in batch:
                        if not fut.done():
                            fut.set_result(None)
        finally:
            self._flusher = None

    async def close(self) -> None:
        if self._flusher is not None:
            await self._flusher
        if self._reader is not None:
            reader, self._reader = self._reader, None
            with contextlib.suppress(sqlite3.Error):
                reader.close()
        await self.call(self.store.close)
        self._thread.shutdown(wait=True)


def _sqlite_reader(store: SampleStore) -> SQLStore | None:
    """A read-only second connection to a file-backed SQLite store, or None."""
    if type(store) is not SQLiteStore or str(store.path) in ("", ":memory:"):
        return None
    try:
        conn = sqlite3.connect(store.path, check_same_thread=False, timeout=0.0,
                               isolation_level=None)
        conn.execute("PRAGMA query_only=ON")
        return _Reader(conn, store.url)
    except sqlite3.Error:
        return None


class _Reader(SQLStore):
    """:class:`SQLStore`'s queries on a read-only connection (no schema creation)."""

    def __init__(self, conn: Any, url: str) -> None:
        self._conn, self.url = conn, url
        self._lock = threading.Lock()
        self._select = ", ".join(f"s.{n}" for n in _NAMES if n != "features")

    def record(self, samples: Any) -> None:
        raise sqlite3.OperationalError("read-only connection")


@dataclass(eq=False)
class _Connection:
    ws: ServerConnection
    client: str
    tasks: dict[str, asyncio.Task[None]] = field(default_factory=dict)
    requests: int = 0


class RaceServer:
    """A websocket validation server. Use :func:`running_server` (or ``start`` and
    ``shutdown``); ``serve_until_signal`` is the CLI's loop.

    Args:
        store: an open sample store (the server closes it at shutdown).
        limits: every enforced bound.
        workers: race processes (default: CPU count).
        host, port: where to listen; port 0 picks a free port (see :attr:`port`).
        token: shared secret required at the handshake as ``Authorization: Bearer ...``;
            None = no authentication.
        mp_context: ``"forkserver"`` (default on Linux), ``"spawn"``.
    """

    def __init__(self, store: SampleStore, *, limits: Limits = DEFAULT_LIMITS,
                 workers: int | None = None, host: str = "127.0.0.1", port: int = 8765,
                 token: str | None = None, mp_context: str | None = None,
                 catalog: P.Catalog | None = None) -> None:
        self.limits, self.host, self._requested_port = limits, host, port
        self.workers = workers or os.cpu_count() or 1
        if self.workers < 1:
            raise ServerError("workers must be >= 1")
        self.token = token or None
        self.catalog = catalog or P.Catalog.from_registries()
        self.store = AsyncStore(store)
        self._mp_context = mp_context or ("forkserver" if sys.platform == "linux" else "spawn")
        from sim import DEFAULT_CONFIG, DEFAULT_RULES, __version__

        #: model fingerprint per offered rule set (races are cached under their own)
        self.fingerprints = {name: DEFAULT_CONFIG.fingerprint(name) for name in self.catalog.rules}
        self.fingerprint = self.fingerprints.get(DEFAULT_RULES,
                                                 next(iter(self.fingerprints.values())))
        self.version = __version__
        self._pool: WorkerPool | None = None
        self._server: Server | None = None
        self._connections: set[_Connection] = set()
        self._in_flight = 0
        self._idle = asyncio.Event()
        self._idle.set()
        self._ready = False
        self._closing = False
        self._closed = asyncio.Event()
        self._started = time.monotonic()
        self.counters = {"requests": 0, "results": 0, "cached_results": 0, "errors": 0}
        self._stored_at_start = 0

    # --- lifecycle ----------------------------------------------------------------

    @property
    def port(self) -> int:
        assert self._server is not None, "server not started"
        return int(self._server.sockets[0].getsockname()[1])

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}{P.PATH}"

    @property
    def health_url(self) -> str:
        return self.url.replace("ws://", "http://", 1).rsplit("/", 1)[0] + "/healthz"

    @property
    def ready(self) -> bool:
        return self._ready and not self._closing

    async def start(self) -> None:
        """Start the pool (warmed up), then listen; :attr:`ready` turns True at the end."""
        t0 = time.perf_counter()
        self._stored_at_start = await self.store.call(self.store.store.count)
        self._pool = WorkerPool(self.workers, self._mp_context)
        try:
            await self._pool.start()
            lim = self.limits
            self._server = await serve(
                self._handle, self.host, self._requested_port,
                process_request=self._process_request, max_size=lim.max_frame_bytes,
                ping_interval=lim.ping_interval_s, ping_timeout=lim.ping_timeout_s,
                close_timeout=min(5.0, lim.shutdown_timeout_s), compression=None,
                max_queue=64, logger=_WEBSOCKETS_LOGGER)
        except BaseException:
            await self._pool.close()
            raise
        self._ready = True
        log_event("server_listening", url=self.url, health=self.health_url, workers=self.workers,
                  store=self.store.store.url, auth=self.token is not None,
                  fingerprint=self.fingerprint, startup_s=round(time.perf_counter() - t0, 3))

    async def shutdown(self) -> None:
        """Graceful stop: refuse new connections and runs, let in-flight races finish for
        up to ``limits.shutdown_timeout_s``, cancel the rest, close connections (1001),
        stop the pool and close the store. Idempotent."""
        if self._closing:
            await self._closed.wait()
            return
        self._closing = True
        t0 = time.perf_counter()
        log_event("server_stopping", in_flight=self._in_flight,
                  connections=len(self._connections))
        deadline = t0 + self.limits.shutdown_timeout_s
        # Keep listening while draining: /healthz answers 503 "stopping" and new
        # handshakes are refused with 503, so orchestrators see the state.
        try:
            await asyncio.wait_for(self._idle.wait(), self.limits.shutdown_timeout_s)
        except asyncio.TimeoutError:
            pass
        cancelled = 0
        for conn in list(self._connections):
            for task in conn.tasks.values():
                cancelled += task.cancel()
        if self._server is not None:
            self._server.close(close_connections=True, code=1001, reason="server shutting down")
            try:
                await asyncio.wait_for(asyncio.shield(self._server.wait_closed()),
                                       max(1.0, deadline - time.perf_counter()))
            except asyncio.TimeoutError:
                # A peer that does not read never completes the closing handshake;
                # drop its TCP connection rather than overrun the shutdown bound.
                for conn in list(self._connections):
                    conn.ws.transport.abort()
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._server.wait_closed(), 1.0)
        if self._pool is not None:
            await self._pool.close()  # a worker stuck in a race is killed after 2 s
        await self.store.close()
        log_event("server_stopped", cancelled=cancelled,
                  shutdown_s=round(time.perf_counter() - t0, 3))
        self._closed.set()

    async def serve_until_signal(self) -> None:
        """Run until SIGTERM or SIGINT, then shut down gracefully."""
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        try:
            await stop.wait()
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.remove_signal_handler(sig)
        await self.shutdown()

    # --- HTTP: health, path, token, connection limit --------------------------------

    def _http(self, conn: ServerConnection, status: HTTPStatus, body: dict[str, Any]) -> Response:
        response = conn.respond(status, json.dumps(body) + "\n")
        response.headers["Content-Type"] = "application/json"
        return response

    def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        path = request.path.split("?", 1)[0]
        if path == "/healthz":
            status = HTTPStatus.OK if self.ready else HTTPStatus.SERVICE_UNAVAILABLE
            return self._http(conn, status, {
                "status": "ok" if self.ready else ("stopping" if self._closing else "starting"),
                "workers": self.workers, "connections": len(self._connections),
                "in_flight": self._in_flight, "protocol": P.PROTOCOL_VERSION})
        if path != P.PATH:
            return self._http(conn, HTTPStatus.NOT_FOUND,
                              {"error": "not_found", "message": f"websocket path is {P.PATH}"})
        if self.token is not None and not _token_ok(request.headers, self.token):
            log_event("connection_rejected", level=logging.WARNING, reason="unauthorized",
                      client=_peer(conn))
            return self._http(conn, HTTPStatus.UNAUTHORIZED,
                              {"error": "unauthorized", "message": "missing or wrong token"})
        if self._closing or not self._ready:
            return self._http(conn, HTTPStatus.SERVICE_UNAVAILABLE,
                              {"error": "shutting_down" if self._closing else "starting",
                               "message": "not accepting connections"})
        if len(self._connections) >= self.limits.max_connections:
            log_event("connection_rejected", level=logging.WARNING, reason="max_connections",
                      client=_peer(conn))
            return self._http(conn, HTTPStatus.SERVICE_UNAVAILABLE,
                              {"error": "busy", "message": "too many connections"})
        return None

    # --- websocket ---------------------------------------------------------------

    async def _handle(self, ws: ServerConnection) -> None:
        conn = _Connection(ws, _peer(ws))
        self._connections.add(conn)
        log_event("connection_open", client=conn.client, connections=len(self._connections))
        reason = "closed by client"
        try:
            while True:
                try:
                    frame = await asyncio.wait_for(ws.recv(), self.limits.idle_timeout_s)
                except asyncio.TimeoutError:
                    if conn.tasks:
                        continue
                    reason = "idle"
                    await ws.close(1000, "idle")
                    break
                await self._dispatch(conn, frame)
        except ConnectionClosed as exc:
            if exc.rcvd is None and exc.sent is not None:
                reason = f"closed by server ({exc.sent.code})"
        finally:
            self._connections.discard(conn)
            pending = list(conn.tasks.values())
            for task in pending:
                task.cancel()
            if pending:
                await asyncio.gather(*pending, return_exceptions=True)
            log_event("connection_close", client=conn.client, reason=reason,
                      requests=conn.requests, discarded=len(pending),
                      connections=len(self._connections))

    async def _send(self, conn: _Connection, text: str) -> None:
        with contextlib.suppress(ConnectionClosed):
            await conn.ws.send(text)

    async def _refuse(self, conn: _Connection, exc: ProtocolError) -> None:
        self.counters["errors"] += 1
        log_event("request_refused", client=conn.client, id=exc.request_id, code=exc.code)
        await self._send(conn, P.error_frame(exc))

    async def _dispatch(self, conn: _Connection, frame: str | bytes) -> None:
        conn.requests += 1
        self.counters["requests"] += 1
        try:
            msg = P.parse_message(frame, self.limits)
            if isinstance(msg, P.RunRequest):
                self._admit(conn, msg)
            elif isinstance(msg, P.DescribeRequest):
                await self._send(conn, P.encode(self.describe(msg.id)))
            elif isinstance(msg, P.StatsRequest):
                await self._send(conn, P.encode(self.stats(msg.id)))
            else:
                await self._send(conn, P.encode(P.Pong(id=msg.id)))
        except ProtocolError as exc:
            await self._refuse(conn, exc)

    def _admit(self, conn: _Connection, req: P.RunRequest) -> None:
        """Validate and start a run, or raise the ProtocolError that refuses it."""
        if self._closing:
            raise ProtocolError("shutting_down", "the server is shutting down", req.id)
        spec = P.check_run(req, self.catalog, self.limits)
        if req.id in conn.tasks:
            raise ProtocolError("duplicate_id", f"request {req.id!r} is still in flight", req.id)
        lim = self.limits
        if len(conn.tasks) >= lim.max_in_flight_per_connection:
            raise ProtocolError("busy", f"{len(conn.tasks)} requests in flight on this "
                                        f"connection (limit {lim.max_in_flight_per_connection})",
                                req.id)
        if self._in_flight >= lim.max_in_flight_total:
            raise ProtocolError("busy", f"server has {self._in_flight} requests in flight "
                                        f"(limit {lim.max_in_flight_total})", req.id)
        self._in_flight += 1
        self._idle.clear()
        task = asyncio.create_task(self._run(conn, req, spec))
        conn.tasks[req.id] = task

        def done(_: asyncio.Task[None]) -> None:
            conn.tasks.pop(req.id, None)
            self._in_flight -= 1
            if self._in_flight == 0:
                self._idle.set()

        task.add_done_callback(done)

    async def _race(self, spec: P.RaceSpec, rid: str) -> dict[str, Any]:
        assert self._pool is not None
        limit = self.limits.race_timeout_s
        try:
            # The worker enforces the limit itself; the pool kills a worker silent for
            # longer (backstop) and replaces a worker that dies.
            return await self._pool.submit(spec.to_dict(), limit)
        except worker.RaceRejected as exc:
            raise ProtocolError("race_failed", str(exc), rid) from None
        except worker.RaceTimeout:
            raise ProtocolError("timeout", f"the race exceeded {limit:g} s", rid) from None
        except WorkerCrashed:
            log_event("worker_crashed", level=logging.ERROR, id=rid)
            raise ProtocolError("race_failed", "a race worker crashed; retry", rid) from None
        except WorkerError as exc:
            raise RuntimeError(f"race raised in the worker:\n{exc}") from None

    async def _run(self, conn: _Connection, req: P.RunRequest, spec: P.RaceSpec) -> None:
        t0 = time.perf_counter()
        fingerprint = self.fingerprints[spec.rules]
        key = cache_key(fingerprint, spec.scenario, spec.planner, spec.solver,
                        spec.cost_structure, spec.weights, spec.metrics, spec.features,
                        spec.rules)
        try:
            hit = None if req.no_cache else await self.store.lookup(key)
            if hit is not None:
                sample = _cached_sample(hit, conn.client, req)
                origin = hit.id
            else:
                out = await self._race(spec, req.id)
                sample = _new_sample(key, fingerprint, conn.client, req, spec, out)
                origin = None
            # Commit first: a result the client receives is always in the log.
            await self.store.record(sample)
        except ProtocolError as exc:
            await self._refuse(conn, exc)
            return
        except asyncio.CancelledError:
            raise
        except Exception:
            log_event("race_failed", level=logging.ERROR, exc_info=True, client=conn.client,
                      id=req.id)
            await self._refuse(conn, ProtocolError("race_failed", "internal error", req.id))
            return
        self.counters["results"] += 1
        self.counters["cached_results"] += origin is not None
        await self._send(conn, _result_frame(req.id, sample, origin is not None))
        log_event("sample", id=sample.id, client=conn.client, request_id=req.id,
                  exploration=req.exploration, phase=req.phase, scenario=spec.scenario,
                  planner=spec.planner, solver=spec.solver, cost_structure=spec.cost_structure,
                  rules=spec.rules,
                  weights=list(spec.weights), metrics=list(spec.metrics),
                  classifications={"pass": sample.cls_pass, "bounds": sample.cls_bounds,
                                   "collision": sample.cls_collision},
                  cached_from=origin, race_ms=round(sample.duration_ms, 3),
                  total_ms=round((time.perf_counter() - t0) * 1e3, 3))

    # --- replies -------------------------------------------------------------------

    def describe(self, rid: str | None = None) -> P.DescribeReply:
        lim = self.limits
        planners = {}
        for name, solvers in self.catalog.solvers.items():
            real = [s for s in solvers if s != "none"]
            planners[name] = P.PlannerInfo(solvers=real, default_solver=real[0] if real else None)
        structures = {name: P.CostStructureInfo(objectives=list(obj), g=len(obj),
                                                description=desc)
                      for name, (obj, desc) in self.catalog.cost_structures.items()}
        default_cs = self.catalog.default_cost_structure
        g = len(self.catalog.cost_structures[default_cs][0])
        return P.DescribeReply(
            id=rid, protocol=P.PROTOCOL_VERSION, server_version=self.version,
            fingerprint=self.fingerprint, fingerprints=dict(self.fingerprints),
            rules=dict(self.catalog.rules), scenarios=dict(self.catalog.scenarios),
            planners=planners, cost_structures=structures, metrics=["pass", "bounds",
                                                                    "collision"],
            weight_bounds=(lim.weight_min, lim.weight_max),
            defaults={"scenario": ("inside_edge" if "inside_edge" in self.catalog.scenarios
                                    else next(iter(self.catalog.scenarios))),
                      "planner": "scalar",
                      "cost_structure": default_cs, "weights": [1.0] + [0.25] * (g - 1),
                      "metrics": [], "features": False,
                      "rules": next(iter(self.catalog.rules))},
            limits=lim.to_dict(), error_codes=P.ERROR_CODES)

    def stats(self, rid: str | None = None) -> P.StatsReply:
        return P.StatsReply(id=rid, uptime_s=round(time.monotonic() - self._started, 3),
                            connections=len(self._connections), in_flight=self._in_flight,
                            workers=self.workers, requests=self.counters["requests"],
                            results=self.counters["results"],
                            cached_results=self.counters["cached_results"],
                            errors=self.counters["errors"],
                            samples_stored=self._stored_at_start + self.counters["results"])


def _peer(conn: ServerConnection) -> str:
    try:
        host, port = conn.remote_address[:2]
        return f"{host}:{port}"
    except Exception:
        return "unknown"


def _token_ok(headers: Headers, token: str) -> bool:
    value = headers.get("Authorization", "")
    scheme, _, given = value.partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(),
                                                              token.encode())


def _new_sample(key: str, fingerprint: str, client: str, req: P.RunRequest, spec: P.RaceSpec,
                out: dict[str, Any]) -> Sample:
    cls, o = out["classifications"], out["outcome"]
    return Sample(
        id=Sample.new_id(), created_at=time.time(), cache_key=key, fingerprint=fingerprint,
        client=client, request_id=req.id, exploration=req.exploration, phase=req.phase,
        scenario=spec.scenario, planner=spec.planner, solver=spec.solver,
        cost_structure=spec.cost_structure, weights=spec.weights, metrics=spec.metrics,
        features_requested=spec.features, cls_pass=cls["pass"], cls_bounds=cls["bounds"],
        cls_collision=cls["collision"], decided=tuple(out["decided"]),
        stopped_early=out["stopped_early"], passed=o["passed"], out_of_bounds=o["out_of_bounds"],
        collision=o["collision"], min_distance=o["min_distance"],
        lead_fraction=o["lead_fraction"], realised_costs=tuple(o["realised_costs"]),
        adjustments=o["adjustments"], duration_ms=out["duration_ms"], cached_from=None,
        features=out["features"], rules=spec.rules)


def _cached_sample(hit: Sample, client: str, req: P.RunRequest) -> Sample:
    from dataclasses import replace

    return replace(hit, id=Sample.new_id(), created_at=time.time(), client=client,
                   request_id=req.id, exploration=req.exploration, phase=req.phase,
                   cached_from=hit.id, features=None)


def _result_frame(rid: str, s: Sample, cached: bool) -> str:
    # Built without re-validating: every value comes from the worker or the store and
    # has the declared type; tests check these frames against ResultMessage.
    return json.dumps({
        "type": "result", "id": rid,
        "classifications": {"pass": s.cls_pass, "bounds": s.cls_bounds,
                            "collision": s.cls_collision},
        "decided": list(s.decided), "stopped_early": s.stopped_early,
        "outcome": {"passed": s.passed, "out_of_bounds": s.out_of_bounds,
                    "collision": s.collision, "min_distance": s.min_distance,
                    "lead_fraction": s.lead_fraction,
                    "realised_costs": list(s.realised_costs), "adjustments": s.adjustments},
        "elapsed_ms": round(s.duration_ms, 4), "cached": cached,
        "sample_id": s.id, "cached_from": s.cached_from, "fingerprint": s.fingerprint,
        "rules": s.rules,
    }, separators=(",", ":"))


@contextlib.asynccontextmanager
async def running_server(store: SampleStore | str | os.PathLike[str] | None = None, *,
                         limits: Limits = DEFAULT_LIMITS, workers: int | None = None,
                         host: str = "127.0.0.1", port: int = 0, token: str | None = None,
                         mp_context: str | None = None) -> AsyncIterator[RaceServer]:
    """Start a real server (pool warmed up, listening on ``host:port``; port 0 = a free
    port) for the duration of the block, then shut it down gracefully::

        async with running_server("samples.sqlite", workers=2) as srv:
            ...connect to srv.url...

    ``store`` may be an open :class:`SampleStore` or a path/URL for :func:`open_store`;
    either way it is closed at the end.
    """
    opened = store if isinstance(store, SampleStore) else open_store(store)
    srv = RaceServer(opened, limits=limits, workers=workers, host=host, port=port, token=token,
                     mp_context=mp_context)
    try:
        await srv.start()
    except BaseException:
        opened.close()
        raise
    try:
        yield srv
    finally:
        await srv.shutdown()


__all__ = ["AsyncStore", "RaceServer", "TOKEN_ENV", "running_server"]
