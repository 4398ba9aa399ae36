"""The scalar (weighted-sum) planner."""

from __future__ import annotations

from typing import Sequence

from .base import Decision, FloatArray
from .game import security_policy, validate_weights, weighted_sum


class ScalarPlanner:
    """Security policy of the weighted sum ``sum_h theta^h C^h`` of any g >= 1 objectives.

    Args:
        weights: ``(theta^1, ..., theta^g)``, finite and non-negative. The sum is added
            in priority order (see :func:`planners.weighted_sum`).
    """

    name = "scalar"

    def __init__(self, weights: Sequence[float]) -> None:
        self.weights = validate_weights(weights)

    def decide(self, costs: FloatArray, opponent_composite: FloatArray | None = None
               ) -> Decision:
        composite = weighted_sum(costs, self.weights)
        return Decision(security_policy(composite), composite)

    def __repr__(self) -> str:
        return f"ScalarPlanner(weights={self.weights})"
