"""Race outcomes, spawns, determinism, early stop, features, and the record's JSON."""

import json
import math

import numpy as np
import pytest

from racebound import sim
from racebound.planners import Decision
from racebound.sim import DEFAULT_CONFIG, ConfigError, RaceResult, Scenario, run_race


class Fixed:
    """A planner that always plays one action (to drive a car deliberately)."""

    name = "fixed"

    def __init__(self, action: int, g: int = 3) -> None:
        self.action, self.weights = action, (1.0,) * g

    def decide(self, costs, opponent_composite=None):
        return Decision(self.action, costs.sum(axis=0))


@pytest.mark.parametrize("name,xy,radius,angle", [
    ("close_tail", (11.7, 30.3), 32.48, 68.9), ("far_tail", (21.9, 24.0), 32.49, 47.6),
    ("outside_edge", (17.1, 31.9), 36.19, 61.8), ("inside_edge", (13.6, 25.4), 28.81, 61.8)])
def test_spawns_match_model_table(name, xy, radius, angle):
    attacker, defender = sim.SCENARIOS[name].initial_states(DEFAULT_CONFIG)
    assert tuple(attacker[:2]) == xy
    assert math.hypot(*attacker[:2]) == pytest.approx(radius, abs=0.01)
    assert math.degrees(math.atan2(attacker[1], attacker[0])) == pytest.approx(angle, abs=0.1)
    assert attacker[3] == pytest.approx(math.atan2(xy[1], xy[0]) + math.pi / 2)
    assert tuple(defender) == (0.0, 32.5, 0.5, math.pi, 0.0)
    assert attacker[2] == 0.5 and attacker[4] == 0.0


def test_offsets_constructor_reproduces_table():
    s = Scenario.from_offsets("x", arc_behind=16.0, lateral=3.69)
    assert s.attacker_xy == pytest.approx((17.1, 31.9), abs=0.06)


def test_head_on_placement_collides():
    head_on = Scenario("head_on", (32.5 * math.cos(math.radians(80)),
                                   32.5 * math.sin(math.radians(80))),
                       defender_heading=0.0)  # defender faces the attacker
    r = run_race(head_on, Fixed(7), stop_when_decided=["collision"])
    assert r.outcome.collision and not r.classifications["collision"]
    assert r.stopped_early and "collision" in r.decided
    assert r.outcome.min_distance < DEFAULT_CONFIG.vehicle.length


def test_driving_straight_leaves_the_track():
    r = run_race("close_tail", Fixed(7))
    assert r.outcome.out_of_bounds and not r.classifications["bounds"]


def test_attacker_just_behind_slow_defender_passes():
    cfg = DEFAULT_CONFIG.with_(defender_v_max=0.5)
    near = Scenario.from_offsets("near", arc_behind=3.0, lateral=-3.0)
    r = run_race(near, "scalar", (1, 0.25, 0.25), config=cfg)
    assert r.outcome.passed and not r.outcome.collision and r.outcome.lead_fraction > 0.5
    assert r.rounds[0].attacker_ahead is False


def test_same_inputs_give_identical_json():
    a = run_race("inside_edge", "scalar", (1, 0.25, 0.25), features=True)
    b = run_race("inside_edge", "scalar", (1, 0.25, 0.25), features=True)
    assert a.to_json() == b.to_json() and a == b
    back = RaceResult.from_dict(json.loads(a.to_json()))
    assert back == a


def test_early_stop_only_when_decided():
    full = run_race("close_tail", "scalar", (1, 0.25, 0.25))
    assert full.outcome.passed and not full.stopped_early and len(full.rounds) == 30
    early = run_race("close_tail", "scalar", (1, 0.25, 0.25), stop_when_decided=["pass"])
    assert early.stopped_early and early.decided == ("pass",) and len(early.rounds) < 30
    assert early.rounds == full.rounds[: len(early.rounds)]
    # bounds are only final at the end when the car stays on the track
    stay = run_race("close_tail", "scalar", (1, 0.25, 0.25), stop_when_decided=["bounds"])
    assert not stay.stopped_early and stay.decided == sim.METRICS


