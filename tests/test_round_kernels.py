"""The round kernel and the decision kernels (issue 29) are the numpy code they replace.

tests/test_kernels_reference.py holds each C kernel equal to its reference bit for bit;
here both are held to numpy itself, the arithmetic the races were recorded with:

* rounding: ``np.round(x, d)`` (numpy's scaling algorithm, halves to even), for any
  decimals, including exact halves, signed zeros, infinities and NaN;
* the reductions the adjustment solver replicates (numpy's pairwise sums and running
  sums down axis 0, NaN-propagating max/min, first-index argmin), sign of zero included;
* the scalar planner's decision (weighted sum in priority order, ``np.argmin`` of the row
  maxima) and the authors' vector planner's (its numpy path, ``decide_in_python``:
  FastAdjuster, authors_candidates, security_policy);
* one round of the race loop (race_round) against the chain of numpy calls and kernels
  it replaces, and whole races with and without it;
* a wrong array given to any of the new kernels is a Python error naming it.

Every test runs on both kernel sets (the C only where it is built).
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racebound import sim
from racebound.planners import (COST_STRUCTURES, AuthorsVectorPlanner, CostParams, ScalarPlanner,
                      kernels, min_pair_distances, round_objectives, security_policy,
                      weighted_sum)
from racebound.planners import _reference as planners_reference
from racebound.planners.geometry import CHUNK
from racebound.sim import DEFAULT_CONFIG
from racebound.sim.dynamics import action_table, rollout
from racebound.sim.kernels import PLANNERS_KERNELS, SIM_KERNELS
from racebound.sim.track import angle_span_progress, point_angle, total_angles

LAP_FROM, LAP_TO = DEFAULT_CONFIG.lap_from, DEFAULT_CONFIG.lap_to
NOT_BUILT = ("the C kernels are not built here (an install without a C compiler); install "
             "racebound with gcc and Python's headers (python3-dev) to test them")


@pytest.fixture(autouse=True, params=[kernels.C, kernels.REFERENCE])
def kernel_set(request: Any) -> Any:
    """Run the test on one kernel set."""
    if request.param == kernels.C and (PLANNERS_KERNELS.compiled is None
                                       or SIM_KERNELS.compiled is None):
        pytest.skip(NOT_BUILT)
    with kernels.using(request.param):
        yield SimpleNamespace(planners=PLANNERS_KERNELS.impl, sim=SIM_KERNELS.impl)


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def _values(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Doubles of every magnitude, exact halves at 1 to 5 decimals, signed zeros, inf, NaN."""
    x = rng.standard_normal(shape) * 10.0 ** rng.integers(-12, 20, shape)
    flat = x.reshape(-1)
    n = flat.size
    if n:
        pick = rng.random(n)
        decimals = rng.integers(1, 6, n)
        halves = (rng.integers(-10**7, 10**7, n) + 0.5) / 10.0 ** decimals
        flat[pick < 0.3] = halves[pick < 0.3]
        specials = np.array([0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324, 1e308, 2.5,
                             -2.5, 0.5, 56294995342131.5])
        flat[pick > 0.9] = rng.choice(specials, int((pick > 0.9).sum()))
    return x


# ---- rounding -------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), decimals=st.lists(st.integers(-25, 25), min_size=1,
                                                         max_size=3))
def test_objectives_round_as_numpy_rounds(seed: int, decimals: list[int]) -> None:
    rng = np.random.default_rng(seed)
    costs = _values(rng, (3, 7, 5))
    rounding = tuple((int(rng.integers(0, 3)), d) for d in decimals)
    want = costs.copy()
    with np.errstate(all="ignore"):
        for h, d in rounding:
            want[h] = np.round(want[h], d)
    got = round_objectives(costs.copy(), rounding)
    assert _bits(got) == _bits(want)
    # a tensor the kernel cannot take (a view with strides) is rounded by numpy, alike
    view = np.asfortranarray(costs)
    with np.errstate(all="ignore"):
        assert _bits(round_objectives(view, rounding)) == _bits(want)


