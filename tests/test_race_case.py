"""The race case (sim.case.RaceCase): its defaults, validation and canonical form, its
key against the keys older code wrote into stores, its wire form, and the one reader of
old rows.

``tests/data/case_keys_v0`` was written by the code before the case type existed
(commit 26ee88d): ``samples.sqlite`` by a server answering ``fixture.json``'s requests,
``grid/`` by ``run_grid`` on its ``grid_spec``."""

from __future__ import annotations

import inspect
import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from hypothesis import given
from hypothesis import strategies as st

import sim
from sim.case import (DEFAULT_CASE, DEFAULT_EXPLORATION_CASE, LEGACY_RULES, RaceCase,
                      recorded_rules)
from sim.errors import ConfigError

FIXTURE = Path(__file__).parent / "data" / "case_keys_v0"


def stored_rows() -> list[dict]:
    with sqlite3.connect(FIXTURE / "samples.sqlite") as conn:
        conn.row_factory = sqlite3.Row
        return [dict(r) for r in conn.execute("SELECT * FROM samples ORDER BY created_at")]


# --- defaults, written once ---------------------------------------------------------

def test_the_default_race_is_run_races_default_and_explorations_differ_in_the_planner():
    params = inspect.signature(sim.run_race).parameters
    assert (params["scenario"].default, params["planner"].default, params["weights"].default,
            params["cost_structure"].default, params["solver"].default,
            params["rules"].default, tuple(params["stop_when_decided"].default),
            params["features"].default) == (
        DEFAULT_CASE.scenario, DEFAULT_CASE.planner, DEFAULT_CASE.weights,
        DEFAULT_CASE.cost_structure, DEFAULT_CASE.solver, DEFAULT_CASE.rules,
        DEFAULT_CASE.metrics, DEFAULT_CASE.features)
    assert DEFAULT_CASE.rules == sim.DEFAULT_RULES and DEFAULT_CASE.planner == "scalar"
    assert DEFAULT_EXPLORATION_CASE == DEFAULT_CASE.with_(planner="vector", metrics=("pass",))
    assert sim.run_race().case == sim.run_case(DEFAULT_CASE).case


def test_race_and_explore_say_why_their_default_planners_differ():
    for command, planner in (("race", "scalar"), ("explore", "vector")):
        out = subprocess.run([sys.executable, "-m", "analysis", command, "--help"],
                             capture_output=True, text=True, check=True).stdout
        text = " ".join(out.split())
        assert f"default {planner}" in text
        assert "the method the paper explores" in text, command


# --- validation and canonical form --------------------------------------------------

def test_equal_races_are_equal_cases_with_one_key():
    a = RaceCase("close_tail", "vector", (1, -0.0, 0.5), metrics=("pass", "bounds", "pass"))
    b = RaceCase("close_tail", "vector", [1.0, 0.0, 0.5], metrics=["bounds", "pass"])
    assert a == b and a.key("f") == b.key("f")
    assert a.weights == (1.0, 0.0, 0.5) and all(type(w) is float for w in a.weights)
    assert a.metrics == ("pass", "bounds")
    assert hash(a) == hash(b)


