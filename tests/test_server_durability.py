"""Durability: kill -9 the server while it streams answers; the SQLite log is intact
and holds every result the client received."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from server_support import start_subprocess, stream_then_kill

pytestmark = pytest.mark.timeout(120)


def test_kill_9_mid_stream_loses_no_acknowledged_sample(tmp_path: Path) -> None:
    store = tmp_path / "durable.sqlite"
    proc, listening, _ = start_subprocess(store, "--workers", "2")
    received = stream_then_kill(listening["url"], proc, kill_after=150)
    db = sqlite3.connect(store)
    try:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        stored = {row[0]: row[1] for row in db.execute("SELECT id, request_id FROM samples")}
    finally:
        db.close()
    missing = [m["id"] for m in received if stored.get(m["sample_id"]) != m["id"]]
    assert missing == []
    assert len(stored) >= len(received)
