"""The one driver of racebound servers: any work queue, pipelined over every given server.

A :class:`WorkQueue` (no I/O) says what to run and hears how it went: explorations
(:mod:`sembas_client.remote`), the grid (:mod:`analysis.campaigns.grid_server`) and the bridge are
queues. :class:`Dispatch` does the bookkeeping without I/O (which request goes where, what
each answer means: the retry rule of :data:`sim.wire.RETRY_RULES`, see docs/protocol.md);
:func:`drive` is the asyncio glue. Each connection keeps up to ``window`` requests in
flight and takes more only when no other live connection with room has fewer, so work
spreads over every server. The queue hears exactly one ``answered`` or ``failed`` per
request it handed out, unless it is ``done`` first or the run ends with a DriverError.
"""

from __future__ import annotations

import asyncio
import json
from collections import deque
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol
from urllib.parse import urlsplit

from websockets import exceptions as ws_errors
from websockets.asyncio.client import connect as ws_connect

from sim.wire import (RETRY_RULES, TOKEN_ENV, DescribeReply, ErrorMessage, ResultMessage,
                      parse_reply)

from .errors import DriverError


@dataclass(frozen=True, eq=False)
class Job:
    """One request: ``ref`` is the queue's own handle, ``fields`` the ``run`` message's
    fields but ``type`` and ``id``."""

    ref: Any
    fields: Mapping[str, Any]


class WorkQueue(Protocol):
    """What a driver runs. Plain state, no I/O; called from one thread only."""

    def next(self) -> Job | None:
        """The next request, or None when nothing is ready now."""

    def answered(self, job: Job, result: ResultMessage, server: str) -> None:
        """The result for ``job`` from the server at URL ``server``."""

    def failed(self, job: Job, reason: str) -> None:
        """``job`` could not be run; ``reason``: one line with the server and code."""

    @property
    def done(self) -> bool:
        """Nothing more will be asked and nothing in flight is wanted: the run is over."""


@dataclass
class ServerReport:
    """What one server did in one run."""

    url: str
    answered: int = 0
    retried: int = 0
    reconnects: int = 0
    alive: bool = False
    last_error: str | None = None


class Verdict:
    """What the transport does after a frame: go on, pause sending (busy), or close."""

    GO_ON, PAUSE, CLOSE = "go_on", "pause", "close"


@dataclass
class _Slot:
    report: ServerReport
    live: bool = False
    cap: int = 1
    seq: int = 0
    in_flight: dict[str, Job] = field(default_factory=dict)


