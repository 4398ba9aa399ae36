"""The server as a process among others: a SIGTERM to its whole process group drains
(workers ignore it and finish), /healthz listens before the pool is warm, a server
listening beyond loopback needs a token or --insecure, and races are dispatched fairly
across connections."""

from __future__ import annotations

import asyncio
import http.client
import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import connect

from racebound.server import Limits, open_store
from racebound.server.runners.pool import DEPTH
from server_support import ServerThread, log_events, run_msg, start_subprocess
from cli_support import racebound

pytestmark = pytest.mark.timeout(180)
SLOW_LIMITS = Limits(race_timeout_s=60)


def health(url: str) -> tuple[int, dict[str, Any], list[str]]:
    host_port = url.split("//", 1)[1].split("/", 1)[0]
    conn = http.client.HTTPConnection(host_port, timeout=10)
    try:
        conn.request("GET", "/healthz")
        resp = conn.getresponse()
        return resp.status, json.loads(resp.read()), resp.headers.get_all("Content-Type") or []
    finally:
        conn.close()


# --- SIGTERM to the process group ---------------------------------------------------

def test_sigterm_to_the_whole_process_group_drains_every_race(tmp_path: Path) -> None:
    store = tmp_path / "group.sqlite"
    proc, listening, log = start_subprocess(store, "--workers", "2", "--shutdown-timeout", "30",
                                            new_session=True)
    n = 12

    async def main() -> list[dict[str, Any]]:
        async with connect(listening["url"]) as ws:
            for i in range(n):
                await ws.send(json.dumps(run_msg(f"g{i}", [1.0, 0.03 * i, 0.3], metrics=[],
                                                 features=True, no_cache=True)))
            replies = [json.loads(await asyncio.wait_for(ws.recv(), 30))]
            os.killpg(proc.pid, signal.SIGTERM)  # as systemd / timeout(1) do
            # every accepted request is answered before the server closes the connection
            while len(replies) < n:
                replies.append(json.loads(await asyncio.wait_for(ws.recv(), 30)))
            return replies
    try:
        replies = asyncio.run(asyncio.wait_for(main(), 120))
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert sorted(r["id"] for r in replies) == sorted(f"g{i}" for i in range(n)), replies
    assert {r["type"] for r in replies} == {"result"}, [r for r in replies if r["type"] != "result"]
    events = [e["event"] for e in log_events(log)]
    assert "worker_lost" not in events and "worker_replaced" not in events, events
    assert events[-1] == "server_stopped"
    with open_store(store) as s:
        assert s.count() == n
    # nothing of the process group is left (helpers such as the forkserver exit once
    # the server is gone: bounded poll)
    for _ in range(200):
        left = _group_members(proc.pid)
        if not left:
            break
        time.sleep(0.05)
    assert not left, left


def _group_members(pgid: int) -> list[str]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
                if int(fields[2]) == pgid and fields[0] != "Z":
                    with open(f"/proc/{entry}/cmdline", "rb") as fh:
                        cmd = fh.read().replace(b"\0", b" ")[:120]
                    out.append(f"{entry}: {cmd!r}")
            except (OSError, IndexError, ValueError):
                pass
    return out


# --- /healthz before the pool is warm -------------------------------------------------

def test_health_listens_first_and_says_starting_until_ready(tmp_path: Path) -> None:
    from racebound.server.app import RaceServer

    gate = threading.Event()

    def opener() -> Any:  # the store becomes available when the test says so
        if not gate.wait(60):
            raise TimeoutError
        return open_store(tmp_path / "late.sqlite")

    async def main() -> None:
        loop = asyncio.get_running_loop()
        srv = RaceServer(opener, workers=1, port=0)
        starting = asyncio.create_task(srv.start())
        try:
            for _ in range(600):  # bounded wait for the listening socket
                if srv.stage != "created":
                    break
                await asyncio.sleep(0.05)
            status, body, types = await loop.run_in_executor(None, health, srv.health_url)
            assert (status, body["status"], body.get("waiting_for")) == (503, "starting",
                                                                         "store")
            assert types == ["application/json"]
            assert not starting.done()
            gate.set()
            await asyncio.wait_for(starting, 120)
            status, body, _ = await loop.run_in_executor(None, health, srv.health_url)
            assert (status, body["status"], body["workers"]) == (200, "ok", 1)
        finally:
            gate.set()
            if starting.done() and starting.exception() is None:
                await srv.shutdown()
    asyncio.run(asyncio.wait_for(main(), 150))


