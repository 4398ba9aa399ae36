"""Rule sets through the protocol, beyond tests/test_server_rules.py: both rule sets
interleaved never share a cache entry, bad values lose nothing (the store count), the
``--schema`` output, an old store on both backends (SQLite and PostgreSQL), and the
``samples export`` command."""

from __future__ import annotations

import asyncio
import io
import json
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from racebound import sim
from racebound.server import open_store
from racebound.server.store import _COLUMNS, Sample
from server_support import ServerThread, ask, run_msg, server_fixture
from cli_support import racebound

pytestmark = pytest.mark.timeout(180)
W = [1.0, 0.15, 0.45]


server = server_fixture(workers=2)


def test_rules_round_trip_run_the_simulator_under_them_and_are_stored(
        server: ServerThread) -> None:
    full = {"metrics": [], "planner": "vector"}
    default, authors, corrected = asyncio.run(ask(
        server.url, run_msg("d", W, **full), run_msg("a", W, rules="authors", **full),
        run_msg("c", W, rules="corrected", **full)))
    assert default["rules"] == "authors" and not default["cached"]
    assert authors["rules"] == "authors" and authors["cached"]  # same request, same rules
    assert authors["cached_from"] == default["sample_id"]
    assert corrected["rules"] == "corrected" and not corrected["cached"]  # other rules
    assert corrected["fingerprint"] == sim.DEFAULT_CONFIG.fingerprint("corrected")
    assert default["fingerprint"] == sim.DEFAULT_CONFIG.fingerprint("authors")
    for reply, rules in ((default, "authors"), (corrected, "corrected")):
        ref = sim.run_race("inside_edge", "vector", W, "radial", rules=rules)
        assert reply["outcome"]["min_distance"] == pytest.approx(ref.outcome.min_distance,
                                                                 abs=1e-12)
        assert reply["outcome"]["adjustments"] == ref.outcome.adjustments
        assert reply["classifications"] == ref.classifications
    with open_store(server.store) as store:
        rows = {s.request_id: s for s in store.samples()}
    assert (rows["d"].case.rules, rows["a"].case.rules, rows["c"].case.rules) == ("authors", "authors",
                                                                   "corrected")
    assert rows["c"].cache_key != rows["d"].cache_key


def test_same_request_under_other_rules_is_never_served_from_the_cache(
        server: ServerThread) -> None:
    w = [1.0, 0.35, 0.05]
    replies = asyncio.run(ask(server.url, *(run_msg(f"x{i}", w, rules=r) for i, r in
                                            enumerate(["corrected", "authors", "corrected",
                                                       "authors"]))))
    assert [r["cached"] for r in replies] == [False, False, True, True]
    assert replies[2]["cached_from"] == replies[0]["sample_id"]
    assert replies[3]["cached_from"] == replies[1]["sample_id"]
    assert [r["rules"] for r in replies] == ["corrected", "authors"] * 2


@pytest.mark.parametrize("value, code", [("paper", "unknown_rules"), ("CORRECTED", "unknown_rules"),
                                         (None, "invalid_message"), (3, "invalid_message")])
def test_bad_rules_are_a_clear_error_and_lose_nothing(server: ServerThread, value: Any,
                                                      code: str) -> None:
    with open_store(server.store) as store:
        before = store.count()
    bad, good = asyncio.run(ask(server.url, run_msg("bad", W, rules=value),
                                run_msg("good", [1.0, 0.2, 0.2], no_cache=True)))
    assert (bad["type"], bad["id"], bad["code"]) == ("error", "bad", code), bad
    if code == "unknown_rules":
        assert "authors" in bad["message"] and "corrected" in bad["message"]
    assert good["type"] == "result"
    with open_store(server.store) as store:
        assert store.count() == before + 1


def test_describe_lists_rule_sets_with_descriptions(server: ServerThread) -> None:
    [reply] = asyncio.run(ask(server.url, {"type": "describe", "id": "d"}))
    assert reply["rules"] == {n: r.description for n, r in sim.RULE_SETS.items()}
    assert reply["defaults"]["rules"] == "authors"
    assert "unknown_rules" in reply["error_codes"]


