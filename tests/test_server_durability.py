"""Durability: kill -9 the server while it streams answers; the SQLite log is intact
and holds every result the client received."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sqlite3
from pathlib import Path
from typing import Any

import pytest
import websockets
from websockets.asyncio.client import connect

from server_support import run_msg, start_subprocess

pytestmark = pytest.mark.timeout(120)


def test_kill_9_mid_stream_loses_no_acknowledged_sample(tmp_path: Path) -> None:
    store = tmp_path / "durable.sqlite"
    proc, listening, _ = start_subprocess(store, "--workers", "2")
    received: list[dict[str, Any]] = []

    async def stream() -> None:
        async with connect(listening["url"]) as ws:
            sent = 0
            window = 8
            try:
                while True:
                    while sent - len(received) < window:
                        # mix short and full races, some with features (bigger rows)
                        await ws.send(json.dumps(run_msg(
                            f"k{sent}", [1.0, 0.01 * (sent % 97), 0.3],
                            metrics=["pass"] if sent % 3 else [], features=sent % 5 == 0,
                            no_cache=True)))
                        sent += 1
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
                    assert msg["type"] == "result", msg
                    received.append(msg)
                    if len(received) == 150:
                        os.kill(proc.pid, signal.SIGKILL)  # while requests are in flight
            except (websockets.exceptions.ConnectionClosed, OSError):
                pass

    try:
        asyncio.run(asyncio.wait_for(stream(), 90))
    finally:
        proc.kill()
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert len(received) >= 150
    db = sqlite3.connect(store)
    try:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        stored = {row[0]: row[1] for row in db.execute("SELECT id, request_id FROM samples")}
    finally:
        db.close()
    missing = [m["id"] for m in received if stored.get(m["sample_id"]) != m["id"]]
    assert missing == []
    assert len(stored) >= len(received)
