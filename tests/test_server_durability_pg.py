"""Durability on PostgreSQL: kill -9 a ``racebound serve`` process while it streams
answers; every result the client received is in the database, and the database still
accepts a new server on the same store."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO, Any

import psycopg
import pytest
from server_support import run_msg, stream_then_kill
from websockets.asyncio.client import connect

pytestmark = pytest.mark.timeout(120)


def _drain(src: IO[bytes], dst: IO[bytes]) -> None:
    with dst:
        for line in src:
            dst.write(line)


def start_server(dsn: str, log: Path) -> tuple[subprocess.Popen[bytes], str]:
    """``racebound serve`` on a free port with the PostgreSQL store; its URL is read from
    its structured log on stderr (a blocking read, no polling)."""
    proc = subprocess.Popen([sys.executable, "-m", "racebound", "serve", "--port", "0",
                             "--workers", "2", "--store", dsn], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    assert proc.stderr is not None
    stderr, out = proc.stderr, open(log, "wb")  # noqa: SIM115 (closed by the drain thread)
    for line in stderr:  # ends at EOF if the server dies before listening
        out.write(line)
        if b'"server_listening"' in line:
            # keep draining, or a full pipe would block the server's logging
            threading.Thread(target=_drain, args=(stderr, out), daemon=True).start()
            return proc, str(json.loads(line)["url"])
    out.close()
    proc.wait(10)
    raise RuntimeError(f"server exited {proc.returncode}: {log.read_text()[-2000:]}")


def test_kill_9_mid_stream_loses_no_acknowledged_sample_in_postgres(pg_dsn: str,
                                                                    tmp_path: Path) -> None:
    proc, url = start_server(pg_dsn, tmp_path / "server.log")
    received = stream_then_kill(url, proc, kill_after=120)
    with psycopg.connect(pg_dsn) as db:
        stored = dict(db.execute("SELECT id, request_id FROM samples").fetchall())
        # the killed session's transaction (if any) was rolled back, not left dangling
        (open_tx,) = db.execute("SELECT count(*) FROM pg_stat_activity WHERE state = "
                                "'idle in transaction' AND application_name = "
                                "'racebound-server'").fetchone() or (0,)
    missing = [m["id"] for m in received if stored.get(m["sample_id"]) != m["id"]]
    assert missing == []
    assert len(stored) >= len(received)
    assert open_tx == 0
    proc2, url2 = start_server(pg_dsn, tmp_path / "server2.log")  # the store still works
    try:
        async def one() -> dict[str, Any]:
            async with connect(url2) as ws:
                await ws.send(json.dumps(run_msg("again", [1.0, 0.0, 0.3], metrics=[],
                                                 no_cache=True)))
                return dict(json.loads(await asyncio.wait_for(ws.recv(), 60)))
        assert asyncio.run(one())["type"] == "result"
    finally:
        proc2.send_signal(signal.SIGTERM)
        assert proc2.wait(60) == 0
