"""Planners by name, so simulators, servers and CLIs can select them from strings."""

from __future__ import annotations

import importlib
from typing import Any, Callable, Sequence

from .base import Planner
from .errors import UnknownNameError

PlannerFactory = Callable[..., Planner]

# name -> "module:attribute"; modules are imported on first use so that choosing the
# scalar planner never pays for importing cvxpy.
_FACTORIES: dict[str, str | PlannerFactory] = {
    "scalar": "racebound.planners.scalar:ScalarPlanner",
    "vector": "racebound.planners.registry:make_vector_planner",
}

#: Variants of the vector-cost method: ``corrected`` (the paper's mathematics) and
#: ``authors`` (the authors' code, decision for decision).
VECTOR_METHODS = ("corrected", "authors")


def make_vector_planner(weights: Sequence[float], solver: str = "fast",
                        method: str = "corrected", **options: Any) -> Planner:
    """The vector-cost planner of one method (see :data:`VECTOR_METHODS`)."""
    if method == "corrected":
        from .vector import VectorCostPlanner

        return VectorCostPlanner(weights, solver=solver, **options)
    if method == "authors":
        from .vector_authors import AuthorsVectorPlanner

        return AuthorsVectorPlanner(weights, solver=solver, **options)
    raise UnknownNameError("vector method", method, VECTOR_METHODS)

#: Solvers each planner accepts (first is the default); empty: no solver choice.
SOLVERS: dict[str, tuple[str, ...]] = {"scalar": (), "vector": ("fast", "cvxpy")}


def planner_names() -> tuple[str, ...]:
    return tuple(_FACTORIES)


def register_planner(name: str, factory: PlannerFactory, solvers: tuple[str, ...] = ()) -> None:
    """Register a user planner factory ``factory(weights, **options) -> Planner``."""
    _FACTORIES[name] = factory
    SOLVERS[name] = solvers


def make_planner(name: str, weights: Sequence[float], **options: Any) -> Planner:
    """Build a registered planner; ``options`` go to its constructor (e.g. ``solver``)."""
    try:
        target = _FACTORIES[name]
    except KeyError:
        raise UnknownNameError("planner", name, planner_names()) from None
    if isinstance(target, str):
        module, attr = target.split(":")
        target = getattr(importlib.import_module(module), attr)
    solver = options.get("solver")
    if solver is not None and solver not in SOLVERS.get(name, ()):
        raise UnknownNameError("solver", solver, SOLVERS.get(name, ()), of=f"planner {name!r}")
    if name == "scalar":
        options.pop("solver", None)
    return target(weights, **options)