class Dispatch:
    """A job is in exactly one place: the queue, the retry line, one connection's
    in-flight map, or told to the queue. Slots are the indices of ``urls``."""

    def __init__(self, queue: WorkQueue, urls: Sequence[str], window: int) -> None:
        if window < 1:
            raise DriverError("the window must be at least 1")
        self.queue, self.window = queue, window
        self.slots = [_Slot(ServerReport(u)) for u in urls]
        self.retry: deque[Job] = deque()
        self._retried_once: set[Job] = set()

    @property
    def finished(self) -> bool:
        return self.queue.done

    def in_flight(self, slot: int) -> int:
        return len(self.slots[slot].in_flight)

    def connected(self, slot: int, max_in_flight: int | None = None) -> None:
        """The connection is open; ``max_in_flight``: the server's limit."""
        s = self.slots[slot]
        s.live, s.report.alive = True, True
        s.cap = max(1, min(self.window, max_in_flight or self.window))

    def take(self, slot: int) -> tuple[str, Job] | None:
        """The next request for this connection and its wire id; None if its window is
        full, another live connection with room has fewer in flight, or nothing is ready."""
        s = self.slots[slot]
        mine = len(s.in_flight)
        if not s.live or mine >= s.cap or self.finished:
            return None
        if any(o.live and len(o.in_flight) < min(mine, o.cap) for o in self.slots):
            return None
        job = self.retry.popleft() if self.retry else self.queue.next()
        if job is None:
            return None
        s.seq += 1
        wire_id = f"{slot}-{s.seq}"
        s.in_flight[wire_id] = job
        return wire_id, job

    def receive(self, slot: int, frame: str | bytes) -> str:
        """Apply one frame; a :class:`Verdict`. ValueError: not a server message (drop
        the connection); DriverError: a request refused as wrong (end the run)."""
        s = self.slots[slot]
        msg = parse_reply(frame)
        if not isinstance(msg, (ResultMessage, ErrorMessage)):
            return Verdict.GO_ON  # describe, stats or pong: not about a run
        job = s.in_flight.pop(str(msg.id), None)
        if job is None:
            return Verdict.GO_ON  # not in flight here (e.g. an error about a frame)
        if isinstance(msg, ResultMessage):
            s.report.answered += 1
            self.queue.answered(job, msg, s.report.url)
            return Verdict.GO_ON
        reason = f"{s.report.url}: {msg.code}: {msg.message}"
        rule = RETRY_RULES.get(msg.code)
        if rule == "once":
            rule = "failed" if job in self._retried_once else "later"
            self._retried_once.add(job)
        if rule == "failed":
            self.queue.failed(job, reason)
            return Verdict.GO_ON
        if rule is None:
            raise DriverError(f"{s.report.url} refused a request: {msg.code}: {msg.message}")
        s.report.retried += 1
        self.retry.appendleft(job)
        if rule == "elsewhere":
            s.report.last_error = reason
            return Verdict.CLOSE
        return Verdict.PAUSE if msg.code == "busy" else Verdict.GO_ON

    def dropped(self, slot: int, reason: str) -> None:
        """The connection is gone: its requests go to the retry line, first."""
        s = self.slots[slot]
        s.live, s.report.alive, s.report.last_error = False, False, reason
        s.report.retried += len(s.in_flight)
        self.retry.extendleft(reversed(list(s.in_flight.values())))
        s.in_flight.clear()


# --------------------------------------------------------------------- transport


def check_urls(urls: Sequence[str]) -> list[str]:
    """``urls`` if there is one at least, none twice, each a websocket URL with a host;
    else a one-line DriverError."""
    if not urls:
        raise DriverError("no server URL given")
    if len(set(urls)) != len(urls):
        raise DriverError("the same server URL was given twice")
    for url in urls:
        try:
            parts = urlsplit(url)
            parts.port  # noqa: B018 -- raises ValueError on a bad port
        except ValueError as exc:
            raise DriverError(f"bad --server URL {url!r}: {exc}") from None
        if parts.scheme not in ("ws", "wss") or not parts.hostname:
            raise DriverError(f"bad --server URL {url!r}: expected ws://HOST:PORT/v1 (or "
                              "wss://)")
    return list(urls)


#: Checks a server before any work goes to it (e.g. that it runs the same model); it
#: raises DriverError (ends the run) to refuse the server.
OnOpen = Callable[[str, DescribeReply], None]

#: Opens a connection to the server at a URL and returns it with the server's
#: ``describe`` answer, or raises DriverError (one line). The connection needs only
#: ``send(str)``, ``recv()``, ``close()`` and ``async with``, ending with websockets'
#: ``ConnectionClosed``: a websocket (:func:`open_server`, the default) or any transport
#: carrying the same frames (e.g. an embedded server's in-process connection).
Connector = Callable[[str], Awaitable[tuple[Any, DescribeReply]]]


