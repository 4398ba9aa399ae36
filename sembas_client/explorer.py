"""The ask/tell boundary explorer: orchestrates the stages, does no I/O.

Usage::

    explorer = Explorer(ExplorerConfig())
    while explorer.phase is not Phase.DONE:
        for request in explorer.ask():
            explorer.tell(request.id, classify(request.point))

Determinism: classifications are *applied* strictly in request-id order (a tell
that arrives early is buffered), and new requests are generated only when a
result is applied. The request stream is therefore a function of the config and
the classes alone, whatever order or timing a driver tells them in; that is
what makes resume-by-replay (``to_state`` / ``from_state``) exact.

Parallelism: global search hands out `global_batch` requests at once; surface
refinement and mesh exploration keep up to `parallel_paths` adherers in flight,
one outstanding request each. Surface search (bisection) is inherently serial.
``ExplorerConfig.with_lookahead(K)`` sets both to K: a fixed look-ahead, part of the
configuration, so the record depends on the seed and K and never on how many
workers answer (K = 1 is the paper's sequential exploration).
"""

from __future__ import annotations

import enum
import heapq
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .adherers import Adherer, AdhererFactory, adherer_factory_for
from .config import ExplorerConfig
from .domain import Domain
from .errors import (
    BoundaryLost,
    DuplicateTellError,
    ExplorationError,
    InvalidClassError,
    OutOfDomain,
    StateError,
    UnknownRequestError,
)
from .global_search import GlobalSearch
from .mesh import MeshExplorer, Path
from .refinement import SurfaceRefinement
from .structs import (ClassifiedSample, FloatArray, FoundBoundary, Halfspace, Phase, Request,
                      Stage, as_point)
from .surface_search import BisectionSurfaceSearch
from .volume import Envelope, estimate_volume

STATE_FORMAT = "racebound.sembas_client.explorer_state"
STATE_VERSION = 1
#: The explorer's arithmetic, recorded in every state: bumped whenever a change of the
#: geometry's arithmetic (an order of operations, a math function) can move a point's last
#: bits, so that a state saved by other arithmetic is refused instead of being resumed
#: into a record that neither arithmetic produces. "fixed-order-1": fixed-order sums, the
#: C library's math functions, no BLAS (issue 23); states before it carry no tag.
ARITHMETIC = "fixed-order-1"


class DoneReason(enum.Enum):
    BOUNDARY_COMPLETE = "boundary_complete"
    """The target number of boundary points was reached."""
    BOUNDARY_SATURATED = "boundary_saturated"
    """The path queue ran empty: the reachable boundary is covered."""
    ALL_TARGET = "all_target"
    """Global search found no non-target sample (volume 1.0, no boundary)."""
    NO_TARGET = "no_target"
    """Global search found no target sample (volume 0.0, no boundary)."""
    SAMPLE_BUDGET = "sample_budget"
    """config.max_samples classifications were used."""


@dataclass(frozen=True)
class ExplorerStatus:
    """A snapshot for progress displays."""

    phase: Phase
    samples: int
    """Classifications told so far."""
    samples_per_stage: Mapping[str, int]
    boundary_points: int
    queue_length: int
    outstanding: int
    """Requests handed out by ask() and not told yet."""
    paths_lost: int
    paths_out_of_domain: int
    paths_skipped: int
    done_reason: DoneReason | None
    used: int = 0
    """Samples that count (the record's): ``samples`` less the answers to requests made
    obsolete meanwhile, whose arrival depends on timing."""


class _Task:
    """A sequential stage (bisection or an adherer) with at most one request out."""

    __slots__ = ("key", "machine", "samples", "stage")

    def __init__(self, stage: Stage, machine: Adherer | BisectionSurfaceSearch,
                 key: int | Path | None) -> None:
        self.stage = stage
        self.machine = machine
        self.key = key
        self.samples = 0


_GS = "global_search"


class _Entry:
    __slots__ = ("asked", "cls", "owner", "request")

    def __init__(self, request: Request, owner: _Task | str | None) -> None:
        self.request = request
        self.owner = owner
        self.asked = False
        self.cls: bool | None = None