@pytest.mark.parametrize("changes, message", [
    ({"weights": ()}, "at least one weight"),
    ({"weights": (1.0, float("nan"), 0.0)}, "weights[1]"),
    ({"weights": (1.0, -0.5, 0.0)}, "finite and >= 0"),
    ({"weights": (1.0, True, 0.0)}, "not a number"),
    ({"weights": "1,2,3"}, "must be numbers"),
    ({"scenario": ""}, "scenario must be a non-empty name"),
    ({"solver": ""}, "solver must be a name or None"),
    ({"metrics": ("speed",)}, "unknown metric 'speed'"),
    ({"metrics": "pass"}, "metrics must be a list"),
    ({"features": 1}, "features must be true or false"),
])
def test_a_bad_case_is_refused_with_a_message_naming_the_field(changes, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        DEFAULT_CASE.with_(**changes)


@given(st.lists(st.floats(min_value=0, max_value=100), min_size=1, max_size=6),
       st.lists(st.sampled_from(sim.METRICS), max_size=5), st.booleans())
def test_the_wire_form_round_trips_and_keys_tell_inputs_apart(weights, metrics, features):
    case = RaceCase("far_tail", "vector", weights, solver="fast", rules="corrected",
                    metrics=metrics, features=features)
    assert RaceCase.from_wire(json.loads(json.dumps(case.to_wire()))) == case
    key = case.key("fp")
    assert len(key) == 64
    assert case.with_(features=not features).key("fp") != key
    assert case.with_(rules="authors").key("fp") != key
    assert case.key("other model") != key
    assert case.with_(weights=(*case.weights[:-1], case.weights[-1] + 1.0)).key("fp") != key


def test_resolving_the_solver_names_the_planners_default():
    solvers = {"vector": ("fast", "cvxpy"), "scalar": ()}
    assert RaceCase(planner="vector").resolved(solvers).solver == "fast"
    assert RaceCase(planner="vector", solver="cvxpy").resolved(solvers).solver == "cvxpy"
    assert RaceCase(planner="scalar").resolved(solvers).solver is None


# --- keys older code wrote ------------------------------------------------------------

def test_every_key_a_store_holds_is_the_key_of_its_case():
    """The sample store's cache keys, as the server before the case type wrote them,
    are the keys of the cases read back from the same rows: old stores keep answering
    from their rows (end to end: test_server_store.py)."""
    rows = stored_rows()
    assert len(rows) == 5 and {r["request_id"] for r in rows} >= {"scalar-default",
                                                                  "corrected-features"}
    for row in rows:
        case = RaceCase.from_row(row)
        assert case.key(row["fingerprint"]) == row["cache_key"], row["request_id"]
    by_id = {r["request_id"]: r for r in rows}
    requests = {r["id"]: r for r in json.loads((FIXTURE / "fixture.json").read_text())[
        "requests"]}
    for rid in ("vector-default-solver", "vector-fast"):  # one race: one key
        wire = RaceCase.from_wire(requests[rid]).resolved({"vector": ("fast", "cvxpy")})
        assert wire.key(by_id[rid]["fingerprint"]) == by_id["vector-default-solver"][
            "cache_key"]
    assert RaceCase.from_row(by_id["corrected-features"]).features
    assert RaceCase.from_row(by_id["corrected-features"]).rules == "corrected"


def test_the_grid_rows_older_code_wrote_read_as_their_cases():
    races = pq.read_table(FIXTURE / "grid" / "races").to_pylist()
    assert len(races) == 8
    cases = [RaceCase.from_row(r) for r in races]
    assert {c.solver for c in cases if c.planner == "scalar"} == {None}  # stored as ""
    assert {c.solver for c in cases if c.planner == "vector"} == {"fast"}
    assert all(len(c.weights) == 3 and c.metrics == () for c in cases)
    assert len(set(cases)) == 8


# --- the one reader of old rows ---------------------------------------------------------

def test_a_row_without_a_rule_set_reads_as_corrected():
    row = {"scenario": "close_tail", "planner": "scalar", "solver": None,
           "cost_structure": "radial", "weights": "[1.0, 0.25, 0.25]", "metrics": "[]"}
    assert RaceCase.from_row(row).rules == LEGACY_RULES == "corrected"
    assert RaceCase.from_row({**row, "rules": "authors"}).rules == "authors"
    assert recorded_rules(None) == recorded_rules("") == "corrected"
    assert recorded_rules("authors") == "authors"


def test_a_race_record_from_before_rule_sets_and_metrics_reads_back():
    race = sim.run_race("close_tail", "scalar", (1, 0.25, 0.25), stop_when_decided=["pass"])
    data = json.loads(race.to_json())
    assert sim.RaceResult.from_dict(data) == race
    old = {k: v for k, v in data.items() if k not in ("rules", "metrics")}
    back = sim.RaceResult.from_dict(old)
    assert back.case.rules == "corrected" and back.case.metrics == ()
    assert back.outcome == race.outcome


def _legacy_grid_key(case: RaceCase, fingerprint: str) -> str:
    """How the grid keyed a race before the one key (analysis.campaigns.grid.RaceTask.key, commit
    26ee88d), kept here only to write run directories of that format."""
    import hashlib

    solver = case.solver if case.planner != "scalar" and case.solver != "fast" else None
    payload = json.dumps([case.scenario, case.planner, solver, case.cost_structure,
                          [float(w) for w in case.weights], fingerprint, case.rules],
                         separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def test_a_grid_run_directory_older_code_wrote_resumes_without_running_its_races(tmp_path):
    """The grid's keys became the one key: a run directory keyed the old way is not
    orphaned. Its rows count as done by the cases they record: the fixture's (written by
    the code before, under its model) and, end to end under this model, a run directory
    rewritten to the old keys, which resumes without racing anything."""
    import shutil

    import pyarrow as pa

    from analysis.errors import RunDirError
    from analysis.campaigns.grid import GridSpec, completed_keys, load_races, race_key, run_grid
    from analysis.rundir import RunDir

    meta = json.loads((FIXTURE / "fixture.json").read_text())
    spec = GridSpec.from_dict(meta["grid_spec"])
    fixture = tmp_path / "fixture"
    shutil.copytree(FIXTURE / "grid", fixture)
    old_keys = set(load_races(fixture)["key"])
    assert all(len(k) == 20 for k in old_keys)  # the grid's own hash, before the case type
    assert old_keys == {_legacy_grid_key(t, meta["fingerprints"][t.rules])
                        for t in spec.tasks()}  # the old format, as the test rewrites it
    assert completed_keys(RunDir(fixture)) == {race_key(t, meta["fingerprints"])
                                               for t in spec.tasks()}
    fingerprints = {r: sim.DEFAULT_CONFIG.fingerprint(r) for r in sim.RULE_SETS}
    if fingerprints != meta["fingerprints"]:  # the model changed since: a stale directory
        with pytest.raises(RunDirError, match="another model version"):
            run_grid(fixture, spec, features=False, workers=1, progress=False)

    run_dir = tmp_path / "grid"
    first = run_grid(run_dir, spec, features=False, workers=1, progress=False)
    assert (first.total, first.ran) == (8, 8)
    [part] = RunDir(run_dir).parts("races").values()
    table = pa.parquet.read_table(part)
    rewritten = [_legacy_grid_key(RaceCase.from_row(row), row["fingerprint"])
                 for row in table.to_pylist()]
    pa.parquet.write_table(table.set_column(table.schema.get_field_index("key"), "key",
                                            pa.array(rewritten)), part)
    again = run_grid(run_dir, spec, features=False, workers=1, progress=False)
    assert (again.total, again.skipped, again.ran) == (8, 8, 0)
    assert set(load_races(run_dir)["key"]) == set(rewritten)  # old rows kept as written
