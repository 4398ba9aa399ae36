"""The candidate sets of the vector-cost method on one opponent column (docs/model.md §3.3).

On the opponent's security column ``sigma`` every own action ``k`` has an outcome vector
``(C^1(k, sigma), ..., C^g(k, sigma))``, column ``k`` of a (g, n) outcome array. The
method keeps the actions that are Pareto-optimal on that column but attain no
objective's worst value there (the *moderate* set), and only tries those whose cost
adjustment can exist (Theorem 2: :meth:`planners.FastAdjuster.feasible`). Everything
here is exact comparison of floats: equal entries are ties.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .game import column_security_policy

FloatArray = NDArray[np.float64]


def pareto_rows(outcomes: FloatArray) -> NDArray[np.bool_]:
    """Rows of a (g, n) outcome array that no other row dominates, (n,).

    Row ``k'`` dominates row ``k`` when it is ``<=`` in every objective and ``<`` in at
    least one, so rows with equal outcome vectors never eliminate each other. With g = 1
    these are the rows attaining the minimum.
    """
    # no_worse[a, b]: row a is <= row b everywhere; better[a, b]: row a is < somewhere.
    no_worse = (outcomes[:, :, None] <= outcomes[:, None, :]).all(axis=0)
    better = (outcomes[:, :, None] < outcomes[:, None, :]).any(axis=0)
    undominated: NDArray[np.bool_] = np.logical_not((no_worse & better).any(axis=0))
    return undominated


def worst_case_rows(outcomes: FloatArray) -> NDArray[np.bool_]:
    """Rows of a (g, n) outcome array at some objective's maximum, (n,), ignoring
    objectives constant over the rows.

    An objective on which every row scores the same singles out no worst case: read
    literally, "rows attaining the maximum" would then be every row, and e.g. a zero
    proximity column (cars far apart, most of a race) would empty the moderate set and
    switch the method off (docs/model.md §3.5). Equality is exact, as the maximum itself is.
    """
    top = outcomes.max(axis=1, keepdims=True)
    varies = top > outcomes.min(axis=1, keepdims=True)
    worst: NDArray[np.bool_] = ((outcomes == top) & varies).any(axis=0)
    return worst


def moderate_rows(outcomes: FloatArray) -> list[int]:
    """Moderate rows of a (g, n) outcome array: Pareto minus worst-case, ascending (may
    be empty)."""
    return np.flatnonzero(pareto_rows(outcomes) & ~worst_case_rows(outcomes)).tolist()


def opponent_security_policy(opponent_composite: FloatArray) -> int:
    """``sigma_s = argmin_l max_k D2(k, l)`` of D2 in the ego's orientation (lowest on ties)."""
    return column_security_policy(opponent_composite)
