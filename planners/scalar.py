"""The scalar (weighted-sum) planner."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .base import Decision, FloatArray
from .errors import InvalidGameError
from .game import KERNELS, _costs_tensor, validate_weights


class ScalarPlanner:
    """Security policy of the weighted sum ``sum_h theta^h C^h`` of any g >= 1 objectives.

    The decision, :func:`planners.weighted_sum` then :func:`planners.security_policy`
    (lowest row on ties), is one call of the ``scalar_decide`` kernel
    (``planners/_game.h``), the same doubles and row as those two functions give.

    Args:
        weights: ``(theta^1, ..., theta^g)``, finite and non-negative. The sum is added
            in priority order (see :func:`planners.weighted_sum`).
    """

    name = "scalar"

    def __init__(self, weights: Sequence[float]) -> None:
        self.weights = validate_weights(weights)
        self._w = np.asarray(self.weights, dtype=np.float64)

    def decide(self, costs: FloatArray, opponent_composite: FloatArray | None = None
               ) -> Decision:
        c = _costs_tensor(costs, self._w.size)
        composite = np.empty(c.shape[1:])
        action = KERNELS.impl.scalar_decide(c, self._w, composite)
        if action < 0:
            raise InvalidGameError("costs contain non-finite values")
        return Decision(action, composite)

    def __repr__(self) -> str:
        return f"ScalarPlanner(weights={self.weights})"