def test_serve_schema_lists_rule_sets() -> None:
    out = racebound("serve", "--schema")
    assert out.returncode == 0, out.stderr
    schema = json.loads(out.stdout)
    assert set(schema["rules"]) == set(sim.RULE_SETS)
    assert schema["client"]["run"]["properties"]["rules"]["default"] == "authors"


# --- stores written before rule sets ----------------------------------------------

_OLD = {k: v for k, v in _COLUMNS.items() if k != "rules"}


def _old_store(target: str, tmp_path: Path) -> None:
    """Create the pre-rules table and one row in it, as the earlier code wrote them."""
    names = list(_OLD)
    row = {"id": "old1", "created_at": 1.0, "cache_key": "k-old", "fingerprint": "f-old",
           "client": "c", "request_id": "r-old", "exploration": "e", "phase": None,
           "scenario": "inside_edge", "planner": "scalar", "solver": None,
           "cost_structure": "radial", "weights": "[1.0, 0.25, 0.25]", "metrics": "[]",
           "features_requested": 0, "cls_pass": 1, "cls_bounds": 1, "cls_collision": 1,
           "decided": '["pass", "bounds", "collision"]', "stopped_early": 0, "passed": 1,
           "out_of_bounds": 0, "collision": 0, "min_distance": 3.5, "lead_fraction": 0.5,
           "realised_costs": "[1.0, 2.0, 3.0]", "adjustments": 0, "duration_ms": 4.0,
           "cached_from": None, "features": None}
    if target.startswith("postgresql://"):
        import psycopg

        types = {"DOUBLE": "DOUBLE PRECISION", "BOOL": "INTEGER", "BLOB": "BYTEA"}
        cols = ", ".join(f"{n} {types.get(t, t)}" for n, t in _OLD.items())
        with psycopg.connect(target) as conn:
            conn.execute(f"CREATE TABLE samples ({cols})")
            conn.execute(f"INSERT INTO samples ({', '.join(names)}) VALUES "
                         f"({', '.join(['%s'] * len(names))})", [row[n] for n in names])
    else:
        types = {"DOUBLE": "DOUBLE PRECISION", "BOOL": "INTEGER"}
        cols = ", ".join(f"{n} {types.get(t, t)}" for n, t in _OLD.items())
        db = sqlite3.connect(target)
        db.execute(f"CREATE TABLE samples ({cols})")
        db.execute(f"INSERT INTO samples ({', '.join(names)}) VALUES "
                   f"({', '.join(['?'] * len(names))})", [row[n] for n in names])
        db.commit()
        db.close()


def test_an_old_store_opens_and_its_rows_read_as_corrected(store_url: str,
                                                           tmp_path: Path) -> None:
    _old_store(store_url, tmp_path)
    with open_store(store_url) as store:
        [old] = list(store.samples())
        assert old.case.rules == "corrected" and old.request_id == "r-old"
        new = Sample(**{**old.__dict__, "id": "new1", "created_at": 2.0, "request_id": "r-new",
                        "case": old.case.with_(rules="authors")})
        store.record([new])
        got = {s.id: s.case.rules for s in store.samples()}
    assert got == {"old1": "corrected", "new1": "authors"}
    with open_store(store_url) as store:  # a second open does not migrate again
        assert store.count() == 2 and store.get("old1").case.rules == "corrected"  # type: ignore[union-attr]


def test_samples_export_carries_the_rule_set(tmp_path: Path) -> None:
    path = tmp_path / "old.sqlite"
    _old_store(str(path), tmp_path)

    async def main() -> None:
        from racebound.server import running_server

        async with running_server(path, workers=1) as srv:
            await ask(srv.url, run_msg("fresh", [1.0, 0.3, 0.3], rules="corrected"),
                      run_msg("fresh2", [1.0, 0.3, 0.3]))
    asyncio.run(asyncio.wait_for(main(), 120))
    out = subprocess.run([sys.executable, "-m", "racebound", "samples", "export", "--store",
                          str(path), "--format", "csv"], capture_output=True, text=True,
                         timeout=120, check=True)
    frame = pd.read_csv(io.StringIO(out.stdout))
    assert dict(zip(frame["request_id"], frame["rules"])) == {
        "r-old": "corrected", "fresh": "corrected", "fresh2": "authors"}
