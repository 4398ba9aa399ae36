"""The candidate sets of the vector-cost method on one opponent column, and Theorem 2.

On the opponent's security column ``sigma`` every own action ``k`` has an outcome vector
``(C^1(k, sigma), ..., C^g(k, sigma))``. The method keeps the actions that are
Pareto-optimal on that column but attain no objective's worst value there (the
*moderate* set), and only tries those whose cost adjustment can exist (Theorem 2).
Everything here is exact comparison of floats: equal entries are ties.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .errors import InvalidGameError
from .game import check_costs, column_security_policy

FloatArray = NDArray[np.float64]


def column_outcomes(costs: FloatArray, column: int) -> FloatArray:
    """Outcome vectors on one opponent column: a (g, n) array, ``[h, k] = C^h(k, column)``."""
    c = check_costs(costs)
    if not 0 <= column < c.shape[2]:
        raise InvalidGameError(f"column {column} out of range for {c.shape[2]} columns")
    return c[:, :, column]


def moderate_rows(outcomes: FloatArray) -> list[int]:
    """Moderate rows of a (g, n) outcome array (Pareto minus worst-case, ascending).

    The unchecked core of :func:`moderate_set` for callers holding one column already.
    """
    no_worse = (outcomes[:, :, None] <= outcomes[:, None, :]).all(axis=0)
    better = (outcomes[:, :, None] < outcomes[:, None, :]).any(axis=0)
    keep = ~(no_worse & better).any(axis=0)
    keep &= ~_worst_mask(outcomes)
    return np.flatnonzero(keep).tolist()


def _worst_mask(outcomes: FloatArray) -> NDArray[np.bool_]:
    """Rows at some objective's maximum, ignoring objectives constant over the rows.

    An objective on which every row scores the same singles out no worst case: read
    literally, "rows attaining the maximum" would then be every row, and e.g. a zero
    proximity column (cars far apart, most of a race) would empty the moderate set and
    switch the method off. Equality is exact, as the maximum itself is.
    """
    top = outcomes.max(axis=1, keepdims=True)
    varies = top > outcomes.min(axis=1, keepdims=True)
    return ((outcomes == top) & varies).any(axis=0)


def pareto_set(costs: FloatArray, column: int) -> tuple[int, ...]:
    """Rows whose outcome vector on ``column`` no other row Pareto-dominates (ascending).

    Row ``k'`` dominates row ``k`` when it is ``<=`` in every objective and ``<`` in at
    least one, so rows with equal outcome vectors never eliminate each other. With g = 1
    this is the set of rows attaining the column minimum.
    """
    out = column_outcomes(costs, column)
    # no_worse[a, b]: row a is <= row b everywhere; better[a, b]: row a is < somewhere.
    no_worse = (out[:, :, None] <= out[:, None, :]).all(axis=0)
    better = (out[:, :, None] < out[:, None, :]).any(axis=0)
    dominated = (no_worse & better).any(axis=0)
    return tuple(int(k) for k in np.flatnonzero(~dominated))


def worst_case_set(costs: FloatArray, column: int) -> tuple[int, ...]:
    """Rows attaining ``max_k C^h(k, column)`` for at least one objective h (ascending).

    Every row tied at an objective's maximum belongs to the set, except on objectives
    that are constant over the rows: those single out no worst case (see _worst_mask).
    """
    out = column_outcomes(costs, column)
    return tuple(int(k) for k in np.flatnonzero(_worst_mask(out)))


def moderate_set(costs: FloatArray, column: int) -> tuple[int, ...]:
    """Pareto set minus worst-case set on ``column`` (ascending; may be empty)."""
    worst = set(worst_case_set(costs, column))
    return tuple(k for k in pareto_set(costs, column) if k not in worst)


def opponent_security_policy(opponent_composite: FloatArray) -> int:
    """``sigma_s = argmin_l max_k D2(k, l)`` of D2 in the ego's orientation (lowest on ties)."""
    return column_security_policy(opponent_composite)


def theorem2_feasible(opponent_composite: FloatArray, row: int, column: int,
                      eps: float = 1e-6) -> bool:
    """Whether the cost adjustment for target ``(row, column)`` exists (the paper's Theorem 2).

    The program of :mod:`planners.adjust_fast` is feasible exactly when
    ``D2(row, j) - D2(row, column) >= eps`` for every ``j != column``: the potential is
    ``phi = D2 + k 1^T``, so row ``row`` of phi is D2's row shifted to vanish at ``column``
    and must be at least ``eps`` everywhere else (other rows can always be lifted).
    """
    d2 = np.asarray(opponent_composite, dtype=np.float64)
    if d2.ndim != 2 or not (0 <= row < d2.shape[0] and 0 <= column < d2.shape[1]):
        raise InvalidGameError(f"target {(row, column)} out of range for shape {d2.shape}")
    gaps = np.delete(d2[row], column) - d2[row, column]
    return bool((gaps >= eps).all())
