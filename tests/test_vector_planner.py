"""The cost-adjustment solvers against each other and the vector-cost planner."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from planners.vector import distinct_columns
from oracles import theorem2_holds
from planners import (Decision, FastAdjuster, InvalidGameError, Planner, ScalarPlanner,
                      UnknownNameError, VectorCostPlanner, constraint_violation, make_planner,
                      moderate_rows, opponent_security_policy, solve_adjustment_cvxpy)

EPS = 1e-6


def random_game(rng: np.random.Generator, integer: bool) -> tuple[np.ndarray, np.ndarray]:
    """(costs (g, n, m), D2 (n, m)) with 2..9 actions each side and g = 1..5."""
    n, m = (int(x) for x in rng.integers(2, 10, size=2))
    g = int(rng.integers(1, 6))
    if integer:  # ties everywhere: duplicate entries, rows and Theorem-2 margins of 0
        costs = rng.integers(-2, 3, size=(g, n, m)).astype(float)
        d2 = rng.integers(-2, 3, size=(n, m)).astype(float)
        if rng.random() < 0.3:  # a degenerate (constant) row and a duplicated row
            d2[rng.integers(n)] = d2[0, 0]
            costs[:, -1] = costs[:, 0]
    else:
        costs = rng.normal(size=(g, n, m))
        d2 = rng.normal(size=(n, m))
    return costs, d2


def make_feasible(d2: np.ndarray, r: int, s: int, rng: np.random.Generator) -> None:
    """Lower D2(r, s) below the rest of row r by eps to 1, sometimes barely more than eps
    (a margin of exactly eps is ambiguous once rounded, and so to any solver tolerance)."""
    others = np.delete(d2[r], s)
    if others.size:
        margin = EPS * (1 + 1e-6) if rng.random() < 0.2 else rng.uniform(2 * EPS, 1.0)
        d2[r, s] = others.min() - margin


def check_agreement(c1: np.ndarray, d2: np.ndarray, r: int, s: int) -> tuple[bool, str]:
    """Both solvers on target (r, s): verdicts equal to Theorem 2, norms and constraints."""
    expected = theorem2_holds(d2, r, s, EPS)
    fast = FastAdjuster(c1, d2, EPS).solve(r, s)
    ref = solve_adjustment_cvxpy(c1, d2, r, s, EPS)
    assert fast.feasible == expected, (fast.status, expected)
    assert ref.feasible == expected, (ref.status, ref.solver, expected)
    assert fast.status == ref.status == ("optimal" if expected else "infeasible")
    if expected:
        assert fast.E is not None and fast.phi is not None and fast.norm is not None
        assert ref.E is not None and ref.phi is not None and ref.norm is not None
        assert abs(fast.norm - ref.norm) <= 1e-6 * max(1.0, fast.norm), (fast.norm, ref.norm)
        assert constraint_violation(c1, d2, r, s, EPS, fast.E, fast.phi) <= 1e-7
        assert constraint_violation(c1, d2, r, s, EPS, ref.E, ref.phi) <= 1e-7
        assert fast.norm == pytest.approx(float(np.linalg.norm(fast.E)), rel=1e-12, abs=1e-12)
    return expected, ref.solver


def test_fast_solver_matches_cvxpy_formulation_on_seeded_games() -> None:
    rng = np.random.default_rng(20250603)
    verdicts = {True: 0, False: 0}
    for game in range(360):
        costs, d2 = random_game(rng, integer=game % 2 == 1)
        n, m = d2.shape
        c1 = costs[0] * rng.choice([1.0, 0.5, 0.001])
        s = opponent_security_policy(d2) if game % 3 else int(rng.integers(m))
        r = int(rng.integers(n))
        if game % 4 == 0:
            make_feasible(d2, r, s, rng)
        elif game % 4 == 1:  # a tie in the target row: infeasible by exactly eps
            d2[r, (s + 1) % m] = d2[r, s]
        feasible, _ = check_agreement(c1, d2, r, s)
        verdicts[feasible] += 1
    assert verdicts[True] >= 100 and verdicts[False] >= 100, verdicts


small_matrices = st.tuples(st.integers(2, 9), st.integers(2, 9)).flatmap(
    lambda shape: st.tuples(
        hnp.arrays(np.float64, shape, elements=st.integers(-3, 3).map(float)),
        hnp.arrays(np.float64, shape, elements=st.floats(-5, 5, width=32)
                   | st.integers(-3, 3).map(float)),
        st.integers(0, shape[0] - 1), st.integers(0, shape[1] - 1), st.booleans()))


@settings(max_examples=150, deadline=None)
@given(small_matrices)
def test_fast_solver_matches_cvxpy_formulation_on_generated_games(
        case: tuple[np.ndarray, np.ndarray, int, int, bool]) -> None:
    d2, c1, r, s, force = case
    if force:
        make_feasible(d2, r, s, np.random.default_rng(r * 10 + s))
    check_agreement(c1, d2.copy(), r, s)


def test_fast_solver_handles_single_row_and_single_column() -> None:
    c1 = np.array([[1.0, 2.0, 3.0]])
    d2 = np.array([[0.0, 1.0, 1.0]])
    sol = FastAdjuster(c1, d2).solve(0, 0)
    assert sol.feasible and sol.norm == pytest.approx(0.0, abs=1e-12)
    for c1, d2 in ((np.array([[1.0], [4.0], [2.0]]), np.array([[0.0], [5.0], [-1.0]])),
                   (np.array([[1.0, 0.0, 2.0]]), np.array([[2.0, 0.0, 1.0]]))):
        for r, s in np.ndindex(*c1.shape):
            check_agreement(c1, d2, r, s)


@settings(max_examples=150, deadline=None)
@given(hnp.arrays(np.float64, st.tuples(st.integers(1, 9), st.integers(1, 9)),
                  elements=st.integers(-3, 3).map(float)),
       st.floats(-3, 3), st.data())
def test_feasible_adjustment_makes_target_the_unique_potential_minimum_and_equilibrium(
        d2: np.ndarray, shift: float, data: st.DataObject) -> None:
    n, m = d2.shape
    c1 = np.roll(d2, 1, axis=0) * 0.5 + shift
    r, s = data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, m - 1))
    sol = FastAdjuster(c1, d2, EPS).solve(r, s)
    assert sol.feasible == theorem2_holds(d2, r, s, EPS)
    if not sol.feasible:
        assert sol.E is None and sol.norm is None
        return
    assert sol.phi is not None and sol.E is not None
    others = np.delete(sol.phi.ravel(), r * m + s)
    assert abs(sol.phi[r, s]) <= 1e-12 and (others >= EPS - 1e-12).all()
    # An exact potential's minimum is a Nash equilibrium of (C1 + E, D2).
    adjusted = c1 + sol.E
    assert adjusted[r, s] <= adjusted[:, s].min() + 1e-9
    assert d2[r, s] <= d2[r].min()


def test_fast_solver_is_optimal_against_feasible_perturbations() -> None:
    # Independent of cvxpy: no feasible (k, a) near the optimum has a smaller norm.
    rng = np.random.default_rng(7)
    for _ in range(40):
        n, m = (int(x) for x in rng.integers(2, 8, size=2))
        c1, d2 = rng.normal(size=(n, m)), rng.normal(size=(n, m))
        r, s = int(rng.integers(n)), int(rng.integers(m))
        make_feasible(d2, r, s, rng)
        sol = FastAdjuster(c1, d2, EPS).solve(r, s)
        assert sol.k is not None and sol.a is not None and sol.norm is not None
        lb = EPS - d2.min(axis=1)
        for _ in range(30):
            k = sol.k + rng.normal(scale=1e-3, size=n)
            k[r] = sol.k[r]
            k = np.where(np.arange(n) == r, k, np.maximum(k, lb))
            a = sol.a + rng.normal(scale=1e-3, size=m)
            E = d2 - c1 + k[:, None] + a[None, :]
            assert np.linalg.norm(E) >= sol.norm - 1e-12


def test_infeasible_targets_return_a_status_not_an_exception() -> None:
    d2 = np.array([[0.0, 0.0], [1.0, 2.0]])
    c1 = np.zeros((2, 2))
    for sol in (FastAdjuster(c1, d2, EPS).solve(0, 0),
                solve_adjustment_cvxpy(c1, d2, 0, 0, EPS)):
        assert not sol.feasible and sol.status == "infeasible" and sol.E is None


# --------------------------------------------------------------------------- planner


def decide_both(weights: tuple[float, ...], costs: np.ndarray, d2: np.ndarray
                ) -> tuple[Decision, Decision]:
    fast = VectorCostPlanner(weights, solver="fast").decide(costs, d2)
    ref = VectorCostPlanner(weights, solver="cvxpy").decide(costs, d2)
    return fast, ref


def test_planner_picks_the_same_action_with_either_solver() -> None:
    rng = np.random.default_rng(99)
    adjusted = 0
    for game in range(160):
        costs, d2 = random_game(rng, integer=game % 2 == 1)
        g = costs.shape[0]
        weights = tuple(float(w) for w in rng.choice([0.0, 0.001, 0.5, 1.0], size=g))
        if game % 3 == 0:  # bias towards games where some candidate is feasible
            s = opponent_security_policy(d2)
            for r in moderate_rows(costs[:, :, s]):
                make_feasible(d2, r, s, rng)
        fast, ref = decide_both(weights, costs, d2)
        assert fast.action == ref.action
        assert fast.adjusted == ref.adjusted
        for key in ("sigma_s", "candidates", "tried", "feasible", "accepted", "chosen",
                    "fell_back"):
            assert fast.info[key] == ref.info[key], key
        if fast.adjusted:
            adjusted += 1
            assert ref.info["chosen_norm"] == pytest.approx(fast.info["chosen_norm"],
                                                            rel=1e-6, abs=1e-6)
            np.testing.assert_allclose(fast.composite, ref.composite, atol=1e-6)
    assert adjusted >= 30


@settings(max_examples=120, deadline=None)
@given(st.integers(1, 5).flatmap(lambda g: st.tuples(st.integers(2, 9), st.integers(2, 9))
                                 .flatmap(lambda nm: st.tuples(
                                     hnp.arrays(np.float64, (g, *nm),
                                                elements=st.integers(-2, 2).map(float)),
                                     hnp.arrays(np.float64, nm,
                                                elements=st.integers(-3, 3).map(float)),
                                     st.lists(st.sampled_from([0.0, 0.5, 1.0]),
                                              min_size=g, max_size=g)))))
def test_accepted_adjustments_satisfy_theorems_1_and_2(
        case: tuple[np.ndarray, np.ndarray, list[float]]) -> None:
    costs, d2, weights = case
    planner = VectorCostPlanner(weights)
    decision = planner.decide(costs, d2)
    info = decision.info
    json.dumps(dict(info))  # JSON-safe
    scalar = ScalarPlanner(weights).decide(costs)
    # The method runs on the game with identical opponent actions merged.
    keep, position = distinct_columns(costs, d2)
    full_costs = costs
    costs, d2 = costs[:, :, keep], d2[:, keep]
    sigma = opponent_security_policy(d2)
    assert info["sigma_s"] == keep[sigma] and info["merged_columns"] == len(position) - len(keep)
    assert set(info["tried"]) == {r for r in info["candidates"]
                                  if theorem2_holds(d2, r, sigma, planner.eps)}
    assert set(info["accepted"]) <= set(info["feasible"]) <= set(info["tried"])
    assert decision.adjusted == (not info["fell_back"]) == bool(info["accepted"])
    if not decision.adjusted:
        assert decision.action == scalar.action
        np.testing.assert_array_equal(decision.composite, scalar.composite)
        assert info["chosen_norm"] is None
        return
    r = info["chosen"]
    assert decision.action == r and r in info["accepted"]
    norms = {q: info["norms"][info["feasible"].index(q)] for q in info["accepted"]}
    smallest = min(norms.values())  # ties within the planner's tolerance go to a lower row
    assert info["chosen_norm"] == norms[r] <= smallest + planner.tie_tolerance * max(1, smallest)
    assert all(norms[q] > smallest + planner.tie_tolerance * max(1, smallest)
               for q in info["accepted"] if q < r)
    progress = weights[0] * costs[0]
    sol = FastAdjuster(progress, d2, planner.eps).solve(r, sigma)
    assert sol.feasible and sol.phi is not None and sol.E is not None
    others = np.delete(sol.phi.ravel(), r * d2.shape[1] + sigma)
    assert abs(sol.phi[r, sigma]) <= 1e-12 and others.min() >= planner.eps - 1e-12
    np.testing.assert_allclose(decision.composite, (progress + sol.E)[:, position], atol=1e-12)
    assert decision.composite.shape == full_costs.shape[1:]
    worst = decision.composite.max(axis=1)
    tol = 1e-9 * max(1.0, float(np.abs(decision.composite).max()))
    assert worst[r] <= worst.min() + tol and (worst[:r] > worst[r] + tol).all()


def test_planner_falls_back_to_scalar_without_opponent_composite() -> None:
    rng = np.random.default_rng(3)
    costs = rng.normal(size=(3, 9, 9))
    decision = VectorCostPlanner((1.0, 0.5, 0.2)).decide(costs)
    scalar = ScalarPlanner((1.0, 0.5, 0.2)).decide(costs)
    assert decision.action == scalar.action and not decision.adjusted
    assert decision.info["fallback_reason"] == "no_opponent_composite"
    np.testing.assert_array_equal(decision.composite, scalar.composite)


def test_planner_adjusts_on_a_hand_made_game() -> None:
    # Column 0 is the opponent's security column (maxima 2, 3, 3). On it row 1 is
    # moderate (row 0 worst in objective 1, row 2 worst in objective 0), D2 row 1 has its
    # strict minimum at column 0, and the adjusted game makes row 1 the security policy.
    c1 = np.array([[0.0, 5.0, 5.0], [1.0, 6.0, 6.0], [2.0, 0.0, 0.0]])
    c2 = np.array([[3.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    d2 = np.array([[2.0, 0.0, 3.0], [0.0, 1.0, 1.0], [1.0, 3.0, 0.0]])
    costs = np.stack([c1, c2])
    fast, ref = decide_both((1.0, 1.0), costs, d2)
    assert fast.info["sigma_s"] == 0 and fast.info["candidates"] == [1]
    assert fast.adjusted and fast.action == 1 and ref.action == 1
    assert fast.info["chosen_norm"] == pytest.approx(ref.info["chosen_norm"], rel=1e-6)
    # Without the adjustment the scalar planner would not play row 1.
    assert ScalarPlanner((1.0, 1.0)).decide(costs).action != 1


def test_zero_weight_removes_an_objective_from_the_sets() -> None:
    c1 = np.array([[0.0, 5.0, 5.0], [1.0, 6.0, 6.0], [2.0, 0.0, 0.0]])
    c2 = np.array([[3.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    c3 = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    # sigma_s = 0; on column 0, c1 and c2 make rows 2 and 0 worst, and c3 (with weight 1)
    # also row 1, emptying the moderate set
    d2 = np.array([[2.0, 0.0, 3.0], [0.0, 1.0, 1.0], [1.0, 3.0, 0.0]])
    costs = np.stack([c1, c2, c3])
    with_zero_objective = VectorCostPlanner((1.0, 1.0, 1.0)).decide(costs, d2)
    assert with_zero_objective.info["fallback_reason"] == "empty_moderate_set"
    dropped = VectorCostPlanner((1.0, 1.0, 0.0)).decide(costs, d2)
    assert dropped.info["candidates"] == [1] and dropped.adjusted


@pytest.mark.parametrize("shape", [(1, 1), (1, 5), (5, 1), (2, 2)])
def test_planner_works_for_tiny_games(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for g in (1, 2, 4):
        costs = rng.integers(-2, 3, size=(g, *shape)).astype(float)
        d2 = rng.integers(-2, 3, size=shape).astype(float)
        fast, ref = decide_both((1.0,) * g, costs, d2)
        assert 0 <= fast.action < shape[0] and fast.action == ref.action
        if shape[0] == 1:  # one row: constant objectives single out no worst row
            assert fast.action == 0 and fast.info["candidates"] == [0]


def test_planner_is_registered_and_validates_inputs() -> None:
    planner = make_planner("vector", (1.0, 1.0, 1.0), solver="cvxpy")
    assert isinstance(planner, VectorCostPlanner) and isinstance(planner, Planner)
    assert planner.solver == "cvxpy" and make_planner("vector", (1.0,)).solver == "fast"
    with pytest.raises(UnknownNameError):
        VectorCostPlanner((1.0,), solver="scs")
    with pytest.raises(InvalidGameError):
        VectorCostPlanner((1.0,), eps=0.0)
    with pytest.raises(InvalidGameError):
        VectorCostPlanner((1.0, 1.0)).decide(np.zeros((2, 3, 3)), np.zeros((3, 4)))
    with pytest.raises(InvalidGameError):
        VectorCostPlanner((1.0,)).decide(np.zeros((2, 3, 3)), np.zeros((3, 3)))


def test_identical_opponent_actions_are_one_outcome() -> None:
    rng = np.random.default_rng(7)
    for _ in range(40):
        costs = rng.normal(size=(3, 5, 4))
        d2 = rng.normal(size=(5, 4))
        twin = rng.integers(0, 4)
        costs_dup = np.concatenate([costs, costs[:, :, twin:twin + 1]], axis=2)
        d2_dup = np.concatenate([d2, d2[:, twin:twin + 1]], axis=1)
        for solver in ("fast", "cvxpy"):
            planner = VectorCostPlanner((1.0, 0.5, 0.5), solver=solver)
            plain, dup = planner.decide(costs, d2), planner.decide(costs_dup, d2_dup)
            assert dup.info["merged_columns"] == 1
            assert (dup.action, dup.adjusted) == (plain.action, plain.adjusted)
            if plain.adjusted:
                np.testing.assert_allclose(dup.composite[:, :4], plain.composite, atol=1e-7)
                np.testing.assert_allclose(dup.composite[:, 4], dup.composite[:, twin])


def test_cvxpy_solve_does_not_depend_on_the_solves_before_it() -> None:
    """The reference solver answers a program the same, bit for bit, whatever its process
    solved before (each solve starts cold): a race's answer must not depend on the races
    its worker ran before it."""
    rng = np.random.default_rng(7)
    games = [(rng.normal(size=(3, 3)), rng.normal(size=(3, 3))) for _ in range(4)]

    def solve(g: int) -> tuple[bool, str, bytes]:
        c1, d2 = games[g]
        adj = solve_adjustment_cvxpy(c1, d2, 1, 1, EPS)
        return adj.feasible, adj.status, b"" if adj.E is None else adj.E.tobytes()

    first = solve(0)
    assert first[1] in ("optimal", "infeasible")
    for other in (1, 2, 3):
        solve(other)
        assert solve(0) == first