class Explorer:
    """One exploration of the boundary of a classifier over [0, 1]^N."""

    def __init__(self, config: ExplorerConfig | None = None, domain: Domain | None = None,
                 adherer_factory: AdhererFactory | None = None) -> None:
        self.config = config if config is not None else ExplorerConfig()
        self.domain = domain if domain is not None else Domain.default_for(self.config.dims)
        if self.domain.dims != self.config.dims:
            raise StateError(f"domain has {self.domain.dims} dimensions, config.dims is "
                             f"{self.config.dims}")
        cfg = self.config
        self._factory = adherer_factory or adherer_factory_for(cfg)
        self._phase = Phase.GLOBAL_SEARCH
        self._done_reason: DoneReason | None = None
        self._next_id = 0
        self._entries: dict[int, _Entry] = {}
        self._order: deque[int] = deque()
        self._unasked: deque[int] = deque()
        self._history: dict[int, ClassifiedSample] = {}
        self._unused = 0
        self._issued_live = 0
        self._stage_counts = {s.value: 0 for s in Stage}
        self._gs = GlobalSearch(cfg.dims, cfg.max_global_samples, cfg.global_sampler, cfg.seed,
                                cfg.global_initial_points)
        self._gs_in_flight = 0
        self._surface: _Task | None = None
        self._refinement: SurfaceRefinement | None = None
        self._root_samples = 0
        self._active: list[_Task] = []
        self._mesh = MeshExplorer(cfg.dims, cfg.jump_distance, cfg.margin, self._factory)
        self._samples_per_point: list[int] = []
        self._lost = 0
        self._out_of_domain = 0
        self._volume_cache: float | None = None
        self._schedule()

    # ----------------------------------------------------------------- ask / tell
    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def done(self) -> bool:
        return self._phase is Phase.DONE

    @property
    def done_reason(self) -> DoneReason | None:
        return self._done_reason

    def ask(self, limit: int | None = None) -> list[Request]:
        """Requests not handed out before (never duplicates), in id order; at most
        `limit`. Empty when DONE or when every pending request is out."""
        out: list[Request] = []
        while self._unasked and (limit is None or len(out) < limit):
            entry = self._entries[self._unasked.popleft()]
            entry.asked = True
            out.append(entry.request)
        return out

    def outstanding(self) -> list[Request]:
        """Requests handed out by ask() whose class has not been told."""
        return [e.request for e in self._entries.values() if e.asked and e.cls is None]

    def tell(self, request_id: int, cls: bool | int | np.bool_ | None = None, *,
             failed: bool = False) -> None:
        """Record the class of an asked request, or with ``failed=True`` (and no class)
        that it could not be classified (its race failed). A failed sample counts as
        outside the target mode, the conservative reading: a race that cannot be run is
        no evidence of success, so every stage treats it as a non-target sample and
        failures can only shrink the estimated target region. It is recorded with
        ``failed`` set, so records and summaries show how many there were.

        Raises UnknownRequestError for an id ask() never returned, DuplicateTellError
        for one already told, and InvalidClassError for a class that is not a bool/0/1
        (or a class given together with ``failed``). Late answers to requests made
        obsolete (e.g. the rest of a global-search batch) are recorded as unused."""
        if failed and cls is not None:
            raise InvalidClassError(cls)
        value = False if failed else _coerce_class(cls)
        entry = self._entries.get(request_id)
        if entry is None:
            if request_id in self._history:
                raise DuplicateTellError(request_id, "its class was already told")
            raise UnknownRequestError(request_id, "no such request was handed out by ask()")
        if not entry.asked:
            raise UnknownRequestError(request_id, "not handed out by ask() yet")
        if entry.cls is not None:
            raise DuplicateTellError(request_id, "its class was already told")
        entry.cls = value
        req = entry.request
        self._stage_counts[req.stage.value] += 1
        used = entry.owner is not None
        self._history[req.id] = ClassifiedSample(req.id, req.point, value, req.stage, used, failed)
        if not used:
            self._unused += 1
            del self._entries[request_id]
            return
        self._drain()

    # ------------------------------------------------------------------ results
    @property
    def boundary(self) -> list[Halfspace]:
        return list(self._mesh.boundary)

    @property
    def samples(self) -> list[ClassifiedSample]:
        """Every told sample, in id order."""
        return [self._history[i] for i in sorted(self._history)]

    @property
    def samples_per_boundary_point(self) -> list[int]:
        """Samples spent on each boundary halfspace (root: surface search + refinement)."""
        return list(self._samples_per_point)

    @property
    def samples_per_stage(self) -> dict[str, int]:
        return dict(self._stage_counts)

    def status(self) -> ExplorerStatus:
        return ExplorerStatus(
            phase=self._phase, samples=len(self._history),
            samples_per_stage=dict(self._stage_counts),
            boundary_points=len(self._mesh.boundary), queue_length=self._mesh.queue_length,
            outstanding=sum(1 for e in self._entries.values() if e.asked and e.cls is None),
            paths_lost=self._lost, paths_out_of_domain=self._out_of_domain,
            paths_skipped=self._mesh.skipped, done_reason=self._done_reason,
            used=len(self._history) - self._unused)

    def envelope(self) -> Envelope:
        """The target region the current boundary predicts."""
        empty_is_target = (self._done_reason is DoneReason.ALL_TARGET
                           or (self._gs.first_target is not None
                               and self._gs.first_non_target is None))
        return Envelope.from_halfspaces(self._mesh.boundary, self.config.dims,
                                        empty_is_target, self.config.volume_neighbours)

    def volume(self) -> float:
        """Estimated share of [0, 1]^N in the target mode (cached once DONE)."""
        if self._volume_cache is not None:
            return self._volume_cache
        vol = estimate_volume(self.envelope(), self.config.volume_samples, self.config.seed)
        if self.done:
            self._volume_cache = vol
        return vol

    # -------------------------------------------------------------- persistence
    def to_state(self) -> dict[str, Any]:
        """JSON-ready state: config, domain and every told sample. Requests that were
        out but not told are simply re-issued after a resume."""
        return {
            "format": STATE_FORMAT, "version": STATE_VERSION, "arithmetic": ARITHMETIC,
            "config": self.config.to_json(), "domain": self.domain.to_json(),
            "samples": [[s.id, [float(c) for c in s.point], bool(s.cls), *(["failed"] *
                         s.failed)] for s in self.samples],
        }

    @classmethod
    def from_state(cls, state: Any) -> Explorer:
        """Rebuild an explorer by deterministically replaying the recorded samples.
        Raises StateError if the state is malformed or the replay diverges (a
        recorded sample is never re-requested, or at a different point)."""
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise StateError(f"not an explorer state (expected format {STATE_FORMAT!r})")
        if state.get("version") != STATE_VERSION:
            raise StateError(f"unsupported explorer state version {state.get('version')!r}")
        check_state_arithmetic(state)
        try:
            config = ExplorerConfig.from_json(state["config"])
            domain = Domain.from_json(state["domain"])
            recorded = {int(i): (np.asarray(p, dtype=np.float64), bool(c), failed == ["failed"])
                        for i, p, c, *failed in state["samples"]}
        except (KeyError, TypeError, ValueError) as exc:
            raise StateError(f"malformed explorer state: {exc}") from exc
        explorer = cls(config, domain)
        explorer._replay(recorded)
        return explorer

    def _replay(self, recorded: dict[int, tuple[FloatArray, bool, bool]]) -> None:
        # Tell in id order, asking again after every tell: a request the replay issues
        # is then asked before anything else is applied, as every recorded one was
        # (it was told), so none is withdrawn unasked by a later cancellation (the
        # original driver may well have asked the rest of a global-search batch before
        # the sample that ended global search was applied).
        remaining = set(recorded)
        held: list[int] = []
        pending = [req.id for req in self.ask()]
        requests = {rid: self._entries[rid].request for rid in pending}
        heapq.heapify(pending)
        while pending and remaining:
            rid = heapq.heappop(pending)
            req = requests.pop(rid)
            if rid not in recorded:
                held.append(rid)
                continue
            point, value, failed = recorded[rid]
            if point.shape != req.point.shape or not np.allclose(point, req.point,
                                                                 rtol=0, atol=1e-12):
                raise StateError(f"replay diverged at request {rid}: recorded point "
                                 f"{point.tolist()} but the explorer asked "
                                 f"{req.point.tolist()}")
            self.tell(rid, None if failed else value, failed=failed)
            remaining.discard(rid)
            for new in self.ask():
                requests[new.id] = new
                heapq.heappush(pending, new.id)
        held.extend(sorted(pending))
        if remaining:
            raise StateError(f"replay diverged: recorded requests {sorted(remaining)[:5]} "
                             "were never asked (different config or code version)")
        # Requests that were out when the state was saved go back to the queue; those
        # made obsolete meanwhile are dropped (their answer would count for nothing).
        for i in held:
            if i in self._entries and self._entries[i].owner is None:
                del self._entries[i]
        still_out = [i for i in held if i in self._entries and self._entries[i].cls is None]
        for i in reversed(still_out):
            self._entries[i].asked = False
            self._unasked.appendleft(i)

    # ---------------------------------------------------------------- internals
    def _can_issue(self) -> bool:
        return self.config.max_samples is None or self._issued_live < self.config.max_samples

    def _issue(self, point: FloatArray, owner: _Task | str, stage: Stage) -> None:
        req = Request(self._next_id, point, stage)
        self._next_id += 1
        self._entries[req.id] = _Entry(req, owner)
        self._order.append(req.id)
        self._unasked.append(req.id)
        self._issued_live += 1

    def _cancel_where(self, predicate: Any) -> None:
        """Make matching pending requests obsolete: unasked ones are withdrawn, asked
        ones stay known so their late tell is recorded as unused.

        Each gives its place under ``max_samples`` back, whether it had been asked, told
        or neither: which of those it is depends on the driver's timing, and the cap
        must not (it counts the samples that can still count, so a capped record is a
        function of the config and the classes, resumed or not)."""
        for rid in list(self._order):
            entry = self._entries[rid]
            if not predicate(entry):
                continue
            self._order.remove(rid)
            self._issued_live -= 1
            if entry.cls is not None:
                # Told but not applied yet (buffered): it no longer influences anything.
                old = self._history[rid]
                self._unused += 1
                self._history[rid] = ClassifiedSample(old.id, old.point, old.cls, old.stage, False,
                                            old.failed)
                del self._entries[rid]
            elif not entry.asked:
                self._unasked.remove(rid)
                del self._entries[rid]
            else:
                entry.owner = None

    def _drain(self) -> None:
        while self._order and self._entries[self._order[0]].cls is not None:
            entry = self._entries.pop(self._order.popleft())
            assert entry.cls is not None
            self._apply(entry, entry.cls)
            self._schedule()

    def _apply(self, entry: _Entry, cls: bool) -> None:
        owner = entry.owner
        if owner == _GS:
            self._gs_in_flight -= 1
            pair = self._gs.observe(entry.request.point, cls)
            if pair is not None and self._phase is Phase.GLOBAL_SEARCH:
                self._cancel_where(lambda e: e.owner == _GS)
                self._gs_in_flight = 0
                self._phase = Phase.SURFACE_SEARCH
                search = BisectionSurfaceSearch(pair, self.config.jump_distance,
                                                self.config.surface_max_samples)
                self._surface = _Task(Stage.SURFACE_SEARCH, search, None)
                self._start(self._surface)
            elif self._gs.exhausted:
                self._finish(DoneReason.ALL_TARGET if self._gs.first_non_target is None
                             else DoneReason.NO_TARGET)
            return
        assert isinstance(owner, _Task)
        task = owner
        task.samples += 1
        try:
            state = task.machine.observe(cls)
        except ExplorationError as exc:
            self._task_ended(task, None, exc)
            return
        if isinstance(state, FoundBoundary):
            self._task_ended(task, state.halfspace, None)
        else:
            self._start(task)

    def _start(self, task: _Task) -> None:
        """Issue the task's next request (or end it if it finished or left the domain)."""
        state = task.machine.state
        if isinstance(state, FoundBoundary):
            self._task_ended(task, state.halfspace, None)
            return
        if not self._can_issue():
            return  # budget spent: the task stays idle and _schedule ends the exploration
        try:
            point = task.machine.sample_next()
        except OutOfDomain as exc:
            self._task_ended(task, None, exc)
            return
        self._issue(point, task, task.stage)

    def _task_ended(self, task: _Task, found: Halfspace | None,
                    error: ExplorationError | None) -> None:
        if task in self._active:
            self._active.remove(task)
        if isinstance(error, BoundaryLost):
            self._lost += 1
        elif isinstance(error, OutOfDomain):
            self._out_of_domain += 1
        if task.stage is Stage.SURFACE_SEARCH:
            assert found is not None
            self._root_samples += task.samples
            self._surface = None
            if self.config.refine_surface:
                self._refinement = SurfaceRefinement(found, self.config.jump_distance,
                                                     self._factory)
            else:
                self._begin_exploration(found)
        elif task.stage is Stage.SURFACE_REFINEMENT:
            assert self._refinement is not None and isinstance(task.key, int)
            self._root_samples += task.samples
            self._refinement.record(task.key, found)
        elif found is not None and self._phase is Phase.BOUNDARY_EXPLORATION:
            self._mesh.add(found)
            self._samples_per_point.append(task.samples)
            if len(self._mesh.boundary) >= self.config.boundary_points:
                self._finish(DoneReason.BOUNDARY_COMPLETE)

    def _begin_exploration(self, root: Halfspace) -> None:
        self._refinement = None
        self._mesh.add(root)
        self._samples_per_point.append(self._root_samples)
        self._phase = Phase.BOUNDARY_EXPLORATION
        if len(self._mesh.boundary) >= self.config.boundary_points:
            self._finish(DoneReason.BOUNDARY_COMPLETE)

    def _finish(self, reason: DoneReason) -> None:
        if self._phase is Phase.DONE:
            return
        self._phase = Phase.DONE
        self._done_reason = reason
        self._active.clear()
        self._cancel_where(lambda e: True)

    def _schedule(self) -> None:
        """Top up requests for the current phase; repeats while the phase changes."""
        while True:
            before = self._phase
            if self._phase is Phase.GLOBAL_SEARCH:
                while (self._gs_in_flight < self.config.global_batch and self._gs.has_more
                       and self._can_issue()):
                    self._issue(self._gs.next_point(), _GS, Stage.GLOBAL_SEARCH)
                    self._gs_in_flight += 1
            elif self._phase is Phase.SURFACE_SEARCH and self._refinement is not None:
                refinement = self._refinement
                while len(self._active) < self.config.parallel_paths and self._can_issue():
                    nxt = refinement.next_adherer()
                    if nxt is None:
                        break
                    task = _Task(Stage.SURFACE_REFINEMENT, nxt[1], nxt[0])
                    self._active.append(task)
                    self._start(task)
                if refinement.done:
                    self._begin_exploration(refinement.refined())
            elif self._phase is Phase.BOUNDARY_EXPLORATION:
                while (len(self._active) < self.config.parallel_paths
                       and len(self._mesh.boundary) + len(self._active)
                       < self.config.boundary_points
                       and self._can_issue()):
                    nxt_path = self._mesh.next_adherer()
                    if nxt_path is None:
                        break
                    task = _Task(Stage.BOUNDARY_EXPLORATION, nxt_path[1], nxt_path[0])
                    self._active.append(task)
                    self._start(task)
                if (self._phase is Phase.BOUNDARY_EXPLORATION and not self._active
                        and self._mesh.queue_length == 0):
                    self._finish(DoneReason.BOUNDARY_SATURATED)
            if self._phase is before:
                break
        if self._phase is not Phase.DONE and not self._order:
            # Nothing pending and nothing more may be issued: only the budget stops us.
            self._finish(DoneReason.SAMPLE_BUDGET)


def check_state_arithmetic(state: Mapping[str, Any]) -> None:
    """Raise StateError (one line) unless `state` was saved with this :data:`ARITHMETIC`."""
    if state.get("arithmetic") != ARITHMETIC:
        written = (f"arithmetic {state['arithmetic']!r}" if "arithmetic" in state
                   else "the arithmetic before fixed-order sums (issue 23)")
        raise StateError(f"saved with {written}, not this racebound's {ARITHMETIC!r}, so it "
                         "cannot be resumed exactly: remove it (or choose another output "
                         "directory) to explore afresh")


def _coerce_class(cls: object) -> bool:
    if isinstance(cls, (bool, np.bool_)):
        return bool(cls)
    if isinstance(cls, (int, np.integer)) and cls in (0, 1):
        return bool(cls)
    raise InvalidClassError(cls)


__all__ = ["ARITHMETIC", "STATE_FORMAT", "DoneReason", "Explorer", "ExplorerStatus", "as_point",
           "check_state_arithmetic"]
