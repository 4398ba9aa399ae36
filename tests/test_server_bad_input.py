"""Bad input over a real socket: every case gets its documented error or close code, a
concurrent well-behaved client keeps being served, and nothing bad is logged."""

from __future__ import annotations

import asyncio
import itertools
import json
from typing import Any

import pytest
import websockets
from websockets.asyncio.client import connect

from racebound.server import Limits, open_store
from racebound.sim.wire import ERROR_CODES, ErrorMessage
from server_support import SLOW_RACE, ServerThread, run_msg, server_fixture

pytestmark = pytest.mark.timeout(120)
TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
LIMITS = Limits(max_message_bytes=4096, max_frame_bytes=16384, max_in_flight_per_connection=4,
                max_in_flight_total=64)
#: request ids answered with a result anywhere in this module (must equal the log)
RESULT_IDS: set[str] = set()
_good = itertools.count()


server = server_fixture(limits=LIMITS, workers=2, token=TOKEN)


def run(**fields: Any) -> str:
    msg = run_msg("bad", **{k: v for k, v in fields.items() if v is not ...})
    for k, v in fields.items():
        if v is ...:
            msg.pop(k)
    return json.dumps(msg)


CASES: list[tuple[str, str | bytes, str]] = [
    ("truncated_json", '{"type": "run", ', "invalid_json"),
    ("json_array", "[1, 2, 3]", "invalid_json"),
    ("json_string", '"hello"', "invalid_json"),
    ("json_number", "42", "invalid_json"),
    ("binary_frame", b'{"type": "ping"}', "binary_frame"),
    ("missing_type", '{"id": "x"}', "unknown_type"),
    ("unknown_type", '{"type": "shutdown", "id": "x"}', "unknown_type"),
    ("type_not_string", '{"type": ["run"]}', "unknown_type"),
    ("extra_field_ping", '{"type": "ping", "id": "x", "debug": true}', "invalid_message"),
    ("extra_field_run", run(priority=1), "invalid_message"),
    ("missing_id", run(id=...), "invalid_message"),
    ("missing_weights", run(weights=...), "invalid_message"),
    ("missing_scenario", run(scenario=...), "invalid_message"),
    ("missing_planner", run(planner=...), "invalid_message"),
    ("weights_string", run(weights="1,0.25,0.25"), "invalid_message"),
    ("weights_bool", run(weights=[True, 0.25, 0.25]), "invalid_message"),
    ("weights_numeric_string", run(weights=["1", 0.25, 0.25]), "invalid_message"),
    ("weights_nested", run(weights=[[1.0], 0.25, 0.25]), "invalid_message"),
    ("weights_null", run(weights=[None, 0.25, 0.25]), "invalid_message"),
    ("weights_empty", run(weights=[]), "invalid_message"),
    ("nan", run().replace("[1.0, 0.25, 0.25]", "[NaN, 0.25, 0.25]"), "invalid_json"),
    ("infinity", run().replace("[1.0, 0.25, 0.25]", "[Infinity, 0.25, 0.25]"), "invalid_json"),
    ("neg_infinity", run().replace("[1.0, 0.25, 0.25]", "[-Infinity, 0.25, 0.25]"),
     "invalid_json"),
    ("overflow_to_inf", run().replace("[1.0, 0.25, 0.25]", "[1e999, 0.25, 0.25]"),
     "invalid_message"),
    ("too_few_weights", run(weights=[1.0, 0.25]), "invalid_weights"),
    ("too_many_weights", run(weights=[1.0, 0.25, 0.25, 0.25]), "invalid_weights"),
    ("negative_weight", run(weights=[1.0, -0.25, 0.25]), "invalid_weights"),
    ("weight_above_bound", run(weights=[1.0, 0.25, 1e6]), "invalid_weights"),
    ("unknown_scenario", run(scenario="monaco"), "unknown_scenario"),
    ("unknown_planner", run(planner="oracle"), "unknown_planner"),
    ("unknown_solver", run(planner="vector", solver="gurobi"), "unknown_solver"),
    ("solver_for_scalar", run(solver="cvxpy"), "unknown_solver"),
    ("unknown_cost_structure", run(cost_structure="quartic"), "unknown_cost_structure"),
    ("unknown_metric", run(metrics=["lap_time"]), "invalid_message"),
    ("huge_id", run(id="i" * 3000), "invalid_message"),
    ("id_not_string", run(id=12345), "invalid_message"),
    ("features_not_bool", run(features="yes"), "invalid_message"),
    ("no_cache_int", run(no_cache=1), "invalid_message"),
    ("label_too_long", run(exploration="e" * 500), "invalid_message"),
    ("oversized_frame", run(phase="p" * 5000), "too_big"),
]


async def good_client(n: int = 3) -> list[dict[str, Any]]:
    """A well-behaved client running alongside the bad one."""
    async with connect(_url, additional_headers=AUTH) as ws:
        out = []
        for _ in range(n):
            rid = f"good-{next(_good)}"
            await ws.send(json.dumps(run_msg(rid, [1.0, 0.25, 0.05 * (next(_good) % 50)])))
            out.append(json.loads(await asyncio.wait_for(ws.recv(), 30)))
        return out


