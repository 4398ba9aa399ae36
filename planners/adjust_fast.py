"""Exact closed-form solver of the cost-adjustment program in O(n log n + nm).

Derivation (the program is stated in :mod:`planners.adjustment`).

1. The row-difference family says ``(C1 + E) - phi`` is constant down every column, and
   the column-difference family says ``phi - D2`` is constant along every row, so every
   feasible point is ``phi = D2 + k 1^T`` and ``E = R + k 1^T + 1 a^T`` with
   ``R = D2 - C1``, for free vectors ``k`` (n) and ``a`` (m).
2. ``phi(r, sigma) = 0`` fixes ``k_r = -D2(r, sigma)``; ``phi >= eps`` elsewhere becomes
   ``D2(r, j) - D2(r, sigma) >= eps`` for ``j != sigma`` (data only: Theorem 2, the whole
   feasibility question) and ``k_i >= lb_i = eps - min_j D2(i, j)`` for ``i != r``.
3. For fixed ``k`` the optimal ``a_j = -mean_i(R(i, j) + k_i)``; substituting leaves
   ``m ||k - mean(k)||^2 + 2 k . t`` (+ const) with ``t = s - mean(s)``, ``s`` the row
   sums of R. With ``k_r`` fixed this is strictly convex in the other ``k_i`` (its only
   flat direction, ``k + c 1``, moves ``k_r``), so the minimiser is unique.
4. KKT for ``i != r``: ``m (k_i - kbar) + t_i = mu_i >= 0``, ``mu_i (k_i - lb_i) = 0``,
   i.e. ``k_i = max(lb_i, kbar - t_i / m)`` with ``kbar = mean(k)``. Hence ``kbar`` is
   the fixed point of ``x -> (k_r + sum_{i != r} max(lb_i, x - t_i / m)) / n``, which
   is nondecreasing, piecewise linear with slope at most (n-1)/n < 1: exactly one fixed
   point. Between consecutive breakpoints ``b_i = lb_i + t_i / m`` the map is linear;
   with the p smallest breakpoints active the fixed point is
   ``x_p = (k_r + sum_inactive lb_i - sum_active t_i / m) / (n - p)``, and the first p
   (in ascending breakpoint order) with ``x_p <= b_(p+1)`` is the answer (``x - map(x)``
   is increasing, so the linear pieces left of the root cross zero to their right).

Everything except the target row is shared by all targets of one decision, so
:class:`FastAdjuster` computes R, t, the bounds and the sorted breakpoints once per
(C1, D2) and each :meth:`FastAdjuster.solve` is a short scan plus a few array operations.
"""

from __future__ import annotations

import math

import numpy as np

from .adjustment import INFEASIBLE, OPTIMAL, Adjustment, FloatArray
from .errors import InvalidGameError


class FastAdjuster:
    """The program for one ``(C1, D2)`` pair, ready to solve for any target ``(r, sigma)``.

    Args:
        progress: C1, the ego's (weighted) progress matrix (n, m).
        opponent_composite: D2 in the ego's orientation (n, m).
        eps: the strictness margin of the potential's minimum (> 0).

    The arrays are copied; the instance is immutable after construction.
    """

    __slots__ = ("progress", "opponent_composite", "eps", "n", "m", "_residual",
                 "_col_mean", "_t_over_m", "_lb", "_order", "_breaks", "_lb_sum")

    def __init__(self, progress: FloatArray, opponent_composite: FloatArray,
                 eps: float = 1e-6, *, _trusted: bool = False) -> None:
        if _trusted:  # the caller validated finite float64 (n, m) arrays it will not mutate
            c1, d2 = progress, opponent_composite
        else:
            c1 = np.array(progress, dtype=np.float64)
            d2 = np.array(opponent_composite, dtype=np.float64)
            if c1.ndim != 2 or c1.shape != d2.shape or c1.size == 0:
                raise InvalidGameError(
                    f"progress and opponent composite must be equal non-empty (n, m) "
                    f"matrices, got {c1.shape} and {d2.shape}")
            if not (np.isfinite(c1).all() and np.isfinite(d2).all()):
                raise InvalidGameError("matrices contain non-finite values")
            if not eps > 0.0:
                raise InvalidGameError(f"eps must be positive, got {eps}")
        self.progress, self.opponent_composite, self.eps = c1, d2, float(eps)
        self.n, self.m = c1.shape
        residual = d2 - c1
        self._residual = residual
        self._col_mean = residual.mean(axis=0)
        row_sums = residual.sum(axis=1)
        self._t_over_m = (row_sums - row_sums.sum() / self.n) / self.m
        self._lb = self.eps - d2.min(axis=1)
        breaks = self._lb + self._t_over_m
        order = np.argsort(breaks, kind="stable")
        # Python lists: the per-target scan is a handful of float operations per row,
        # far cheaper on lists than as tiny numpy calls.
        self._order: list[int] = order.tolist()
        self._breaks: list[float] = breaks[order].tolist()
        self._lb_sum = float(self._lb.sum())

    def feasible(self, row: int, column: int) -> bool:
        """Whether the adjustment for target ``(row, column)`` exists (the paper's Theorem 2):
        ``D2(row, j) - D2(row, column) >= eps`` for every ``j != column`` (docs/model.md
        §3.3 step 3; the module docstring derives it)."""
        d2_row = self.opponent_composite[row]
        gaps = d2_row - d2_row[column]
        gaps[column] = math.inf
        return bool(gaps.min() >= self.eps)

    def _mean_offset(self, row: int, k_row: float) -> float:
        """The fixed point kbar for target row ``row`` with ``k_row`` pinned."""
        n = self.n
        num = k_row + self._lb_sum - float(self._lb[row])
        p = 0
        for i, b in zip(self._order, self._breaks):
            if i == row:
                continue
            x = num / (n - p)
            if x <= b:
                return x
            num -= b  # row i becomes active: lb_i leaves the sum, -t_i/m joins it
            p += 1
        return num / (n - p)

    def solve(self, row: int, column: int) -> Adjustment:
        """Minimum-norm adjustment making ``(row, column)`` the potential's unique minimum.

        Returns an infeasible :class:`Adjustment` (no exception) when Theorem 2 fails.
        """
        if not (0 <= row < self.n and 0 <= column < self.m):
            raise InvalidGameError(f"target {(row, column)} out of range for {(self.n, self.m)}")
        if not self.feasible(row, column):
            return Adjustment(False, INFEASIBLE, solver="fast")
        return self.solve_feasible(row, column)

    def solve_feasible(self, row: int, column: int) -> Adjustment:
        """:meth:`solve` for a target the caller has checked with :meth:`feasible`."""
        k_row = -float(self.opponent_composite[row, column])
        kbar = self._mean_offset(row, k_row)
        k = np.maximum(self._lb, kbar - self._t_over_m)
        k[row] = k_row
        a = -(self._col_mean + k.sum() / self.n)
        E = self._residual + k[:, None] + a
        # ||E||_F from the correctly rounded sum of the squares (math.fsum): the same
        # double on any CPU and in any order of the entries, unlike a BLAS dot product
        norm = math.sqrt(math.fsum((E * E).ravel().tolist()))
        phi = self.opponent_composite + k[:, None]
        return Adjustment(True, OPTIMAL, E, phi, k, a, norm, "fast")
