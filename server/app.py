"""The asyncio transport around the service core: websocket and in-process connections,
the race runner and the store thread.

Glue only: every decision is :class:`~server.core.ServiceCore`'s (sans I/O). This module
moves frames between connections and the core, and carries the core's actions out:
frames go out on their connection (in order, through one writer per websocket), cache
look-ups and commits go to the sample store through
:class:`~server.async_store.AsyncStore`, races to a
:class:`~server.runners.base.RaceRunner` (by default a
:class:`~server.runners.pool.ProcessRunner` on this machine), log lines to the JSON log.
Every bound comes from the frozen :class:`~server.limits.Limits`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Sequence
from functools import partial
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from sim import wire

from . import protocol as P
from .access import is_loopback, reachability, token_ok
from .async_store import AsyncStore, NotNow
from .connections import Connection, Connections
from .core import Commit, Log, Lookup, Run, Send, ServiceCore, StartRaces, StoreRetry
from .errors import ServerError, StoreUnavailable, WorkerCrashed
from .limits import DEFAULT_LIMITS, Limits
from .local import ADDRESS as LOCAL_ADDRESS
from .local import LocalEnd
from .local import pair as local_pair
from .logs import ConciseRateLimit, RateLimit, log_event, log_task_failure, logger
from .runners.base import RaceAnswer, RaceRunner
from .runners.worker import load_extensions
from .store import SampleStore
from .store_url import open_store

# websockets' own messages (handshake failures...) go through the JSON log; its routine
# "connection open" lines are left out, the server logs its own structured events.
_WEBSOCKETS_LOGGER = logging.getLogger("racebound.server.websockets")
_WEBSOCKETS_LOGGER.setLevel(logging.WARNING)


StoreOpener = Callable[[], SampleStore]
#: A connection's transport object: a websocket, or an in-process end (server.local).
Handle = ServerConnection | LocalEnd
#: Builds the server's runner inside its event loop (see :class:`RaceServer`).
RunnerFactory = Callable[[], RaceRunner]


class RaceServer:
    """A websocket validation server. Use :func:`running_server` (or ``start`` and
    ``shutdown``); ``serve_until_signal`` is the CLI's loop.

    Args:
        store: an open sample store, or a function opening one; the server closes it at
            shutdown. A function that raises :class:`~server.errors.StoreUnavailable`
            is retried with backoff for up to ``limits.store_wait_s`` while the server
            already listens (``/healthz`` answers 503 ``starting`` meanwhile).
        limits: every enforced bound.
        workers: race processes of the default runner (default: CPU count).
        host, port: where to listen; port 0 picks a free port (see :attr:`port`).
        token: shared secret required at the handshake as ``Authorization: Bearer ...``;
            None = no authentication.
        mp_context: the default runner's ``"forkserver"`` (default on Linux), ``"spawn"``.
        extensions: importable modules that register scenarios, planners or cost
            structures; imported here before the catalogue is built and in every worker
            (see :func:`server.runners.worker.load_extensions`).
        runner: where races run: a function building the
            :class:`~server.runners.base.RaceRunner` (called in the server's event loop
            at start); default: a :class:`~server.runners.pool.ProcessRunner` of
            ``workers`` processes with the limits' start-up, backstop and grace bounds.
    """

    def __init__(self, store: SampleStore | StoreOpener, *, limits: Limits = DEFAULT_LIMITS,
                 workers: int | None = None, host: str = "127.0.0.1", port: int = 8765,
                 token: str | None = None, mp_context: str | None = None,
                 catalog: P.Catalog | None = None, extensions: Sequence[str] = (),
                 runner: RunnerFactory | None = None) -> None:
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
        self._make_runner = runner or partial(
            _process_runner, self.workers, mp_context, limits, self.extensions)
        from sim import DEFAULT_CONFIG, __version__
        from sim.kernels import in_use as kernels_in_use

        #: model fingerprint per offered rule set (races are cached under their own)
        self.fingerprints = {name: DEFAULT_CONFIG.fingerprint(name) for name in self.catalog.rules}
        self.version = __version__
        #: the kernels the races run on (the default runner's workers inherit the choice:
        #: same install and environment), reported by describe and server_listening
        self.kernels = kernels_in_use()
        #: every decision: admission, the run sequence, fairness, counters (no I/O)
        self.core: ServiceCore[Handle] = ServiceCore(
            limits, self.catalog, self.fingerprints, version=__version__, now=time.monotonic(),
            kernels=self.kernels, log_enabled=logger.isEnabledFor)
        self.fingerprint = self.core.fingerprint
        self._runner: RaceRunner | None = None
        self._server: Server | None = None
        self._outboxes: dict[Connection[Handle], _Outbox] = {}
        self._idle = asyncio.Event()
        self._idle.set()
        self._closed = asyncio.Event()
        #: why the runner can race no more (a cluster's scheduler gone), once it is so
        self.lost: BaseException | None = None
        self._lost = asyncio.Event()
        self._stopping: asyncio.Future[None] | None = None
        self._background: set[asyncio.Task[Any]] = set()
        self._log_filter = ConciseRateLimit(limits.log_lines_per_s)
        self._limited_log = RateLimit(limits.log_lines_per_s)
        self._previous_handler: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        #: action type -> what carries it out (every Action kind has one)
        self._handlers: dict[type, Callable[[Any], None]] = {
            Send: self._send, Lookup: self._look_up, StartRaces: self._start_races,
            Commit: self._commit, Log: self._log}

    # --- lifecycle ----------------------------------------------------------------

    @property
    def store(self) -> AsyncStore:
        assert self._store is not None, "the store is not open yet"
        return self._store

    @property
    def connections(self) -> Connections[Handle]:
        return self.core.connections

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
        return self.core.stage

    @property
    def ready(self) -> bool:
        return self.core.ready

    async def start(self) -> None:
        """Listen first (``/healthz`` answers 503 ``starting``, handshakes 503), then
        reach the store (waiting for it if need be), start the runner and warm it up;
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
            self.core.starting("listening")
            log_event("server_starting", url=self.url, health=self.health_url,
                      reachable_by=reachability(self.host, self.port),
                      auth="token" if self.token is not None else "none")
            if self.token is None and not is_loopback(self.host):
                log_event("server_exposed", level=logging.WARNING,
                          message=f"no token: {reachability(self.host, self.port)} can run "
                                  "races and write the sample log (--insecure)")
            self.core.starting("store")
            await self._open_store()
            stored = await self.store.call(self.store.store.count)
            self.core.starting("workers")
            self._runner = runner = self._make_runner()
            runner.on_capacity = self._capacity_changed
            runner.on_lost = self._runner_lost
            await runner.start()
        except BaseException:
            await self._abort_start()
            raise
        self.core.started(stored, runner.capacity, runner.workers, time.monotonic())
        self._carry_out()
        log_event("server_listening", url=self.url, health=self.health_url,
                  workers=runner.workers, store=self.store.store.url,
                  auth=self.token is not None, fingerprint=self.fingerprint,
                  kernels=self.kernels,
                  startup_s=round(time.perf_counter() - t0, 3))

    async def _open_store(self) -> None:
        """Open the store through the opener, retrying an unreachable one as
        :class:`~server.core.StoreRetry` says (0.25 s doubling, at most 5 s apart, for up
        to ``limits.store_wait_s``); any other store error is final at once."""
        if self._store is not None:
            return
        assert self._opener is not None
        loop = asyncio.get_running_loop()
        retry = StoreRetry(self.limits.store_wait_s, time.monotonic())
        while True:
            try:
                opened = await loop.run_in_executor(None, self._opener)
            except StoreUnavailable as exc:
                pause = retry.failed(time.monotonic())
                if pause is None:
                    raise StoreUnavailable(
                        f"{exc} (still unreachable after {self.limits.store_wait_s:g} s, "
                        f"{retry.attempts} attempts; limit store_wait_s)") from None
                log_event("store_waiting", level=logging.WARNING, attempt=retry.attempts,
                          retry_in_s=round(pause, 3), error=str(exc))
                await asyncio.sleep(pause)
                continue
            self._store = AsyncStore(opened)
            if retry.attempts:
                log_event("store_reached", attempts=retry.attempts + 1, store=opened.url)
            return

    async def _abort_start(self) -> None:
        self.core.begin_shutdown(time.monotonic())
        # Deliberate catch-alls: clean up what did start; the start-up error is re-raised.
        if self._server is not None:
            self._server.close(close_connections=True)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), self.limits.close_timeout_s)
        if self._runner is not None:
            with contextlib.suppress(Exception):
                await self._runner.close()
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
        up to ``limits.shutdown_timeout_s``, answer the rest ``shutting_down``, close
        connections (1001), stop the runner and close the store. Idempotent."""
        core = self.core
        if core.closing:
            await self._closed.wait()
            return
        core.begin_shutdown(time.monotonic())
        t0 = time.perf_counter()
        log_event("server_stopping", in_flight=core.in_flight, connections=len(core.connections))
        deadline = t0 + self.limits.shutdown_timeout_s
        # Keep listening while draining: /healthz answers 503 "stopping" and new
        # handshakes are refused with 503, so orchestrators see the state.
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self._idle.wait(), self.limits.shutdown_timeout_s)
        ended = core.abandon_all(time.monotonic())
        self._carry_out()
        if self._outboxes:  # the answers just decided, before the close frames
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(asyncio.gather(*(o.flushed() for o in
                                                        list(self._outboxes.values()))),
                                       self.limits.close_timeout_s)
        for conn in list(core.connections.open):  # the websocket server closes its own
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
                for conn in list(core.connections.open):
                    if isinstance(conn.handle, ServerConnection):
                        conn.handle.transport.abort()
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._server.wait_closed(), 1.0)
        if self._runner is not None:
            await self._runner.close()  # a worker stuck in a race is killed after the grace
        for task in list(self._background):
            task.cancel()
        if self._background:
            await asyncio.gather(*self._background, return_exceptions=True)
        if self._store is not None:
            await self._store.close()
        c = core.counters
        log_event("server_stopped", cancelled=ended,
                  shutdown_s=round(time.perf_counter() - t0, 3), results=c.results,
                  cached_results=c.cached_results, errors=c.errors)
        self._restore_loop()
        self._closed.set()

    async def serve_until_signal(self, *, start: bool = False) -> None:
        """Run until SIGTERM or SIGINT (or the runner is lost: :attr:`lost`), then shut
        down gracefully. With ``start``, start first; a signal during start-up (e.g. while
        waiting for the store) stops it cleanly."""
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
            lost = asyncio.ensure_future(self._lost.wait())
            stopping = asyncio.ensure_future(stop.wait())
            await asyncio.wait({lost, stopping}, return_when=asyncio.FIRST_COMPLETED)
            lost.cancel()
            stopping.cancel()
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.remove_signal_handler(sig)
        await self.shutdown()

    # --- carrying the core's actions out -------------------------------------------

    def _carry_out(self) -> None:
        """Carry out every action the core decided (and those they lead to). An action
        that fails is reported to the core as its run's failure, never dropped."""
        core = self.core
        while actions := core.actions():
            for action in actions:
                try:
                    self._do(action)
                except Exception as exc:  # deliberate: reported to the core (logged)
                    self._failed(action, exc)
        if core.in_flight == 0:
            self._idle.set()
        else:
            self._idle.clear()

    def _do(self, action: Any) -> None:
        self._handlers[type(action)](action)

    def _send(self, action: Send[Handle]) -> None:
        handle, conn = action.conn.handle, action.conn
        if isinstance(handle, LocalEnd):
            with contextlib.suppress(ConnectionClosed):  # the client left
                handle.send_nowait(action.frame)
                self.core.sent(conn, time.monotonic())
        else:
            outbox = self._outboxes.get(conn)
            if outbox is not None:
                outbox.put(action.frame)

    def _look_up(self, action: Lookup[Handle]) -> None:
        hit = self.store.lookup_now(action.run.key)
        if isinstance(hit, NotNow):
            self._spawn(self._lookup(action.run), "cache look-up")
        else:
            self.core.looked_up(action.run, hit, time.monotonic())

    def _start_races(self, action: StartRaces[Handle]) -> None:
        assert self._runner is not None
        futures = self._runner.submit([run.case for run in action.runs],
                                      timeout_s=self.limits.race_timeout_s, features="blob")
        for run, fut in zip(action.runs, futures):
            fut.add_done_callback(partial(self._race_done, run))

    def _commit(self, action: Commit[Handle]) -> None:
        assert action.run.sample is not None
        commit = self.store.record_soon(action.run.sample, action.linger_s)
        if commit is None:
            self.core.committed(action.run, time.monotonic())
        else:
            commit.add_done_callback(partial(self._commit_done, action.run))

    @staticmethod
    def _log(action: Log) -> None:
        exc = action.exc_info
        log_event(action.event, level=action.level,
                  exc_info=(type(exc), exc, exc.__traceback__) if exc is not None else False,
                  **action.fields)

    def _failed(self, action: Any, exc: Exception) -> None:
        now = time.monotonic()
        if isinstance(action, StartRaces):
            for run in action.runs:
                self.core.failed(run, exc, "race submission", now)
        elif isinstance(action, (Lookup, Commit)):
            self.core.failed(action.run, exc, type(action).__name__.lower(), now)
        else:  # a log line or a frame that cannot be written: logged, the rest goes on
            self.core.counters.internal_errors += 1
            log_event("internal_error", level=logging.ERROR, where=type(action).__name__,
                      exc_info=(type(exc), exc, exc.__traceback__))
            if isinstance(action, Send):
                self._spawn(_close_quietly(action.conn.handle, 1011,
                                           "the server could not send a reply"), "close")

    def _report(self, fn: Callable[..., None], *args: Any) -> None:
        """Feed one event to the core and carry out what it decides; an unexpected
        failure in the core is logged, never lost in a callback."""
        try:
            fn(*args, time.monotonic())
        except Exception:  # deliberate: a bug in the core must not vanish in a callback
            self.core.counters.internal_errors += 1
            log_event("internal_error", level=logging.ERROR, exc_info=True, where="core",
                      handler=getattr(fn, "__name__", str(fn)))
        self._carry_out()

    def _race_done(self, run: Run[Handle], fut: asyncio.Future[RaceAnswer]) -> None:
        if fut.cancelled():
            self._report(self.core.race_failed, run, WorkerCrashed("the race was cancelled"))
        elif (exc := fut.exception()) is not None:
            self._report(self.core.race_failed, run, exc)
        else:
            self._report(self.core.raced, run, fut.result())

    def _commit_done(self, run: Run[Handle], fut: asyncio.Future[None]) -> None:
        exc = None if fut.cancelled() else fut.exception()
        if exc is not None:
            self._report(partial(self.core.failed, run, exc, "commit"))
        else:
            self._report(self.core.committed, run)

    async def _lookup(self, run: Run[Handle]) -> None:
        try:
            hit = await self.store.lookup(run.key)
        except Exception as exc:  # deliberate: reported to the core (logged)
            self._report(partial(self.core.failed, run, exc, "lookup"))
            return
        self._report(self.core.looked_up, run, hit)

    def _runner_lost(self, error: BaseException) -> None:
        """The runner can race no more (its races were failed, code ``shutting_down``):
        the server stops, so its clients go elsewhere and its command ends."""
        self.lost = error
        log_event("runner_lost", level=logging.ERROR, error=str(error))
        self._lost.set()
        # not one of self._background, which shutdown() cancels
        self._stopping = task = asyncio.ensure_future(self.shutdown())
        task.add_done_callback(log_task_failure)

    def _capacity_changed(self) -> None:
        runner = self._runner
        if runner is not None:
            self._report(partial(self.core.capacity_changed, runner.capacity, runner.workers))

    # --- HTTP: health, path, token, connection limits -------------------------------

    def _http(self, conn: ServerConnection, status: int, body: dict[str, Any]) -> Response:
        response = conn.respond(status, json.dumps(body) + "\n")
        del response.headers["Content-Type"]  # respond() set text/plain
        response.headers["Content-Type"] = "application/json"
        return response

    def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        try:
            return self._route(conn, request)
        except Exception:  # deliberate: an unexpected failure is a logged 500, not a crash
            self.core.counters.internal_errors += 1
            log_event("internal_error", level=logging.ERROR, exc_info=True, where="handshake",
                      client=_peer(conn))
            return self._http(conn, 500, {"error": "internal_error",
                                          "message": "the server failed handling the handshake"})

    def _route(self, conn: ServerConnection, request: Request) -> Response | None:
        authorized = self.token is None or token_ok(request.headers, self.token)
        upgrade = "websocket" in request.headers.get("Upgrade", "").lower()
        answer = self.core.route(request.path, authorized, upgrade)
        if answer is not None:
            if answer.refused is not None:
                self._limited_log.log("connection_rejected", level=logging.WARNING,
                                      reason=answer.refused, client=_peer(conn))
            return self._http(conn, answer.status, answer.body)
        refusal = self._admit_connection(conn, _host(conn), _peer(conn))
        if refusal is not None:
            return self._http(conn, 503, {"error": "busy", "message": refusal})
        return None

    def _admit_connection(self, handle: Any, address: str, client: str) -> str | None:
        """May a new connection open? None if so (an idle one may be closed to make
        room), else why not (logged)."""
        now = time.monotonic()
        decision = self.core.handshake(handle, address, now)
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
            state = "shutting down" if self.core.closing else "starting"
            raise ServerError(f"the server is {state}: not accepting connections")
        client, end = local_pair()
        refusal = self._admit_connection(end, LOCAL_ADDRESS, _peer(end))
        if refusal is not None:
            raise ServerError(refusal)
        self._spawn(self._handle(end), "local connection")
        return client

    # --- connections ---------------------------------------------------------------

    async def _handle(self, ws: Handle) -> None:
        core = self.core
        conn = core.opened(ws, _peer(ws), _host(ws), time.monotonic())
        log_event("connection_open", client=conn.client, connections=len(core.connections))
        outbox = None
        if not isinstance(ws, LocalEnd):
            outbox = self._outboxes[conn] = _Outbox(self, conn)
        reason = "closed by client"
        closed_idle: list[bool] = []
        idle = self._spawn(self._close_when_idle(conn, closed_idle), "idle watch")
        try:
            while True:
                frame = await ws.recv()
                core.receive(conn, frame, time.monotonic())
                self._carry_out()
                if outbox is not None and outbox.full:
                    await outbox.room()  # a client that does not read is not read either
        except ConnectionClosed as exc:
            if closed_idle:
                reason = "idle"
            elif exc.rcvd is None and exc.sent is not None:
                reason = f"closed by server ({exc.sent.code})"
            elif conn.evicted:
                reason = "evicted"
        except Exception:  # deliberate: an unexpected failure closes this connection only
            reason = "internal error"
            core.counters.internal_errors += 1
            log_event("internal_error", level=logging.ERROR, exc_info=True, where="connection",
                      client=conn.client)
            await _close_quietly(ws, 1011, "internal error")
        finally:
            idle.cancel()
            discarded = core.closed(conn, time.monotonic())
            self._carry_out()
            if outbox is not None:
                del self._outboxes[conn]
                outbox.stop()
            log_event("connection_close", client=conn.client, reason=reason,
                      requests=conn.requests, discarded=discarded,
                      connections=len(core.connections))

    async def _close_when_idle(self, conn: Connection[Handle], closed: list[bool]) -> None:
        """Close ``conn`` (1000, "idle") once it stays silent for ``idle_timeout_s`` with
        nothing in flight (``closed`` gets True first): one timer per connection, not
        one per frame."""
        conns = self.core.connections
        while (wait := conns.idle_wait(conn, time.monotonic())) > 0 or not conns.idle_expired(
                conn, time.monotonic()):
            await asyncio.sleep(max(wait, 0.0))
        closed.append(True)
        await conn.handle.close(1000, "idle")

    # --- replies -------------------------------------------------------------------

    def describe(self, rid: str | None = None) -> wire.DescribeReply:
        return self.core.describe(rid)

    def stats(self, rid: str | None = None) -> wire.StatsReply:
        return self.core.stats(rid, time.monotonic())


