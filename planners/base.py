"""The small interface between a simulator and a planner."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Decision:
    """What a planner decided for one round.

    Attributes:
        action: index of the chosen own candidate (row).
        composite: (n, m) scalar matrix the decision was taken on, in the deciding
            player's orientation (rows: own actions). The opponent may read it.
        adjusted: ``True`` when a vector-cost adjustment was used (did not fall back).
        info: JSON-safe diagnostics specific to the planner.
    """

    action: int
    composite: FloatArray
    adjusted: bool = False
    info: Mapping[str, Any] = field(default_factory=dict)


@runtime_checkable
class Planner(Protocol):
    """Anything that picks an action from an objective tensor.

    ``decide`` receives the player's objectives ``costs`` of shape (g, n, m) (rows: own
    candidates, columns: opponent candidates, objectives by priority) and, when the
    opponent has already decided, the opponent's scalar composite matrix written in this
    player's orientation (n, m), i.e. transposed from the opponent's own. It must be a
    pure function of its inputs so races replay exactly.
    """

    name: str
    weights: tuple[float, ...]

    def decide(self, costs: FloatArray, opponent_composite: FloatArray | None = None
               ) -> Decision: ...
