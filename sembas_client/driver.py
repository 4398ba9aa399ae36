"""Synchronous driver: run an Explorer against an in-process classifier."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

from .config import ExplorerConfig
from .domain import Domain
from .explorer import Explorer, ExplorerStatus
from .record import ExplorationRecord
from .structs import FloatArray


@runtime_checkable
class Classifier(Protocol):
    """The function under test: True when the normalised point is in the target mode."""

    def classify(self, point: FloatArray) -> bool: ...


ClassifierLike = Classifier | Callable[[FloatArray], bool]


def classify_function(classifier: ClassifierLike) -> Callable[[FloatArray], bool]:
    """Accept an object with ``classify(point)`` or a plain callable."""
    if isinstance(classifier, Classifier):
        return classifier.classify
    if callable(classifier):
        return classifier
    raise TypeError(f"classifier must be callable or have classify(point), got "
                    f"{type(classifier).__name__}")


def run(classifier: ClassifierLike, config: ExplorerConfig | None = None, *,
        budget: int | None = None, domain: Domain | None = None,
        explorer: Explorer | None = None,
        on_progress: Callable[[ExplorerStatus], None] | None = None) -> ExplorationRecord:
    """Drive `explorer` (a new one from `config`/`domain` if None) until DONE or until
    `budget` classifications were made by this call, then return its record.

    A budget-stopped explorer can be driven further by passing it again: requests it
    handed out but never heard back about are classified first."""
    fn = classify_function(classifier)
    ex = explorer if explorer is not None else Explorer(config, domain)
    used = 0

    def spend(request_id: int, point: FloatArray) -> bool:
        nonlocal used
        if budget is not None and used >= budget:
            return False
        ex.tell(request_id, bool(fn(point)))
        used += 1
        return True

    for req in ex.outstanding():
        if not spend(req.id, req.point):
            return ExplorationRecord.from_explorer(ex)
    while not ex.done:
        requests = ex.ask()
        if not requests:
            break
        for req in requests:
            if not spend(req.id, req.point):
                return ExplorationRecord.from_explorer(ex)
        if on_progress is not None:
            on_progress(ex.status())
    return ExplorationRecord.from_explorer(ex)