def test_points_round_as_numpy_rounds_them_to_1_mm(kernel_set: Any) -> None:
    """The authors' 1 mm points (np.round(x, 3)), through the round kernel's rounding."""
    rng = np.random.default_rng(7)
    x = _values(rng, (1, 200, 2)).reshape(2, 10, 20)
    costs = np.ascontiguousarray(x.reshape(2, 20, 10))
    want = costs.copy()
    with np.errstate(all="ignore"):
        want[0] = np.round(want[0], 3)
        want[1] = np.round(want[1], 5)
    kernel_set.planners.round_objectives(costs, np.array([[0, 3], [1, 5]], dtype=np.int64))
    assert _bits(costs) == _bits(want)


# ---- numpy's reductions, replicated ----------------------------------------------------

@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300), m=st.integers(1, 12),
       zeros=st.booleans())
def test_the_replicated_reductions_are_numpys(seed: int, n: int, m: int, zeros: bool) -> None:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, m)) * 10.0 ** rng.integers(-8, 9, (n, m))
    if zeros:  # signed zeros: sums of zeros keep or lose the sign as numpy's do
        a[rng.random((n, m)) < 0.7] = -0.0
    rows = a.tolist()
    ref = planners_reference
    assert _bits(np.array([ref._np_sum(r) for r in rows])) == _bits(a.sum(axis=1))
    assert _bits(np.array(ref._np_sum_axis0(rows))) == _bits(a.sum(axis=0))
    assert _bits(np.array([ref._np_sum(a[:, 0].tolist())])) == _bits(np.array([a[:, 0].sum()]))
    assert _bits(np.array(ref._np_sum_axis0(rows)) / n) == _bits(a.mean(axis=0))
    with_nan = a.copy()
    with_nan[rng.random((n, m)) < 0.05] = math.nan
    assert ref._security_row(with_nan.tolist()) == int(np.argmin(with_nan.max(axis=1)))
    assert ref._security_column(with_nan.tolist()) == int(np.argmin(with_nan.max(axis=0)))
    breaks = rng.integers(-3, 3, n).astype(float)
    breaks[rng.random(n) < 0.1] = math.nan
    order = np.argsort(breaks, kind="stable").tolist()
    keyed = sorted(range(n), key=lambda i: (breaks[i] != breaks[i],
                                            0.0 if breaks[i] != breaks[i] else breaks[i]))
    assert keyed == order


# ---- the decisions --------------------------------------------------------------------

def _game(rng: np.random.Generator, g: int, n: int, m: int, ties: bool) -> np.ndarray:
    if ties:
        return (rng.integers(-3, 4, (g, n, m)) * 0.25).astype(float)
    return rng.uniform(-5, 5, (g, n, m))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), g=st.integers(1, 4), n=st.integers(1, 9),
       m=st.integers(1, 9), ties=st.booleans())
def test_the_scalar_decision_is_the_weighted_sum_and_its_security_policy(
        seed: int, g: int, n: int, m: int, ties: bool) -> None:
    rng = np.random.default_rng(seed)
    costs = _game(rng, g, n, m, ties)
    weights = tuple(rng.choice([0.0, 0.25, 1.0, 0.3, 7.5], g).tolist())
    want = weights[0] * costs[0]
    for h in range(1, g):
        want = want + weights[h] * costs[h]
    decision = ScalarPlanner(weights).decide(costs)
    assert _bits(decision.composite) == _bits(want) == _bits(weighted_sum(costs, weights))
    assert decision.action == int(np.argmin(want.max(axis=1))) == security_policy(want)


