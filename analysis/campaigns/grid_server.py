"""Grid races through running validation servers (``racebound grid --server URL ...``).

:class:`ServerRunner` is a :data:`analysis.campaigns.grid.Runner`:
:func:`analysis.campaigns.grid.run_grid` drives it exactly as it drives the local process pool, so the run directory, its
chunks, resumption and the progress line are the same code. The races are a work queue
(:class:`GridQueue`) on the one driver of servers, :func:`sembas_client.pipeline.drive`
(pipelined over every server; a dropped server's races go to the others, and a race
that failed or timed out is not written, a later run retries it). The driver runs on an
event loop in a thread of its own and hands answers to the caller's thread
(:func:`server.runners.batch.thread_stream`, as a local grid's runner does).

Each race is a :class:`~sim.case.RaceCase`: its ``run`` message is the case's wire form
(:meth:`~sim.case.RaceCase.to_wire`), and its row is built by
:func:`analysis.campaigns.grid.race_row` from the case and the answer, as a local race's is. What
a ``result`` message does not carry: the solver (the sample store's row when
``--store`` is given, else the planner's ``default_solver`` from the server's
``describe``, to which the server resolves an omitted solver) and the rounds (every grid
race is a full race of the model whose fingerprint we checked, so it is that model's
``rounds``; with ``--store`` it is checked against the logged feature record).

The features table comes from the servers' shared sample store: requests carry
``features: true`` (so the servers log the per-round features) and each answer's
``sample_id`` is looked up there (a cached answer's row points at the row that ran the
race; :meth:`server.store.SampleStore.get` joins it).
"""

from __future__ import annotations

import asyncio
import os
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import sim
from sembas_client.errors import DriverError
from sembas_client.pipeline import Job, check_urls, drive, open_server
from server.runners.batch import thread_stream
from sim.case import RaceCase
from sim.wire import DescribeReply, ResultMessage

from analysis.errors import AnalysisError
from analysis.campaigns.grid import Fingerprints, RaceRow, race_features, race_key, race_row

#: Label stored with every grid sample in the servers' log (``phase``). No
#: ``exploration`` label: the log's explorations are what the report explains.
PHASE = "grid"


class GridServerError(AnalysisError):
    """The grid could not be run through the given servers."""


# ------------------------------------------------------------------ pure helpers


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
    def from_describe(cls, url: str, msg: DescribeReply) -> ServerInfo:
        return cls(url, dict(msg.fingerprints), frozenset(msg.scenarios),
                   {name: (tuple(p.solvers), p.default_solver)
                    for name, p in msg.planners.items()},
                   {name: c.g for name, c in msg.cost_structures.items()},
                   msg.weight_bounds, int(msg.limits["max_in_flight_per_connection"]))

    def solver_for(self, task: RaceCase) -> str | None:
        """The solver this server runs ``task`` with."""
        return task.solver or self.solvers[task.planner][1]


def check_server(info: ServerInfo, tasks: Sequence[RaceCase], fingerprints: Fingerprints
                 ) -> None:
    """Refuse a server that would run other races than the local pool would."""
    for rules in sorted({t.rules for t in tasks}):
        theirs = info.fingerprints.get(rules)
        if theirs is None:
            raise GridServerError(f"{info.url} does not offer rule set {rules!r}")
        if theirs != fingerprints[rules]:
            raise GridServerError(f"{info.url} runs model {theirs} under rule set {rules!r}, "
                              f"this is model {fingerprints[rules]}; its races would not "
                              "match this run directory")
    lo, hi = info.weight_bounds
    for task in {(t.scenario, t.planner, t.solver, t.cost_structure): t for t in tasks}.values():
        if task.scenario not in info.scenarios:
            raise GridServerError(f"{info.url} does not offer scenario {task.scenario!r}")
        if task.planner not in info.solvers:
            raise GridServerError(f"{info.url} does not offer planner {task.planner!r}")
        offered = info.solvers[task.planner][0]
        if task.solver is not None and task.solver not in offered:
            raise GridServerError(f"{info.url} does not offer solver {task.solver!r} for "
                              f"planner {task.planner!r}")
        if task.cost_structure not in info.cost_structures:
            raise GridServerError(f"{info.url} does not offer cost structure "
                              f"{task.cost_structure!r}")
    outside = sorted({w for t in tasks for w in t.weights if not lo <= w <= hi})
    if outside:
        raise GridServerError(f"{info.url} accepts weights in [{lo:g}, {hi:g}]; the grid has "
                          f"{', '.join(f'{w:g}' for w in outside[:3])}")