class _Outbox:
    """The frames waiting to go out on one websocket, sent in order by one writer task
    (so the core's actions never wait on a send). A frame that cannot be sent for
    another reason than the client leaving is logged and the connection closed
    (1011), so the client sees its requests end rather than wait forever."""

    def __init__(self, server: RaceServer, conn: Connection[Handle]) -> None:
        self.server, self.conn = server, conn
        self.frames: deque[str] = deque()
        self._wake = asyncio.Event()
        self._emptied = asyncio.Event()
        self._emptied.set()
        self._limit = server.limits.max_queue_frames
        self._task = server._spawn(self._write(), "writer")

    @property
    def full(self) -> bool:
        return len(self.frames) >= self._limit

    def put(self, frame: str) -> None:
        self.frames.append(frame)
        self._emptied.clear()
        self._wake.set()

    async def room(self) -> None:
        """Return once every waiting frame is sent (or the connection is gone)."""
        await self._emptied.wait()

    async def flushed(self) -> None:
        await self._emptied.wait()

    def stop(self) -> None:
        self._task.cancel()
        self.frames.clear()
        self._emptied.set()

    async def _write(self) -> None:
        ws, core = self.conn.handle, self.server.core
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self.frames:
                frame = self.frames.popleft()
                try:
                    await ws.send(frame)
                except ConnectionClosed:  # the client left: nothing more to send
                    self.frames.clear()
                    break
                except Exception:  # deliberate: logged, the connection closed (1011)
                    core.counters.internal_errors += 1
                    log_event("internal_error", level=logging.ERROR, exc_info=True,
                              where="send", client=self.conn.client)
                    self.frames.clear()
                    await _close_quietly(ws, 1011, "the server could not send a reply")
                    break
                core.sent(self.conn, time.monotonic())
            self._emptied.set()