def test_subprocess_health_is_503_between_listening_and_ready(tmp_path: Path) -> None:
    proc, starting, log = start_subprocess(tmp_path / "s.sqlite", "--workers", "2",
                                           until="server_starting")
    try:
        status, body, _ = health(starting["health"])
        ready = any(e["event"] == "server_listening" for e in log_events(log))
        assert status == (200 if ready else 503)
        if not ready:
            assert body["status"] == "starting"
        for _ in range(1200):  # bounded: ready within 60 s
            if any(e["event"] == "server_listening" for e in log_events(log)):
                break
            time.sleep(0.05)
        assert health(starting["health"])[0] == 200
        assert starting["reachable_by"].startswith("only processes on this machine")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)


# --- listening beyond loopback -------------------------------------------------------

def _serve(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items()
             if k not in ("RACEBOUND_TOKEN", "RACEBOUND_INSECURE")}
    return racebound("serve", *args, env={**clean, **(env or {})})


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.0.2.1", "example.invalid"])
def test_listening_beyond_loopback_without_token_is_refused(tmp_path: Path, host: str) -> None:
    out = _serve("--host", host, "--port", "0", "--store", str(tmp_path / "x.sqlite"))
    assert out.returncode == 2, out
    assert "without a token" in out.stderr and "--insecure" in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "x.sqlite").exists()  # refused before touching anything


def test_insecure_or_token_allows_it_and_says_who_can_reach_it(tmp_path: Path) -> None:
    proc, starting, log = start_subprocess(tmp_path / "i.sqlite", "--host", "0.0.0.0",
                                           "--insecure", "--workers", "1",
                                           until="server_starting")
    try:
        assert "every network interface" in starting["reachable_by"]
        assert starting["auth"] == "none"
        for _ in range(200):
            if any(e["event"] == "server_exposed" for e in log_events(log)):
                break
            time.sleep(0.05)
        exposed = [e for e in log_events(log) if e["event"] == "server_exposed"]
        assert exposed and exposed[0]["level"] == "WARNING"
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
    proc, starting, log = start_subprocess(tmp_path / "t.sqlite", "--host", "0.0.0.0",
                                           "--workers", "1", until="server_starting",
                                           env={"RACEBOUND_TOKEN": "tok"})
    try:
        assert starting["auth"] == "token"
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
    assert not any(e["event"] == "server_exposed" for e in log_events(log))


# --- fair dispatch over sockets (the order itself: test_server_connection_state) ----

def test_a_new_clients_race_goes_to_the_next_free_worker(tmp_path: Path) -> None:
    """Client A queues a slow race (about 2 s: the cvxpy solver) and 15 short ones on one
    worker; client B's single race, sent while the slow one runs, is dispatched as soon
    as the worker has room: behind at most the DEPTH - 1 races the worker already holds,
    not after A's backlog (FIFO would make it the 17th)."""
    path = tmp_path / "fair.sqlite"
    with ServerThread(path, workers=1, limits=SLOW_LIMITS) as st:
        async def main() -> None:
            async with connect(st.url) as a, connect(st.url) as b:
                await a.send(json.dumps(run_msg("A-slow", [1.0, 0.25, 0.25], planner="vector",
                                                solver="cvxpy", metrics=[], no_cache=True)))
                for i in range(15):
                    await a.send(json.dumps(run_msg(f"A{i}", [1.0, 0.02 * i, 0.3], metrics=[],
                                                    no_cache=True)))
                await b.send(json.dumps(run_msg("B0", [1.0, 0.5, 0.5], metrics=[],
                                                no_cache=True)))
                assert json.loads(await asyncio.wait_for(b.recv(), 60))["type"] == "result"
                for _ in range(16):
                    assert json.loads(await asyncio.wait_for(a.recv(), 60))["type"] == "result"
        asyncio.run(asyncio.wait_for(main(), 150))
    with open_store(path) as store:
        order = [s.request_id for s in store.samples()]
    assert order[0] == "A-slow" and "B0" in order[1:DEPTH + 1], order