def _authors_game(seed: int, n: int, feasible: bool) -> tuple[np.ndarray, np.ndarray]:
    """Costs (3, n, n) of a race's kind (progress: the opponent's minus the own, ties) and
    an opponent composite in the ego's orientation; `feasible`: every target passes
    Theorem 2 (one low column of the defender's own matrix)."""
    rng = np.random.default_rng(seed)
    costs = np.round(rng.uniform(0, 1, (3, n, n)), int(rng.integers(1, 4)))
    costs[0] = np.round(rng.uniform(0, 1, n)[None, :] - rng.uniform(0, 1, n)[:, None], 5)
    own = np.round(rng.uniform(0, 2, (n, n)), 2)
    if feasible:
        own = rng.uniform(1, 2, (n, n))
        own[:, rng.integers(n)] = rng.uniform(0, 0.5, n)
    return costs, np.ascontiguousarray(own.T)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 9), feasible=st.booleans(),
       eps=st.sampled_from([1e-6, 0.05]))
def test_the_authors_vector_decision_is_its_numpy_path(seed: int, n: int, feasible: bool,
                                                       eps: float) -> None:
    costs, opponent = _authors_game(seed, n, feasible)
    planner = AuthorsVectorPlanner((1.0, 0.25, 0.5), eps=eps)
    got = planner.decide(costs, opponent)
    want = planner.decide_in_python(costs, opponent)
    assert (got.action, got.adjusted) == (want.action, want.adjusted)
    assert got.info == want.info
    assert [x.hex() for x in got.info["norms"]] == [x.hex() for x in want.info["norms"]]
    assert np.array_equal(got.composite, want.composite)  # -0.0 == 0.0: see _game.h


def test_the_authors_vector_decision_adjusts_and_falls_back_as_before() -> None:
    """Over many games both outcomes occur, so the test above compares both paths."""
    seen = set()
    for seed in range(60):
        costs, opponent = _authors_game(seed, 9, seed % 2 == 0)
        seen.add(AuthorsVectorPlanner((1.0, 0.25, 0.5)).decide(costs, opponent).adjusted)
    assert seen == {True, False}


def test_validated_costs_keep_their_memory_layout() -> None:
    """numpy sums the corrected vector planner's matrices in an order that follows their
    layout, so check_costs must not copy a Fortran-ordered tensor into C order (its last
    bits would move: measured on 4,275 decisions against main)."""
    from racebound.planners.game import check_costs

    costs = np.asfortranarray(np.random.default_rng(3).uniform(0, 1, (3, 5, 4)))
    checked = check_costs(costs, 3)
    assert checked.flags.f_contiguous and not checked.flags.c_contiguous
    assert np.shares_memory(checked, costs)


@pytest.mark.parametrize("planner", [ScalarPlanner((1.0, 1.0, 1.0)),
                                     AuthorsVectorPlanner((1.0, 1.0, 1.0))])
def test_bad_costs_are_refused_as_before(planner: Any) -> None:
    from racebound.planners import InvalidGameError

    costs = np.zeros((3, 4, 4))
    costs[1, 2, 3] = math.nan
    with pytest.raises(InvalidGameError, match="costs contain non-finite values"):
        planner.decide(costs, np.zeros((4, 4)))
    with pytest.raises(InvalidGameError, match=r"costs must have shape \(g, n, m\)"):
        planner.decide(np.zeros((3, 0, 4)), None)
    with pytest.raises(InvalidGameError, match="3 weights given for 2 objectives"):
        planner.decide(np.zeros((2, 4, 4)), None)
    if isinstance(planner, AuthorsVectorPlanner):
        bad = np.zeros((4, 4))
        bad[0, 0] = math.inf
        with pytest.raises(InvalidGameError, match="opponent composite contains non-finite"):
            planner.decide(np.zeros((3, 4, 4)), bad)
        with pytest.raises(InvalidGameError, match="opponent composite must have shape"):
            planner.decide(np.zeros((3, 4, 4)), np.zeros((4, 3)))
        with pytest.raises(InvalidGameError, match="costs contain non-finite"):  # first
            planner.decide(costs, np.zeros((4, 3)))


# ---- one round, and whole races --------------------------------------------------------

