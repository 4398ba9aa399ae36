"""Cost structures: hand-computed entries, any g, shapes and symmetries; exact pruning."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from oracles import brute_force_min_pair_distances
from planners import (CostParams, CostStructure, InvalidGameError, ScalarPlanner,
                      get_cost_structure, min_pair_distances, register_cost_structure,
                      security_policy, weighted_sum)

P = CostParams()
RADIAL, LINEAR = get_cost_structure("radial"), get_cost_structure("linear")


def costs(structure, own, opp, own_progress, opp_progress, params=None):
    """The objective tensor of the player owning ``own``, as the race computes it."""
    return structure.evaluate_both(own, opp, own_progress, opp_progress, params)[0]


def line(start, direction, n=50, step=0.1):
    start, direction = np.asarray(start, float), np.asarray(direction, float)
    return start + np.outer(np.arange(1, n + 1) * step, direction)


def test_centerline_has_no_bounds_cost_and_far_opponent_no_proximity():
    own = np.array([[[0.0, 32.5]] * 5])
    opp = np.array([[[0.0, -32.5]] * 5])
    for s in (RADIAL, LINEAR):
        c = costs(s, own, opp, np.array([1.0]), np.array([3.0]))
        assert c.shape == (3, 1, 1)
        assert c[0, 0, 0] == pytest.approx(2.0)  # behind by 2 rad
        assert c[1, 0, 0] == 0.0 and c[2, 0, 0] == 0.0


def test_radial_entries_by_hand():
    # Own candidate reaches 37.5 m (5 m off the centerline); opponent 2 m away.
    own = np.array([[[0.0, 35.0], [0.0, 37.5]]])
    opp = np.array([[[2.0, 37.5], [3.0, 37.5]]])
    c = costs(RADIAL, own, opp, np.array([0.5]), np.array([0.25]))
    assert c[0, 0, 0] == pytest.approx(-0.25)
    assert c[1, 0, 0] == pytest.approx(1 - math.exp(-(2 * 5 / 20.5) ** 2))
    assert c[2, 0, 0] == pytest.approx(math.exp(-2 * 2 / 4.5))


def test_radial_squared_option_squares_distances_in_exponents():
    own = np.array([[[0.0, 34.5]]])
    opp = np.array([[[1.5, 34.5]]])
    c = costs(RADIAL, own, opp, np.zeros(1), np.zeros(1), CostParams(squared=True))
    assert c[1, 0, 0] == pytest.approx(1 - math.exp(-(2 * 4 / 20.5) ** 2))
    assert c[2, 0, 0] == pytest.approx(math.exp(-2 * 2.25 / 4.5))


def test_linear_entries_at_track_edges():
    inside = np.array([[[0.0, 24.0]]])  # 1 m inside the inner edge
    outside = np.array([[[0.0, 41.5]]])  # 1.5 m beyond the outer edge
    opp = np.array([[[3.0, 24.0]]])
    c_in = costs(LINEAR, inside, opp, np.zeros(1), np.zeros(1))
    c_out = costs(LINEAR, outside, opp, np.zeros(1), np.zeros(1))
    assert c_in[1, 0, 0] == pytest.approx(1.0)
    assert c_out[1, 0, 0] == pytest.approx(1.5)
    assert c_in[2, 0, 0] == pytest.approx(4.5 - 3.0)
    assert c_out[2, 0, 0] == 0.0  # 17.76 m apart
    edge = np.array([[[0.0, 25.0], [0.0, 40.0]]])
    assert costs(LINEAR, edge, opp, np.zeros(1), np.zeros(1))[1, 0, 0] == 0.0


def test_proximity_threshold_is_strict():
    own = np.array([[[0.0, 30.0]]])
    at = np.array([[[4.5, 30.0]]])
    assert costs(RADIAL, own, at, np.zeros(1), np.zeros(1))[2, 0, 0] == 0.0
    assert costs(LINEAR, own, at, np.zeros(1), np.zeros(1))[2, 0, 0] == 0.0


coords = st.floats(-50, 50, allow_nan=False)


@given(n=st.integers(1, 9), m=st.integers(1, 9), t=st.integers(1, 60), seed=st.integers(0, 10**6),
       spread=st.floats(0.1, 8))
def test_pruned_distances_are_exact_below_cutoff(n, m, t, seed, spread):
    rng = np.random.default_rng(seed)
    own = rng.normal(size=(1, 1, 2)) * 3 + rng.normal(size=(n, t, 2)).cumsum(axis=1) * 0.2
    opp = own[:1, :1] + rng.normal(size=(m, 1, 2)) * spread + \
        rng.normal(size=(m, t, 2)).cumsum(axis=1) * 0.2
    ref = brute_force_min_pair_distances(own, opp)
    for cutoff in (4.5, np.inf):
        got = min_pair_distances(own, opp, cutoff)
        near = ref < cutoff
        np.testing.assert_allclose(got[near], ref[near], rtol=0, atol=1e-12)
        assert (got[~near] >= cutoff).all()


@given(n=st.integers(1, 9), m=st.integers(1, 9), seed=st.integers(0, 10**6))
def test_both_players_costs_are_consistent(n, m, seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-40, 40, size=(1, 1, 2)) + rng.normal(size=(n, 20, 2)).cumsum(axis=1) * 0.3
    b = a[:1, :1] + rng.normal(size=(m, 1, 2)) * 3 + rng.normal(size=(m, 20, 2)).cumsum(axis=1)
    pa, pb = rng.uniform(0, 7, n), rng.uniform(0, 7, m)
    for s in (RADIAL, LINEAR):
        ca, cb = s.evaluate_both(a, b, pa, pb)
        assert ca.shape == (3, n, m) and cb.shape == (3, m, n)
        np.testing.assert_allclose(ca[0], -cb[0].T)  # progress is antisymmetric
        np.testing.assert_allclose(ca[2], cb[2].T)  # proximity is symmetric
        assert np.all(ca[1] == ca[1][:, :1])  # bounds do not depend on the opponent
        # the pruned distances give the tensor that every pair measured gives
        exact = brute_force_min_pair_distances(a, b)
        np.testing.assert_array_equal(ca, s.function(a, b, pa, pb, P, exact))
        np.testing.assert_array_equal(cb, s.function(b, a, pb, pa, P, exact.T.copy()))
        assert (ca[2] >= 0).all() and (ca[1] >= 0).all()


@given(c=arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 9), st.integers(1, 9)),
                elements=st.floats(-5, 5)),
       data=st.data())
def test_scalar_planner_any_g(c, data):
    g = c.shape[0]
    w = data.draw(st.lists(st.floats(0, 3), min_size=g, max_size=g))
    d = ScalarPlanner(w).decide(c)
    manual = sum(wi * ci for wi, ci in zip(w, c))
    np.testing.assert_allclose(d.composite, manual, atol=1e-12)
    assert d.action == security_policy(d.composite)
    assert d.composite.max(axis=1)[d.action] == d.composite.max(axis=1).min()


def test_security_policy_ties_go_to_lowest_index():
    assert security_policy(np.array([[1.0, 2.0], [0.0, 2.0], [2.0, 2.0]])) == 0
    assert security_policy(np.array([[3.0], [1.0], [1.0]])) == 1


def test_weights_validated():
    for bad in ([], [1, -1, 0], [1, float("nan"), 1], ["x"]):
        with pytest.raises(InvalidGameError):
            ScalarPlanner(bad)
    with pytest.raises(InvalidGameError, match="2 weights given for 3 objectives"):
        weighted_sum(np.zeros((3, 2, 2)), [1, 1])


def test_user_structure_with_four_objectives():
    def four(own, opp, po, pp, params, dist):
        base = RADIAL.function(own, opp, po, pp, params, dist)
        return np.concatenate([base, np.ones((1,) + base.shape[1:])])

    s = CostStructure("radial_plus_one", ("Prog", "Bound", "Prox", "Const"), four)
    register_cost_structure(s)
    own = line([0, 32.5], [-1, 0]).reshape(1, 50, 2)
    c = costs(get_cost_structure("radial_plus_one"), own, own + 10, np.zeros(1), np.zeros(1))
    assert c.shape == (4, 1, 1) and c[3, 0, 0] == 1.0


def test_bad_arrays_rejected():
    with pytest.raises(InvalidGameError):
        costs(RADIAL, np.zeros((2, 3)), np.zeros((1, 3, 2)), np.zeros(2), np.zeros(1))
    with pytest.raises(InvalidGameError):
        costs(RADIAL, np.full((1, 3, 2), np.nan), np.zeros((1, 3, 2)), np.zeros(1), np.zeros(1))
    with pytest.raises(InvalidGameError):
        costs(RADIAL, np.zeros((1, 3, 2)), np.zeros((1, 3, 2)), np.zeros(2), np.zeros(1))
