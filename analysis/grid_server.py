"""Grid races through running validation servers (``racebound grid --server URL ...``).

:class:`ServerRunner` is a :data:`analysis.grid.Runner`: :func:`analysis.grid.run_grid`
drives it exactly as it drives the local process pool, so the run directory, its
chunks, resumption and the progress line are the same code. Each server connection
keeps a window of ``run`` requests in flight (pipelined, answered in any order); all
connections take races from one shared queue, so a faster server does more; when a
connection drops, its unanswered races go back to the front of the queue and are sent
to whichever server is live (a race is deterministic, so a retry is safe and, if the
dead server had already logged it, the retry is answered from the shared log).

Where the columns of the races table come from (``docs/protocol.md``):

* the ``result`` message: classifications, every outcome metric, ``fingerprint``,
  ``elapsed_ms`` (the race's time in the server's worker; the original race's when the
  answer came from the log);
* the request: key, scenario, planner, cost structure, weights;
* ``solver``: not in a result message; the sample store's row when ``--store`` is given,
  else the planner's ``default_solver`` from the server's ``describe`` (the server
  resolves an omitted solver to exactly that);
* ``rounds``: not in a result message; every grid race is a full race (``metrics: []``,
  ``stopped_early`` false) of the model whose fingerprint we checked, so it is that
  model's ``rounds``; with ``--store`` it is checked against the logged feature record.

The features table comes from the servers' shared sample store: requests carry
``features: true`` (so the servers log the per-round features) and each answer's
``sample_id`` is looked up there (a cached answer's row points at the row that ran the
race; :meth:`server.store.SampleStore.get` joins it).

The scheduling (:class:`Dispatch`), the request and row building and the server checks
are plain functions without I/O; the websocket work runs on an event loop in a thread
of its own and hands answers to the caller's thread through a queue.
"""

from __future__ import annotations

import asyncio
import json
import os
import queue
import threading
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any, Iterator, Mapping, Sequence
from urllib.parse import urlsplit

import sim

from .errors import AnalysisError
from .grid import Fingerprints, RaceRow, RaceTask, race_features, race_row

TOKEN_ENV = "RACEBOUND_TOKEN"
#: Label stored with every grid sample in the servers' log (``phase``). No
#: ``exploration`` label: the log's explorations are what the report explains.
PHASE = "grid"


class ServerError(AnalysisError):
    """The grid could not be run through the given servers."""


# ------------------------------------------------------------------ pure helpers


def check_server_url(url: str) -> str:
    """``url`` if it is a websocket URL with a host, else a one-line :class:`ServerError`."""
    try:
        parts = urlsplit(url)
        parts.port  # noqa: B018 -- raises ValueError on a bad port
    except ValueError as exc:
        raise ServerError(f"bad --server URL {url!r}: {exc}") from None
    if parts.scheme not in ("ws", "wss") or not parts.hostname:
        raise ServerError(f"bad --server URL {url!r}: expected ws://HOST:PORT/v1 "
                          "(or wss://)")
    return url


def store_file(store: str) -> str | None:
    """The SQLite file a store argument names, or None for a server DSN."""
    if store.startswith("sqlite:///"):
        return store[len("sqlite:///"):].partition("?")[0]
    return None if "://" in store else store


@dataclass(frozen=True)
class ServerInfo:
    """What a server's ``describe`` answer says that the grid needs."""

    url: str
    fingerprints: Mapping[str, str]  # rule set -> model fingerprint
    scenarios: frozenset[str]
    solvers: Mapping[str, tuple[tuple[str, ...], str | None]]  # planner -> (offered, default)
    cost_structures: Mapping[str, int]  # name -> g
    weight_bounds: tuple[float, float]
    max_in_flight: int

    @classmethod
    def from_describe(cls, url: str, msg: Mapping[str, Any]) -> "ServerInfo":
        try:
            # servers from before rule sets describe one fingerprint: the corrected model
            fingerprints = ({str(k): str(v) for k, v in msg["fingerprints"].items()}
                            if "fingerprints" in msg else {"corrected": str(msg["fingerprint"])})
            return cls(url, fingerprints, frozenset(msg["scenarios"]),
                       {name: (tuple(p["solvers"]), p["default_solver"])
                        for name, p in msg["planners"].items()},
                       {name: int(c["g"]) for name, c in msg["cost_structures"].items()},
                       (float(msg["weight_bounds"][0]), float(msg["weight_bounds"][1])),
                       int(msg["limits"]["max_in_flight_per_connection"]))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ServerError(f"{url} is not a racebound validation server "
                              f"(bad describe answer: {exc!r})") from None

    def solver_for(self, task: RaceTask) -> str | None:
        """The solver this server runs ``task`` with."""
        return task.solver or self.solvers[task.planner][1]


