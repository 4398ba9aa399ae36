"""The one driver of racebound servers: any work queue, pipelined over every given server.

A :class:`WorkQueue` says what to run and hears how it went; it does no I/O. An
exploration queue (:mod:`sembas_client.remote`), the grid's list of races
(:mod:`analysis.grid_server`) and the bridge's one-at-a-time classifier are such queues;
:func:`drive` runs any of them through websocket servers speaking ``docs/protocol.md``.

Every server connection keeps up to ``window`` run requests in flight (capped by the
server's own ``max_in_flight_per_connection``); answers come in any order. A connection
takes a request only when no other live connection that could take one has fewer in
flight, so work spreads over every server, however little of it is ready at once. One
retry rule for every queue, from :data:`sim.wire.RETRY_RULES`:

* a dropped connection (closed, silent for ``reply_timeout_s`` with requests in flight,
  a frame that is not a server message): its requests go to any live connection first
  (a race is deterministic, so resending is safe); the server is reconnected after a
  bounded back-off, at most ``reconnects`` times in a row without an answer;
* ``busy``: sent again after ``busy_pause_s``; ``shutting_down``: sent elsewhere, the
  connection is closed and retried as a drop;
* ``internal_error``: sent once more; the second time the request has failed;
* ``race_failed``, ``timeout``: that request has failed (:meth:`WorkQueue.failed`), the
  rest goes on;
* any other code: the request itself is wrong (a bug, or a server that offers other
  names): :class:`~sembas_client.errors.DriverError` ends the run.

The queue hears exactly one :meth:`~WorkQueue.answered` or :meth:`~WorkQueue.failed`
per request it handed out, unless it reports :attr:`~WorkQueue.done` first (requests
still in flight then are not waited for) or the run ends with a ``DriverError``.

:class:`Dispatch` holds all of that bookkeeping without I/O; :func:`drive` is the
asyncio glue around it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol
from urllib.parse import urlsplit

from sim.wire import RETRY_RULES, DescribeReply, ErrorMessage, ResultMessage, parse_reply

from .errors import DriverError

#: Environment variable holding the bearer token of the servers (docs/protocol.md).
TOKEN_ENV = "RACEBOUND_TOKEN"


@dataclass(frozen=True, eq=False)
class Job:
    """One request of a work queue.

    Attributes:
        ref: the queue's own handle for it (the driver never looks inside).
        fields: the ``run`` message's fields, everything but ``type`` and ``id``.
    """

    ref: Any
    fields: Mapping[str, Any]


class WorkQueue(Protocol):
    """What a driver runs. Plain state, no I/O; called from one thread only."""

    def next(self) -> Job | None:
        """The next request to send, or None when nothing is ready now (more may be
        ready after an answer)."""

    def answered(self, job: Job, result: ResultMessage, server: str) -> None:
        """The result for ``job`` from the server at URL ``server``."""

    def failed(self, job: Job, reason: str) -> None:
        """``job`` could not be run (its race failed or timed out, or the server failed
        twice); ``reason`` is one line naming the server and the error code."""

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
    """What the transport does after a frame (see :meth:`Dispatch.receive`)."""

    GO_ON = "go_on"
    PAUSE = "pause"  # the server was busy: wait busy_pause_s before sending more
    CLOSE = "close"  # the server takes no more work: drop this connection


@dataclass
class _Slot:
    report: ServerReport
    live: bool = False
    cap: int = 1
    seq: int = 0
    in_flight: dict[str, Job] = field(default_factory=dict)


class Dispatch:
    """Which request goes to which connection, and what each answer means; no I/O.

    A job is in exactly one place: the queue (not handed out yet), the retry line, one
    connection's in-flight map, or told to the queue (answered or failed). Slots are
    the indices of ``urls``.
    """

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
        """The connection is open; it keeps at most ``max_in_flight`` (the server's
        limit) or the window in flight, whichever is smaller."""
        s = self.slots[slot]
        s.live, s.report.alive = True, True
        s.cap = max(1, min(self.window, max_in_flight or self.window))

    def take(self, slot: int) -> tuple[str, Job] | None:
        """The next request for this connection, with its wire id; None if it has a
        full window, if another live connection with room has fewer in flight, or if
        no work is ready."""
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
        """Apply one frame from this connection; returns a :class:`Verdict` value.

        Raises:
            ValueError: the frame is not a server message (drop the connection).
            DriverError: the server refused a request as wrong (end the run).
        """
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
        if rule == "once" and job not in self._retried_once:
            self._retried_once.add(job)
            rule = "later"
        elif rule == "once":
            rule = "failed"
        if rule == "failed":
            self._retried_once.discard(job)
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


def check_url(url: str) -> str:
    """``url`` if it is a websocket URL with a host, else a one-line DriverError."""
    try:
        parts = urlsplit(url)
        parts.port  # noqa: B018 -- raises ValueError on a bad port
    except ValueError as exc:
        raise DriverError(f"bad --server URL {url!r}: {exc}") from None
    if parts.scheme not in ("ws", "wss") or not parts.hostname:
        raise DriverError(f"bad --server URL {url!r}: expected ws://HOST:PORT/v1 (or wss://)")
    return url


def connect_error(url: str, exc: BaseException) -> str:
    """One line for a failed connection attempt."""
    from websockets.exceptions import InvalidStatus

    if isinstance(exc, InvalidStatus):
        status = exc.response.status_code
        hint = {401: f"it needs a token (set {TOKEN_ENV})",
                404: "no websocket endpoint there (the path is /v1)",
                503: "it is full or shutting down"}.get(status, "handshake refused")
        return f"server {url} answered HTTP {status}: {hint}"
    if isinstance(exc, TimeoutError):
        return f"server {url} did not answer in time"
    if isinstance(exc, OSError):
        return f"cannot reach server {url}: {exc.strerror or exc}"
    return f"cannot reach server {url}: {exc}"


#: Checks a server before any work goes to it (e.g. that it runs the same model); it
#: raises DriverError (ends the run) to refuse the server.
OnOpen = Callable[[str, DescribeReply], None]


async def open_server(url: str, *, token: str | None = None, timeout_s: float = 10.0
                      ) -> tuple[Any, DescribeReply]:
    """A connection to ``url`` and the server's ``describe`` answer.

    Raises:
        DriverError: cannot connect, or what answers is not a racebound server.
    """
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidHandshake, InvalidURI, WebSocketException

    headers = {"Authorization": f"Bearer {token}"} if token else None
    try:
        async with asyncio.timeout(timeout_s):
            ws = await connect(url, additional_headers=headers, max_size=2**22,
                               compression=None, open_timeout=timeout_s)
    except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
        raise DriverError(connect_error(url, exc)) from None
    try:
        async with asyncio.timeout(timeout_s):
            await ws.send('{"type": "describe", "id": "describe"}')
            reply = parse_reply(await ws.recv())
    except (OSError, TimeoutError, WebSocketException, ValueError) as exc:
        await ws.close()
        detail = "" if isinstance(exc, ValueError) else f": {exc!r}"
        raise DriverError(f"{url} is not a racebound validation server{detail}") from None
    if not isinstance(reply, DescribeReply):
        await ws.close()
        raise DriverError(f"{url} is not a racebound validation server")
    return ws, reply


async def drive(queue: WorkQueue, urls: Sequence[str], *, token: str | None = None,
                window: int = 8, connect_timeout_s: float = 10.0,
                reply_timeout_s: float = 120.0, reconnects: int = 3,
                busy_pause_s: float = 0.05, on_open: OnOpen | None = None,
                wake: asyncio.Event | None = None) -> list[ServerReport]:
    """Run ``queue`` through the servers at ``urls`` until it is done.

    Args:
        window: run requests in flight per connection (capped by the server's limit).
        reply_timeout_s: a connection with requests in flight and no frame for this
            long is dropped (its requests move to other servers).
        reconnects: attempts to re-open a server's connection after it failed, in a
            row without an answer in between, before that server is given up.
        on_open: called with every connection's ``describe`` answer before it is used.
        wake: set it when the queue got new work from outside (e.g. the bridge).

    Returns one report per URL. Raises DriverError when every server was given up
    while the queue was not done, or when a server refused a request as wrong.
    """
    if not urls:
        raise DriverError("no server URL given")
    if len(set(urls)) != len(urls):
        raise DriverError("the same server URL was given twice")
    dispatch = Dispatch(queue, urls, window)
    changed = asyncio.Event()
    wakes = [asyncio.Event() for _ in urls]

    def poke() -> None:
        changed.set()
        for event in wakes:
            event.set()

    async def pause(seconds: float) -> None:
        """Wait ``seconds``, or less if the queue is done meanwhile."""
        loop = asyncio.get_running_loop()
        until = loop.time() + seconds
        while not dispatch.finished and (left := until - loop.time()) > 0:
            changed.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(left):
                    await changed.wait()

    async def session(slot: int, ws: Any) -> None:
        """Send and receive on one connection until the queue is done."""
        loop = asyncio.get_running_loop()
        hold = [0.0]  # no sending before this loop time (after a busy answer)

        async def send() -> None:
            while not dispatch.finished:
                if (wait := hold[0] - loop.time()) > 0:
                    await asyncio.sleep(wait)
                wakes[slot].clear()
                while (out := dispatch.take(slot)) is not None:
                    wire_id, job = out
                    await ws.send(json.dumps({**job.fields, "type": "run", "id": wire_id}))
                if not dispatch.finished:
                    await wakes[slot].wait()

        async def receive() -> None:
            while True:
                try:
                    async with asyncio.timeout(reply_timeout_s):
                        frame = await ws.recv()
                except TimeoutError:
                    if dispatch.in_flight(slot):
                        raise _Dropped(f"{urls[slot]}: no answer for {reply_timeout_s:g} s"
                                       ) from None
                    continue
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

        sender, reader = asyncio.create_task(send()), asyncio.create_task(receive())
        try:
            await asyncio.wait((sender, reader), return_when=asyncio.FIRST_COMPLETED)
            if reader.done():
                reader.result()  # raises why the connection ended
            sender.result()
        finally:
            for task in (sender, reader):
                task.cancel()
            await asyncio.gather(sender, reader, return_exceptions=True)

    async def connection(slot: int) -> None:
        from websockets.exceptions import ConnectionClosed

        url, report = urls[slot], dispatch.slots[slot].report
        failures = 0  # in a row, without an answer in between
        while not dispatch.finished:
            if failures:
                await pause(min(0.2 * 2 ** failures, 2.0))
                if dispatch.finished:
                    return
            try:
                ws, describe = await open_server(url, token=token, timeout_s=connect_timeout_s)
            except DriverError as exc:
                report.alive, report.last_error = False, str(exc)
                failures += 1
                if failures > reconnects:
                    return
                continue
            answered = report.answered
            try:
                if on_open is not None:
                    on_open(url, describe)
                limit = describe.limits.get("max_in_flight_per_connection")
                dispatch.connected(slot, limit if isinstance(limit, int) else None)
                poke()
                async with ws:
                    await session(slot, ws)
                return  # the queue is done
            except (ConnectionClosed, OSError, TimeoutError, _Dropped) as exc:
                dispatch.dropped(slot, str(exc) if isinstance(exc, _Dropped)
                                 else f"{url}: connection lost: {exc!r}")
                poke()
                failures = 1 if report.answered > answered else failures + 1
                if failures > reconnects:
                    return
                report.reconnects += 1
            except BaseException:
                dispatch.dropped(slot, "the run ended")
                raise

    async def relay_wake() -> None:
        assert wake is not None
        while True:
            await wake.wait()
            wake.clear()
            poke()

    for url in urls:
        check_url(url)
    tasks = [asyncio.create_task(connection(i)) for i in range(len(urls))]
    relay = asyncio.create_task(relay_wake()) if wake is not None else None
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
        for task in done:
            task.result()  # a DriverError (or a bug) of one connection ends the run
    finally:
        for task in [*tasks, *([relay] if relay else [])]:
            task.cancel()
        await asyncio.gather(*tasks, *([relay] if relay else []), return_exceptions=True)
    reports = [s.report for s in dispatch.slots]
    if not dispatch.finished:
        lost = "; ".join(r.last_error or f"{r.url}: gone" for r in reports)
        raise DriverError(f"servers unreachable with work left to do ({lost})")
    return reports


class _Dropped(Exception):
    """This connection is unusable; its requests go to other servers."""


__all__ = [
    "TOKEN_ENV",
    "Dispatch",
    "Job",
    "ServerReport",
    "Verdict",
    "WorkQueue",
    "check_url",
    "connect_error",
    "drive",
    "open_server",
]