def test_features_have_paper_names_and_values():
    r = run_race("far_tail", "scalar", (0.5, 0.5, 0.5), features=True)
    f = r.features
    names = f.names()
    assert len(names) == 30 * 2 * (3 * 81 + 5) == 14880 == f.flat().size
    assert names[0] == "Prog1_1_1_1" and "Bound2_9_9_30" in names and "State1_v_7" in names
    values = f.as_dict()
    assert values["State1_x_1"] == 21.9 and values["State2_y_1"] == 32.5
    assert values["Prog1_2_3_4"] == f.attacker_costs[3, 0, 1, 2]
    assert values["Prox2_3_2_4"] == f.defender_costs[3, 2, 2, 1]
    assert [(a, d) for a, d in f.actions] == [(x.attacker_action, x.defender_action)
                                              for x in r.rounds]
    # defender's progress is the attacker's, negated and transposed
    np.testing.assert_allclose(f.defender_costs[:, 0], -np.swapaxes(f.attacker_costs[:, 0], 1, 2))


@pytest.mark.parametrize("rules,counted", [("corrected", 30), ("authors", 29)])
def test_realised_costs_and_lead_fraction(rules, counted):
    """Realised costs sum the executed pairs of every round (corrected) or of rounds
    1-29, as the authors' table sums decision points 2-30 (authors)."""
    r = run_race("inside_edge", "scalar", (1, 0.25, 0.25), features=True, rules=rules)
    f = r.features
    idx = np.arange(counted)
    expected = f.attacker_costs[idx, :, f.actions[idx, 0], f.actions[idx, 1]].sum(axis=0)
    np.testing.assert_allclose(r.outcome.realised_costs, expected)
    assert r.outcome.lead_fraction == sum(x.attacker_ahead for x in r.rounds) / 30


def test_linear_structure_races():
    r = run_race("outside_edge", "scalar", (1, 1, 1), "linear")
    assert r.case.cost_structure == "linear" and len(r.rounds) == 30


@pytest.mark.parametrize("kwargs,message", [
    ({"scenario": "nowhere"}, "unknown scenario"),
    ({"planner": "nope"}, "unknown planner"),
    ({"weights": (1, 1)}, "2 weights given for 3 objectives"),
    ({"weights": (1, -1, 1)}, "non-negative"),
    ({"weights": (1, math.inf, 1)}, "finite"),
    ({"cost_structure": "cubic"}, "unknown cost structure"),
    ({"stop_when_decided": ["speed"]}, "unknown metric"),
    ({"planner": "scalar", "solver": "cvxpy"}, "planner 'scalar' has no solver to choose"),
    ({"rules": "mine"}, "unknown rule set 'mine'; known: authors, corrected"),
])
def test_bad_arguments_raise_config_error(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        run_race(**kwargs)


def test_attacker_must_start_behind():
    ahead = Scenario("ahead", (-5.0, 32.1))
    with pytest.raises(ConfigError, match="behind"):
        run_race(ahead)


def test_vector_race_is_deterministic_and_counts_adjustments():
    a = run_race("inside_edge", "vector", (1, 0.25, 0.25), features=True)
    b = run_race("inside_edge", "vector", (1, 0.25, 0.25), features=True)
    assert a.to_json() == b.to_json() and a.case.planner == "vector" and a.case.solver == "fast"
    assert a.outcome.adjustments == sum(r.adjusted for r in a.rounds) > 0


#: Hold and accelerate at the speed limit drive the same motion.
TWINS = {3: 6, 6: 3, 4: 7, 7: 4, 5: 8, 8: 5}


@pytest.mark.parametrize("rules", ["corrected", "authors"])
def test_vector_race_with_the_reference_solver_takes_the_same_actions(rules):
    """Same motion with either solver: the same actions up to the twins (hold and
    accelerate at the speed limit), whose adjustments have equal norms. Under `authors`
    the comparisons are exact; under `corrected` the cvxpy solver's solution for one twin
    can be inaccurate by ~1e-6 (OSQP: "solution may be inaccurate"), and which twin it
    then prefers depends on where numpy put its arrays (measured in round 3 of this race,
    with the same inputs: either twin, from one allocation pattern to the next)."""
    fast = run_race("close_tail", "vector", (1, 0.25, 0.25), stop_when_decided=["pass"],
                    rules=rules)
    ref = run_race("close_tail", "vector", (1, 0.25, 0.25), solver="cvxpy",
                   stop_when_decided=["pass"], rules=rules)
    assert ref.case.solver == "cvxpy"
    assert fast.outcome.adjustments > 0
    for f, r in zip(fast.rounds, ref.rounds, strict=True):
        assert f.adjusted == r.adjusted
        assert r.attacker_action in (f.attacker_action, TWINS.get(f.attacker_action))
        assert f.attacker_state == r.attacker_state
    assert fast.outcome == ref.outcome