def check_server(info: ServerInfo, tasks: Sequence[RaceTask], fingerprints: Fingerprints
                 ) -> None:
    """Refuse a server that would run other races than the local pool would."""
    for rules in sorted({t.rules for t in tasks}):
        theirs = info.fingerprints.get(rules)
        if theirs is None:
            raise ServerError(f"{info.url} does not offer rule set {rules!r}")
        if theirs != fingerprints[rules]:
            raise ServerError(f"{info.url} runs model {theirs} under rule set {rules!r}, "
                              f"this is model {fingerprints[rules]}; its races would not "
                              "match this run directory")
    lo, hi = info.weight_bounds
    for task in {(t.scenario, t.planner, t.solver, t.cost_structure): t for t in tasks}.values():
        if task.scenario not in info.scenarios:
            raise ServerError(f"{info.url} does not offer scenario {task.scenario!r}")
        if task.planner not in info.solvers:
            raise ServerError(f"{info.url} does not offer planner {task.planner!r}")
        offered = info.solvers[task.planner][0]
        if task.solver is not None and task.solver not in offered:
            raise ServerError(f"{info.url} does not offer solver {task.solver!r} for "
                              f"planner {task.planner!r}")
        if task.cost_structure not in info.cost_structures:
            raise ServerError(f"{info.url} does not offer cost structure "
                              f"{task.cost_structure!r}")
    outside = sorted({w for t in tasks for w in t.weights if not lo <= w <= hi})
    if outside:
        raise ServerError(f"{info.url} accepts weights in [{lo:g}, {hi:g}]; the grid has "
                          f"{', '.join(f'{w:g}' for w in outside[:3])}")


def run_message(task: RaceTask, wire_id: str, features: bool) -> dict[str, Any]:
    """The ``run`` request of one grid race: a full race (no early stop)."""
    message: dict[str, Any] = {
        "type": "run", "id": wire_id, "scenario": task.scenario, "planner": task.planner,
        "weights": [float(w) for w in task.weights], "cost_structure": task.cost_structure,
        "metrics": [], "features": bool(features), "phase": PHASE, "rules": task.rules}
    if task.solver is not None:
        message["solver"] = task.solver
    return message


def reply_row(task: RaceTask, key: str, reply: Mapping[str, Any], solver: str | None,
              fingerprints: Fingerprints, rounds: int = sim.DEFAULT_CONFIG.rounds
              ) -> dict[str, Any]:
    """The races-table row of one ``result`` message (see the module notes for the
    columns a result message does not carry)."""
    fingerprint = fingerprints[task.rules]
    if reply.get("fingerprint") != fingerprint:
        raise ServerError(f"a server answered with model {reply.get('fingerprint')}, this "
                          f"is model {fingerprint} (rule set {task.rules!r})")
    if reply.get("stopped_early"):
        raise ServerError("a server stopped a full grid race early")
    outcome = sim.Outcome.from_wire(reply["outcome"])
    return race_row(key, scenario=task.scenario, planner=task.planner, solver=solver,
                    cost_structure=task.cost_structure, weights=task.weights,
                    outcome=outcome,
                    rounds=rounds, fingerprint=reply["fingerprint"],
                    elapsed_ms=reply["elapsed_ms"], rules=task.rules)