async def open_server(url: str, *, token: str | None = None, timeout_s: float = 10.0
                      ) -> tuple[Any, DescribeReply]:
    """A websocket to ``url`` and its ``describe`` answer; DriverError (one line) if
    it cannot connect or what answers is not a racebound server."""
    headers = {"Authorization": f"Bearer {token}"} if token else None
    try:
        async with asyncio.timeout(timeout_s):
            ws = await ws_connect(url, additional_headers=headers, max_size=2**22,
                               compression=None, open_timeout=timeout_s)
    except ws_errors.InvalidStatus as exc:
        status = exc.response.status_code
        hint = {401: f"it needs a token (set {TOKEN_ENV})",
                404: "no websocket endpoint there (the path is /v1)",
                503: "it is full or shutting down"}.get(status, "handshake refused")
        raise DriverError(f"server {url} answered HTTP {status}: {hint}") from None
    except TimeoutError:
        raise DriverError(f"server {url} did not answer in time") from None
    except (OSError, ws_errors.InvalidHandshake, ws_errors.InvalidURI) as exc:
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise DriverError(f"cannot reach server {url}: {detail}") from None
    return ws, await describe(ws, url, timeout_s)


async def describe(ws: Any, url: str, timeout_s: float = 10.0) -> DescribeReply:
    """Ask the server on the open connection ``ws`` to describe itself; DriverError
    (one line, ``ws`` closed) if what answers is not a racebound server."""
    try:
        async with asyncio.timeout(timeout_s):
            await ws.send('{"type": "describe", "id": "describe"}')
            reply = parse_reply(await ws.recv())
    except (OSError, TimeoutError, ws_errors.WebSocketException, ValueError) as exc:
        await ws.close()
        detail = "" if isinstance(exc, ValueError) else f": {exc!r}"
        raise DriverError(f"{url} is not a racebound validation server{detail}") from None
    if not isinstance(reply, DescribeReply):
        await ws.close()
        raise DriverError(f"{url} is not a racebound validation server")
    return reply