def _numpy_round(state_a: np.ndarray, state_d: np.ndarray, angle_a: float, laps_a: int,
                 angle_d: float, laps_d: int, rules: sim.RuleSet, structure: str
                 ) -> tuple[float, float, list[np.ndarray]]:
    """The round as main's race loop computed it: one numpy call or kernel at a time."""
    cfg, numerics = DEFAULT_CONFIG, rules.costs
    accel, steer = action_table(cfg)
    if rules.accounting == "decision_points":
        angle_a, angle_d = point_angle(*state_a[:2].tolist()), point_angle(*state_d[:2].tolist())
    roll_a = rollout(state_a, accel, steer, cfg.attacker_v_max, 50, cfg.dt, cfg.vehicle)
    roll_d = rollout(state_d, accel, steer, cfg.defender_v_max, 50, cfg.dt, cfg.vehicle)
    params = cfg.costs
    dist = None
    pts_a, pts_d = roll_a.points, roll_d.points
    if numerics.point_decimals is not None:
        pts_a = np.round(pts_a, numerics.point_decimals)
        pts_d = np.round(pts_d, numerics.point_decimals)
        dist = min_pair_distances(pts_a, pts_d, params.proximity_range)
    if numerics.progress == "angle_span":
        end_a = angle_span_progress(pts_a, angle_a, laps_a)
        end_d = angle_span_progress(pts_d, angle_d, laps_d)
    else:
        end_a = total_angles(pts_a, angle_a, laps_a, LAP_FROM, LAP_TO, False)[0][:, 0]
        end_d = total_angles(pts_d, angle_d, laps_d, LAP_FROM, LAP_TO, False)[0][:, 0]
    cs = COST_STRUCTURES[structure]
    costs_a, costs_d = cs.evaluate_both(roll_a.points, roll_d.points, end_a, end_d, params,
                                        dist)
    rounding = tuple((cs.objectives.index(name), d) for name, d in numerics.objective_decimals)
    for h, d in rounding:
        costs_a[h] = np.round(costs_a[h], d)
        costs_d[h] = np.round(costs_d[h], d)
    return angle_a, angle_d, [np.stack([roll_a.points, roll_d.points]),
                              np.stack([roll_a.headings, roll_d.headings]),
                              np.stack([roll_a.final, roll_d.final]),
                              np.stack([costs_a, costs_d])]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rules=st.sampled_from(list(sim.RULE_SETS)),
       structure=st.sampled_from(["radial", "linear"]), side_by_side=st.booleans(),
       laps=st.integers(0, 2))
def test_the_round_kernel_is_the_chain_of_calls_it_replaces(
        seed: int, rules: str, structure: str, side_by_side: bool, laps: int) -> None:
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(2):
        angle, r = rng.uniform(0, 2 * math.pi), rng.uniform(24, 41)
        states.append(np.array([r * math.cos(angle), r * math.sin(angle), rng.uniform(0, 2.2),
                                angle + math.pi / 2 + rng.uniform(-0.05, 0.05), 0.0]))
    if side_by_side:
        states[1][:2] = states[0][:2] + rng.uniform(-3, 3, 2)
    angle_a, angle_d = rng.uniform(0, 2 * math.pi, 2).tolist()
    rs = sim.rule_set(rules)
    want = _numpy_round(states[0], states[1], angle_a, laps, angle_d, laps + 1, rs, structure)
    cfg, params = DEFAULT_CONFIG, DEFAULT_CONFIG.costs
    accel, steer = action_table(cfg)
    cs = COST_STRUCTURES[structure]
    pairs = np.array([(cs.objectives.index(name), d) for name, d in rs.costs.objective_decimals],
                     dtype=np.int64).reshape(-1, 2)
    out = [np.empty((2, 9, 50, 2)), np.empty((2, 9, 50)), np.empty((2, 9, 5)),
           np.empty((2, 3, 9, 9))]
    got = SIM_KERNELS.impl.race_round(  # the kernel set of the autouse fixture
        states[0], states[1], accel, steer, cfg.attacker_v_max, cfg.defender_v_max, cfg.dt,
        cfg.vehicle.l_r, cfg.vehicle.l_f, angle_a, laps, angle_d, laps + 1,
        rs.accounting == "decision_points", LAP_FROM, LAP_TO, rs.costs.point_decimals or 0,
        rs.costs.point_decimals is not None, rs.costs.progress == "angle_span", structure,
        *cs.kernel_constants(params), params.proximity_range, CHUNK, pairs, *out)
    assert got == (want[0], want[1], None)
    assert [_bits(a) for a in out] == [_bits(a) for a in want[2]]


