"""Pareto, worst-case and moderate rows on one column; sigma_s; the Theorem-2 test."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from oracles import theorem2_holds
from planners import (FastAdjuster, moderate_rows, opponent_security_policy, pareto_rows,
                      worst_case_rows)


def tensor_with_column(outcomes: list[list[float]], column: int = 1, m: int = 3) -> np.ndarray:
    """(g, n, m) tensor whose column ``column`` holds ``outcomes`` (rows = actions, g cols);
    the other columns hold values that would change every set if they were read."""
    out = np.asarray(outcomes, dtype=float).T  # (g, n)
    g, n = out.shape
    costs = np.empty((g, n, m))
    costs[:] = np.arange(n)[None, ::-1, None] * 100.0  # reversed order elsewhere
    costs[:, :, column] = out
    return costs


def pareto_set(costs: np.ndarray, column: int) -> tuple[int, ...]:
    return tuple(int(k) for k in np.flatnonzero(pareto_rows(costs[:, :, column])))


def worst_case_set(costs: np.ndarray, column: int) -> tuple[int, ...]:
    return tuple(int(k) for k in np.flatnonzero(worst_case_rows(costs[:, :, column])))


def moderate_set(costs: np.ndarray, column: int) -> tuple[int, ...]:
    return tuple(moderate_rows(costs[:, :, column]))


def theorem2_feasible(d2: np.ndarray, row: int, column: int, eps: float = 1e-6) -> bool:
    """The planner's Theorem-2 test (progress plays no part in it)."""
    return FastAdjuster(np.zeros_like(d2), d2, eps).feasible(row, column)


def test_sets_with_duplicate_and_dominated_rows() -> None:
    costs = tensor_with_column([[1, 2], [1, 2], [2, 1], [2, 2], [0, 3]])
    # rows 0 and 1 are equal, so neither dominates the other; row 3 is dominated by 0 and 2
    assert pareto_set(costs, 1) == (0, 1, 2, 4)
    # objective 0 peaks (2) at rows 2 and 3, objective 1 (3) at row 4
    assert worst_case_set(costs, 1) == (2, 3, 4)
    assert moderate_set(costs, 1) == (0, 1)


def test_single_objective_sets_are_the_column_extremes_with_ties() -> None:
    costs = tensor_with_column([[3], [1], [2], [1], [3]])
    assert pareto_set(costs, 1) == (1, 3)
    assert worst_case_set(costs, 1) == (0, 4)
    assert moderate_set(costs, 1) == (1, 3)


def test_constant_objectives_single_out_no_worst_row() -> None:
    costs = tensor_with_column([[1, 0], [1, 0], [1, 0]])
    assert pareto_set(costs, 1) == (0, 1, 2)
    assert worst_case_set(costs, 1) == ()
    assert moderate_set(costs, 1) == (0, 1, 2)
    # a constant proximity column (cars far apart) leaves the other objectives in charge
    costs = tensor_with_column([[0, 2, 0], [1, 1, 0], [2, 0, 0], [2, 2, 0]])
    assert worst_case_set(costs, 1) == (0, 2, 3)
    assert moderate_set(costs, 1) == (1,)


def test_a_row_can_be_pareto_and_worst_at_once() -> None:
    # row 0 is best in objective 0 and worst in objective 1
    costs = tensor_with_column([[0, 5], [1, 1], [2, 0], [3, 3]])
    assert pareto_set(costs, 1) == (0, 1, 2)
    assert worst_case_set(costs, 1) == (0, 3)
    assert moderate_set(costs, 1) == (1, 2)


def naive_pareto(out: np.ndarray) -> tuple[int, ...]:
    g, n = out.shape
    keep = []
    for k in range(n):
        dominated = any(all(out[h, j] <= out[h, k] for h in range(g))
                        and any(out[h, j] < out[h, k] for h in range(g))
                        for j in range(n))
        if not dominated:
            keep.append(k)
    return tuple(keep)


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 5).flatmap(lambda g: st.integers(1, 9).flatmap(
    lambda n: hnp.arrays(np.float64, (g, n, 2), elements=st.integers(-2, 2).map(float)))),
    st.integers(0, 1))
def test_sets_match_their_definitions(costs: np.ndarray, column: int) -> None:
    out = costs[:, :, column]
    assert pareto_set(costs, column) == naive_pareto(out)
    worst = tuple(k for k in range(out.shape[1])
                  if any(out[h, k] == out[h].max() > out[h].min() for h in range(out.shape[0])))
    assert worst_case_set(costs, column) == worst
    assert moderate_set(costs, column) == tuple(k for k in naive_pareto(out) if k not in worst)
    # The Pareto set is never empty: a lexicographic minimum is always undominated.
    assert pareto_set(costs, column)


def test_opponent_security_policy_minimises_column_maxima_lowest_on_ties() -> None:
    d2 = np.array([[1.0, 5.0, 2.0, 2.0],
                   [4.0, 0.0, 3.0, 1.0]])
    # column maxima 4, 5, 3, 2 -> column 3
    assert opponent_security_policy(d2) == 3
    d2[1, 3] = 3.0  # maxima 4, 5, 3, 3 -> tie, lowest index
    assert opponent_security_policy(d2) == 2


def test_theorem2_needs_a_strict_margin_of_eps_in_the_target_row() -> None:
    eps = 1e-6
    d2 = np.array([[0.0, 1.0, 2.0],
                   [0.0, 0.0, 1.0],
                   [0.0, 1e-6, 1.0]])
    assert theorem2_feasible(d2, 0, 0, eps)
    assert not theorem2_feasible(d2, 0, 1, eps)  # D2(0, 0) < D2(0, 1)
    assert not theorem2_feasible(d2, 1, 0, eps)  # a tie is not enough
    assert theorem2_feasible(d2, 2, 0, eps)  # a margin of exactly eps is
    assert not theorem2_feasible(d2, 2, 0, 2 * eps)
    assert theorem2_feasible(np.array([[3.0], [1.0]]), 0, 0, eps)  # one column: vacuous


@settings(max_examples=100, deadline=None)
@given(hnp.arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 6)),
                  elements=st.integers(-3, 3).map(float)))
def test_theorem2_matches_its_statement(d2: np.ndarray) -> None:
    for r, s in itertools.product(range(d2.shape[0]), range(d2.shape[1])):
        assert theorem2_feasible(d2, r, s) == theorem2_holds(d2, r, s)
