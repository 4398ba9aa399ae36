"""The PostgreSQL store at the edges, with real servers: a database that is not UTF-8
is refused at open with a clear message (no retries, no traceback), and a server
started before its PostgreSQL waits for it (bounded, with backoff, /healthz 503
meanwhile), then serves."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import psycopg
import pytest
from websockets.asyncio.client import connect

from racebound.server import StoreError, open_store
from racebound.server.errors import StoreUnavailable
from racebound.server.pg_local import LocalPostgres, free_port, start_local_postgres
from server_support import health, log_events, run_msg, start_subprocess
from cli_support import racebound

pytestmark = pytest.mark.timeout(240)


def encoded_database(pg: LocalPostgres, name: str, encoding: str) -> str:
    with psycopg.connect(pg.dsn(), autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {name} ENCODING '{encoding}' TEMPLATE template0 "
                     "LC_COLLATE 'C' LC_CTYPE 'C'")
    return pg.dsn(name)


@pytest.mark.parametrize("encoding", ["SQL_ASCII", "LATIN1", "WIN1252"])
def test_non_utf8_database_is_refused_at_open(postgres_server: LocalPostgres,
                                              encoding: str) -> None:
    dsn = encoded_database(postgres_server, f"enc_{encoding.lower()}_{os.getpid()}", encoding)
    with pytest.raises(StoreError) as info:
        open_store(dsn)
    assert not isinstance(info.value, StoreUnavailable)  # final: never retried
    message = str(info.value)
    assert f"encoding {encoding}" in message and "UTF8" in message
    assert "CREATE DATABASE" in message
    # nothing was created in it
    with psycopg.connect(dsn) as conn:
        assert conn.execute("SELECT to_regclass('samples')").fetchone() == (None,)


def test_serve_on_a_non_utf8_database_exits_with_one_clear_line(
        postgres_server: LocalPostgres) -> None:
    dsn = encoded_database(postgres_server, f"enc_cli_{os.getpid()}", "SQL_ASCII")
    t0 = time.monotonic()
    out = racebound("serve", "--port", "0", "--store", dsn, "--workers", "1")
    assert out.returncode == 2, out
    assert time.monotonic() - t0 < 60  # refused at once, not after store_wait_s
    assert "encoding SQL_ASCII" in out.stderr and "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("racebound serve: error: PostgreSQL database")


def test_server_started_before_postgres_waits_for_it_then_serves(tmp_path: Path) -> None:
    port = free_port()
    dsn = f"postgresql://racebound@127.0.0.1:{port}/postgres"
    log = tmp_path / "server.log"
    proc, starting, _ = start_subprocess(dsn, "--workers", "1", "--store-wait", "120",
                                         log=log, until="server_starting")
    pg: LocalPostgres | None = None
    try:
        # the store is not there: listening, 503 starting, retrying with backoff
        for _ in range(400):
            if sum(e["event"] == "store_waiting" for e in log_events(log)) >= 2:
                break
            time.sleep(0.05)
        status, body = health(starting["health"])
        assert (status, body["status"], body["waiting_for"]) == (503, "starting", "store")
        waits = [e for e in log_events(log) if e["event"] == "store_waiting"]
        assert len(waits) >= 2 and waits[1]["retry_in_s"] > waits[0]["retry_in_s"]
        assert proc.poll() is None
        pg = start_local_postgres(port=port, fsync=False)
        for _ in range(1200):  # bounded: ready within 60 s of PostgreSQL accepting
            if any(e["event"] == "server_listening" for e in log_events(log)):
                break
            assert proc.poll() is None, log.read_text()[-2000:]
            time.sleep(0.05)
        assert health(starting["health"])[0] == 200

        async def run() -> dict[str, Any]:
            async with connect(starting["url"]) as ws:
                await ws.send(json.dumps(run_msg("after-wait")))
                return json.loads(await asyncio.wait_for(ws.recv(), 30))
        reply = asyncio.run(run())
        assert reply["type"] == "result", reply
        assert any(e["event"] == "store_reached" for e in log_events(log))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
        with open_store(pg.dsn()) as store:
            assert [s.request_id for s in store.samples()] == ["after-wait"]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if pg is not None:
            pg.stop()
    assert "Traceback" not in log.read_text()


def test_a_store_that_never_comes_is_a_clear_error_after_store_wait(tmp_path: Path) -> None:
    dsn = f"postgresql://racebound@127.0.0.1:{free_port()}/postgres"
    t0 = time.monotonic()
    out = racebound("serve", "--port", "0", "--store", dsn, "--workers", "1", "--store-wait", "2")
    elapsed = time.monotonic() - t0
    assert out.returncode == 2, out
    assert "still unreachable after 2 s" in out.stderr and "Traceback" not in out.stderr
    assert elapsed < 60
