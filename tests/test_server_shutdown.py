"""Graceful shutdown (SIGTERM, SIGINT, in-process) and the health endpoint."""

from __future__ import annotations

import asyncio
import json
import signal
import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest
import websockets
from websockets.asyncio.client import connect

from racebound.server import Limits, running_server
from server_support import health, log_events, run_msg, start_subprocess

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_drains_in_flight_work_and_exits_cleanly(tmp_path: Path, sig: int) -> None:
    store = tmp_path / "graceful.sqlite"
    # DEBUG: one "sample" line per answered run, on top of the INFO lines
    proc, listening, log = start_subprocess(store, "--workers", "1",
                                            "--shutdown-timeout", "20", "--log-level", "DEBUG")
    status, body = health(listening["health"])
    assert (status, body["status"]) == (200, "ok")

    async def main() -> tuple[list[dict[str, Any]], int | None]:
        async with connect(listening["url"]) as ws:
            n = 12  # full races with features, queued behind one worker
            for i in range(n):
                await ws.send(json.dumps(run_msg(f"g{i}", [1.0, 0.02 * i, 0.3], metrics=[],
                                                 features=True)))
            first = json.loads(await ws.recv())  # work is flowing
            proc.send_signal(sig)
            replies = [first]
            try:
                while True:
                    replies.append(json.loads(await asyncio.wait_for(ws.recv(), 30)))
            except websockets.exceptions.ConnectionClosed as exc:
                return replies, exc.rcvd.code if exc.rcvd else None
    started = time.monotonic()
    replies, close_code = asyncio.run(asyncio.wait_for(main(), 60))
    assert proc.wait(30) == 0
    elapsed = time.monotonic() - started
    assert elapsed < 25
    assert close_code == 1001
    # every request accepted before the signal was finished and answered
    assert sorted(r["id"] for r in replies) == sorted(f"g{i}" for i in range(12))
    assert {r["type"] for r in replies} == {"result"}
    db = sqlite3.connect(store)
    try:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert db.execute("SELECT COUNT(*) FROM samples").fetchone()[0] == 12
    finally:
        db.close()
    lines = log_events(log)
    events = [e["event"] for e in lines]
    assert "server_stopping" in events and events[-1] == "server_stopped"
    assert events.count("sample") == 12 and "connection_open" in events
    assert lines[-1]["results"] == 12 and lines[-1]["errors"] == 0
    assert "Traceback" not in log.read_text()
    # the last connection's close checkpointed the write-ahead log and removed it
    assert not store.with_name(store.name + "-wal").exists()


def test_in_process_shutdown_refuses_new_work_and_reports_stopping(tmp_path: Path) -> None:
    limits = Limits(shutdown_timeout_s=20, max_in_flight_per_connection=16)

    async def main() -> None:
        async with running_server(tmp_path / "s.sqlite", limits=limits, workers=1) as srv:
            loop = asyncio.get_running_loop()
            assert (await loop.run_in_executor(None, health, srv.health_url))[0] == 200
            url = srv.url
            async with connect(url) as ws:
                # Races on the cvxpy solver (the first compiles its problem, ~0.7 s): on
                # the round kernel a default race takes 1-2 ms, and the drain would be
                # over before the checks below could see it.
                for i in range(6):
                    await ws.send(json.dumps(run_msg(f"s{i}", [1.0, 0.05 * i, 0.2],
                                                     planner="vector", solver="cvxpy",
                                                     metrics=[], features=True)))
                first = json.loads(await ws.recv())
                stopping = asyncio.create_task(srv.shutdown())
                for _ in range(100):  # bounded wait for the state flip (no sleeps as sync)
                    if not srv.ready:
                        break
                    await asyncio.sleep(0)
                assert not srv.ready
                status, body = await loop.run_in_executor(None, health, srv.health_url)
                assert (status, body["status"]) == (503, "stopping")
                with pytest.raises(websockets.exceptions.InvalidStatus) as info:
                    async with connect(url):
                        pass
                assert info.value.response.status_code == 503
                await ws.send(json.dumps(run_msg("late", [1.0, 0.5, 0.5])))
                replies = [first]
                with pytest.raises(websockets.exceptions.ConnectionClosed):
                    while True:
                        replies.append(json.loads(await asyncio.wait_for(ws.recv(), 30)))
                await stopping
            late = [r for r in replies if r["id"] == "late"]
            assert late and late[0]["code"] == "shutting_down"
            assert sorted(r["id"] for r in replies if r["type"] == "result") == \
                [f"s{i}" for i in range(6)]
    asyncio.run(asyncio.wait_for(main(), 90))


def test_shutdown_timeout_cancels_what_cannot_finish(tmp_path: Path) -> None:
    limits = Limits(shutdown_timeout_s=0.2, max_in_flight_per_connection=32)

    async def main() -> float:
        async with running_server(tmp_path / "s.sqlite", limits=limits, workers=1) as srv:
            async with connect(srv.url, close_timeout=1) as ws:
                for i in range(30):
                    await ws.send(json.dumps(run_msg(f"t{i}", [1.0, 0.01 * i, 0.2],
                                                     metrics=[], features=True)))
                await ws.recv()
                t0 = time.monotonic()
                await srv.shutdown()
                return time.monotonic() - t0
    assert asyncio.run(asyncio.wait_for(main(), 60)) < 5.0
