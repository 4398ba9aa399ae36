"""The authors' vector method (docs/authors.md §3) against a direct transcription,
against the cvxpy reference path, and where it must differ from the corrected method."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planners import (AuthorsVectorPlanner, FastAdjuster, VectorCostPlanner, authors_candidates,
                      make_planner, whole_matrix_worst_rows)


def transcription(costs: np.ndarray, defender_matrix: np.ndarray, weights) -> tuple[int, bool]:
    """Section 3 written out literally, loops and all; ``defender_matrix`` is D2 with the
    defender's actions as rows, as the authors' code passes it."""
    a, b, c = costs
    n = a.shape[0]
    d2 = defender_matrix
    worst_cols = [max(d2[i, j] for i in range(n)) for j in range(n)]
    s = worst_cols.index(min(worst_cols))  # lowest index on ties
    worst = set()
    for matrix in (a, b, c):
        top = matrix.max()
        worst |= {i for i in range(n) if any(matrix[i, j] == top for j in range(n))}
    pareto = set()
    for i in range(n):
        dominated = False
        for k in range(n):
            mine = (a[i, s], b[i, s], c[i, s])
            other = (a[k, s], b[k, s], c[k, s])
            if all(o <= x for o, x in zip(other, mine)) and any(o < x for o, x in zip(other, mine)):
                dominated = True
        if not dominated:
            pareto.add(i)
    best_row, best_norm = None, math.inf
    for r in sorted(pareto - worst):
        if any(d2[r, j] - d2[r, s] < 1e-6 for j in range(n) if j != s):
            continue
        adjustment = FastAdjuster(a, d2, 1e-6).solve(r, s)
        assert adjustment.feasible and adjustment.E is not None and adjustment.norm is not None
        adjusted = a + adjustment.E
        row_worst = [max(adjusted[k, l] for l in range(n)) for k in range(n)]
        if row_worst.index(min(row_worst)) == r and adjustment.norm < best_norm:
            best_row, best_norm = r, adjustment.norm
    if best_row is not None:
        return best_row, True
    scalar = (weights[0] * a + weights[1] * b) + weights[2] * c
    row_worst = [max(scalar[k, l] for l in range(n)) for k in range(n)]
    return row_worst.index(min(row_worst)), False


def _games(n: int):
    # small integers make ties (the case where the exact rules matter) common
    entries = st.integers(-3, 3).map(float)
    return st.tuples(arrays(np.float64, (3, n, n), elements=entries),
                     arrays(np.float64, (n, n), elements=st.integers(-4, 4).map(float)),
                     st.tuples(*[st.sampled_from([0.0, 0.25, 1.0])] * 3))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_games(4))
def test_authors_planner_matches_transcription_on_small_games(game):
    costs, defender_matrix, weights = game
    decision = AuthorsVectorPlanner(weights).decide(costs, defender_matrix.T)
    assert (decision.action, decision.adjusted) == transcription(costs, defender_matrix, weights)


@settings(max_examples=150, deadline=None)
@given(arrays(np.float64, (3, 9, 9), elements=st.floats(-2, 2, width=32).map(float)),
       arrays(np.float64, (9, 9), elements=st.floats(-2, 2, width=32).map(float)))
def test_authors_planner_matches_transcription_on_real_valued_games(costs, defender_matrix):
    weights = (1.0, 0.25, 0.25)
    decision = AuthorsVectorPlanner(weights).decide(costs, defender_matrix.T)
    assert (decision.action, decision.adjusted) == transcription(costs, defender_matrix, weights)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (3, 5, 5), elements=st.integers(-2, 2).map(float)), st.integers(0, 4))
def test_worst_and_candidate_sets_follow_the_whole_matrix_rule(costs, column):
    worst = whole_matrix_worst_rows(costs)
    for i in range(5):
        assert worst[i] == any((costs[h, i] == costs[h].max()).any() for h in range(3))
    for r in authors_candidates(costs, column):
        assert not worst[r]
        mine = costs[:, r, column]
        assert not any((costs[:, k, column] <= mine).all() and (costs[:, k, column] < mine).any()
                       for k in range(5))


def test_constant_proximity_empties_the_authors_candidates_but_not_the_corrected_ones():
    """C = 0 (cars apart): every row holds C's maximum, so the authors' method always
    falls back; the corrected reading ignores a constant objective and adjusts."""
    rng = np.random.default_rng(3)
    progress = rng.normal(size=(9, 9))
    bounds = np.repeat(rng.uniform(0, 0.5, size=(9, 1)), 9, axis=1)
    costs = np.stack([progress, bounds, np.zeros((9, 9))])
    d2_own_view = rng.normal(size=(9, 9))
    authors = AuthorsVectorPlanner((1, 1, 1)).decide(costs, d2_own_view)
    assert not authors.adjusted and authors.info["fallback_reason"] == "empty_candidate_set"
    corrected = VectorCostPlanner((1, 1, 1)).decide(costs, d2_own_view)
    assert corrected.info["candidates"], "a constant objective must not empty the corrected set"


def test_authors_method_reads_the_opponent_matrix_untransposed():
    """The security index comes from the defender's own matrix (columns: the attacker's
    actions) where the corrected method uses its transpose: a game where the two differ."""
    rng = np.random.default_rng(11)
    costs = rng.normal(size=(3, 9, 9))
    own_view = rng.normal(size=(9, 9))  # D2 in the attacker's orientation
    authors = AuthorsVectorPlanner((1, 1, 1)).decide(costs, own_view)
    corrected = VectorCostPlanner((1, 1, 1)).decide(costs, own_view)
    assert authors.info["sigma_s"] == int(np.argmin(own_view.T.max(axis=0)))
    assert corrected.info["sigma_s"] == int(np.argmin(own_view.max(axis=0)))
    assert authors.info["sigma_s"] != corrected.info["sigma_s"]


def test_weights_enter_the_authors_method_only_through_the_fallback():
    rng = np.random.default_rng(5)
    for _ in range(50):
        costs = rng.normal(size=(3, 9, 9))
        own_view = rng.normal(size=(9, 9))
        one = AuthorsVectorPlanner((1, 1, 1)).decide(costs, own_view)
        other = AuthorsVectorPlanner((0.05, 0.6, 0.3)).decide(costs, own_view)
        assert one.adjusted == other.adjusted
        if one.adjusted:
            assert one.action == other.action
            np.testing.assert_array_equal(one.composite, other.composite)


def test_registry_builds_the_authors_method_by_name():
    planner = make_planner("vector", (1, 1, 1), method="authors", solver="fast")
    assert isinstance(planner, AuthorsVectorPlanner)
    with pytest.raises(KeyError, match="unknown vector method 'mine'"):
        make_planner("vector", (1, 1, 1), method="mine")


@pytest.mark.parametrize("seed", range(12))
def test_authors_cvxpy_path_agrees_with_the_fast_solver(seed):
    rng = np.random.default_rng(seed)
    # a game where adjustments are feasible: D2 rows with a clear unique minimum column
    costs = rng.normal(size=(3, 9, 9))
    costs[2] = np.where(rng.uniform(size=(9, 9)) < 0.3, rng.uniform(0, 1, size=(9, 9)), 0.0)
    defender_matrix = rng.normal(size=(9, 9))
    s = int(np.argmin(defender_matrix.max(axis=0)))
    defender_matrix[:, s] -= 2.0
    fast = AuthorsVectorPlanner((1, 1, 1)).decide(costs, defender_matrix.T)
    ref = AuthorsVectorPlanner((1, 1, 1), solver="cvxpy").decide(costs, defender_matrix.T)
    assert fast.adjusted == ref.adjusted
    assert fast.info["feasible"] == ref.info["feasible"]
    np.testing.assert_allclose(fast.info["norms"], ref.info["norms"], atol=1e-6)
    if fast.adjusted:
        assert fast.action == ref.action
        np.testing.assert_allclose(fast.composite, ref.composite, atol=1e-6)
