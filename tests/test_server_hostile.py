"""The server under hostile input, over real loopback sockets: each case gets one
specific answer (an error frame, an HTTP status, a close code), runs already in flight
on the same connection are still answered, nothing is logged as a traceback except real
internal errors, and after every case the server is alive and answers a normal request.

Built for classes of input, not single frames: any nesting deeper than the limit, any
string that is not valid Unicode, any malformed or duplicated header, any pre-handshake
connection behaviour."""

from __future__ import annotations

import asyncio
import itertools
import json
from pathlib import Path
from typing import Any, Iterator

import pytest
from websockets.asyncio.client import connect

from racebound.server import Limits
from server_support import LogCapture, ServerThread, run_msg

pytestmark = pytest.mark.timeout(180)
TOKEN = "hostile-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
LIMITS = Limits(max_message_bytes=64 * 1024, max_frame_bytes=128 * 1024,
                max_in_flight_per_connection=16, max_in_flight_total=128,
                handshake_timeout_s=1.0)
_seq = itertools.count()


@pytest.fixture(scope="module")
def logs() -> Iterator[LogCapture]:
    with LogCapture() as cap:
        yield cap


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, logs: LogCapture) -> Iterator[ServerThread]:
    path = tmp_path_factory.mktemp("hostile") / "samples.sqlite"
    with ServerThread(path, limits=LIMITS, workers=2, token=TOKEN) as st:
        yield st