_url = ""


def alongside(server: ServerThread, bad: Any) -> Any:
    """Run ``bad`` and a good client concurrently; the good one must be fully served."""
    global _url
    _url = server.url

    async def main() -> Any:
        result, good = await asyncio.gather(bad(), good_client())
        assert [g["type"] for g in good] == ["result"] * len(good), good
        RESULT_IDS.update(g["id"] for g in good)
        return result
    return asyncio.run(asyncio.wait_for(main(), 60))


@pytest.mark.parametrize("name, frame, code", CASES, ids=[c[0] for c in CASES])
def test_bad_frame_gets_documented_error(server: ServerThread, name: str, frame: str | bytes,
                                         code: str) -> None:
    async def bad() -> dict[str, Any]:
        async with connect(server.url, additional_headers=AUTH) as ws:
            await ws.send(frame)
            reply = json.loads(await asyncio.wait_for(ws.recv(), 10))
            # the connection survives a bad frame and still answers
            await ws.send('{"type": "ping", "id": "after"}')
            after = json.loads(await asyncio.wait_for(ws.recv(), 10))
            assert after == {"type": "pong", "id": "after"}
            return reply
    reply = alongside(server, bad)
    assert code in ERROR_CODES
    err = ErrorMessage.model_validate(reply)
    assert (err.type, err.code) == ("error", code), reply
    assert "Traceback" not in err.message and len(err.message) < 400


def test_known_id_is_echoed_in_errors(server: ServerThread) -> None:
    async def bad() -> dict[str, Any]:
        async with connect(server.url, additional_headers=AUTH) as ws:
            await ws.send(json.dumps(run_msg("mine", [1.0, 0.25])))
            return json.loads(await ws.recv())
    assert alongside(server, bad) == {"type": "error", "id": "mine", "code": "invalid_weights",
                                      "message": "cost structure 'radial' needs exactly 3 "
                                                 "weights, got 2"}


def test_frame_beyond_transport_cap_closes_with_1009(server: ServerThread) -> None:
    async def bad() -> int | None:
        async with connect(server.url, additional_headers=AUTH) as ws:
            await ws.send("x" * (LIMITS.max_frame_bytes + 1))
            with pytest.raises(websockets.exceptions.ConnectionClosed) as info:
                await asyncio.wait_for(ws.recv(), 10)
            return info.value.rcvd.code if info.value.rcvd else None
    assert alongside(server, bad) == 1009


@pytest.mark.parametrize("headers", [None, {"Authorization": "Bearer wrong"},
                                     {"Authorization": f"Basic {TOKEN}"},
                                     {"Authorization": f"Bearer {TOKEN}x"}],
                         ids=["missing", "wrong", "wrong_scheme", "suffix"])
def test_missing_or_wrong_token_is_401(server: ServerThread, headers: dict[str, str] | None
                                       ) -> None:
    async def bad() -> int:
        with pytest.raises(websockets.exceptions.InvalidStatus) as info:
            async with connect(server.url, additional_headers=headers):
                pass
        return info.value.response.status_code
    assert alongside(server, bad) == 401


def test_flood_beyond_in_flight_limit_gets_busy_and_every_request_one_answer(
        server: ServerThread) -> None:
    async def bad() -> list[dict[str, Any]]:
        async with connect(server.url, additional_headers=AUTH) as ws:
            n = 40
            for i in range(n):  # full races with features: slow enough to pile up
                await ws.send(json.dumps(run_msg(f"flood-{i}", [1.0, 0.25, 0.01 * i],
                                                 metrics=[], features=True)))
            return [json.loads(await asyncio.wait_for(ws.recv(), 30)) for _ in range(n)]
    replies = alongside(server, bad)
    ids = sorted(r["id"] for r in replies)
    assert ids == sorted(f"flood-{i}" for i in range(40))
    kinds = {r.get("code", r["type"]) for r in replies}
    assert kinds <= {"result", "busy"} and "busy" in kinds
    RESULT_IDS.update(r["id"] for r in replies if r["type"] == "result")


def test_duplicate_in_flight_id_is_refused(server: ServerThread) -> None:
    async def bad() -> list[dict[str, Any]]:
        async with connect(server.url, additional_headers=AUTH) as ws:
            # a slow race: a fast one can be answered before its twin frame arrives
            msg = json.dumps(run_msg("dup", [1.0, 0.25, 0.33], **SLOW_RACE))
            await ws.send(msg)
            await ws.send(msg)
            return [json.loads(await asyncio.wait_for(ws.recv(), 30)) for _ in range(2)]
    replies = alongside(server, bad)
    assert sorted(r.get("code", r["type"]) for r in replies) == ["duplicate_id", "result"]
    RESULT_IDS.add("dup")


def test_zz_nothing_bad_was_logged(server: ServerThread) -> None:
    """Runs last in this module: the log holds exactly the results that were sent."""
    store = open_store(server.store)
    try:
        logged = [s.request_id for s in store.samples()]
    finally:
        store.close()
    assert len(logged) == len(set(logged)) == len(RESULT_IDS)
    assert set(logged) == RESULT_IDS
