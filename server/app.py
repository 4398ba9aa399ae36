"""The asyncio transport: websocket connections, the worker pool and the store thread.

Glue only: frames go to :mod:`server.protocol` for parsing and validation; who may
connect and which runs are admitted is decided by :class:`~server.connections.Connections`
(sans I/O); races go to :mod:`server.worker` processes of a
:class:`~server.pool.WorkerPool` (driven from the event loop, no executor threads); rows
go to the sample store through :class:`~server.async_store.AsyncStore`. Every bound
comes from the frozen :class:`~server.limits.Limits`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import sys
import time
from http import HTTPStatus
from typing import Any, AsyncIterator, Callable, Sequence

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from sim import wire

from . import protocol as P
from .access import is_loopback, reachability, token_ok
from .async_store import AsyncStore
from .connections import Connection, Connections
from .errors import (ProtocolError, RaceRejected, RaceTimeout, ServerError, StoreUnavailable,
                     WorkerCrashed, WorkerError)
from .limits import DEFAULT_LIMITS, Limits
from .local import ADDRESS as LOCAL_ADDRESS
from .local import LocalEnd
from .local import pair as local_pair
from .logs import ConciseRateLimit, RateLimit, log_event, log_task_failure, logger
from .pool import WorkerPool
from .store import Sample, SampleStore
from .store_url import open_store
from .worker import load_extensions

# websockets' own messages (handshake failures...) go through the JSON log; its routine
# "connection open" lines are left out, the server logs its own structured events.
_WEBSOCKETS_LOGGER = logging.getLogger("racebound.server.websockets")
_WEBSOCKETS_LOGGER.setLevel(logging.WARNING)


StoreOpener = Callable[[], SampleStore]
#: A connection's transport object: a websocket, or an in-process end (server.local).
Handle = ServerConnection | LocalEnd


class RaceServer:
    """A websocket validation server. Use :func:`running_server` (or ``start`` and
    ``shutdown``); ``serve_until_signal`` is the CLI's loop.

    Args:
        store: an open sample store, or a function opening one; the server closes it at
            shutdown. A function that raises :class:`~server.errors.StoreUnavailable`
            is retried with backoff for up to ``limits.store_wait_s`` while the server
            already listens (``/healthz`` answers 503 ``starting`` meanwhile).
        limits: every enforced bound.
        workers: race processes (default: CPU count).
        host, port: where to listen; port 0 picks a free port (see :attr:`port`).
        token: shared secret required at the handshake as ``Authorization: Bearer ...``;
            None = no authentication.
        mp_context: ``"forkserver"`` (default on Linux), ``"spawn"``.
        extensions: importable modules that register scenarios, planners or cost
            structures; imported here before the catalogue is built and in every worker
            (see :func:`server.worker.load_extensions`).
    """

    def __init__(self, store: SampleStore | StoreOpener, *, limits: Limits = DEFAULT_LIMITS,
                 workers: int | None = None, host: str = "127.0.0.1", port: int = 8765,
                 token: str | None = None, mp_context: str | None = None,
                 catalog: P.Catalog | None = None, extensions: Sequence[str] = ()) -> None:
        self.limits, self.host, self._requested_port = limits, host, port
        self.workers = workers or os.cpu_count() or 1
        if self.workers < 1:
            raise ServerError("workers must be >= 1")
        self.token = token or None
        self.extensions = tuple(extensions)
        load_extensions(self.extensions)
        self.catalog = catalog or P.Catalog.from_registries()
        if isinstance(store, SampleStore):
            self._store: AsyncStore | None = AsyncStore(store)
            self._opener: StoreOpener | None = None
        else:
            self._store, self._opener = None, store
        self._mp_context = mp_context or ("forkserver" if sys.platform == "linux" else "spawn")
        from sim import DEFAULT_CONFIG, DEFAULT_RULES, __version__
        from sim.kernels import in_use as kernels_in_use

        #: model fingerprint per offered rule set (races are cached under their own)
        self.fingerprints = {name: DEFAULT_CONFIG.fingerprint(name) for name in self.catalog.rules}
        self.fingerprint = self.fingerprints.get(DEFAULT_RULES,
                                                 next(iter(self.fingerprints.values())))
        self.version = __version__
        #: the kernels the races run on (the workers inherit the choice: same install and
        #: environment), reported by describe and the server_listening line
        self.kernels = kernels_in_use()
        self._pool: WorkerPool | None = None
        self._server: Server | None = None
        #: every connection and its runs in flight (the admission policy, no I/O)
        self.connections: Connections[Handle] = Connections(limits)
        self._tasks: dict[tuple[Connection[Handle], str], asyncio.Task[None]] = {}
        self._idle = asyncio.Event()
        self._idle.set()
        self._stage = "created"
        self._closed = asyncio.Event()
        self._started = time.monotonic()
        self.counters = {"requests": 0, "results": 0, "cached_results": 0, "errors": 0,
                         "internal_errors": 0}
        self._stored_at_start = 0
        self._progress = (time.monotonic(), 0)  # when the last progress line was, results then
        self._background: set[asyncio.Task[Any]] = set()
        self._log_filter = ConciseRateLimit(limits.log_lines_per_s)
        self._limited_log = RateLimit(limits.log_lines_per_s)
        self._previous_handler: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None

    # --- lifecycle ----------------------------------------------------------------

    @property
    def store(self) -> AsyncStore:
        assert self._store is not None, "the store is not open yet"
        return self._store

    @property
    def port(self) -> int:
        assert self._server is not None, "server not started"
        return int(self._server.sockets[0].getsockname()[1])

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}{wire.PATH}"

    @property
    def health_url(self) -> str:
        return self.url.replace("ws://", "http://", 1).rsplit("/", 1)[0] + "/healthz"

    @property
    def stage(self) -> str:
        """Where start-up is: created, listening, store, workers, ready."""
        return self._stage

    @property
    def worker_pids(self) -> list[int]:
        """The pids of the race worker processes (none before the pool started)."""
        return [] if self._pool is None else self._pool.pids

    @property
    def ready(self) -> bool:
        return self._stage == "ready" and not self.connections.closing

    async def start(self) -> None:
        """Listen first (``/healthz`` answers 503 ``starting``, handshakes 503), then
        reach the store (waiting for it if need be), start the pool and warm it up;
        :attr:`ready` turns True at the end and ``server_listening`` is logged."""
        t0 = time.perf_counter()
        self._loop = loop = asyncio.get_running_loop()
        self._previous_handler = loop.get_exception_handler()
        loop.set_exception_handler(self._loop_exception)
        _WEBSOCKETS_LOGGER.addFilter(self._log_filter)
        lim = self.limits
        try:
            self._server = await serve(
                self._handle, self.host, self._requested_port,
                process_request=self._process_request, max_size=lim.max_frame_bytes,
                ping_interval=lim.ping_interval_s, ping_timeout=lim.ping_timeout_s,
                open_timeout=lim.handshake_timeout_s, close_timeout=lim.close_timeout_s,
                compression=None, max_queue=lim.max_queue_frames, logger=_WEBSOCKETS_LOGGER)
            self._stage = "listening"
            log_event("server_starting", url=self.url, health=self.health_url,
                      reachable_by=reachability(self.host, self.port),
                      auth="token" if self.token is not None else "none")
            if self.token is None and not is_loopback(self.host):
                log_event("server_exposed", level=logging.WARNING,
                          message=f"no token: {reachability(self.host, self.port)} can run "
                                  "races and write the sample log (--insecure)")
            self._stage = "store"
            await self._open_store()
            self._stored_at_start = await self.store.call(self.store.store.count)
            self._stage = "workers"
            self._pool = WorkerPool(self.workers, self._mp_context,
                                    ready_timeout_s=lim.pool_start_timeout_s,
                                    backstop_s=lim.worker_backstop_s,
                                    exit_grace_s=lim.worker_exit_grace_s,
                                    extensions=self.extensions)
            await self._pool.start()
        except BaseException:
            await self._abort_start()
            raise
        self._stage = "ready"
        log_event("server_listening", url=self.url, health=self.health_url, workers=self.workers,
                  store=self.store.store.url, auth=self.token is not None,
                  fingerprint=self.fingerprint, kernels=self.kernels,
                  startup_s=round(time.perf_counter() - t0, 3))

    async def _open_store(self) -> None:
        """Open the store through the opener, retrying an unreachable one with
        exponential backoff (0.25 s doubling, at most 5 s apart) for up to
        ``limits.store_wait_s``; any other store error is final at once."""
        if self._store is not None:
            return
        assert self._opener is not None
        loop = asyncio.get_running_loop()
        deadline = time.monotonic() + self.limits.store_wait_s
        delay, attempt = 0.25, 0
        while True:
            attempt += 1
            try:
                opened = await loop.run_in_executor(None, self._opener)
            except StoreUnavailable as exc:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise StoreUnavailable(
                        f"{exc} (still unreachable after {self.limits.store_wait_s:g} s, "
                        f"{attempt} attempts; limit store_wait_s)") from None
                pause = min(delay, remaining)
                log_event("store_waiting", level=logging.WARNING, attempt=attempt,
                          retry_in_s=round(pause, 3), error=str(exc))
                await asyncio.sleep(pause)
                delay = min(delay * 2, 5.0)
                continue
            self._store = AsyncStore(opened)
            if attempt > 1:
                log_event("store_reached", attempts=attempt, store=opened.url)
            return

    async def _abort_start(self) -> None:
        self.connections.closing = True
        # Deliberate catch-alls: clean up what did start; the start-up error is re-raised.
        if self._server is not None:
            self._server.close(close_connections=True)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), self.limits.close_timeout_s)
        if self._pool is not None:
            with contextlib.suppress(Exception):
                await self._pool.close()
        if self._store is not None:
            with contextlib.suppress(Exception):
                await self._store.close()
        self._restore_loop()
        self._closed.set()

    def _restore_loop(self) -> None:
        _WEBSOCKETS_LOGGER.removeFilter(self._log_filter)
        if self._loop is not None:
            self._loop.set_exception_handler(self._previous_handler)
            self._loop = None

    def _loop_exception(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """Whatever asyncio would print (an exception nobody retrieved...) goes to the
        JSON log with its traceback instead."""
        exc = context.get("exception")
        log_event("loop_error", level=logging.ERROR, message=str(context.get("message")),
                  exc_info=(type(exc), exc, exc.__traceback__) if exc is not None else False)

    def _spawn(self, coro: Any, name: str) -> asyncio.Task[Any]:
        """A background task whose failure is logged with its traceback, never dropped."""
        task = asyncio.create_task(coro, name=name)
        self._background.add(task)
        task.add_done_callback(self._background.discard)
        task.add_done_callback(log_task_failure)
        return task

    async def shutdown(self) -> None:
        """Graceful stop: refuse new connections and runs, let in-flight races finish for
        up to ``limits.shutdown_timeout_s``, cancel the rest, close connections (1001),
        stop the pool and close the store. Idempotent."""
        if self.connections.closing:
            await self._closed.wait()
            return
        self.connections.closing = True
        t0 = time.perf_counter()
        log_event("server_stopping", in_flight=self.connections.in_flight,
                  connections=len(self.connections))
        deadline = t0 + self.limits.shutdown_timeout_s
        # Keep listening while draining: /healthz answers 503 "stopping" and new
        # handshakes are refused with 503, so orchestrators see the state.
        try:
            await asyncio.wait_for(self._idle.wait(), self.limits.shutdown_timeout_s)
        except asyncio.TimeoutError:
            pass
        cancelled = sum(task.cancel() for task in list(self._tasks.values()))
        for conn in list(self.connections.open):  # the websocket server closes its own
            if isinstance(conn.handle, LocalEnd):
                await conn.handle.close(1001, "server shutting down")
        if self._server is not None:
            self._server.close(close_connections=True, code=1001, reason="server shutting down")
            try:
                await asyncio.wait_for(asyncio.shield(self._server.wait_closed()),
                                       max(1.0, deadline - time.perf_counter()))
            except asyncio.TimeoutError:
                # A peer that does not read never completes the closing handshake;
                # drop its TCP connection rather than overrun the shutdown bound.
                for conn in list(self.connections.open):
                    if isinstance(conn.handle, ServerConnection):
                        conn.handle.transport.abort()
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._server.wait_closed(), 1.0)
        if self._pool is not None:
            await self._pool.close()  # a worker stuck in a race is killed after the grace
        for task in list(self._background):
            task.cancel()
        if self._background:
            await asyncio.gather(*self._background, return_exceptions=True)
        if self._store is not None:
            await self._store.close()
        log_event("server_stopped", cancelled=cancelled,
                  shutdown_s=round(time.perf_counter() - t0, 3),
                  results=self.counters["results"],
                  cached_results=self.counters["cached_results"],
                  errors=self.counters["errors"])
        self._restore_loop()
        self._closed.set()

    async def serve_until_signal(self, *, start: bool = False) -> None:
        """Run until SIGTERM or SIGINT, then shut down gracefully. With ``start``, start
        first; a signal during start-up (e.g. while waiting for the store) stops it
        cleanly."""
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        try:
            if start:
                starting = asyncio.create_task(self.start())
                stopping = asyncio.create_task(stop.wait())
                await asyncio.wait({starting, stopping}, return_when=asyncio.FIRST_COMPLETED)
                stopping.cancel()
                if not starting.done():
                    starting.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await starting
                    log_event("server_stopped", during="start-up")
                    return
                starting.result()
            await stop.wait()
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.remove_signal_handler(sig)
        await self.shutdown()

    # --- HTTP: health, path, token, connection limits -------------------------------

    def _http(self, conn: ServerConnection, status: HTTPStatus, body: dict[str, Any]) -> Response:
        response = conn.respond(status, json.dumps(body) + "\n")
        del response.headers["Content-Type"]  # respond() set text/plain
        response.headers["Content-Type"] = "application/json"
        return response

    def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        try:
            return self._route(conn, request)
        except Exception:  # deliberate: an unexpected failure is a logged 500, not a crash
            self.counters["internal_errors"] += 1
            log_event("internal_error", level=logging.ERROR, exc_info=True, where="handshake",
                      client=_peer(conn))
            return self._http(conn, HTTPStatus.INTERNAL_SERVER_ERROR,
                              {"error": "internal_error",
                               "message": "the server failed handling the handshake"})

    def _route(self, conn: ServerConnection, request: Request) -> Response | None:
        path, has_query, _ = request.path.partition("?")
        if has_query:
            return self._http(conn, HTTPStatus.BAD_REQUEST,
                              {"error": "bad_request",
                               "message": "no endpoint takes a query string; use "
                                          f"{wire.PATH} or /healthz"})
        if path == "/healthz":
            status = HTTPStatus.OK if self.ready else HTTPStatus.SERVICE_UNAVAILABLE
            state = "ok" if self.ready else ("stopping" if self.connections.closing else "starting")
            body = {"status": state, "workers": self.workers,
                    "connections": len(self.connections),
                    "in_flight": self.connections.in_flight,
                    "protocol": wire.PROTOCOL_VERSION}
            if state == "starting":
                body["waiting_for"] = {"store": "store", "workers": "workers"}.get(
                    self._stage, "start-up")
            return self._http(conn, status, body)
        if path != wire.PATH:
            return self._http(conn, HTTPStatus.NOT_FOUND,
                              {"error": "not_found", "message": f"websocket path is {wire.PATH}"})
        if "websocket" not in request.headers.get("Upgrade", "").lower():
            # A plain GET (a browser, curl): JSON like every other answer, not the
            # websockets library's text/plain 426.
            return self._http(conn, HTTPStatus.UPGRADE_REQUIRED,
                              {"error": "upgrade_required",
                               "message": f"{wire.PATH} is a websocket endpoint: open it with "
                                          "a websocket client (health: GET /healthz)"})
        if self.token is not None and not token_ok(request.headers, self.token):
            self._limited_log.log("connection_rejected", level=logging.WARNING,
                                  reason="unauthorized", client=_peer(conn))
            return self._http(conn, HTTPStatus.UNAUTHORIZED,
                              {"error": "unauthorized", "message": "missing or wrong token"})
        if not self.ready:
            state = "shutting_down" if self.connections.closing else "starting"
            return self._http(conn, HTTPStatus.SERVICE_UNAVAILABLE,
                              {"error": state, "message": "not accepting connections"})
        refusal = self._admit_connection(conn, _host(conn), _peer(conn))
        if refusal is not None:
            return self._http(conn, HTTPStatus.SERVICE_UNAVAILABLE,
                              {"error": "busy", "message": refusal})
        return None

    def _admit_connection(self, handle: Any, address: str, client: str) -> str | None:
        """May a new connection open? None if so (an idle one may be closed to make
        room), else why not (logged)."""
        now = time.monotonic()
        decision = self.connections.handshake(handle, address, now)
        if not decision.accept:
            self._limited_log.log("connection_rejected", level=logging.WARNING,
                                  reason=decision.reason, client=client)
            return decision.message
        victim = decision.evict
        if victim is not None:
            self._limited_log.log("connection_evicted", client=victim.client,
                                  reason=decision.reason,
                                  idle_s=round(now - victim.last_active, 3))
            self._spawn(victim.handle.close(1000, "idle; closed to make room for a new client"),
                        "evict")
        return None

    def connect_local(self) -> LocalEnd:
        """A connection from this process without a socket (:mod:`server.local`): the
        client's end. Its frames are handled as a websocket's, under the same admission
        and limits; no token is asked (the caller is this process). ServerError if the
        server is not ready or has no room."""
        if not self.ready:
            state = "shutting down" if self.connections.closing else "starting"
            raise ServerError(f"the server is {state}: not accepting connections")
        client, end = local_pair()
        refusal = self._admit_connection(end, LOCAL_ADDRESS, _peer(end))
        if refusal is not None:
            raise ServerError(refusal)
        self._spawn(self._handle(end), "local connection")
        return client

    # --- websocket ---------------------------------------------------------------

    async def _handle(self, ws: Handle) -> None:
        conns = self.connections
        conn = conns.opened(ws, _peer(ws), _host(ws), time.monotonic())
        log_event("connection_open", client=conn.client, connections=len(conns))
        reason = "closed by client"
        closed_idle: list[bool] = []
        idle = self._spawn(self._close_when_idle(conn, closed_idle), "idle watch")
        try:
            while True:
                frame = await ws.recv()
                conns.received(conn, time.monotonic())
                await self._dispatch(conn, frame)
        except ConnectionClosed as exc:
            if closed_idle:
                reason = "idle"
            elif exc.rcvd is None and exc.sent is not None:
                reason = f"closed by server ({exc.sent.code})"
            elif conn.evicted:
                reason = "evicted"
        except Exception:  # deliberate: an unexpected failure closes this connection only
            reason = "internal error"
            self.counters["internal_errors"] += 1
            log_event("internal_error", level=logging.ERROR, exc_info=True, where="connection",
                      client=conn.client)
            with contextlib.suppress(Exception):  # best effort: it may be broken already
                await ws.close(1011, "internal error")
        finally:
            idle.cancel()
            pending = [self._tasks[conn, rid] for rid in conns.closed(conn)]
            for task in pending:
                task.cancel()
            if pending:
                await asyncio.gather(*pending, return_exceptions=True)
            log_event("connection_close", client=conn.client, reason=reason,
                      requests=conn.requests, discarded=len(pending),
                      connections=len(conns))

    async def _close_when_idle(self, conn: Connection[Handle], closed: list[bool]) -> None:
        """Close ``conn`` (1000, "idle") once it stays silent for ``idle_timeout_s`` with
        nothing in flight (``closed`` gets True first): one timer per connection, not
        one per frame."""
        conns = self.connections
        while (wait := conns.idle_wait(conn, time.monotonic())) > 0 or not conns.idle_expired(
                conn, time.monotonic()):
            await asyncio.sleep(max(wait, 0.0))
        closed.append(True)
        await conn.handle.close(1000, "idle")

    async def _send(self, conn: Connection[Handle], text: str) -> None:
        """Send one frame; a connection already closed is not an error (the client left).
        Anything else (e.g. text that cannot be encoded) raises."""
        with contextlib.suppress(ConnectionClosed):
            await conn.handle.send(text)
            self.connections.sent(conn, time.monotonic())

    async def _refuse(self, conn: Connection[Handle], exc: ProtocolError) -> None:
        """Answer ``exc`` as an error frame. Never raises: if even that frame cannot be
        sent, the failure is logged and the connection closed (1011), so the client
        sees its requests end rather than wait forever."""
        self.counters["errors"] += 1
        log_event("request_refused", client=conn.client, id=exc.request_id, code=exc.code)
        try:
            await self._send(conn, P.error_frame(exc))
        except Exception:  # deliberate: never raises (see above)
            self.counters["internal_errors"] += 1
            log_event("internal_error", level=logging.ERROR, exc_info=True,
                      where="error reply", client=conn.client, id=exc.request_id)
            with contextlib.suppress(Exception):  # best effort: it may be broken already
                await conn.handle.close(1011, "the server could not send a reply")

    async def _internal_error(self, conn: Connection[Handle], rid: str | None,
                              where: str) -> None:
        """Log the exception being handled with its traceback, answer ``internal_error``."""
        self.counters["internal_errors"] += 1
        log_event("internal_error", level=logging.ERROR, exc_info=True, where=where,
                  client=conn.client, id=rid)
        await self._refuse(conn, ProtocolError(
            "internal_error", "the server failed while handling this request (logged); "
                              "retry once", rid))

    async def _dispatch(self, conn: Connection[Handle], frame: str | bytes) -> None:
        self.counters["requests"] += 1
        rid: str | None = None
        try:
            msg = P.parse_message(frame, self.limits)
            rid = msg.id
            if isinstance(msg, wire.RunRequest):
                self._admit(conn, msg)
            elif isinstance(msg, wire.DescribeRequest):
                await self._send(conn, wire.encode(self.describe(msg.id)))
            elif isinstance(msg, wire.StatsRequest):
                await self._send(conn, wire.encode(self.stats(msg.id)))
            else:
                await self._send(conn, wire.encode(wire.Pong(id=msg.id)))
        except ProtocolError as exc:
            await self._refuse(conn, exc)
        except Exception:  # deliberate: an unexpected failure is answered internal_error
            await self._internal_error(conn, rid, "dispatch")

    def _admit(self, conn: Connection[Handle], req: wire.RunRequest) -> None:
        """Validate and start a run, or raise the ProtocolError that refuses it."""
        spec = self.connections.admit(conn, req.id,
                                      lambda: P.check_run(req, self.catalog, self.limits))
        self._idle.clear()
        task = asyncio.create_task(self._run(conn, req, spec), name=f"run {req.id}")
        self._tasks[conn, req.id] = task

        def done(t: asyncio.Task[None]) -> None:
            del self._tasks[conn, req.id]
            if self.connections.done(conn, req.id):
                self._idle.set()
            log_task_failure(t)

        task.add_done_callback(done)

    async def _race(self, spec: P.RaceSpec, rid: str, owner: Any) -> dict[str, Any]:
        assert self._pool is not None
        limit = self.limits.race_timeout_s
        try:
            # The worker enforces the limit itself; the pool kills a worker silent for
            # longer (backstop) and replaces a worker that dies.
            return await self._pool.submit(spec.to_dict(), limit, owner)
        except RaceRejected as exc:
            raise ProtocolError("race_failed", str(exc), rid) from None
        except RaceTimeout:
            raise ProtocolError("timeout", f"the race exceeded {limit:g} s", rid) from None
        except WorkerCrashed:
            log_event("worker_crashed", level=logging.ERROR, id=rid)
            raise ProtocolError("race_failed", "a race worker crashed; retry", rid) from None
        except WorkerError as exc:
            self.counters["internal_errors"] += 1
            log_event("internal_error", level=logging.ERROR, where="worker", id=rid,
                      exc=str(exc))
            raise ProtocolError("internal_error", "the race raised unexpectedly in its worker "
                                                  "(logged); retry once", rid) from None

    async def _run(self, conn: Connection[Handle], req: wire.RunRequest,
                   spec: P.RaceSpec) -> None:
        """Answer one run: a result, or an error frame; never silence."""
        try:
            await self._answer(conn, req, spec)
        except asyncio.CancelledError:
            raise
        except ProtocolError as exc:
            await self._refuse(conn, exc)
        except Exception:  # deliberate: an unexpected failure is answered internal_error
            await self._internal_error(conn, req.id, "run")

    async def _answer(self, conn: Connection[Handle], req: wire.RunRequest,
                      spec: P.RaceSpec) -> None:
        t0 = time.perf_counter()
        fingerprint = self.fingerprints[spec.rules]
        key = spec.cache_key(fingerprint)
        hit = None if req.no_cache else await self.store.lookup(key)
        if hit is not None:
            sample = _cached_sample(hit, conn.client, req)
            origin = hit.id
        else:
            out = await self._race(spec, req.id, conn)
            sample = _new_sample(key, fingerprint, conn.client, req, spec, out)
            origin = None
        # The frame is built (and so checked) before the commit, and the commit comes
        # before the send: a result the client receives is always in the log, and a row
        # whose answer cannot be written is never logged.
        frame = _result_frame(req.id, sample, origin is not None)
        frame.encode("utf-8")
        await self.store.record(sample, self._linger())
        self.counters["results"] += 1
        self.counters["cached_results"] += origin is not None
        await self._send(conn, frame)
        if logger.isEnabledFor(logging.DEBUG):  # the fields cost more than the check
            log_event("sample", level=logging.DEBUG, id=sample.id, client=conn.client,
                      request_id=req.id, exploration=req.exploration, phase=req.phase,
                      scenario=spec.scenario, planner=spec.planner, solver=spec.solver,
                      cost_structure=spec.cost_structure, rules=spec.rules,
                      weights=list(spec.weights), metrics=list(spec.metrics),
                      classifications=sample.classifications,
                      cached_from=origin, race_ms=round(sample.duration_ms, 3),
                      total_ms=round((time.perf_counter() - t0) * 1e3, 3))
        if time.monotonic() >= self._progress[0] + self.limits.progress_log_s:
            self._log_progress()

    def _linger(self) -> float:
        """How long a result may wait for others to share its commit: while the pool
        holds at least a race per worker beyond the ones they run, the workers stay busy
        and more results come soon; once it holds fewer, the answers (and so the clients'
        next requests) must go out now, with every result waiting for a commit."""
        pool = self._pool
        if pool is not None and pool.waiting >= self.workers:
            return self.limits.group_commit_s
        return 0.0

    def _log_progress(self) -> None:
        """The ``progress`` line: totals so far and the rate since the previous line."""
        now, (since, results_then) = time.monotonic(), self._progress
        results = self.counters["results"]
        self._progress = (now, results)
        log_event("progress", results=results, cached_results=self.counters["cached_results"],
                  errors=self.counters["errors"], in_flight=self.connections.in_flight,
                  connections=len(self.connections),
                  results_per_s=round((results - results_then) / max(now - since, 1e-9), 1))

    # --- replies -------------------------------------------------------------------

    def describe(self, rid: str | None = None) -> wire.DescribeReply:
        return self.catalog.describe(rid, limits=self.limits, version=self.version,
                                     fingerprint=self.fingerprint,
                                     fingerprints=self.fingerprints, kernels=self.kernels)

    def stats(self, rid: str | None = None) -> wire.StatsReply:
        return wire.StatsReply(id=rid, uptime_s=round(time.monotonic() - self._started, 3),
                            connections=len(self.connections),
                            in_flight=self.connections.in_flight,
                            workers=self.workers, requests=self.counters["requests"],
                            results=self.counters["results"],
                            cached_results=self.counters["cached_results"],
                            errors=self.counters["errors"],
                            samples_stored=self._stored_at_start + self.counters["results"])


def _peer(conn: Handle) -> str:
    try:
        host, port = conn.remote_address[:2]
        return f"{host}:{port}"
    except (TypeError, ValueError):  # no peer address (None): the socket is gone
        return "unknown"


def _host(conn: Handle) -> str:
    try:
        return str(conn.remote_address[0])
    except (TypeError, IndexError):  # no peer address (None): the socket is gone
        return "unknown"


def _new_sample(key: str, fingerprint: str, client: str, req: wire.RunRequest,
                spec: P.RaceSpec, out: dict[str, Any]) -> Sample:
    return Sample(
        id=Sample.new_id(), created_at=time.time(), cache_key=key, fingerprint=fingerprint,
        client=client, request_id=req.id, exploration=req.exploration, phase=req.phase,
        scenario=spec.scenario, planner=spec.planner, solver=spec.solver,
        cost_structure=spec.cost_structure, weights=spec.weights, metrics=spec.metrics,
        features_requested=spec.features, decided=tuple(out["decided"]),
        stopped_early=out["stopped_early"], outcome=out["outcome"],
        duration_ms=out["duration_ms"], cached_from=None, features=out["features"],
        rules=spec.rules)


def _cached_sample(hit: Sample, client: str, req: wire.RunRequest) -> Sample:
    from dataclasses import replace

    return replace(hit, id=Sample.new_id(), created_at=time.time(), client=client,
                   request_id=req.id, exploration=req.exploration, phase=req.phase,
                   cached_from=hit.id, features=None)


def _result_frame(rid: str, s: Sample, cached: bool) -> str:
    # Built without re-validating: every value comes from the worker or the store and
    # has the declared type; tests check these frames against wire.ResultMessage.
    return _COMPACT({
        "type": "result", "id": rid, "classifications": s.classifications,
        "decided": list(s.decided), "stopped_early": s.stopped_early,
        "outcome": s.outcome.to_wire(), "elapsed_ms": round(s.duration_ms, 4),
        "cached": cached, "sample_id": s.id, "cached_from": s.cached_from,
        "fingerprint": s.fingerprint, "rules": s.rules,
    })


_COMPACT = json.JSONEncoder(separators=(",", ":")).encode


@contextlib.asynccontextmanager
async def running_server(store: SampleStore | StoreOpener | str | os.PathLike[str] | None = None,
                         *, limits: Limits = DEFAULT_LIMITS, workers: int | None = None,
                         host: str = "127.0.0.1", port: int = 0, token: str | None = None,
                         mp_context: str | None = None,
                         extensions: Sequence[str] = ()) -> AsyncIterator[RaceServer]:
    """Start a real server (pool warmed up, listening on ``host:port``; port 0 = a free
    port) for the duration of the block, then shut it down gracefully::

        async with running_server("samples.sqlite", workers=2) as srv:
            ...connect to srv.url...

    ``store`` may be an open :class:`SampleStore`, a function opening one (retried while
    the store is unreachable, see :class:`RaceServer`) or a path/URL for
    :func:`open_store`; either way it is closed at the end.
    """
    if isinstance(store, SampleStore) or callable(store):
        target: SampleStore | StoreOpener = store
    else:
        target = open_store(store)
    try:
        srv = RaceServer(target, limits=limits, workers=workers, host=host, port=port,
                         token=token, mp_context=mp_context, extensions=extensions)
    except BaseException:
        if isinstance(target, SampleStore):
            target.close()
        raise
    await srv.start()  # on failure, start() itself closes what it opened (the store too)
    try:
        yield srv
    finally:
        await srv.shutdown()


__all__ = ["RaceServer", "running_server"]