def weights() -> list[float]:
    """Fresh weights, so races really run (no cache hits between cases)."""
    n = next(_seq)
    return [1.0, round(0.01 * (n % 90), 4), round(0.3 + 0.001 * (n // 90), 4)]


async def assert_alive(url: str, headers: dict[str, str] | None = None) -> None:
    """A new, well-behaved client is answered: pong, then a result."""
    async with connect(url, additional_headers=headers if headers is not None else AUTH,
                       open_timeout=10) as ws:
        await ws.send('{"type": "ping", "id": "alive"}')
        assert json.loads(await asyncio.wait_for(ws.recv(), 10)) == {"type": "pong",
                                                                      "id": "alive"}
        rid = f"alive-{next(_seq)}"
        await ws.send(json.dumps(run_msg(rid, weights())))
        reply = json.loads(await asyncio.wait_for(ws.recv(), 30))
        assert (reply["type"], reply["id"]) == ("result", rid), reply


def alive(st: ServerThread) -> None:
    asyncio.run(asyncio.wait_for(assert_alive(st.url), 60))


def no_tracebacks_except_internal(cap: LogCapture) -> None:
    for e in cap.events():
        assert e["event"] not in ("task_failed", "loop_error"), e
        assert "never retrieved" not in json.dumps(e), e
        if "exc" in e:
            assert e["event"] == "internal_error", e


async def with_runs_in_flight(url: str, bad: str | bytes, n: int = 8
                              ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Queue ``n`` full races, send ``bad`` behind them on the same connection; return
    (results, other replies) once all n + 1 answers are in; then the connection must
    still answer a ping."""
    async with connect(url, additional_headers=AUTH, max_size=None) as ws:
        ids = [f"inflight-{next(_seq)}" for _ in range(n)]
        for rid in ids:
            await ws.send(json.dumps(run_msg(rid, weights(), metrics=[], no_cache=True)))
        await ws.send(bad)
        replies = [json.loads(await asyncio.wait_for(ws.recv(), 60)) for _ in range(n + 1)]
        await ws.send('{"type": "ping", "id": "after"}')
        assert json.loads(await asyncio.wait_for(ws.recv(), 30)) == {"type": "pong",
                                                                      "id": "after"}
    results = [r for r in replies if r["type"] == "result"]
    assert sorted(r["id"] for r in results) == sorted(ids), replies
    return results, [r for r in replies if r["type"] != "result"]


# --- deep nesting: any structure, anywhere, past the limit -------------------------

RUN_HEAD = '{"type": "run", "id": "deep", "scenario": "inside_edge", "planner": "scalar", '
DEEP: dict[str, str] = {
    "arrays_8000": "[" * 8000 + "]" * 8000,
    "objects_8000": '{"a": ' * 8000 + "1" + "}" * 8000,
    "weights_8000": RUN_HEAD + '"weights": ' + "[" * 8000 + "]" * 8000 + "}",
    "mixed_4000": '{"a": [' * 4000 + "]}" * 4000,
    "id_object_3000": '{"type": "ping", "id": ' + '{"x": ' * 3000 + "0" + "}" * 3000 + "}",
    # below the JSON decoder's own recursion guard, above max_json_depth
    "weights_50": RUN_HEAD + '"weights": ' + "[" * 50 + "1" + "]" * 50 + "}",
    "labels_20": RUN_HEAD + '"weights": [1, 0.25, 0.25], "exploration": ' + '{"e": ' * 20
                 + "1" + "}" * 20 + "}",
}


@pytest.mark.parametrize("name", list(DEEP))
def test_deep_nesting_is_invalid_json_and_spares_runs_in_flight(
        server: ServerThread, logs: LogCapture, name: str) -> None:
    results, others = asyncio.run(asyncio.wait_for(with_runs_in_flight(server.url, DEEP[name]),
                                                   120))
    assert len(others) == 1
    err = others[0]
    # the id is echoed when it could be read (the frame parsed) and is valid
    rid = "deep" if name in ("weights_50", "labels_20") else None
    assert (err["type"], err["code"], err["id"]) == ("error", "invalid_json", rid), err
    assert "deeper than" in err["message"]
    alive(server)
    no_tracebacks_except_internal(logs)


# --- strings that are not valid Unicode, or not storable ----------------------------

def _frame(msg: dict[str, Any]) -> str:
    return json.dumps(msg)  # ensure_ascii: a lone surrogate is written as \udXXX


BAD_TEXT: dict[str, str] = {
    "run_id_lone_high": _frame(run_msg("\ud800", [1.0, 0.25, 0.25])),
    "run_id_lone_low": _frame(run_msg("ok\udfff", [1.0, 0.25, 0.25])),
    "ping_id": _frame({"type": "ping", "id": "\ud800"}),
    "describe_id": _frame({"type": "describe", "id": "\udbff"}),
    "stats_id": _frame({"type": "stats", "id": "x\udc00y"}),
    "exploration": _frame(run_msg("lbl", [1.0, 0.25, 0.25], exploration="\ud83d")),
    "phase": _frame(run_msg("lbl2", [1.0, 0.25, 0.25], phase="p\ud800")),
    "scenario": _frame(run_msg("scn", [1.0, 0.25, 0.25], scenario="\ud800")),
    "key": '{"type": "ping", "id": "k", "\\ud800": 1}',
    "type_value": _frame({"type": "\ud800", "id": "t"}),
    "nul_in_id": _frame(run_msg("a\u0000b", [1.0, 0.25, 0.25])),
    "nul_in_label": _frame(run_msg("nul", [1.0, 0.25, 0.25], exploration="e\u0000")),
}


ECHOED = {"exploration": "lbl", "phase": "lbl2", "scenario": "scn", "key": "k",
          "type_value": "t", "nul_in_label": "nul"}


@pytest.mark.parametrize("name", list(BAD_TEXT))
def test_invalid_unicode_is_invalid_message_with_null_id(
        server: ServerThread, logs: LogCapture, name: str) -> None:
    results, others = asyncio.run(asyncio.wait_for(
        with_runs_in_flight(server.url, BAD_TEXT[name], n=4), 120))
    assert len(others) == 1
    err = others[0]
    # an invalid id is never echoed (null); a valid id beside another bad string is
    rid = ECHOED.get(name)
    assert (err["type"], err["code"], err["id"]) == ("error", "invalid_message", rid), err
    alive(server)
    no_tracebacks_except_internal(logs)


# --- the HTTP side: headers, query strings, content type ----------------------------

async def http_raw(port: int, request: bytes, read_timeout: float = 10
                   ) -> tuple[int, list[tuple[str, str]], bytes]:
    """Send raw bytes, return (status, headers, body) of the HTTP response."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(request)
        await writer.drain()
        raw = await asyncio.wait_for(reader.read(65536), read_timeout)
        while b"\r\n\r\n" not in raw:
            more = await asyncio.wait_for(reader.read(65536), read_timeout)
            if not more:
                break
            raw += more
    finally:
        writer.close()
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    headers = [(k.strip(), v.strip()) for k, _, v in (ln.partition(":") for ln in lines[1:])]
    return status, headers, body


def upgrade(path: str = "/v1", *extra: bytes) -> bytes:
    return (f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
            "Sec-WebSocket-Version: 13\r\n").encode() + b"".join(e + b"\r\n" for e in extra) \
        + b"\r\n"


BAD_AUTH: dict[str, list[bytes]] = {
    "non_ascii_utf8": ["Authorization: Bearer t\u00f6k\u00e9n".encode()],
    "non_ascii_latin1": [b"Authorization: Bearer \xe9\xff\xfe"],
    "non_ascii_right_prefix": [f"Authorization: Bearer {TOKEN}\u00e9".encode()],
    "duplicate_headers": [f"Authorization: Bearer {TOKEN}".encode(),
                          f"Authorization: Bearer {TOKEN}".encode()],
    "empty_bearer": [b"Authorization: Bearer"],
    "other_scheme": [f"Authorization: Basic {TOKEN}".encode()],
    "huge_token": [b"Authorization: Bearer " + b"x" * 7000],
    "missing": [],
}


@pytest.mark.parametrize("name", list(BAD_AUTH))
def test_bad_authorization_is_401(server: ServerThread, logs: LogCapture, name: str) -> None:
    assert server.srv is not None
    status, headers, body = asyncio.run(http_raw(server.srv.port,
                                                 upgrade("/v1", *BAD_AUTH[name])))
    assert status == 401, body
    assert json.loads(body)["error"] == "unauthorized"
    alive(server)
    no_tracebacks_except_internal(logs)


@pytest.mark.parametrize("path, status", [
    ("/healthz", 200), ("/nowhere", 404), ("/v1?x=1", 400), ("/healthz?probe=1", 400),
    ("/v1?", 400), ("/v1", 401)])
def test_http_answers_have_exactly_one_json_content_type(
        server: ServerThread, path: str, status: int) -> None:
    assert server.srv is not None
    got, headers, body = asyncio.run(http_raw(server.srv.port, upgrade(path)))
    assert got == status
    types = [v for k, v in headers if k.lower() == "content-type"]
    assert types == ["application/json"], headers
    json.loads(body)
    alive(server)


MALFORMED_HTTP: dict[str, tuple[bytes, set[int]]] = {
    "non_ascii_path": (b"GET /v\xff\xfe1 HTTP/1.1\r\nHost: x\r\n\r\n", {404}),
    "non_ascii_health_query": (b"GET /healthz?\xe9 HTTP/1.1\r\nHost: x\r\n\r\n", {400}),
    "no_upgrade_with_token": (b"GET /v1 HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer "
                              + TOKEN.encode() + b"\r\n\r\n", {400, 426}),
    "header_without_colon": (b"GET /healthz HTTP/1.1\r\nHost: x\r\nbroken\r\n\r\n",
                             {0, 400}),
    "many_headers": (b"GET /healthz HTTP/1.1\r\n" + b"".join(b"X-%d: y\r\n" % i
                                                             for i in range(300)) + b"\r\n",
                     {0, 400}),
    "non_ascii_header_name": (b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-\xe9: 1\r\n\r\n",
                              {0, 400}),
    "post_healthz": (b"POST /healthz HTTP/1.1\r\nHost: x\r\nContent-Length: 3\r\n\r\nabc",
                     {0, 400, 405}),
}


@pytest.mark.parametrize("name", list(MALFORMED_HTTP))
def test_malformed_http_gets_a_status_or_is_dropped_never_a_traceback(
        server: ServerThread, logs: LogCapture, name: str) -> None:
    assert server.srv is not None
    request, allowed = MALFORMED_HTTP[name]
    try:
        status, _, _ = asyncio.run(http_raw(server.srv.port, request))
    except (IndexError, ValueError, ConnectionError):
        status = 0  # dropped without an HTTP answer
    assert status in allowed, status
    alive(server)
    no_tracebacks_except_internal(logs)
    assert not [e for e in logs.events() if e["event"] == "internal_error"]


def test_query_string_on_the_websocket_path_is_refused_with_400(server: ServerThread) -> None:
    import websockets

    async def main() -> int:
        with pytest.raises(websockets.exceptions.InvalidStatus) as info:
            async with connect(server.url + "?x=1", additional_headers=AUTH):
                pass
        return info.value.response.status_code
    assert asyncio.run(main()) == 400
    alive(server)


# --- before the handshake: silent, closed, garbage ------------------------------------

async def pre_handshake_abuse(port: int, n: int) -> None:
    """n connections that never complete a handshake: closed at once, garbage, half a
    request, silent until the server drops them."""
    async def one(i: int) -> None:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        try:
            kind = i % 5
            if kind == 1:
                writer.write(b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03garbage\r\n\r\n")
            elif kind == 2:
                writer.write(b"GET /v1 HTTP/1.1\r\nHost: x\r\n")  # never finished
            elif kind == 3:
                writer.write(b"GET /v1 HTTP/9.9\r\n\r\n")
            elif kind == 4:
                writer.write(b"GET /v1 HTTP/1.1\r\n" + b"X-Pad: " + b"a" * 20000 + b"\r\n\r\n")
            if kind:
                await writer.drain()
                if kind != 2:
                    await asyncio.wait_for(reader.read(), 15)  # server answers or drops
                else:
                    await asyncio.wait_for(reader.read(), 15)  # dropped at handshake timeout
        except (ConnectionError, asyncio.TimeoutError):
            pass
        finally:
            writer.close()
    await asyncio.gather(*(one(i) for i in range(n)))


def test_connections_that_never_handshake_log_one_short_line_at_most(
        server: ServerThread, logs: LogCapture) -> None:
    assert server.srv is not None
    before = len(logs.lines)
    asyncio.run(asyncio.wait_for(pre_handshake_abuse(server.srv.port, 300), 90))
    alive(server)
    new = [json.loads(line) for line in logs.lines[before:]]
    noise = [e for e in new if e.get("source", "").startswith("racebound.server.websockets")
             or e["event"] in ("opening handshake failed",)]
    assert all("exc" not in e for e in noise), noise[:3]
    assert all(len(json.dumps(e)) < 600 for e in new), [e for e in new if len(json.dumps(e)) >= 600][:2]
    # rate-limited: 300 broken connections in a few seconds give far fewer lines
    assert len(noise) < 150, len(noise)
    assert not any("Traceback" in line for line in logs.lines[before:])
    no_tracebacks_except_internal(logs)


# --- canonical cache keys ---------------------------------------------------------------

def test_equal_requests_share_one_cache_entry(server: ServerThread) -> None:
    async def main() -> list[dict[str, Any]]:
        async with connect(server.url, additional_headers=AUTH) as ws:
            out = []
            forms = [
                {"weights": [1.0, -0.0, 0.3125], "metrics": ["pass", "bounds"]},
                {"weights": [1, 0, 0.3125], "metrics": ["bounds", "pass", "pass"]},
                {"weights": [1.0, 0.0, 0.3125], "metrics": ["bounds", "pass"],
                 "solver": None, "cost_structure": "radial"},
                {"weights": [1.00000000000000001, -0e5, 3125e-4],
                 "metrics": ["pass", "bounds"]},
            ]
            for i, form in enumerate(forms):
                await ws.send(json.dumps({"type": "run", "id": f"eq{i}",
                                          "scenario": "inside_edge", "planner": "scalar",
                                          **form}))
                out.append(json.loads(await asyncio.wait_for(ws.recv(), 30)))
            return out
    first, *rest = asyncio.run(main())
    assert first["type"] == "result", first
    for r in rest:
        assert r["type"] == "result" and r["cached"] and r["cached_from"] == first["sample_id"], r


# --- failures inside the server answer the request: internal_error ----------------------

class FaultyStore:
    """A real SQLite store with one fault injected (the reply path of issue 14)."""

    @staticmethod
    def make(path: Path, fault: str) -> Any:
        from racebound.server.store import SQLiteStore

        class Store(SQLiteStore):
            def lookup(self, key: str) -> Any:
                if fault == "lookup_raises":
                    raise RuntimeError("injected: the store read failed")
                hit = super().lookup(key)
                if fault == "lookup_returns_bytes" and hit is not None:
                    from dataclasses import replace

                    # what a SQL_ASCII PostgreSQL database hands back for TEXT
                    return replace(hit, fingerprint=hit.fingerprint.encode())
                return hit

            def record(self, samples: Any) -> None:
                if fault == "record_raises" and any(s.request_id.startswith("victim")
                                                    for s in samples):
                    raise RuntimeError("injected: the store write failed")
                super().record(samples)
        return Store(path)


@pytest.mark.parametrize("fault", ["lookup_raises", "lookup_returns_bytes", "record_raises"])
def test_a_failure_while_answering_is_an_internal_error_reply(tmp_path: Path,
                                                              fault: str) -> None:
    store = FaultyStore.make(tmp_path / "faulty.sqlite", fault)
    with LogCapture() as cap, ServerThread(store, workers=1, limits=LIMITS) as st:
        async def main() -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
            async with connect(st.url) as ws:
                w = [1.0, 0.125, 0.375]
                await ws.send(json.dumps(run_msg("seed", w)))   # a row to be found
                seed = json.loads(await asyncio.wait_for(ws.recv(), 30))
                await ws.send(json.dumps(run_msg("victim", w)))
                victim = json.loads(await asyncio.wait_for(ws.recv(), 30))
                await ws.send(json.dumps(run_msg("after", [1.0, 0.5, 0.5], no_cache=True)))
                after = json.loads(await asyncio.wait_for(ws.recv(), 30))
                return seed, victim, after
        seed, victim, after = asyncio.run(asyncio.wait_for(main(), 90))
        if fault != "lookup_raises":
            assert seed["type"] == "result", seed
        assert victim["type"] == "error" and victim["id"] == "victim", victim
        assert victim["code"] == "internal_error", victim
        assert "Traceback" not in victim["message"]
        assert after["type"] == "result", after
        count = st.call(lambda: st.srv.store.call(st.srv.store.store.count))  # type: ignore[union-attr]
    # nothing acknowledged is missing, nothing unacknowledged was logged
    assert count == (1 if fault == "lookup_raises" else 2)
    internal = [e for e in cap.events() if e["event"] == "internal_error"]
    assert internal and all("Traceback" in e["exc"] for e in internal), internal
    no_tracebacks_except_internal(cap)


from hypothesis import given, strategies as st_  # noqa: E402


@given(st_.lists(st_.floats(0, 100, allow_nan=False), min_size=1, max_size=4),
       st_.lists(st_.sampled_from(["pass", "bounds", "collision"]), max_size=5),
       st_.randoms(use_true_random=False))
def test_cache_key_is_canonical_for_values_that_compare_equal(
        ws: list[float], metrics: list[str], rnd: Any) -> None:
    from racebound.sim.case import RaceCase

    def variant(w: float) -> float | int:
        if w == 0:
            return rnd.choice([0.0, -0.0, 0])
        return int(w) if w == int(w) and rnd.random() < 0.5 else w
    other = [variant(w) for w in ws]
    shuffled = list(metrics)
    rnd.shuffle(shuffled)
    assert other == ws
    assert RaceCase(weights=ws, metrics=metrics).key("fp") == \
        RaceCase(weights=other, metrics=shuffled + shuffled[:1]).key("fp")


def test_refused_handshakes_are_logged_at_a_bounded_rate(server: ServerThread,
                                                         logs: LogCapture) -> None:
    import time

    assert server.srv is not None
    port = server.srv.port
    before = len(logs.lines)

    async def main() -> list[int]:
        return [(await http_raw(port, upgrade("/v1", b"Authorization: Bearer wrong")))[0]
                for _ in range(200)]
    statuses = asyncio.run(asyncio.wait_for(main(), 120))
    assert statuses == [401] * 200
    time.sleep(1.1)  # a rate limit refills with wall time
    assert asyncio.run(http_raw(port, upgrade("/v1", b"Authorization: Bearer wrong")))[0] == 401
    rejected = [json.loads(line) for line in logs.lines[before:]
                if '"connection_rejected"' in line]
    assert 2 <= len(rejected) < 150, len(rejected)
    # every refusal is accounted for: written, or counted in the next written line
    assert sum(1 + e.get("suppressed", 0) for e in rejected) == 201
    alive(server)