async def _close_quietly(handle: Handle, code: int, reason: str) -> None:
    with contextlib.suppress(Exception):  # best effort: it may be broken already
        await handle.close(code, reason)


def _process_runner(workers: int, mp_context: str | None, limits: Limits,
                    extensions: tuple[str, ...]) -> RaceRunner:
    from .runners.pool import ProcessRunner

    return ProcessRunner(workers, mp_context, ready_timeout_s=limits.pool_start_timeout_s,
                         backstop_s=limits.worker_backstop_s,
                         exit_grace_s=limits.worker_exit_grace_s, extensions=extensions)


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


@contextlib.asynccontextmanager
async def running_server(store: SampleStore | StoreOpener | str | os.PathLike[str] | None = None,
                         *, limits: Limits = DEFAULT_LIMITS, workers: int | None = None,
                         host: str = "127.0.0.1", port: int = 0, token: str | None = None,
                         mp_context: str | None = None, extensions: Sequence[str] = (),
                         runner: RunnerFactory | None = None) -> AsyncIterator[RaceServer]:
    """Start a real server (runner warmed up, listening on ``host:port``; port 0 = a
    free port) for the duration of the block, then shut it down gracefully::

        async with running_server("samples.sqlite", workers=2) as srv:
            ...connect to srv.url...

    ``store`` may be an open :class:`SampleStore`, a function opening one (retried while
    the store is unreachable, see :class:`RaceServer`) or a path/URL for
    :func:`open_store`; either way it is closed at the end. ``runner``: see
    :class:`RaceServer`.
    """
    if isinstance(store, SampleStore) or callable(store):
        target: SampleStore | StoreOpener = store
    else:
        target = open_store(store)
    try:
        srv = RaceServer(target, limits=limits, workers=workers, host=host, port=port,
                         token=token, mp_context=mp_context, extensions=extensions,
                         runner=runner)
    except BaseException:
        if isinstance(target, SampleStore):
            target.close()
        raise
    await srv.start()  # on failure, start() itself closes what it opened (the store too)
    try:
        yield srv
    finally:
        await srv.shutdown()


__all__ = ["RaceServer", "RunnerFactory", "running_server"]
