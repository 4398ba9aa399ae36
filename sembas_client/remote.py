"""Explorations classified by racebound servers: work queues on the one driver.

:class:`ExplorationQueue` turns ask/tell explorers into one work queue for
:func:`~sembas_client.pipeline.drive`. Each explorer keeps at most its look-ahead K
requests out, so the record depends on the seed and K, never on the servers or their
timing; a race that failed is told as a failed sample (:meth:`Explorer.tell`) and the
exploration goes on. :class:`RemoteClassifier` is the bridge's one-point-at-a-time form.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from sim.wire import METRICS, ResultMessage

from .errors import DriverError, InvalidInputError
from .explorer import Explorer, ExplorerStatus
from .pipeline import Job, ServerReport, drive
from .record import ExplorationRecord
from .structs import Request


def _check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise InvalidInputError(f"metric must be one of {', '.join(METRICS)}, got {metric!r}")


@dataclass
class RemoteExploration:
    """One exploration to run remotely: ``name`` (logged by the server), the explorer,
    the ``run`` fields (scenario, planner, metrics...; the queue adds weights,
    exploration and phase) and the target ``metric``. ``failures``: why each failed
    sample failed; ``per_server``: answers by server URL."""

    name: str
    explorer: Explorer
    request: Mapping[str, Any]
    metric: str
    failures: list[str] = field(default_factory=list)
    per_server: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_metric(self.metric)
        for key in ("type", "id", "weights", "exploration", "phase"):
            if key in self.request:
                raise InvalidInputError(f"request fields may not set {key!r}; the driver does")

    def job(self, req: Request) -> Job:
        weights = [float(w) for w in self.explorer.domain.to_weights(req.point)]
        return Job((self, req), {**self.request, "weights": weights, "exploration": self.name,
                                 "phase": req.phase.label})


@dataclass(frozen=True)
class ExplorationProgress:
    """Snapshot handed to ``on_progress`` after every classification."""

    name: str
    status: ExplorerStatus
    total_samples: int
    elapsed_s: float


@dataclass(frozen=True)
class RemoteResult:
    records: dict[str, ExplorationRecord]
    #: exploration name -> why its failed samples failed (only explorations with some)
    failures: dict[str, list[str]]
    servers: tuple[ServerReport, ...]
    elapsed_s: float


class ExplorationQueue:
    """Several explorations as one work queue (no I/O), one request from each in turn;
    after ``samples_budget`` requests (all together) it is done once their answers are in."""

    def __init__(self, explorations: Sequence[RemoteExploration],
                 samples_budget: int | None = None,
                 on_progress: Callable[[ExplorationProgress], None] | None = None) -> None:
        names = [e.name for e in explorations]
        if len(set(names)) != len(names):
            raise InvalidInputError("exploration names must be unique")
        self.explorations = list(explorations)
        self.budget, self.on_progress = samples_budget, on_progress
        self.issued = self.told = self.outstanding = 0
        self._turn = 0
        self._started = time.monotonic()

    @property
    def budget_spent(self) -> bool:
        return self.budget is not None and self.issued >= self.budget

    @property
    def done(self) -> bool:
        if all(e.explorer.done for e in self.explorations):
            return True
        return self.budget_spent and self.outstanding == 0

    def next(self) -> Job | None:
        if self.budget_spent:
            return None
        count = len(self.explorations)
        for offset in range(count):
            ex = self.explorations[(self._turn + offset) % count]
            if ex.explorer.done:
                continue
            asked = ex.explorer.ask(1)
            if asked:
                self._turn = (self._turn + offset + 1) % count
                self.issued += 1
                self.outstanding += 1
                return ex.job(asked[0])
        return None

    def answered(self, job: Job, result: ResultMessage, server: str) -> None:
        ex, req = job.ref
        ex.per_server[server] = ex.per_server.get(server, 0) + 1
        self._tell(ex, req, result.classification(ex.metric), None)

    def failed(self, job: Job, reason: str) -> None:
        ex, req = job.ref
        self._tell(ex, req, None, reason)

    def _tell(self, ex: RemoteExploration, req: Request, cls: bool | None,
              failure: str | None) -> None:
        self.outstanding -= 1
        if ex.explorer.done:
            return  # an answer the finished exploration no longer needs
        if failure is not None:
            ex.failures.append(failure)
            ex.explorer.tell(req.id, failed=True)
        else:
            ex.explorer.tell(req.id, cls)
        self.told += 1
        if self.on_progress is not None:
            self.on_progress(ExplorationProgress(ex.name, ex.explorer.status(), self.told,
                                                 time.monotonic() - self._started))


async def explore_remote(explorations: Sequence[RemoteExploration], urls: Sequence[str], *,
                         token: str | None = None, window: int = 8,
                         samples_budget: int | None = None,
                         on_progress: Callable[[ExplorationProgress], None] | None = None,
                         **limits: Any) -> RemoteResult:
    """Drive ``explorations`` to completion (or ``samples_budget``) through ``urls``
    (``limits``: :func:`~sembas_client.pipeline.drive`'s). Every record (an unfinished
    one is resumable), failed samples' reasons, per-server counts; DriverError if no
    server is left with work remaining."""
    queue = ExplorationQueue(explorations, samples_budget, on_progress)
    reports = await drive(queue, urls, token=token, window=window, **limits)
    return RemoteResult(
        records={e.name: ExplorationRecord.from_explorer(e.explorer) for e in explorations},
        failures={e.name: list(e.failures) for e in explorations if e.failures},
        servers=tuple(reports), elapsed_s=time.monotonic() - queue._started)


class _PointQueue:
    """Points submitted one by one from outside (the bridge), answered by futures."""

    def __init__(self) -> None:
        self.waiting: deque[Job] = deque()
        self.closed = False

    @property
    def done(self) -> bool:
        return self.closed

    def next(self) -> Job | None:
        return self.waiting.popleft() if self.waiting else None

    def answered(self, job: Job, result: ResultMessage, server: str) -> None:
        metric, future = job.ref
        if not future.done():
            future.set_result(result.classification(metric))

    def failed(self, job: Job, reason: str) -> None:
        _, future = job.ref
        if not future.done():
            future.set_result(None)


class RemoteClassifier:
    """Servers as an async classifier of normalised points (the bridge): ``await
    classifier(point)`` runs it with ``request`` fields and returns the ``metric`` class;
    a failed race is False (as :meth:`Explorer.tell` reads it), counted in ``failed``.
    ``phase`` and ``exploration`` (log labels) may change between calls."""

    def __init__(self, urls: Sequence[str], request: Mapping[str, Any], metric: str,
                 domain: Any, *, token: str | None = None, **limits: Any) -> None:
        _check_metric(metric)
        self.urls, self.request, self.metric, self.domain = list(urls), dict(request), metric, domain
        self.exploration: str | None = None
        self.phase: str | None = None
        self.failed = 0
        self._token, self._limits = token, limits
        self._queue = _PointQueue()
        self._wake = asyncio.Event()
        self._driver: asyncio.Task[list[ServerReport]] | None = None

    async def __call__(self, point: Any) -> bool:
        if self._driver is None:
            self._driver = asyncio.create_task(drive(
                self._queue, self.urls, token=self._token, window=1, wake=self._wake,
                **self._limits))
        labels = {k: v for k, v in (("exploration", self.exploration),
                                    ("phase", self.phase)) if v}
        fields = {**self.request, **labels,
                  "weights": [float(w) for w in self.domain.to_weights(point)]}
        future: asyncio.Future[bool | None] = asyncio.get_running_loop().create_future()
        self._queue.waiting.append(Job((self.metric, future), fields))
        self._wake.set()
        await asyncio.wait((future, self._driver), return_when=asyncio.FIRST_COMPLETED)
        if not future.done():
            self._driver.result()  # the driver ended: raises why
            raise DriverError("the servers' driver ended")
        cls = future.result()
        if cls is None:
            self.failed += 1
        return bool(cls)

    async def close(self) -> None:
        self._queue.closed = True
        self._wake.set()
        if self._driver is not None:
            await asyncio.gather(self._driver, return_exceptions=True)
