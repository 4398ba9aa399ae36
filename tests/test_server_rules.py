"""The rule set over the wire: the `rules` field round-trips, is validated, is listed by
describe, enters the cache key and the store, and an old store reads as `corrected`."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from racebound import sim
from racebound.server import open_store
from racebound.server.export import samples_frame
from racebound.server.protocol import json_schemas
from server_support import SMALL, ServerThread, ask, go, run_msg, server_fixture

pytestmark = pytest.mark.timeout(120)


server = server_fixture(limits=SMALL, workers=2)


def test_describe_lists_rule_sets_with_descriptions_and_fingerprints(server: ServerThread):
    [reply] = go(ask(server.url, {"type": "describe", "id": "d"}))
    assert list(reply["rules"]) == ["authors", "corrected"]
    assert reply["rules"]["authors"] == sim.RULE_SETS["authors"].description
    assert reply["defaults"]["rules"] == "authors"
    assert reply["fingerprints"] == {r: sim.DEFAULT_CONFIG.fingerprint(r) for r in sim.RULE_SETS}
    assert reply["fingerprint"] == reply["fingerprints"]["authors"]
    assert "unknown_rules" in reply["error_codes"]
    schema = json_schemas()["client"]["run"]["properties"]["rules"]
    assert schema["default"] == "authors"


def test_rules_default_round_trip_and_stay_apart_in_the_cache(server: ServerThread):
    weights = [1.0, 0.2, 0.7]
    # one at a time: a pipelined twin would race before the first is in the log
    default, authors, corrected, corrected_again = (go(ask(server.url, m))[0] for m in (
        run_msg("d", weights), run_msg("a", weights, rules="authors"),
        run_msg("c", weights, rules="corrected"), run_msg("c2", weights, rules="corrected")))
    assert default["rules"] == "authors" and not default["cached"]
    assert authors["rules"] == "authors" and authors["cached_from"] == default["sample_id"]
    # an identical request under other rules is never served from the cache
    assert corrected["rules"] == "corrected" and not corrected["cached"]
    assert corrected["fingerprint"] == sim.DEFAULT_CONFIG.fingerprint("corrected")
    assert corrected["fingerprint"] != default["fingerprint"]
    assert corrected_again["cached_from"] == corrected["sample_id"]
    store = open_store(server.store)
    try:
        assert store.get(default["sample_id"]).case.rules == "authors"  # type: ignore[union-attr]
        assert store.get(corrected["sample_id"]).case.rules == "corrected"  # type: ignore[union-attr]
        frame = samples_frame(store)
        assert set(frame["rules"]) == {"authors", "corrected"}
    finally:
        store.close()


def test_the_server_races_under_the_requested_rules(server: ServerThread):
    """A vector race adjusts in many more rounds under corrected: the worker really
    switched models, not only the label."""
    full = {"scenario": "inside_edge", "planner": "vector", "metrics": []}
    a, c = go(ask(server.url, {**run_msg("va", [1.0, 0.25, 0.25]), **full},
                       {**run_msg("vc", [1.0, 0.25, 0.25]), **full, "rules": "corrected"}))
    ref_a = sim.run_race("inside_edge", "vector", (1.0, 0.25, 0.25), rules="authors")
    ref_c = sim.run_race("inside_edge", "vector", (1.0, 0.25, 0.25), rules="corrected")
    assert a["outcome"]["adjustments"] == ref_a.outcome.adjustments
    assert c["outcome"]["adjustments"] == ref_c.outcome.adjustments
    assert ref_c.outcome.adjustments > ref_a.outcome.adjustments


@pytest.mark.parametrize("value,message", [
    ("mine", "unknown rule set 'mine'; known: authors, corrected"),
    ("", None), (7, None), (None, None), (["authors"], None), ("x" * 200, None),
])
def test_bad_rules_are_clear_errors_and_lose_nothing(server: ServerThread, value, message):
    bad, good = go(ask(server.url, run_msg("bad", rules=value), run_msg("good")))
    assert bad["type"] == "error" and bad["id"] == "bad"
    if message is None:
        assert bad["code"] == "invalid_message" and "rules" in bad["message"]
    else:
        assert bad["code"] == "unknown_rules" and message in bad["message"]
    assert good["type"] == "result" and good["id"] == "good"


def test_a_store_from_before_rule_sets_opens_and_reads_as_corrected(tmp_path: Path):
    path = tmp_path / "old.sqlite"
    with open_store(path) as store:  # make the current schema, then drop the column
        pass
    conn = sqlite3.connect(path)
    conn.execute("ALTER TABLE samples DROP COLUMN rules")
    conn.execute("INSERT INTO samples (id, created_at, cache_key, fingerprint, client, "
                 "request_id, scenario, planner, cost_structure, weights, metrics, "
                 "features_requested, cls_pass, cls_bounds, cls_collision, decided, "
                 "stopped_early, passed, out_of_bounds, collision, min_distance, "
                 "lead_fraction, realised_costs, adjustments, duration_ms) VALUES "
                 "('old', 1.7e9, 'k', 'fp', 'c', 'r', 'inside_edge', 'scalar', 'radial', "
                 "'[1.0, 0.25, 0.25]', '[\"pass\"]', 0, 1, 1, 1, '[\"pass\"]', 1, 1, 0, 0, "
                 "3.0, 0.5, '[1.0, 2.0, 3.0]', 0, 2.5)")
    conn.commit()
    conn.close()
    with open_store(path) as store:
        old = store.get("old")
        assert old is not None and old.case.rules == "corrected"
        assert samples_frame(store)["rules"].tolist() == ["corrected"]
    columns = [r[1] for r in sqlite3.connect(path).execute("PRAGMA table_info(samples)")]
    assert columns.count("rules") == 1