async def drive(queue: WorkQueue, urls: Sequence[str], *, token: str | None = None,
                window: int = 8, connect_timeout_s: float = 10.0,
                reply_timeout_s: float = 120.0, reconnects: int = 3,
                busy_pause_s: float = 0.05, on_open: OnOpen | None = None,
                wake: asyncio.Event | None = None,
                connect: Connector | None = None) -> list[ServerReport]:
    """Run ``queue`` through the servers at ``urls`` until it is done; one report per
    URL. ``window``: requests in flight per connection (capped by the server's limit);
    a connection with requests in flight and no frame for ``reply_timeout_s`` is
    dropped; a server is given up after ``reconnects`` failed attempts in a row (back-off
    0.4 s doubling, at most 2 s); ``on_open`` sees each connection's ``describe`` first;
    set ``wake`` when the queue got work from outside; ``connect`` opens a connection
    (default: a websocket with ``token``, see :data:`Connector`). DriverError when every
    server was given up with work left, or a server refused a request as wrong."""
    dispatch = Dispatch(queue, check_urls(urls), window)
    if connect is None:
        def connect(url: str) -> Awaitable[tuple[Any, DescribeReply]]:
            return open_server(url, token=token, timeout_s=connect_timeout_s)
    wakes = [asyncio.Event() for _ in urls]
    finished = asyncio.Event()

    def poke() -> None:
        for event in wakes:
            event.set()
        if dispatch.finished:
            finished.set()

    async def session(slot: int, ws: Any) -> None:
        """Send and receive on one connection until the queue is done."""
        loop = asyncio.get_running_loop()
        hold = [0.0]  # no sending before this loop time (after a busy answer)
        heard = [loop.time()]  # the last frame, or the first request after a silence

        async def send() -> None:
            while not dispatch.finished:
                if (wait := hold[0] - loop.time()) > 0:
                    await asyncio.sleep(wait)
                wakes[slot].clear()
                if not dispatch.in_flight(slot):
                    heard[0] = loop.time()  # nothing was awaited: the clock starts now
                while (out := dispatch.take(slot)) is not None:
                    wire_id, job = out
                    await ws.send(json.dumps({**job.fields, "type": "run", "id": wire_id}))
                if not dispatch.finished:
                    await wakes[slot].wait()

        async def watch() -> None:
            """A timer per connection, not one per frame: drop the connection when
            requests are in flight and no frame came for ``reply_timeout_s``."""
            while True:
                if (left := heard[0] + reply_timeout_s - loop.time()) > 0:
                    await asyncio.sleep(left)
                elif dispatch.in_flight(slot):
                    raise _Dropped(f"{urls[slot]}: no answer for {reply_timeout_s:g} s")
                else:  # idle: look again soon
                    await asyncio.sleep(reply_timeout_s / 4)

        async def receive() -> None:
            while True:
                frame = await ws.recv()
                heard[0] = loop.time()
                try:
                    verdict = dispatch.receive(slot, frame)
                except ValueError:
                    raise _Dropped(f"{urls[slot]} sent a frame that is not a server "
                                   "message") from None
                poke()
                if verdict == Verdict.CLOSE:
                    raise _Dropped(f"{urls[slot]} is shutting down")
                if verdict == Verdict.PAUSE:
                    hold[0] = loop.time() + busy_pause_s

        tasks = [asyncio.create_task(f()) for f in (send, receive, watch)]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for task in tasks:
                if task.done():
                    task.result()  # raises why the connection ended
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    async def connection(slot: int) -> None:
        url, report = urls[slot], dispatch.slots[slot].report
        failures = 0  # in a row, without an answer in between
        while not dispatch.finished:
            if failures:
                await asyncio.sleep(min(0.2 * 2 ** failures, 2.0))  # not on a decision path
            try:
                ws, description = await connect(url)
            except DriverError as exc:
                report.alive, report.last_error = False, str(exc)
                failures += 1
                if failures > reconnects:
                    return
                continue
            answered = report.answered
            try:
                if on_open is not None:
                    on_open(url, description)
                limit = description.limits.get("max_in_flight_per_connection")
                dispatch.connected(slot, limit if isinstance(limit, int) else None)
                poke()
                async with ws:
                    await session(slot, ws)
                return  # the queue is done
            except (ws_errors.ConnectionClosed, OSError, TimeoutError, _Dropped) as exc:
                idle = not dispatch.in_flight(slot)  # e.g. closed after its idle timeout
                dispatch.dropped(slot, str(exc) if isinstance(exc, _Dropped)
                                 else f"{url}: connection lost: {exc!r}")
                poke()
                failures = 1 if idle or report.answered > answered else failures + 1
                if failures > reconnects:
                    return
                report.reconnects += 1
            except asyncio.CancelledError:
                raise  # the queue is done (or the caller gave up): this server was fine
            except BaseException:
                dispatch.dropped(slot, "the run ended")
                raise

    async def relay(event: asyncio.Event) -> None:
        while True:
            await event.wait()
            event.clear()
            poke()

    tasks: set[asyncio.Task[Any]] = {asyncio.create_task(connection(i))
                                     for i in range(len(urls))}
    watch = asyncio.create_task(finished.wait())
    helpers = [watch, *([asyncio.create_task(relay(wake))] if wake is not None else [])]
    try:
        while tasks and not dispatch.finished:
            done, tasks = await asyncio.wait({*tasks, watch},
                                             return_when=asyncio.FIRST_COMPLETED)
            for task in done - {watch}:
                task.result()  # a DriverError (or a bug) of one connection ends the run
            tasks.discard(watch)
    finally:
        for task in [*tasks, *helpers]:
            task.cancel()
        await asyncio.gather(*tasks, *helpers, return_exceptions=True)
    reports = [s.report for s in dispatch.slots]
    if not dispatch.finished:
        lost = "; ".join(r.last_error or f"{r.url}: gone" for r in reports)
        raise DriverError(f"servers unreachable with work left to do ({lost})")
    return reports


class _Dropped(Exception):
    """This connection is unusable; its requests go to other servers."""


__all__ = ["Connector", "Dispatch", "Job", "ServerReport", "Verdict", "WorkQueue",
           "check_urls", "describe", "drive", "open_server"]