class Dispatch:
    """Which race goes where; no I/O. Races are indices into the task list.

    A race is in exactly one place: the queue, one connection's in-flight map, done, or
    failed. A dropped connection's races go back to the front of the queue; an answer
    for a race already done (or not in flight there) is ignored, so nothing is added
    twice whatever the servers do.
    """

    def __init__(self, count: int, max_attempts: int = 3) -> None:
        self.count, self.max_attempts = count, max_attempts
        self.queue: deque[int] = deque(range(count))
        self.in_flight: dict[int, dict[str, int]] = {}
        self.done: set[int] = set()
        self.failed: dict[int, str] = {}
        self.attempts: Counter[int] = Counter()

    @property
    def finished(self) -> bool:
        return len(self.done) + len(self.failed) >= self.count

    def pending(self, slot: int) -> int:
        return len(self.in_flight.get(slot, {}))

    def has_work(self) -> bool:
        return bool(self.queue)

    def take(self, slot: int, wire_id: str) -> int | None:
        while self.queue:
            index = self.queue.popleft()
            if index not in self.done and index not in self.failed:
                self.in_flight.setdefault(slot, {})[wire_id] = index
                return index
        return None

    def answered(self, slot: int, wire_id: str) -> int | None:
        """The race a result answers, or None if it is not ours to count."""
        index = self.in_flight.get(slot, {}).pop(wire_id, None)
        if index is None or index in self.done:
            return None
        self.done.add(index)
        return index

    def later(self, slot: int, wire_id: str) -> None:
        """The server was busy: send this race again (first)."""
        index = self.in_flight.get(slot, {}).pop(wire_id, None)
        if index is not None:
            self.queue.appendleft(index)

    def refused(self, slot: int, wire_id: str, message: str, max_attempts: int | None = None
                ) -> bool:
        """The race failed on a server; retry it (True) unless it failed ``max_attempts``
        times (default: the dispatcher's)."""
        index = self.in_flight.get(slot, {}).pop(wire_id, None)
        if index is None:
            return False
        self.attempts[index] += 1
        if self.attempts[index] >= (max_attempts or self.max_attempts):
            self.failed[index] = message
            return False
        self.queue.append(index)
        return True

    def drop(self, slot: int) -> int:
        """The connection is gone: its races go back first; returns how many."""
        lost = self.in_flight.pop(slot, {})
        for index in sorted(lost.values(), reverse=True):
            if index not in self.done:
                self.queue.appendleft(index)
        return len(lost)


@dataclass
class ServerReport:
    """What one server did in one run."""

    url: str
    answered: int = 0
    retried: int = 0
    reconnects: int = 0
    alive: bool = True
    last_error: str | None = None


def describe_connect_error(url: str, exc: BaseException) -> str:
    """One line for a failed connection."""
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


# ------------------------------------------------------------------ the runner


class _Dropped(Exception):
    """This connection is unusable; its races go to other servers."""


_END = object()


