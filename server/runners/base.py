"""Where races run: the one interface every runner implements, and what a race answers.

A :class:`RaceRunner` takes batches of :class:`~sim.case.RaceCase` and gives back one
future per case, resolved with a :class:`RaceAnswer` or failed with one of the
:class:`~server.errors.RaceError` kinds. The service core (:mod:`racebound.server.core`) keeps
fairness between clients and hands a runner no more races than its :attr:`capacity`;
the grid, the volume check and the feature recomputation of ``samples export`` drive
one through :func:`racebound.server.runners.batch.run_cases`. Implementations:
:class:`~server.runners.pool.ProcessRunner` (warmed-up worker processes on this
machine), :class:`~server.runners.inline.InlineRunner` (this process, one race at a
time) and :class:`~server.runners.cluster.DaskRunner` (a Dask cluster).

Nothing here imports asyncio, numpy or pydantic at run time: a race worker imports this
module for :class:`RaceAnswer` and nothing more.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from racebound.sim.case import RaceCase
from racebound.sim.outcome import Outcome

if TYPE_CHECKING:
    import asyncio

    from racebound.sim.features import FeatureRecord

#: How a race's per-round features travel back from its worker, when its case asks for
#: them: ``"blob"``, compressed as the sample store keeps them (``np.savez_compressed``,
#: ~20 kB, ~3 ms of the worker's time); ``"record"``, the ``sim.FeatureRecord`` arrays
#: themselves (~120 kB pickled, no compression: for callers that use the arrays, as the
#: grid does).
FeatureForm = Literal["blob", "record"]
FEATURE_FORMS: tuple[str, ...] = ("blob", "record")


def check_feature_form(features: str) -> None:
    """ValueError unless ``features`` is one of :data:`FEATURE_FORMS` (a caller's bug)."""
    if features not in FEATURE_FORMS:
        raise ValueError(f"features must be one of {FEATURE_FORMS}, got {features!r}")


@dataclass(frozen=True)
class RaceAnswer:
    """What a runner returns for one race: everything a stored sample, a result frame
    and a grid row take from the race (not its per-round records).

    Attributes:
        outcome: the race's outcomes (``sim.Outcome``).
        decided: the classifications that are final (all after a full race).
        stopped_early: the race stopped once its case's metrics were decided.
        rounds: decision rounds run.
        fingerprint: the model fingerprint of the race (model, rule set, code version).
        solver: the solver the attacker's planner used (None: it has none).
        duration_ms: wall time of the race in its worker (ms).
        features: per-round features when the case asked for them, in the form the
            submitter asked for (see :data:`FeatureForm`); None otherwise.
    """

    outcome: Outcome
    decided: tuple[str, ...]
    stopped_early: bool
    rounds: int
    fingerprint: str
    solver: str | None
    duration_ms: float
    features: bytes | FeatureRecord | None = None

    def feature_blob(self) -> bytes | None:
        """The features as the sample store keeps them (compressed here if they came
        back as arrays), or None."""
        if self.features is None or isinstance(self.features, bytes):
            return self.features
        from ..store import encode_features

        return encode_features(self.features.to_arrays())

    def feature_record(self) -> FeatureRecord | None:
        """The features as a ``sim.FeatureRecord`` (decoded here if they came back
        compressed), or None."""
        if isinstance(self.features, bytes):
            from ..store import decode_features

            return decode_features(self.features)  # type: ignore[no-any-return]
        return self.features


class RaceRunner(ABC):
    """Where races run: a pool of workers driven from one asyncio event loop.

    The life of a runner: construct it inside the event loop that will drive it, await
    :meth:`start` once, then :meth:`submit` batches from that loop (never from another
    thread), and await :meth:`close` once at the end (idempotent; also after a failed
    start). Every member but :meth:`start` and :meth:`close` returns at once.

    Promises:

    * every future :meth:`submit` returns is resolved exactly once, with a
      :class:`RaceAnswer` or a :class:`~server.errors.RaceError`, unless its submitter
      cancels it; by :meth:`close` at the latest;
    * a race runs under the rule set, model and code its worker loaded: a runner whose
      workers could run another model than this process refuses them at :meth:`start`
      (the answer carries the ``fingerprint`` anyway, and the core checks it);
    * a worker that is lost fails the race it was running with
      :class:`~server.errors.WorkerCrashed` (the submitter may send it again) and
      runs the races it held but had not started on other workers;
    * a race past its ``timeout_s`` fails with :class:`~server.errors.RaceTimeout` and
      its worker is freed (stopped, or killed and replaced);
    * nothing here writes a sample or talks to a client: the runner only races.
    """

    #: Called (no arguments, on the loop) whenever :attr:`capacity` or :attr:`workers`
    #: change (a worker lost, replaced or joining), so a caller holding back races
    #: submits more, or fewer; set by the caller, None by default.
    on_capacity: Callable[[], None] | None = None

    #: Called once (with the error, on the loop) if the runner can race no more, ever:
    #: a cluster whose scheduler is gone. Every race it held has failed with that error
    #: (and every later one will); the caller stops. Set by the caller, None by default.
    on_lost: Callable[[BaseException], None] | None = None

    @property
    @abstractmethod
    def capacity(self) -> int:
        """Races the runner takes at once now: the caller keeps at most this many
        submitted and unanswered. It counts the races running and those held ready so
        that no worker waits between two races (the process pool: two per worker).
        Races beyond it are still accepted and queued inside the runner in the order
        given, but fairness between clients is the caller's, decided by what it
        submits. It may change while running (workers lost or joining):
        :attr:`on_capacity` is called then."""

    @property
    @abstractmethod
    def workers(self) -> int:
        """Races that run at the same time when the runner is full (worker slots)."""

    @abstractmethod
    async def start(self) -> None:
        """Start the workers and return once every one is warm: the simulator and its
        compiled kernels loaded and a warm-up race run, so the first real race pays no
        start-up. Raises :class:`~server.errors.ServerError` (e.g. ``WorkerCrashed``)
        if they cannot start within the runner's start-up bound; then :meth:`close`
        still has to be awaited."""

    @abstractmethod
    def submit(self, cases: Sequence[RaceCase], *, timeout_s: float | None = None,
               features: FeatureForm = "blob") -> list[asyncio.Future[RaceAnswer]]:
        """Queue ``cases`` (a batch: a runner may send several to one worker at once);
        returns one future per case, in order. Never raises for a bad case or a closed
        runner: the futures carry the failure.

        Args:
            cases: the races, each run exactly as its case says.
            timeout_s: per-race wall-clock limit in its worker (s); None: no limit.
            features: how a case's features come back when it asks for them.

        A future fails with :class:`~server.errors.RaceRejected` (the simulator refused
        the inputs; its message is safe to show a client),
        :class:`~server.errors.RaceTimeout`, :class:`~server.errors.WorkerCrashed` (the
        worker died, or the runner is closed or closing: the race may be tried again)
        or :class:`~server.errors.WorkerError` (the race raised unexpectedly: its
        message is the traceback, for the log only). Cancelling a future drops its race
        if it has not started; a race already running runs to its end and its answer
        is dropped."""

    @abstractmethod
    async def close(self, grace_s: float | None = None) -> None:
        """Stop: races not started fail with ``WorkerCrashed``, a worker still in a race
        gets ``grace_s`` (default: the runner's own grace) to finish it, then it is
        killed; returns once every worker is gone. Idempotent."""

    @property
    def pids(self) -> list[int]:
        """The operating-system processes racing for this runner, if it knows them."""
        return []

    def describe(self) -> dict[str, Any]:
        """A few facts for logs and health answers (kind, workers, capacity)."""
        return {"runner": type(self).__name__, "workers": self.workers,
                "capacity": self.capacity}


__all__ = ["FEATURE_FORMS", "FeatureForm", "RaceAnswer", "RaceRunner", "check_feature_form"]
