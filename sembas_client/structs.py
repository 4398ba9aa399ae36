"""Small value types of the SEMBAS method: modes, halfspaces, requests, samples."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .errors import InvalidInputError

FloatArray = NDArray[np.float64]


def as_point(values: object, dims: int | None = None, what: str = "point") -> FloatArray:
    """Return `values` as a read-only float64 vector (copy), checking its length."""
    arr = np.array(values, dtype=np.float64).reshape(-1)
    if dims is not None and arr.shape[0] != dims:
        raise InvalidInputError(f"{what} has {arr.shape[0]} coordinates, expected {dims}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class WithinMode:
    """A sample known to be in the target mode (classifier returned True)."""

    p: FloatArray


@dataclass(frozen=True, eq=False)
class OutOfMode:
    """A sample known to be outside the target mode (classifier returned False)."""

    p: FloatArray


@dataclass(frozen=True, eq=False)
class BoundaryPair:
    """A target and a non-target sample: the boundary lies between them."""

    t: WithinMode
    x: OutOfMode


@dataclass(frozen=True, eq=False)
class Halfspace:
    """Boundary point `b` (a target sample) and unit surface vector `n` pointing
    from the target side toward the non-target side. Both in [0, 1]^N units."""

    b: FloatArray
    n: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "b", as_point(self.b, what="boundary point"))
        object.__setattr__(self, "n", as_point(self.n, self.b.shape[0], "surface vector"))

    def to_json(self) -> dict[str, list[float]]:
        return {"b": [float(v) for v in self.b], "n": [float(v) for v in self.n]}


@dataclass(frozen=True)
class Searching:
    """Stage state: more samples are needed."""


@dataclass(frozen=True, eq=False)
class FoundBoundary:
    """Stage state: the stage is finished and found `halfspace`."""

    halfspace: Halfspace


StageState = Searching | FoundBoundary
SEARCHING = Searching()


class Phase(enum.Enum):
    """Lifecycle of one exploration."""

    GLOBAL_SEARCH = "global_search"
    SURFACE_SEARCH = "surface_search"
    BOUNDARY_EXPLORATION = "boundary_exploration"
    DONE = "done"

    @property
    def label(self) -> str:
        """The SEMBAS phase label: GS, SS, BE (DONE for the terminal state)."""
        return _PHASE_LABELS[self]


_PHASE_LABELS = {
    Phase.GLOBAL_SEARCH: "GS",
    Phase.SURFACE_SEARCH: "SS",
    Phase.BOUNDARY_EXPLORATION: "BE",
    Phase.DONE: "DONE",
}


class Stage(enum.Enum):
    """The method stage a sample was taken for (finer than Phase)."""

    GLOBAL_SEARCH = "global_search"
    SURFACE_SEARCH = "surface_search"
    SURFACE_REFINEMENT = "surface_refinement"
    BOUNDARY_EXPLORATION = "boundary_exploration"

    @property
    def phase(self) -> Phase:
        return _STAGE_PHASES[self]


_STAGE_PHASES = {
    Stage.GLOBAL_SEARCH: Phase.GLOBAL_SEARCH,
    Stage.SURFACE_SEARCH: Phase.SURFACE_SEARCH,
    Stage.SURFACE_REFINEMENT: Phase.SURFACE_SEARCH,
    Stage.BOUNDARY_EXPLORATION: Phase.BOUNDARY_EXPLORATION,
}


@dataclass(frozen=True, eq=False)
class Request:
    """A point the explorer wants classified. `point` is in [0, 1]^N (read-only);
    answer with ``Explorer.tell(request.id, cls)``."""

    id: int
    point: FloatArray
    stage: Stage

    @property
    def phase(self) -> Phase:
        return self.stage.phase


@dataclass(frozen=True, eq=False)
class ClassifiedSample:
    """A classified request, as recorded in the exploration history.

    `used` is False for a request that was already outstanding when its stage
    ended (e.g. the rest of a global-search batch); it is recorded but did not
    influence the exploration. `failed` is True for a request whose classification
    failed (its race could not be run); its `cls` is then False (see Explorer.tell)."""

    id: int
    point: FloatArray
    cls: bool
    stage: Stage
    used: bool = field(default=True)
    failed: bool = field(default=False)