RACES = [("inside_edge", "vector", (1.0, 0.25, 0.25), "radial", "authors"),
         ("close_tail", "scalar", (0.5, 1.0, 0.75), "linear", "authors"),
         ("outside_edge", "vector", (0.05, 0.6, 0.3), "radial", "corrected"),
         ("far_tail", "scalar", (1.0, 0.0, 1.0), "linear", "corrected")]


@pytest.mark.parametrize("scenario, planner, weights, structure, rules", RACES)
def test_a_race_with_the_round_kernel_is_the_race_without_it(
        scenario: str, planner: str, weights: tuple[float, ...], structure: str, rules: str
        ) -> None:
    """A structure without a compiled form (kernel None) runs the numpy chain of main's
    race loop; the same structure with it runs race_round and the decision kernels."""
    fused = COST_STRUCTURES[structure]
    python_only = dataclasses.replace(fused, kernel=None)
    a = sim.run_race(scenario, planner, weights, fused, rules=rules, features=True)
    b = sim.run_race(scenario, planner, weights, python_only, rules=rules, features=True)
    assert a.to_json() == b.to_json()


def test_a_structure_without_a_compiled_form_says_so() -> None:
    from racebound.planners import InvalidGameError

    bare = dataclasses.replace(COST_STRUCTURES["radial"], name="mine", kernel=None)
    with pytest.raises(InvalidGameError, match="cost structure 'mine' has no compiled form"):
        bare.kernel_constants(CostParams())


# ---- bad input to the new kernels --------------------------------------------------------

def _round_args(**change: Any) -> tuple[Any, ...]:
    k, t = 3, 4
    args: dict[str, Any] = {
        "state_a": np.array([0.0, 30.0, 1.0, 3.2, 0.0]), "state_d": np.array([1.0, 32.5, 1.0,
                                                                            3.2, 0.0]),
        "accel": np.zeros(k), "delta": np.zeros(k), "v_max_a": 2.0, "v_max_d": 1.5,
        "dt": 0.05, "l_r": 0.1, "l_f": 0.1, "angle_a": 1.5, "laps_a": 0, "angle_d": 1.55,
        "laps_d": 0, "angles_from_states": True, "lap_from": LAP_FROM, "lap_to": LAP_TO,
        "point_decimals": 3, "round_points": True, "angle_span": True, "structure": "radial",
        "c1": 32.5, "c2": 20.5, "c3": 4.5, "c4": 0.0, "squared": False, "cutoff": 4.5,
        "chunk": 10, "rounding": np.array([[0, 5]], dtype=np.int64),
        "points": np.empty((2, k, t, 2)), "headings": np.empty((2, k, t)),
        "final": np.empty((2, k, 5)), "costs": np.empty((2, 3, k, k))}
    args.update(change)
    return tuple(args.values())