def run_message(task: RaceCase, features: bool) -> dict[str, Any]:
    """The ``run`` request's fields of one grid race: the case's wire form (a full race),
    asking for its features to be logged when ``features``, labelled as the grid's."""
    return {**task.with_(features=bool(features)).to_wire(), "phase": PHASE}


def reply_row(task: RaceCase, key: str, reply: ResultMessage, solver: str | None,
              fingerprints: Fingerprints, rounds: int = sim.DEFAULT_CONFIG.rounds
              ) -> dict[str, Any]:
    """The races-table row of one ``result`` message (see the module notes for the
    columns a result message does not carry)."""
    fingerprint = fingerprints[task.rules]
    if reply.fingerprint != fingerprint:
        raise GridServerError(f"a server answered with model {reply.fingerprint}, this is "
                              f"model {fingerprint} (rule set {task.rules!r})")
    if reply.stopped_early:
        raise GridServerError("a server stopped a full grid race early")
    return race_row(key, task.with_(solver=solver), reply.outcome, rounds, reply.fingerprint,
                    reply.elapsed_ms)


class GridQueue:
    """The grid's races as a work queue; no I/O. Every race is sent once (the driver
    resends dropped ones); answers go to ``answer((index, result))``, failures to
    :attr:`failures` (those races are not written; a later run retries them)."""

    def __init__(self, messages: Sequence[Mapping[str, Any]],
                 answer: Callable[[Any], None]) -> None:
        self.messages, self.answer = messages, answer
        self.todo = deque(range(len(messages)))
        self.left = len(messages)
        self.failures: list[str] = []

    @property
    def done(self) -> bool:
        return self.left == 0

    def next(self) -> Job | None:
        if not self.todo:
            return None
        index = self.todo.popleft()
        return Job(index, self.messages[index])

    def answered(self, job: Job, result: ResultMessage, server: str) -> None:
        self.left -= 1
        self.answer((job.ref, result))

    def failed(self, job: Job, reason: str) -> None:
        self.left -= 1
        self.failures.append(reason)


