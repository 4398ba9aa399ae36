"""The vector-cost method as the authors' code runs it (rule set ``authors``).

The paper's published figures came from code that departs from the typeset Algorithm 1
(the ``corrected`` reading in :mod:`planners.vector`) in five ways, reproduced here on
purpose so that racebound tests the planner the paper measured:

1. The opponent's matrix is used in the opponent's own orientation (rows = opponent
   actions): the security index ``s = argmin_j max_i D2[i, j]`` then ranges over the
   ego's own actions, and is used as the column of the ego's matrices anyway.
2. A row is *worst* when it holds the maximum of a whole objective matrix (not of column
   ``s``); a constant matrix, e.g. proximity 0 while the cars are apart, makes every row
   worst and empties the candidate set, so most rounds fall back.
3. The candidate sets and the adjustment see the unweighted objectives; the weights
   enter only through the scalar fallback.
4. Identical opponent actions are not merged.
5. Comparisons are exact: a candidate is accepted when the security policy of
   ``C^1 + E`` is exactly its row (lowest index on ties) and its ``||E||_F`` is strictly
   below the best accepted so far.

The adjustment program itself is the paper's (:mod:`planners.adjustment`), solved by the
exact fast solver or by the cvxpy reference; the authors solved it with SCS and then
re-checked the solution, a check an exact solver always passes.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from .adjust_fast import FastAdjuster
from .adjustment import Adjustment
from .base import Decision, FloatArray
from .errors import InvalidGameError, UnknownNameError
from .game import KERNELS, _costs_tensor, check_costs, security_policy, validate_weights, \
    weighted_sum
from .vector_sets import pareto_rows

#: Solvers of the adjustment program, as for the corrected planner.
AUTHORS_SOLVERS = ("fast", "cvxpy")


def whole_matrix_worst_rows(costs: FloatArray) -> NDArray[np.bool_]:
    """Rows holding the maximum of some whole objective matrix (exact equality), (n,)."""
    g = costs.shape[0]
    flat = costs.reshape(g, -1)
    top = flat.max(axis=1)
    worst: NDArray[np.bool_] = (costs == top[:, None, None]).any(axis=(0, 2))
    return worst


def authors_candidates(costs: FloatArray, column: int) -> list[int]:
    """Pareto rows on ``column`` that are not whole-matrix worst rows, ascending."""
    keep = pareto_rows(costs[:, :, column]) & ~whole_matrix_worst_rows(costs)
    return np.flatnonzero(keep).tolist()


class AuthorsVectorPlanner:
    """The vector-cost planner exactly as the authors' code decides (docs/authors.md §3).

    ``decide`` follows the :class:`planners.Planner` protocol: the opponent composite
    arrives in the ego's orientation (rows = ego actions) and is transposed back here,
    because the authors' code handed the defender's own matrix to the method.

    Args:
        weights: ``(theta^1, ..., theta^g)``; used only by the scalar fallback.
        solver: ``"fast"`` (exact closed form, default) or ``"cvxpy"`` (reference).
        eps: margin of the potential's unique minimum, also the feasibility threshold.
    """

    name = "vector"
    method = "authors"

    def __init__(self, weights: Sequence[float], solver: str = "fast", eps: float = 1e-6
                 ) -> None:
        self.weights = validate_weights(weights)
        if solver not in AUTHORS_SOLVERS:
            raise UnknownNameError("solver", solver, AUTHORS_SOLVERS, of="planner 'vector'")
        if not (math.isfinite(eps) and eps > 0.0):
            raise InvalidGameError(f"eps must be positive and finite, got {eps}")
        self.solver, self.eps = solver, float(eps)
        self._w = np.asarray(self.weights, dtype=np.float64)

    def __repr__(self) -> str:
        return f"AuthorsVectorPlanner(weights={self.weights}, solver={self.solver!r})"

    def _fallback(self, costs: FloatArray, info: dict[str, Any], reason: str) -> Decision:
        scalar = weighted_sum(costs, self.weights)
        info.update(fell_back=True, fallback_reason=reason, chosen=None, chosen_norm=None)
        return Decision(security_policy(scalar), scalar, False, info)

    def _solve(self, fast: FastAdjuster, progress: FloatArray, d2: FloatArray, row: int,
               column: int) -> Adjustment:
        if self.solver == "fast":
            return fast.solve_feasible(row, column)
        from .adjust_cvxpy import solve_adjustment_cvxpy

        return solve_adjustment_cvxpy(progress, d2, row, column, self.eps)

    def decide(self, costs: FloatArray, opponent_composite: FloatArray | None = None
               ) -> Decision:
        """Decide one round (see the class docstring). With the fast solver the whole
        decision (candidate sets, every adjustment, the acceptance tests, the fallback) is
        one call of the ``authors_vector_decide`` kernel (``planners/_game.h``), the same
        doubles and the same info as :meth:`decide_in_python`."""
        if self.solver != "fast":
            return self.decide_in_python(costs, opponent_composite)
        c = _costs_tensor(costs, len(self.weights))
        if opponent_composite is None:
            return self._fallback(c, _empty_info(), "no_opponent_composite")
        own_view = self._checked_opponent(c, opponent_composite)
        composite = np.empty(c.shape[1:])
        action, reason, column, candidates, tried, feasible, norms, accepted = \
            KERNELS.impl.authors_vector_decide(c, np.ascontiguousarray(own_view.T), self._w,
                                               self.eps, composite)
        if action < 0:
            raise InvalidGameError(reason)
        info: dict[str, Any] = {"sigma_s": column, "candidates": candidates, "tried": tried,
                                "feasible": feasible, "norms": norms, "accepted": accepted}
        if reason is not None:
            info.update(fell_back=True, fallback_reason=reason, chosen=None, chosen_norm=None)
            return Decision(action, composite, False, info)
        info.update(fell_back=False, fallback_reason=None, chosen=action,
                    chosen_norm=float(norms[feasible.index(action)]))
        return Decision(action, composite, True, info)

    def _checked_opponent(self, c: FloatArray, opponent_composite: FloatArray) -> FloatArray:
        """The opponent composite (ego orientation) as float64, its shape checked; the
        costs' values are checked first, as :func:`check_costs` orders the errors."""
        own_view = np.asarray(opponent_composite, dtype=np.float64)
        if own_view.shape != c.shape[1:]:
            check_costs(c)
            raise InvalidGameError(
                f"opponent composite must have shape {c.shape[1:]}, got {own_view.shape}")
        if c.shape[1] != c.shape[2]:
            check_costs(c)
            raise InvalidGameError("the authors' method indexes the ego's columns by the "
                                   "opponent's security index, so it needs n == m")
        return own_view

    def decide_in_python(self, costs: FloatArray, opponent_composite: FloatArray | None = None
                         ) -> Decision:
        """:meth:`decide` step by step in numpy (:func:`authors_candidates`,
        :class:`FastAdjuster`, :func:`security_policy`): the path of the cvxpy solver, and
        the fast solver's oracle in the tests."""
        c = check_costs(costs, len(self.weights))
        info = _empty_info()
        if opponent_composite is None:
            return self._fallback(c, info, "no_opponent_composite")
        own_view = self._checked_opponent(c, opponent_composite)
        if not np.isfinite(own_view).all():
            raise InvalidGameError("opponent composite contains non-finite values")
        d2 = np.ascontiguousarray(own_view.T)  # the defender's own matrix, as in their code
        column = int(np.argmin(d2.max(axis=0)))
        info["sigma_s"] = column
        candidates = authors_candidates(c, column)
        info["candidates"] = candidates
        if not candidates:
            return self._fallback(c, info, "empty_candidate_set")

        progress = np.ascontiguousarray(c[0])
        fast = FastAdjuster(progress, d2, self.eps, _trusted=True)
        best: Adjustment | None = None
        best_row, best_norm = -1, math.inf
        for r in candidates:
            if not fast.feasible(r, column):
                continue
            info["tried"].append(r)
            adjustment = self._solve(fast, progress, d2, r, column)
            if not adjustment.feasible:
                continue
            assert adjustment.E is not None and adjustment.norm is not None
            info["feasible"].append(r)
            info["norms"].append(adjustment.norm)
            if security_policy(progress + adjustment.E) != r:
                continue
            info["accepted"].append(r)
            if adjustment.norm < best_norm:
                best, best_row, best_norm = adjustment, r, adjustment.norm
        if best is None:
            reason = "no_accepted_candidate" if info["feasible"] else "no_feasible_candidate"
            return self._fallback(c, info, reason)
        assert best.E is not None
        info.update(fell_back=False, fallback_reason=None, chosen=best_row,
                    chosen_norm=float(best_norm))
        return Decision(best_row, progress + best.E, True, info)


def _empty_info() -> dict[str, Any]:
    return {"sigma_s": None, "candidates": [], "tried": [], "feasible": [], "norms": [],
            "accepted": []}
