"""The vector-cost planner: the paper's Algorithm 1 over the moderate set, any g >= 1."""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from .adjust_fast import FastAdjuster
from .adjustment import Adjustment
from .base import Decision, FloatArray
from .errors import InvalidGameError, UnknownNameError
from .game import check_costs, security_policy, validate_weights, weighted_sum
from .vector_sets import moderate_rows, opponent_security_policy

VECTOR_SOLVERS = ("fast", "cvxpy")


def _tolerant_security_policy(matrix: FloatArray, tolerance: float) -> int:
    """Lowest row whose worst case is within ``tolerance`` of the best worst case."""
    worst = matrix.max(axis=1)
    return int(np.argmax(worst <= worst.min() + tolerance))


def distinct_columns(costs: FloatArray, opponent: FloatArray
                     ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Columns equal in the opponent matrix and in every objective are duplicates.

    Returns ``keep`` (first occurrences, ascending) and ``position`` with
    ``keep[position[j]]`` the kept twin of column ``j``.
    """
    m = opponent.shape[1]
    # + 0.0 turns -0.0 into 0.0 so that bytes compare as the numbers do
    stacked = np.ascontiguousarray(
        np.concatenate([opponent[None], costs]).transpose(2, 0, 1).reshape(m, -1) + 0.0)
    seen: dict[bytes, int] = {}
    keep: list[int] = []
    position = np.empty(m, dtype=np.intp)
    for j in range(m):
        slot = seen.setdefault(stacked[j].tobytes(), len(keep))
        if slot == len(keep):
            keep.append(j)
        position[j] = slot
    return np.asarray(keep, dtype=np.intp), position


class VectorCostPlanner:
    """Algorithm 1 of the paper (docs/model.md §3.3) for the ego (row) player.

    Each round: the opponent's security column ``sigma_s`` of D2; the moderate set on
    that column; for each moderate row ``r`` passing Theorem 2, the minimum-norm
    adjustment E making ``(r, sigma_s)`` the unique minimum of an exact potential; keep
    the smallest ``||E||_F`` among those whose security policy of ``theta^1 C^1 + E`` is
    ``r`` and act on it. Otherwise fall back to the scalar weighted-sum security policy.

    Design decisions (docs/model.md §3.5):

    * Weights act on the objectives: the method works on ``theta^h C^h``. Positive
      weights do not change the Pareto or worst-case sets, so their effect there is that
      an objective with ``theta^h = 0`` is removed from both sets (it would otherwise make
      every row "worst" on a constant-zero objective). ``theta^1`` scales the progress
      matrix that E adjusts, so the composite is ``theta^1 C^1 + E``. With every weight 0
      there are no objectives left: no row is dominated or worst, all rows are moderate.
    * Opponent actions that are indistinguishable (equal columns in D2 and in every
      objective, e.g. holding and accelerating once the opponent is at its speed limit)
      are one outcome: the method runs on the game with the duplicates merged (lowest
      index kept) and the adjusted composite copies each twin's column back. Read
      literally, Theorem 2 would otherwise fail whenever sigma_s has a twin, since the
      potential could never have a *unique* minimum between two identical outcomes.
    * The fallback (no opponent composite, empty moderate set, no candidate feasible or
      accepted) is the scalar planner with the same weights.
    * Comparisons of numerical solutions use a relative tolerance ``tie_tolerance``
      (times ``max(1, scale)``): a candidate is accepted when no lower row's worst case
      is within tolerance of (or below) its own and no higher row's is below it by more
      than the tolerance, and a later candidate displaces the best only when its norm is
      smaller by more than the tolerance (ties go to the lowest row). The exact solver is
      accurate to rounding and the reference to ~1e-9, so this makes both solvers decide
      alike on exact ties (e.g. duplicate rows), which are common with integer costs.

    Args:
        weights: ``(theta^1, ..., theta^g)``, finite and non-negative.
        solver: ``"fast"`` (exact closed form, default) or ``"cvxpy"`` (the reference
            formulation; imports cvxpy on first use).
        eps: margin of the potential's unique minimum (> 0).
        tie_tolerance: relative tolerance of the comparisons above (>= 0).
    """

    name = "vector"

    def __init__(self, weights: Sequence[float], solver: str = "fast", eps: float = 1e-6,
                 tie_tolerance: float = 1e-7) -> None:
        self.weights = validate_weights(weights)
        if solver not in VECTOR_SOLVERS:
            raise UnknownNameError("solver", solver, VECTOR_SOLVERS, of="planner 'vector'")
        if not (math.isfinite(eps) and eps > 0.0):
            raise InvalidGameError(f"eps must be positive and finite, got {eps}")
        if not (math.isfinite(tie_tolerance) and tie_tolerance >= 0.0):
            raise InvalidGameError(f"tie_tolerance must be finite and >= 0, got {tie_tolerance}")
        self.solver, self.eps, self.tie_tolerance = solver, float(eps), float(tie_tolerance)
        self._w = np.asarray(self.weights, dtype=np.float64)
        self._active = self._w > 0.0
        self._any_active = bool(self._active.any())

    def __repr__(self) -> str:
        return (f"VectorCostPlanner(weights={self.weights}, solver={self.solver!r}, "
                f"eps={self.eps})")

    def _fallback(self, scalar: FloatArray, info: dict[str, Any], reason: str) -> Decision:
        info.update(fell_back=True, fallback_reason=reason, chosen=None, chosen_norm=None)
        return Decision(security_policy(scalar), scalar, False, info)

    def _solver(self, progress: FloatArray, d2: FloatArray
                ) -> tuple[Callable[[int, int], bool], Callable[[int, int], Adjustment]]:
        """(Theorem-2 test, solve) for one decision, sharing what targets have in common."""
        fast = FastAdjuster(progress, d2, self.eps, _trusted=True)
        if self.solver == "fast":
            return fast.feasible, fast.solve_feasible
        from .adjust_cvxpy import solve_adjustment_cvxpy

        eps = self.eps
        return fast.feasible, lambda r, s: solve_adjustment_cvxpy(progress, d2, r, s, eps)

    def decide(self, costs: FloatArray, opponent_composite: FloatArray | None = None
               ) -> Decision:
        """Decide one round; see the class docstring. ``costs`` is (g, n, m), the
        opponent composite (n, m) is D2 already in this player's orientation."""
        c = check_costs(costs, self._w.size)
        scalar = weighted_sum(c, self.weights)  # exactly the scalar planner's composite
        info: dict[str, Any] = {"sigma_s": None, "candidates": [], "tried": [], "feasible": [],
                                "norms": [], "accepted": []}
        if opponent_composite is None:
            return self._fallback(scalar, info, "no_opponent_composite")
        d2 = np.array(opponent_composite, dtype=np.float64)  # a private copy: see _trusted
        if d2.shape != scalar.shape:
            raise InvalidGameError(
                f"opponent composite must have shape {scalar.shape}, got {d2.shape}")
        if not np.isfinite(d2).all():
            raise InvalidGameError("opponent composite contains non-finite values")

        keep, position = distinct_columns(c, d2)
        merged = keep.size < d2.shape[1]
        if merged:  # identical opponent actions are one outcome (see the class docstring)
            c, d2 = c[:, :, keep], d2[:, keep]
        info["merged_columns"] = int(position.size - keep.size)
        sigma = opponent_security_policy(d2)
        info["sigma_s"] = int(keep[sigma])
        if self._any_active:  # the sets only need the weighted outcomes on column sigma
            outcomes = c[self._active, :, sigma] * self._w[self._active, None]
            candidates = moderate_rows(outcomes)
        else:
            candidates = list(range(scalar.shape[0]))
        info["candidates"] = candidates
        if not candidates:
            return self._fallback(scalar, info, "empty_moderate_set")

        progress = c[0] * self._w[0]
        feasible, solve = self._solver(progress, d2)
        best: Adjustment | None = None
        best_row, best_norm = -1, math.inf
        for r in candidates:
            if not feasible(r, sigma):
                continue  # Theorem 2: no adjustment exists
            info["tried"].append(r)
            adjustment = solve(r, sigma)
            if not adjustment.feasible:
                continue
            assert adjustment.E is not None and adjustment.norm is not None
            info["feasible"].append(r)
            info["norms"].append(adjustment.norm)
            adjusted = progress + adjustment.E
            tol = self.tie_tolerance * max(1.0, float(np.abs(adjusted).max()))
            if _tolerant_security_policy(adjusted, tol) != r:
                continue
            info["accepted"].append(r)
            if best is None or adjustment.norm < best_norm - self.tie_tolerance * max(1.0,
                                                                                     best_norm):
                best, best_row, best_norm = adjustment, r, adjustment.norm
        if best is None:
            reason = "no_accepted_candidate" if info["feasible"] else "no_feasible_candidate"
            return self._fallback(scalar, info, reason)

        assert best.E is not None
        composite = progress + best.E
        tol = self.tie_tolerance * max(1.0, float(np.abs(composite).max()))
        action = _tolerant_security_policy(composite, tol)  # == best_row by acceptance
        if merged:  # duplicate columns take their twin's entries; row maxima are unchanged
            composite = composite[:, position]
        info.update(fell_back=False, fallback_reason=None, chosen=best_row,
                    chosen_norm=float(best_norm))
        return Decision(action, composite, True, info)
