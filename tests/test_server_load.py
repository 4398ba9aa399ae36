"""Load: 32 concurrent clients x 50 pipelined requests; each answered exactly once,
each result logged exactly once, server memory bounded, no work left behind."""

from __future__ import annotations

import asyncio
import json
import resource
import sqlite3
from typing import Any

import pytest
from websockets.asyncio.client import connect

from server import Limits, open_store
from server_support import ServerThread, run_msg

pytestmark = pytest.mark.timeout(180)
CLIENTS, REQUESTS, WINDOW = 32, 50, 4


async def client(url: str, c: int) -> dict[str, dict[str, Any]]:
    """Keep WINDOW requests in flight; retry on busy (which must not happen here)."""
    answers: dict[str, dict[str, Any]] = {}
    async with connect(url) as ws:
        pending: set[str] = set()
        todo = [f"c{c}-r{r}" for r in range(REQUESTS)]
        while todo or pending:
            while todo and len(pending) < WINDOW:
                rid = todo.pop()
                r = int(rid.rsplit("r", 1)[1])
                # ~1/3 repeats across clients -> cache hits as well as fresh races
                weights = [1.0, 0.25 + 0.01 * (r % 17), 0.25 + 0.001 * (c % 11)]
                await ws.send(json.dumps(run_msg(rid, weights, exploration=f"load-{c}")))
                pending.add(rid)
            msg = json.loads(await ws.recv())
            assert msg["id"] not in answers, f"answered twice: {msg}"
            answers[msg["id"]] = msg
            pending.discard(msg["id"])
    return answers


def test_32_clients_x_50_requests(tmp_path: Any) -> None:
    path = tmp_path / "load.sqlite"
    limits = Limits(max_in_flight_per_connection=WINDOW, max_in_flight_total=CLIENTS * WINDOW)
    with ServerThread(path, limits=limits, workers=2) as st:
        async def main() -> list[dict[str, dict[str, Any]]]:
            return await asyncio.gather(*(client(st.url, c) for c in range(CLIENTS)))
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        results = asyncio.run(asyncio.wait_for(main(), 150))
        rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        assert st.srv is not None

        async def residue() -> tuple[int, int]:
            assert st.srv is not None
            for _ in range(3000):  # closing handshakes may still be finishing: bounded poll
                if not st.srv.stats().connections:
                    break
                await asyncio.sleep(0.01)
            stats = st.srv.stats()
            return stats.in_flight, stats.connections
        assert st.call(residue) == (0, 0)
        stats = st.srv.stats()
    answers = {rid: m for r in results for rid, m in r.items()}
    assert len(answers) == CLIENTS * REQUESTS
    assert {m["type"] for m in answers.values()} == {"result"}
    assert stats.cached_results > 0 and stats.results == CLIENTS * REQUESTS
    # ru_maxrss is in kB on Linux; 1600 requests must not grow the process by > 200 MB
    assert rss_after - rss_before < 200_000
    with open_store(path) as store:
        rows = list(store.samples())
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    by_id = {}
    for s in rows:
        assert (s.exploration, s.request_id) not in by_id, "logged twice"
        by_id[(s.exploration, s.request_id)] = s
    assert len(rows) == CLIENTS * REQUESTS
    for rid, m in answers.items():
        c = rid.split("-")[0][1:]
        s = by_id[(f"load-{c}", rid)]
        assert s.id == m["sample_id"] and s.classifications == m["classifications"]