class ServerRunner:
    """Run grid races through the servers at ``urls`` (a :data:`analysis.grid.Runner`).

    Args:
        urls: websocket URLs (``ws://HOST:PORT/v1``).
        store: the sample store the servers log to (path or ``postgresql://`` DSN);
            needed for the features table.
        window: run requests in flight per server (capped by the server's limit).
        log_features: send ``features: true`` (the servers log the per-round features,
            so a later run with ``--store`` is answered from their log).
        token: bearer token (default ``$RACEBOUND_TOKEN``).

    After a run, :attr:`reports` holds per-server counts and :attr:`errors` the races
    the servers refused repeatedly (not written; a later run retries them).
    """

    def __init__(self, urls: Sequence[str], store: str | os.PathLike[str] | None = None, *,
                 window: int = 8, log_features: bool = True, token: str | None = None,
                 connect_timeout_s: float = 10.0, reply_timeout_s: float = 120.0,
                 reconnects: int = 3, busy_pause_s: float = 0.05) -> None:
        if not urls:
            raise ServerError("no --server URL given")
        if window < 1:
            raise ServerError("the window must be at least 1")
        self.urls = [check_server_url(u) for u in urls]
        if len(set(self.urls)) != len(self.urls):
            raise ServerError("the same --server URL was given twice")
        self.store = None if store is None else str(store)
        self.window, self.log_features = window, log_features
        self.token = token if token is not None else (os.environ.get(TOKEN_ENV) or None)
        self.connect_timeout_s, self.reply_timeout_s = connect_timeout_s, reply_timeout_s
        self.reconnects, self.busy_pause_s = reconnects, busy_pause_s
        self.reports: dict[str, ServerReport] = {u: ServerReport(u) for u in self.urls}
        self.errors: list[str] = []

    # -- checks before a run -----------------------------------------------------

    def probe(self, tasks: Sequence[RaceTask], fingerprints: Fingerprints) -> list[ServerInfo]:
        """Connect to every server and check it runs our model and offers the grid's
        scenarios, planners, solvers and cost structure; one-line ServerError if not."""
        async def one(url: str) -> ServerInfo:
            ws, info = await self._open(url, tasks, fingerprints)
            await ws.close()
            return info

        async def every() -> list[ServerInfo]:
            return list(await asyncio.gather(*(one(u) for u in self.urls)))

        return asyncio.run(every())

    def check_store(self) -> None:
        """Refuse a store path that does not exist (the servers create theirs at start,
        so a missing file is a typo, and opening it would create an empty log)."""
        path = None if self.store is None else store_file(self.store)
        if path is not None and not os.path.exists(path):
            raise ServerError(f"--store {self.store}: no such sample store (give the one the "
                              "servers log to)")

    async def _open(self, url: str, tasks: Sequence[RaceTask], fingerprints: Fingerprints
                    ) -> tuple[Any, ServerInfo]:
        from websockets.asyncio.client import connect
        from websockets.exceptions import InvalidHandshake, InvalidURI

        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        try:
            async with asyncio.timeout(self.connect_timeout_s):
                ws = await connect(url, additional_headers=headers, max_size=2**22,
                                   open_timeout=self.connect_timeout_s)
                try:
                    await ws.send(json.dumps({"type": "describe", "id": "describe"}))
                    reply = json.loads(await ws.recv())
                except BaseException:
                    await ws.close()
                    raise
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
            raise ServerError(describe_connect_error(url, exc)) from None
        except (ValueError, TypeError):
            await ws.close()
            raise ServerError(f"{url} is not a racebound validation server") from None
        except Exception as exc:  # e.g. closed during the describe exchange
            raise ServerError(describe_connect_error(url, exc)) from None
        if not isinstance(reply, dict) or reply.get("type") != "describe":
            await ws.close()
            raise ServerError(f"{url} is not a racebound validation server")
        info = ServerInfo.from_describe(url, reply)
        try:
            check_server(info, tasks, fingerprints)
        except ServerError:
            await ws.close()
            raise
        return ws, info

    # -- the Runner --------------------------------------------------------------

    def __call__(self, tasks: Sequence[RaceTask], fingerprints: Fingerprints, features: bool
                 ) -> Iterator[RaceRow]:
        if features and self.store is None:
            raise ServerError("the features table is read from the servers' sample store; "
                              "give --store")
        if not tasks:
            return
        from server import open_store
        from server.errors import StoreError
        from server.store import decode_features

        self.check_store()
        store = None
        if features:
            try:
                store = open_store(self.store)
            except StoreError as exc:
                raise ServerError(f"--store {self.store}: {exc}") from None
        answers: queue.Queue[Any] = queue.Queue()
        loop = asyncio.new_event_loop()
        driver = loop.create_task(self._drive(tasks, fingerprints,
                                              features or self.log_features, answers))
        failure: list[BaseException] = []

        def main() -> None:
            try:
                loop.run_until_complete(driver)
            except asyncio.CancelledError:
                pass
            except BaseException as exc:  # surfaced in the caller's thread
                failure.append(exc)
            finally:
                answers.put(_END)

        thread = threading.Thread(target=main, name="grid-servers", daemon=True)
        thread.start()
        try:
            while True:
                item = answers.get()
                if item is _END:
                    break
                index, reply, info = item
                task = tasks[index]
                key = task.key(fingerprints)
                if store is None:
                    yield RaceRow(reply_row(task, key, reply, info.solver_for(task),
                                            fingerprints))
                    continue
                sample = store.get(reply["sample_id"])
                if sample is None:
                    raise ServerError(f"sample {reply['sample_id']} answered by {info.url} "
                                      f"is not in --store {self.store}; give the store "
                                      "those servers log to")
                if sample.features is None:
                    raise ServerError(f"sample {sample.id} in {self.store} has no features")
                out = RaceRow(reply_row(task, key, reply, sample.solver, fingerprints))
                out.features, out.actions = race_features(decode_features(sample.features))
                if len(out.features) != out.row["rounds"]:
                    raise ServerError(f"sample {sample.id} logged {len(out.features)} rounds, "
                                      f"a full race has {out.row['rounds']}")
                yield out
            if failure:
                error = failure[0]
                if isinstance(error, AnalysisError):
                    raise error
                raise ServerError(f"grid through servers failed: {error!r}") from error
        finally:
            if not driver.done():
                loop.call_soon_threadsafe(driver.cancel)
            thread.join()
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()
            if store is not None:
                store.close()

    # -- the event loop side -----------------------------------------------------

    async def _drive(self, tasks: Sequence[RaceTask], fingerprints: Fingerprints, features: bool,
                     answers: "queue.Queue[Any]") -> None:
        from websockets.exceptions import ConnectionClosed

        dispatch = Dispatch(len(tasks))
        changed = asyncio.Event()
        self.errors = []
        self.reports = {u: ServerReport(u) for u in self.urls}
        messages = {i: run_message(t, "", features) for i, t in enumerate(tasks)}

        def poke() -> None:
            changed.set()

        async def pause(seconds: float) -> None:
            """Wait ``seconds`` or until the grid is finished, whichever is first."""
            try:
                async with asyncio.timeout(seconds):
                    while not dispatch.finished:
                        changed.clear()
                        await changed.wait()
            except TimeoutError:
                pass

        async def connection(slot: int, url: str) -> None:
            report = self.reports[url]
            failures, seq = 0, 0
            while not dispatch.finished:
                try:
                    ws, info = await self._open(url, tasks, fingerprints)
                except ServerError as exc:
                    report.alive, report.last_error = False, str(exc)
                    failures += 1
                    if failures > self.reconnects:
                        return
                    await pause(min(0.2 * 2**failures, 2.0))
                    continue
                report.alive, failures = True, 0
                try:
                    async with ws:
                        seq = await pump(ws, slot, seq, info, report)
                except _Dropped as exc:
                    report.alive, report.last_error = False, str(exc)
                    failures += 1
                except (ConnectionClosed, OSError, TimeoutError) as exc:
                    report.alive, report.last_error = False, f"{url}: connection lost: {exc!r}"
                    failures += 1
                except asyncio.CancelledError:
                    dispatch.drop(slot)  # the run is over: nothing is retried
                    raise
                # every other way out: its unanswered races go to the other servers
                report.retried += dispatch.drop(slot)
                poke()
                if dispatch.finished or failures > self.reconnects:
                    return
                report.reconnects += 1
                await pause(min(0.2 * 2**failures, 2.0))

        async def pump(ws: Any, slot: int, seq: int, info: ServerInfo,
                       report: ServerReport) -> int:
            window = max(1, min(self.window, info.max_in_flight))
            while True:
                while dispatch.pending(slot) < window:
                    seq += 1
                    wire_id = f"g{slot}-{seq}"
                    index = dispatch.take(slot, wire_id)
                    if index is None:
                        break
                    await ws.send(json.dumps({**messages[index], "id": wire_id}))
                if not dispatch.pending(slot):
                    if dispatch.finished:
                        return seq
                    changed.clear()
                    if not dispatch.has_work():
                        await changed.wait()
                    continue
                async with asyncio.timeout(self.reply_timeout_s):
                    raw = await ws.recv()
                try:
                    reply = json.loads(raw)
                    wire_id = str(reply.get("id"))
                except (TypeError, ValueError, AttributeError):
                    raise _Dropped(f"{info.url} sent a frame that is not a JSON object"
                                   ) from None
                kind, code = reply.get("type"), reply.get("code")
                if kind == "result":
                    index = dispatch.answered(slot, wire_id)
                    if index is not None:
                        report.answered += 1
                        answers.put((index, reply, info))
                elif kind == "error" and code in ("busy", "shutting_down"):
                    dispatch.later(slot, wire_id)
                    report.retried += 1
                    if code == "shutting_down":
                        raise _Dropped(f"{info.url} is shutting down")
                    await asyncio.sleep(self.busy_pause_s)  # back-off, not synchronisation
                elif kind == "error" and code in ("race_failed", "timeout", "internal_error"):
                    message = f"{info.url}: {code}: {reply.get('message')}"
                    # a server's own failure is retried once, then that race is failed
                    limit = 2 if code == "internal_error" else None
                    if dispatch.refused(slot, wire_id, message, limit):
                        report.retried += 1
                    else:
                        self.errors.append(message)
                elif kind == "error" and wire_id in dispatch.in_flight.get(slot, {}):
                    raise ServerError(f"{info.url} refused a grid race: {code}: "
                                      f"{reply.get('message')}")
                poke()

        conns = [asyncio.create_task(connection(i, u)) for i, u in enumerate(self.urls)]
        try:
            done, _ = await asyncio.wait(conns, return_when=asyncio.FIRST_EXCEPTION)
            for task in done:
                task.result()  # a fatal error of one connection ends the run
            if not dispatch.finished:
                lost = "; ".join(r.last_error or f"{r.url}: gone" for r in
                                 self.reports.values())
                raise ServerError(f"no server left with {dispatch.count - len(dispatch.done)}"
                                  f" race(s) to run ({lost}); run again to resume")
        finally:
            for task in conns:
                task.cancel()
            await asyncio.gather(*conns, return_exceptions=True)


__all__ = ["Dispatch", "ServerError", "ServerInfo", "ServerReport", "ServerRunner",
           "check_server", "check_server_url", "reply_row", "run_message"]