@pytest.mark.parametrize("change, error, message", [
    ({"state_a": np.zeros(5, dtype=np.int64)}, TypeError, "state_a: expected a 1-d float64"),
    ({"state_d": np.zeros(4)}, ValueError, "state_d: axis 0 has length 4, expected 5"),
    ({"accel": np.zeros((3, 1))}, TypeError, "accel: expected a 1-d float64 array, got 2-d"),
    ({"delta": np.zeros(2)}, ValueError, "delta: axis 0 has length 2, expected 3"),
    ({"rounding": np.zeros((1, 2))}, TypeError, "rounding: expected a 2-d int64 array"),
    ({"rounding": np.zeros((1, 3), dtype=np.int64)}, ValueError,
     "rounding: axis 1 has length 3, expected 2"),
    ({"rounding": np.array([[3, 5]], dtype=np.int64)}, ValueError,
     "rounding: objective index 3 out of range for 3 objectives"),
    ({"points": np.empty((2, 2, 4, 2))}, ValueError, "points: axis 1 has length 2, expected 3"),
    ({"headings": np.empty((2, 3, 5))}, ValueError, "headings: axis 2 has length 5, expected 4"),
    ({"final": np.empty((2, 3, 5), dtype=np.float32)}, TypeError, "final: expected a 3-d float64"),
    ({"costs": np.empty((2, 3, 3, 2))}, ValueError, "costs: axis 3 has length 2, expected 3"),
    ({"costs": [[0.0]]}, TypeError, "costs: expected a C-contiguous, writable float64"),
    ({"points": np.empty((2, 3, 0, 2)), "headings": np.empty((2, 3, 0))}, ValueError,
     "points: a round needs at least one step"),
    ({"accel": np.zeros(0), "delta": np.zeros(0), "points": np.empty((2, 0, 4, 2)),
      "headings": np.empty((2, 0, 4)), "final": np.empty((2, 0, 5)),
      "costs": np.empty((2, 3, 0, 0))}, ValueError, "accel: a round needs at least one"),
    ({"structure": "cubic"}, ValueError, "structure: no cost kernel cubic"),
    ({"chunk": 0}, ValueError, "chunk: 0 is not positive"),
    ({"point_decimals": 2**40}, OverflowError, "point_decimals: 1099511627776 is out of range"),
])
def test_a_wrong_argument_to_the_round_kernel_is_a_clear_error_naming_it(
        change: dict[str, Any], error: type, message: str, kernel_set: Any) -> None:
    with pytest.raises(error, match=message.replace("(", r"\(")):
        kernel_set.sim.race_round(*_round_args(**change))


def test_the_round_kernel_reports_a_car_whose_candidates_leave_the_numbers(
        kernel_set: Any) -> None:
    args = _round_args(v_max_d=math.inf, state_d=np.array([1.0, 32.5, math.inf, 3.2, 0.0]))
    assert kernel_set.sim.race_round(*args)[2] == "b"
    from racebound.planners import InvalidGameError

    wild = DEFAULT_CONFIG.with_(defender_v_max=math.inf, initial_speed=1e308,
                                attacker_v_max=math.inf)
    for structure in (COST_STRUCTURES["radial"],
                      dataclasses.replace(COST_STRUCTURES["radial"], kernel=None)):
        with pytest.raises(InvalidGameError, match="^a contains non-finite values$"), \
                np.errstate(all="ignore"):  # numpy's rounding of inf by inf, on the way
            sim.run_race(cost_structure=structure, config=wild)


