"""Asyncio driver: explorations classified by racebound validation servers over websocket.

Several explorations run at once over one or more servers. Every server connection keeps
up to ``window`` run requests in flight (pipelined; answers may come out of order). The
requests of all explorations share one queue, so a slow exploration never idles a server.
When a connection drops, its in-flight requests go back to the queue and are retried on
any live connection (the race is deterministic, so a retry is safe); the dropped server
is retried with back-off a bounded number of times. A server's ``busy`` answer puts the
request back after a short pause. Any other error answer fails that exploration only.

The driver speaks the JSON protocol of ``docs/protocol.md`` (``run`` / ``result`` /
``error`` messages) and knows nothing else of the server.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI

from .errors import ExplorationError
from .explorer import Explorer, ExplorerStatus
from .record import ExplorationRecord
from .structs import Request

#: Target-mode classifications a racebound server returns.
METRICS = ("pass", "bounds", "collision")


class RemoteError(ExplorationError):
    """The explorations could not be completed through the given servers."""


class _Dropped(Exception):
    """This connection is unusable (the server misbehaved or is shutting down)."""


@dataclass
class RemoteExploration:
    """One exploration to run remotely.

    Attributes:
        name: exploration id, sent with every request and logged by the server.
        explorer: the ask/tell explorer (fresh, or resumed from a saved state).
        request: fields merged into every ``run`` message (scenario, planner, solver,
            cost_structure, metrics, features, no_cache...); ``weights`` is added from the
            explorer's domain, ``id``, ``exploration`` and ``phase`` by the driver.
        metric: the classification that is the target mode (pass, bounds or collision).
    """

    name: str
    explorer: Explorer
    request: Mapping[str, Any]
    metric: str
    error: str | None = None
    per_server: dict[str, int] = field(default_factory=dict)
    #: request ids already retried after a server's ``internal_error`` (once each)
    retried_internal: set[int] = field(default_factory=set)

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {', '.join(METRICS)}, got {self.metric!r}")
        for key in ("type", "id", "weights", "exploration", "phase"):
            if key in self.request:
                raise ValueError(f"request fields may not set {key!r}; the driver does")

    @property
    def finished(self) -> bool:
        return self.error is not None or self.explorer.done


@dataclass(frozen=True)
class Progress:
    """Snapshot handed to ``on_progress`` after every classification."""

    name: str
    status: ExplorerStatus
    total_samples: int
    elapsed_s: float


@dataclass(frozen=True)
class ServerReport:
    """What one server connection did."""

    url: str
    answered: int
    retried: int
    reconnects: int
    alive: bool
    last_error: str | None


@dataclass(frozen=True)
class RemoteResult:
    records: dict[str, ExplorationRecord]
    errors: dict[str, str]
    servers: tuple[ServerReport, ...]
    elapsed_s: float


class _Scheduler:
    """Shared queue of requests across explorations; no I/O."""

    def __init__(self, explorations: Sequence[RemoteExploration], samples_budget: int | None):
        self.explorations = list(explorations)
        self.retry: deque[tuple[RemoteExploration, Request]] = deque()
        self.fresh: deque[tuple[RemoteExploration, Request]] = deque()
        self.budget = samples_budget
        self.issued = 0
        self.changed = asyncio.Event()
        self.loads: dict[int, int] = {}  # in-flight requests per live connection
        self._turn = 0

    def may_take(self, slot: int) -> bool:
        """Spread work: a connection takes more only if no live one has less in flight."""
        mine = self.loads.get(slot, 0)
        return all(mine <= load for other, load in self.loads.items() if other != slot)

    def next(self) -> tuple[RemoteExploration, Request] | None:
        while self.retry:
            item = self.retry.popleft()
            if not item[0].finished:
                return item
        if not self.fresh:
            self._refill()
        while self.fresh:
            item = self.fresh.popleft()
            if not item[0].finished:
                self.issued += 1
                return item
        return None

    def _refill(self) -> None:
        count = len(self.explorations)
        for offset in range(count):
            ex = self.explorations[(self._turn + offset) % count]
            if ex.finished:
                continue
            limit = None if self.budget is None else max(self.budget - self.issued, 0)
            if limit == 0:
                return
            asked = ex.explorer.ask(limit)
            if asked:
                self.fresh.extend((ex, r) for r in asked)
                self._turn = (self._turn + offset + 1) % count
                return

    def has_work(self) -> bool:
        """Whether a request can be handed out right now."""
        if self.retry or self.fresh:
            return True
        self._refill()
        return bool(self.fresh)

    def all_finished(self, in_flight: int) -> bool:
        if all(ex.finished for ex in self.explorations):
            return True
        exhausted = self.budget is not None and self.issued >= self.budget
        return exhausted and in_flight == 0 and not self.retry

    def poke(self) -> None:
        self.changed.set()


def _run_message(ex: RemoteExploration, req: Request, wire_id: str) -> str:
    weights = [float(w) for w in ex.explorer.domain.to_weights(req.point)]
    message = {**ex.request, "type": "run", "id": wire_id, "weights": weights,
               "exploration": ex.name, "phase": req.phase.label}
    return json.dumps(message)


async def explore_remote(explorations: Sequence[RemoteExploration], urls: Sequence[str], *,
                         token: str | None = None, window: int = 8,
                         connect_timeout_s: float = 10.0, reply_timeout_s: float = 120.0,
                         reconnects: int = 3, busy_pause_s: float = 0.05,
                         samples_budget: int | None = None,
                         on_progress: Callable[[Progress], None] | None = None
                         ) -> RemoteResult:
    """Drive ``explorations`` to completion through the servers at ``urls``.

    Args:
        window: run requests in flight per server connection.
        reply_timeout_s: a connection with requests in flight and no answer for this
            long is considered dead (its requests move to other servers).
        reconnects: attempts to re-open a dropped connection before giving it up.
        samples_budget: stop handing out requests after this many (all explorations).

    Returns the record of every exploration (finished or not; unfinished ones carry a
    resumable state), errors by exploration name, and per-server counts.

    Raises:
        RemoteError: when no server is reachable while work remains.
    """
    if not urls:
        raise RemoteError("no server URL given")
    if window < 1:
        raise ValueError("window must be at least 1")
    names = [e.name for e in explorations]
    if len(set(names)) != len(names):
        raise ValueError("exploration names must be unique")
    sched = _Scheduler(explorations, samples_budget)
    started = time.monotonic()
    headers = {"Authorization": f"Bearer {token}"} if token else None
    reports: dict[str, dict[str, Any]] = {}
    told = 0

    def tell(ex: RemoteExploration, req: Request, cls: bool) -> None:
        nonlocal told
        if ex.finished:
            return
        ex.explorer.tell(req.id, cls)
        told += 1
        if on_progress is not None:
            on_progress(Progress(ex.name, ex.explorer.status(), told,
                                 time.monotonic() - started))

    async def serve_connection(url: str, slot: int) -> None:
        report = reports[url] = {"answered": 0, "retried": 0, "reconnects": 0, "alive": True,
                                 "last_error": None}
        failures = 0
        seq = 0
        while not sched.all_finished(0):
            try:
                async with asyncio.timeout(connect_timeout_s):
                    ws = await connect(url, additional_headers=headers, max_size=2**22,
                                       open_timeout=connect_timeout_s)
            except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
                failures += 1
                report["alive"] = False
                report["last_error"] = f"connect: {exc}"
                if isinstance(exc, InvalidURI) or failures > reconnects:
                    break
                await asyncio.sleep(min(0.2 * 2**failures, 2.0))
                continue
            report["alive"] = True
            pending: dict[str, tuple[RemoteExploration, Request]] = {}
            try:
                async with ws:
                    failures = 0
                    seq = await _pump(ws, url, slot, seq, pending, report)
                    if sched.all_finished(0):
                        return
            except (ConnectionClosed, OSError, TimeoutError, _Dropped) as exc:
                report["last_error"] = f"connection lost: {exc!r}"
                report["alive"] = False
                failures += 1
            finally:
                sched.loads.pop(slot, None)
                for item in pending.values():  # move unanswered work to other servers
                    sched.retry.append(item)
                    report["retried"] += 1
                pending.clear()
                sched.poke()
            if failures > reconnects:
                break
            report["reconnects"] += 1
            await asyncio.sleep(min(0.2 * 2**failures, 2.0))
        # "alive" is the state of the last attempt: True only if the server was still
        # reachable, not merely because the other servers finished the work.

    async def _pump(ws: ClientConnection, url: str, slot: int, seq: int,
                    pending: dict[str, tuple[RemoteExploration, Request]],
                    report: dict[str, Any]) -> int:
        while True:
            while len(pending) < window:
                sched.loads[slot] = len(pending)
                if not sched.may_take(slot):
                    sched.poke()  # let a less loaded connection take it
                    break
                item = sched.next()
                if item is None:
                    break
                seq += 1
                wire_id = f"s{slot}-{seq}"
                pending[wire_id] = item
                sched.loads[slot] = len(pending)
                await ws.send(_run_message(item[0], item[1], wire_id))
            if not pending:
                if sched.all_finished(0):
                    return seq
                sched.changed.clear()
                if not sched.has_work():
                    await sched.changed.wait()
                continue
            async with asyncio.timeout(reply_timeout_s):
                raw = await ws.recv()
            try:
                reply = json.loads(raw)
            except (TypeError, ValueError):
                raise _Dropped(f"{url} sent a frame that is not JSON") from None
            item = pending.pop(str(reply.get("id")), None)
            sched.loads[slot] = len(pending)
            if item is None:
                continue  # not ours (e.g. an error without id about a frame); ignore
            ex, req = item
            if reply.get("type") == "result":
                report["answered"] += 1
                ex.per_server[url] = ex.per_server.get(url, 0) + 1
                tell(ex, req, bool(reply["classifications"][ex.metric]))
            elif reply.get("code") in ("busy", "shutting_down"):
                sched.retry.append(item)
                report["retried"] += 1
                if reply.get("code") == "shutting_down":
                    raise _Dropped(f"{url} is shutting down")
                await asyncio.sleep(busy_pause_s)
            elif (reply.get("code") == "internal_error"
                  and req.id not in ex.retried_internal):
                # the server's own failure, not the race's: retry it once (on any server)
                ex.retried_internal.add(req.id)
                sched.retry.append(item)
                report["retried"] += 1
            else:
                ex.error = f"{reply.get('code')}: {reply.get('message')}"
            sched.poke()

    tasks = [asyncio.create_task(serve_connection(url, i)) for i, url in enumerate(urls)]
    try:
        await asyncio.gather(*tasks)
    finally:
        for t in tasks:
            t.cancel()
    unfinished = [e.name for e in explorations if not e.finished]
    budget_done = samples_budget is not None and sched.issued >= samples_budget
    if unfinished and not budget_done:
        errs = "; ".join(f"{u}: {r['last_error']}" for u, r in reports.items())
        raise RemoteError(f"servers unreachable with {len(unfinished)} exploration(s) "
                          f"unfinished ({errs})")
    return RemoteResult(
        records={e.name: ExplorationRecord.from_explorer(e.explorer) for e in explorations},
        errors={e.name: e.error for e in explorations if e.error is not None},
        servers=tuple(ServerReport(u, r["answered"], r["retried"], r["reconnects"],
                                   r["alive"], r["last_error"]) for u, r in reports.items()),
        elapsed_s=time.monotonic() - started)


class RemoteClassifier:
    """One racebound server as an async classifier of normalised points (for the bridge).

    ``await classifier(point)`` maps the point to weights with ``domain``, sends one ``run``
    message with ``request`` fields and returns the ``metric`` classification. The
    connection opens on first use and is re-opened (bounded) if it drops; ``phase`` and
    ``exploration`` labels for the server's log can be changed between calls.
    """

    def __init__(self, url: str, request: Mapping[str, Any], metric: str, domain: Any, *,
                 token: str | None = None, reply_timeout_s: float = 120.0,
                 reconnects: int = 3) -> None:
        if metric not in METRICS:
            raise ValueError(f"metric must be one of {', '.join(METRICS)}, got {metric!r}")
        self.url, self.request, self.metric, self.domain = url, dict(request), metric, domain
        self.exploration: str | None = None
        self.phase: str | None = None
        self._headers = {"Authorization": f"Bearer {token}"} if token else None
        self._timeout, self._reconnects = reply_timeout_s, reconnects
        self._ws: ClientConnection | None = None
        self._seq = 0

    async def __call__(self, point: Any) -> bool:
        weights = [float(w) for w in self.domain.to_weights(point)]
        for attempt in range(self._reconnects + 1):
            try:
                if self._ws is None:
                    self._ws = await connect(self.url, additional_headers=self._headers,
                                             open_timeout=self._timeout)
                self._seq += 1
                wire_id = f"b{self._seq}"
                labels = {k: v for k, v in (("exploration", self.exploration),
                                            ("phase", self.phase)) if v}
                await self._ws.send(json.dumps({**self.request, "type": "run", "id": wire_id,
                                                "weights": weights, **labels}))
                while True:
                    async with asyncio.timeout(self._timeout):
                        reply = json.loads(await self._ws.recv())
                    if reply.get("id") == wire_id:
                        break
            except (ConnectionClosed, OSError, TimeoutError, InvalidHandshake) as exc:
                self._ws = None
                if attempt == self._reconnects:
                    raise RemoteError(f"{self.url}: {exc!r}") from None
                await asyncio.sleep(min(0.2 * 2**attempt, 2.0))
                continue
            if reply.get("type") == "result":
                return bool(reply["classifications"][self.metric])
            if reply.get("code") == "busy":
                await asyncio.sleep(0.05)
                continue
            raise RemoteError(f"{reply.get('code')}: {reply.get('message')}")
        raise RemoteError(f"{self.url}: server stayed busy")

    async def close(self) -> None:
        if self._ws is not None:
            await self._ws.close()
            self._ws = None
