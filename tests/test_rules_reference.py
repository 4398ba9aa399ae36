"""The `authors` rule set against 32 races recorded from the authors' code.

Acceptance data: tests/data/authors_races.json (docs/authors.md §6.1: both planners x 4
spawns x 4 weight vectors, round by round). States must agree to 1e-9 in every
component, actions up to the twins that drive the same motion at the speed limit,
adjusted flags, per-round counters and final classes exactly; the recorded matrices to
their rounding, and the adjustment E to the authors' solver tolerance.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import sim
from planners import AuthorsVectorPlanner, weighted_sum

REF = Path(__file__).parent / "data" / "authors_races.json"

#: Hold and accelerate at the speed limit drive the same motion.
TWINS = {3: 6, 6: 3, 4: 7, 7: 4, 5: 8, 8: 5}


def _cases() -> list[dict]:
    return json.loads(REF.read_text())["cases"]


def _id(case: dict) -> str:
    return f"{case['planner']}-{case['spawn']}-{'_'.join(str(w) for w in case['weights'])}"


CASES = _cases()


def _same_action(recorded: int, ours: int) -> bool:
    return recorded == ours or TWINS.get(recorded) == ours


@pytest.fixture(scope="module")
def races() -> dict[str, sim.RaceResult]:
    return {_id(c): sim.run_race(c["spawn"], c["planner"], c["weights"], rules="authors",
                                 features=True) for c in CASES}


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_authors_rules_reproduce_recorded_race(case: dict, races: dict) -> None:
    race = races[_id(case)]
    assert race.case.rules == "authors"
    assert len(race.rounds) == len(case["rounds"]) == 30
    for ref, ours in zip(case["rounds"], race.rounds):
        where = f"round {ref['round']}"
        np.testing.assert_allclose(ours.attacker_state, ref["attacker_state"], rtol=0,
                                   atol=1e-9, err_msg=where)
        assert _same_action(ref["attacker_action"], ours.attacker_action), where
        assert _same_action(ref["defender_action"], ours.defender_action), where
        assert ours.adjusted == ref["adjusted"], where
        assert ours.counters == (ref["pass_cnt"], ref["out_bounds_cnt"],
                                 ref["collision_cnt"]), where
    assert race.outcome.adjustments == case["final"]["adjust_cnt"]
    assert race.classifications == case["classes_as_authors_test"]


def _round_matrices(race: sim.RaceResult, round_number: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    assert race.features is not None
    a, b, c = race.features.attacker_costs[round_number - 1]
    d2 = weighted_sum(race.features.defender_costs[round_number - 1], (1.0, 1.0, 1.0),
                      left_to_right=True)
    return a, b, c, d2


VECTOR_MATRICES = [(c, which) for c in CASES if c["planner"] == "vector"
                   for which in ("first_round", "first_adjusted_round")
                   if c["matrices"].get(which)]


@pytest.mark.parametrize("case,which", VECTOR_MATRICES,
                         ids=[f"{_id(c)}-{w}" for c, w in VECTOR_MATRICES])
def test_authors_matrices_and_adjustment(case: dict, which: str, races: dict) -> None:
    rec = case["matrices"][which]
    race = races[_id(case)]
    a, b, c, d2 = _round_matrices(race, rec["round"])
    np.testing.assert_array_equal(np.round(a, 5), np.round(np.array(rec["A1"]), 5))
    np.testing.assert_array_equal(np.round(c, 5), np.round(np.array(rec["C1"]), 5))
    np.testing.assert_allclose(b, rec["B1"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(d2, rec["D2"], rtol=0, atol=1e-12)
    if rec["E"] is None:
        return
    planner = AuthorsVectorPlanner(case["weights"])
    decision = planner.decide(np.stack([a, b, c]), d2.T)
    assert decision.adjusted
    ours = decision.composite - a
    theirs = np.array(rec["E"])
    recorded_row = case["rounds"][rec["round"] - 1]["attacker_action"]
    if _same_action(recorded_row, decision.action):  # the same row accepted (up to twins)
        if recorded_row != decision.action:
            # twin rows are identical in A and D2: their adjustments have equal norms and
            # E for one target is E for the other with the two rows swapped (SCS's norms
            # differ in the last digits, so the authors may have accepted the other twin)
            ours[[recorded_row, decision.action]] = ours[[decision.action, recorded_row]]
        norm_ours, norm_theirs = np.linalg.norm(ours), np.linalg.norm(theirs)
        assert abs(norm_ours - norm_theirs) <= 1e-6
        tolerance = np.maximum(1e-6, 1e-3 * np.abs(theirs))
        assert (np.abs(ours - theirs) <= tolerance).all()


def test_rule_sets_differ_on_recorded_races(races: dict) -> None:
    """`corrected` is a different model: on these races it adjusts far more often."""
    case = next(c for c in CASES if c["planner"] == "vector" and c["spawn"] == "inside_edge")
    corrected = sim.run_race(case["spawn"], "vector", case["weights"], rules="corrected")
    assert corrected.case.rules == "corrected"
    assert corrected.outcome.adjustments > races[_id(case)].outcome.adjustments
    assert corrected.fingerprint != races[_id(case)].fingerprint