@pytest.mark.parametrize("call, error, message", [
    (lambda k: k.round_objectives(np.zeros((3, 2, 2), dtype=np.float32),
                                  np.zeros((0, 2), dtype=np.int64)),
     TypeError, "costs: expected a 3-d float64 array, got 3-d of format 'f'"),
    (lambda k: k.round_objectives(np.zeros((3, 2, 2)), np.zeros((1, 2))),
     TypeError, "rounding: expected a 2-d int64 array"),
    (lambda k: k.round_objectives(np.zeros((3, 2, 2)), np.array([[-1, 2]], dtype=np.int64)),
     ValueError, "rounding: objective index -1 out of range for 3 objectives"),
    (lambda k: k.round_objectives(np.zeros((3, 2, 2)), np.array([[0, 2**33]], dtype=np.int64)),
     OverflowError, "rounding: 8589934592 decimals is out of range"),
    (lambda k: k.weighted_sum(np.zeros((3, 2, 2)), np.zeros(2), np.empty((2, 2))),
     ValueError, "weights: axis 0 has length 2, expected 3"),
    (lambda k: k.weighted_sum(np.zeros((3, 2, 2)), np.zeros(3), np.empty((2, 3))),
     ValueError, "out: axis 1 has length 3, expected 2"),
    (lambda k: k.scalar_decide(np.zeros((3, 2)), np.zeros(3), np.empty((2, 2))),
     TypeError, "costs: expected a 3-d float64 array, got 2-d"),
    (lambda k: k.scalar_decide(np.zeros((3, 0, 2)), np.zeros(3), np.empty((0, 2))),
     ValueError, "costs: an empty tensor has no composite"),
    (lambda k: k.authors_vector_decide(np.zeros((3, 2, 2)), np.zeros((2, 3)), np.zeros(3),
                                       1e-6, np.empty((2, 2))),
     ValueError, "d2: axis 1 has length 3, expected 2"),
    (lambda k: k.authors_vector_decide(np.zeros((3, 2, 3)), np.zeros((2, 3)), np.zeros(3),
                                       1e-6, np.empty((2, 3))),
     ValueError, "costs: the authors' method needs n == m, got 2 x 3"),
    (lambda k: k.authors_vector_decide(np.zeros((3, 2, 2)), np.zeros((2, 2)), np.zeros(3),
                                       1e-6, np.empty((2, 2), dtype=np.int64)),
     TypeError, "out: expected a 2-d float64 array"),
])
def test_a_wrong_array_to_a_decision_kernel_is_a_clear_error_naming_it(
        call: Any, error: type, message: str, kernel_set: Any) -> None:
    with pytest.raises(error, match=message.replace("(", r"\(")):
        call(kernel_set.planners)


def test_non_finite_values_are_reported_not_decided(kernel_set: Any) -> None:
    k = kernel_set.planners
    costs = np.zeros((2, 3, 3))
    costs[1, 1, 1] = math.nan
    out = np.full((3, 3), 7.0)
    assert k.weighted_sum(costs, np.ones(2), out) is False and (out == 7.0).all()
    assert k.scalar_decide(costs, np.ones(2), out) == -1 and (out == 7.0).all()
    got = k.authors_vector_decide(costs, np.zeros((3, 3)), np.ones(2), 1e-6, out)
    assert got[:2] == (-1, "costs contain non-finite values") and (out == 7.0).all()
    d2 = np.zeros((3, 3))
    d2[2, 0] = -math.inf
    got = k.authors_vector_decide(np.zeros((2, 3, 3)), d2, np.ones(2), 1e-6, out)
    assert got[:2] == (-1, "opponent composite contains non-finite values")


# ---- the kernels' sources ------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
#: the C library's functions whose last bits differ by CPU (glibc's FMA variants) or by C
#: library; only planners/fixedmath.h may call them (sin and cos past its reduction limit)
LIBM_CALL = re.compile(r"(?<![\w.])(sin|cos|tan|asin|acos|atan|atan2|exp|expm1|exp2|log|log2|"
                       r"log10|log1p|pow|hypot|sinh|cosh|tanh|cbrt|erf|erfc|lgamma|tgamma)"
                       r"\s*\(")


@pytest.mark.parametrize("source", sorted(
    p.relative_to(ROOT).as_posix() for pattern in ("planners/*.[ch]", "sim/*.[ch]")
    for p in ROOT.glob(pattern) if p.name != "fixedmath.h"))
def test_no_kernel_calls_a_c_library_transcendental(source: str) -> None:
    """Kernels call fm_exp, fm_sin, ... (planners/fixedmath.h), never libm's, whose results
    are not the same double on every CPU (issue 23)."""
    code = re.sub(r"/\*.*?\*/|//[^\n]*", "", (ROOT / source).read_text(), flags=re.S)
    assert LIBM_CALL.findall(code) == []
