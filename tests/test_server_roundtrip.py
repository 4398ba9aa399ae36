"""Round trips over a real loopback socket: describe, run, cached rerun, stats, ping,
pipelining, features in the log, exploration labels."""

from __future__ import annotations

import json
from typing import Any, Iterator

import pytest
import websockets
from websockets.asyncio.client import connect

from racebound.server import open_store
from racebound.sim.wire import DescribeReply, ResultMessage, StatsReply
from racebound.server.store import decode_features
from pg_support import BACKENDS, store_target
from server_support import SMALL, ServerThread, ask, go, health, run_msg

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module", params=BACKENDS)
def server(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
           ) -> Iterator[ServerThread]:
    """One server per store backend (SQLite file, real PostgreSQL database)."""
    path = store_target(request.param, request, tmp_path_factory.mktemp("roundtrip"))
    with ServerThread(path, limits=SMALL, workers=2) as st:
        yield st


def test_describe_declares_catalogue_bounds_and_limits(server: ServerThread) -> None:
    [reply] = go(ask(server.url, {"type": "describe", "id": "d"}))
    DescribeReply.model_validate_json(json.dumps(reply))
    assert reply["protocol"] == 1 and reply["weight_bounds"] == [0.0, 100.0]
    assert "inside_edge" in reply["scenarios"] and "scalar" in reply["planners"]
    assert reply["planners"]["vector"]["solvers"] == ["fast", "cvxpy"]
    assert reply["cost_structures"]["radial"]["g"] == 3
    assert reply["limits"]["max_in_flight_per_connection"] == 8
    assert "busy" in reply["error_codes"]


def test_run_then_identical_run_is_cached_and_both_are_logged(server: ServerThread) -> None:
    first, second, fresh = go(ask(
        server.url, run_msg("a", [1.0, 0.3, 0.2], exploration="rt", phase="surface"),
        run_msg("b", [1.0, 0.3, 0.2], exploration="rt", phase="explore"),
        run_msg("c", [1.0, 0.3, 0.2], no_cache=True)))
    for r in (first, second, fresh):
        ResultMessage.model_validate_json(json.dumps(r))
    assert (first["cached"], second["cached"], fresh["cached"]) == (False, True, False)
    assert second["cached_from"] == first["sample_id"] != second["sample_id"]
    assert first["classifications"] == second["classifications"] == fresh["classifications"]
    assert first["outcome"] == fresh["outcome"] and first["decided"] == ["pass"]
    store = open_store(server.store)
    try:
        a, b = store.get(first["sample_id"]), store.get(second["sample_id"])
        assert a is not None and b is not None
        assert (a.exploration, a.phase, b.phase) == ("rt", "surface", "explore")
        assert a.case.weights == (1.0, 0.3, 0.2) and b.cached_from == a.id
        assert a.fingerprint == first["fingerprint"]
    finally:
        store.close()


def test_different_metrics_or_weights_are_not_cached(server: ServerThread) -> None:
    replies = go(ask(server.url, run_msg("base", [2.0, 0.5, 0.5]),
                     run_msg("other_metrics", [2.0, 0.5, 0.5], metrics=["pass", "bounds"]),
                     run_msg("nudged", [2.0, 0.5, 0.5 + 2 ** -50])))
    assert [r["cached"] for r in replies] == [False, False, False]


def test_full_race_with_features_is_stored_compactly_with_paper_names(server: ServerThread
                                                                       ) -> None:
    [reply] = go(ask(server.url, run_msg("full", metrics=[], features=True)))
    assert reply["decided"] == ["pass", "bounds", "collision"] and not reply["stopped_early"]
    store = open_store(server.store)
    try:
        sample = store.get(reply["sample_id"])
        assert sample is not None and sample.features is not None
        assert len(sample.features) < 60_000
        rec = decode_features(sample.features)
        assert rec.names()[0] == "Prog1_1_1_1" and len(rec.flat()) == 14_880
    finally:
        store.close()


def test_pipelined_requests_are_answered_once_each_with_their_ids(server: ServerThread) -> None:
    async def main() -> list[dict[str, Any]]:
        async with connect(server.url) as ws:
            ids = [f"p{i}" for i in range(8)]
            for i, rid in enumerate(ids):
                # a full race first, short ones after: answers may overtake
                await ws.send(json.dumps(run_msg(rid, [1.0, 0.1 + i / 10, 0.3],
                                                 metrics=[] if i == 0 else ["pass"])))
            await ws.send(json.dumps({"type": "ping", "id": "ping"}))
            return [json.loads(await ws.recv()) for _ in range(len(ids) + 1)]
    replies = go(main())
    got = sorted(r["id"] for r in replies)
    assert got == sorted([f"p{i}" for i in range(8)] + ["ping"])
    assert all(r["type"] == "result" for r in replies if r["id"] != "ping")
    assert [r["type"] for r in replies if r["id"] == "ping"] == ["pong"]


def test_stats_count_requests_results_and_cache_hits(server: ServerThread) -> None:
    before, _, _, after = go(ask(server.url, {"type": "stats", "id": "s0"},
                                 run_msg("r1", [3.0, 0.25, 0.25]),
                                 run_msg("r2", [3.0, 0.25, 0.25]), {"type": "stats", "id": "s1"}))
    StatsReply.model_validate_json(json.dumps(after))
    assert after["results"] - before["results"] == 2
    assert after["cached_results"] - before["cached_results"] == 1
    assert after["connections"] >= 1 and after["workers"] == 2 and after["in_flight"] == 0


def test_ping_pong_and_health_endpoint(server: ServerThread) -> None:
    assert go(ask(server.url, {"type": "ping", "id": "p"}))[0]["type"] == "pong"
    assert server.srv is not None
    status, body = health(server.srv.health_url)
    assert status == 200 and body["status"] == "ok" and body["workers"] == 2


def test_wrong_path_is_404(server: ServerThread) -> None:
    async def main() -> None:
        with pytest.raises(websockets.exceptions.InvalidStatus) as info:
            async with connect(server.url.replace("/v1", "/v2")):
                pass
        assert info.value.response.status_code == 404
    go(main())


@pytest.mark.parametrize("solver", [None, "fast"])
def test_vector_planner_round_trip(server: ServerThread, solver: str | None) -> None:
    extra = {"solver": solver} if solver else {}
    first, again = go(ask(server.url, run_msg("v1", planner="vector", **extra),
                          run_msg("v2", planner="vector", **extra)))
    assert first["type"] == "result", first
    assert again["cached"] and again["classifications"] == first["classifications"]