class ServerRunner:
    """Run grid races through the servers at ``urls`` (a :data:`analysis.campaigns.grid.Runner`).

    ``store``: the sample store the servers log to (path or DSN), needed for the
    features table; ``log_features``: ask the servers to log features (so a later run
    with ``--store`` is answered from their log); ``token`` defaults to
    ``$RACEBOUND_TOKEN``; ``window`` and ``limits`` go to :func:`~sembas_client.pipeline.drive`.
    After a run, :attr:`reports` holds per-server counts and :attr:`errors` the races
    that failed on the servers (not written; a later run retries them)."""

    def __init__(self, urls: Sequence[str], store: str | os.PathLike[str] | None = None, *,
                 window: int = 8, log_features: bool = True, token: str | None = None,
                 **limits: Any) -> None:
        if window < 1:
            raise GridServerError("the window must be at least 1")
        self.urls = check_urls(urls)  # DriverError: one line, as the CLI prints it
        self.store = None if store is None else str(store)
        self.window, self.log_features, self.limits = window, log_features, limits
        self.token = token
        self.reports: dict[str, Any] = {}
        self.errors: list[str] = []

    # -- checks before a run -----------------------------------------------------

    def probe(self, tasks: Sequence[RaceCase], fingerprints: Fingerprints) -> list[ServerInfo]:
        """Connect to every server and check it runs our model and offers the grid's
        scenarios, planners, solvers and cost structure; one-line error if not."""
        async def one(url: str) -> ServerInfo:
            ws, reply = await open_server(url, token=self.token,
                                          timeout_s=self.limits.get("connect_timeout_s", 10))
            await ws.close()
            info = ServerInfo.from_describe(url, reply)
            check_server(info, tasks, fingerprints)
            return info

        async def every() -> list[ServerInfo]:
            return list(await asyncio.gather(*(one(u) for u in self.urls)))

        return asyncio.run(every())

    def check_store(self) -> None:
        """Refuse a store path that does not exist (the servers create theirs at start,
        so a missing file is a typo, and opening it would create an empty log)."""
        from server.errors import StoreError
        from server.store_url import parse_store_url

        if self.store is None:
            return
        try:
            path = parse_store_url(self.store).path
        except StoreError as exc:
            raise GridServerError(f"--store {self.store}: {exc}") from None
        if path is not None and not os.path.exists(path):
            raise GridServerError(f"--store {self.store}: no such sample store (give the one "
                                  "the servers log to)")

    # -- the Runner --------------------------------------------------------------

    def __call__(self, tasks: Sequence[RaceCase], fingerprints: Fingerprints, features: bool
                 ) -> Iterator[RaceRow]:
        if features and self.store is None:
            raise GridServerError("the features table is read from the servers' sample "
                                  "store; give --store")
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
                raise GridServerError(f"--store {self.store}: {exc}") from None
        infos: dict[str, ServerInfo] = {}

        def on_open(url: str, reply: DescribeReply) -> None:
            info = ServerInfo.from_describe(url, reply)
            check_server(info, tasks, fingerprints)
            if infos and info.solvers != next(iter(infos.values())).solvers:
                raise GridServerError(f"{url} offers other solvers than "
                                      f"{next(iter(infos))}: rows would not agree")
            infos.setdefault(url, info)

        async def run(put: Callable[[Any], None]) -> None:
            grid = GridQueue([run_message(t, features or self.log_features) for t in tasks],
                             put)
            self.errors = grid.failures
            reports = await drive(grid, self.urls, token=self.token, window=self.window,
                                  on_open=on_open, **self.limits)
            self.reports = {r.url: r for r in reports}

        try:
            for index, reply in thread_stream(run, name="grid-servers"):
                task = tasks[index]
                info = next(iter(infos.values()))
                yield self._row(task, race_key(task, fingerprints), reply, info, fingerprints,
                                store, decode_features)
        except AnalysisError:
            raise
        except DriverError as error:
            raise GridServerError(f"{error}; run again to resume") from None
        except Exception as error:  # deliberate: whatever stopped the driver, one line
            raise GridServerError(f"grid through servers failed: {error!r}") from error
        finally:
            if store is not None:
                store.close()

    def _row(self, task: RaceCase, key: str, reply: ResultMessage, info: ServerInfo,
             fingerprints: Fingerprints, store: Any, decode_features: Any) -> RaceRow:
        if store is None:
            return RaceRow(reply_row(task, key, reply, info.solver_for(task), fingerprints))
        sample = store.get(reply.sample_id)
        if sample is None:
            raise GridServerError(f"sample {reply.sample_id} answered by a server is not in "
                                  f"--store {self.store}; give the store those servers log to")
        if sample.features is None:
            raise GridServerError(f"sample {sample.id} in {self.store} has no features")
        out = RaceRow(reply_row(task, key, reply, sample.case.solver, fingerprints))
        out.features, out.actions = race_features(decode_features(sample.features))
        if len(out.features) != out.row["rounds"]:
            raise GridServerError(f"sample {sample.id} logged {len(out.features)} rounds, a "
                                  f"full race has {out.row['rounds']}")
        return out


__all__ = ["GridQueue", "GridServerError", "ServerInfo", "ServerRunner", "check_server",
           "reply_row", "run_message"]
