"""Connection slots under abuse, over real loopback sockets from several client
addresses (127.0.0.2 and up): idle connections never lock new clients out (a limit per
address, room kept for new addresses, idle connections closed to make room), while
connections with work in flight are never closed for room; the idle timeout closes
silent connections."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
import websockets
from websockets.asyncio.client import ClientConnection, connect

from server import DEFAULT_LIMITS, Limits
from server_support import LogCapture, ServerThread, run_msg
from server_support import live_by_address as connections_by_address

pytestmark = pytest.mark.timeout(240)


async def open_idle(url: str, addresses: list[str], per_address: int
                    ) -> tuple[list[ClientConnection], dict[int, int]]:
    """Open ``per_address`` connections from each address, keep the ones accepted open
    (they send nothing); returns them and the HTTP refusals by status."""
    kept: list[ClientConnection] = []
    refused: dict[int, int] = {}
    for _ in range(per_address):
        for addr in addresses:
            try:
                kept.append(await connect(url, local_addr=(addr, 0), open_timeout=10,
                                          ping_interval=None))
            except websockets.exceptions.InvalidStatus as exc:
                code = exc.response.status_code
                refused[code] = refused.get(code, 0) + 1
    return kept, refused


async def good_client(url: str, rid: str, attempts: int = 20) -> dict[str, Any]:
    """A new client from 127.0.0.1: connects (retrying a refusal a bounded number of
    times) and gets a result."""
    for attempt in range(attempts):
        try:
            async with connect(url, open_timeout=10) as ws:
                await ws.send(json.dumps(run_msg(rid)))
                return json.loads(await asyncio.wait_for(ws.recv(), 30))
        except websockets.exceptions.InvalidStatus:
            if attempt == attempts - 1:
                raise
            await asyncio.sleep(0.25)  # back-off between connection attempts
    raise AssertionError("unreachable")


def live_by_address(st: ServerThread) -> dict[str, int]:
    async def count() -> dict[str, int]:
        assert st.srv is not None
        return connections_by_address(st.srv.connections)
    return st.call(count)  # type: ignore[no-any-return]


async def close_all(conns: list[ClientConnection]) -> None:
    await asyncio.gather(*(c.close() for c in conns), return_exceptions=True)


def test_300_idle_connections_from_a_few_addresses_do_not_lock_out_a_new_client(
        tmp_path: Path) -> None:
    lim = DEFAULT_LIMITS
    with ServerThread(tmp_path / "c.sqlite", workers=1) as st:
        async def main() -> tuple[dict[str, Any], dict[int, int]]:
            addrs = [f"127.0.0.{i}" for i in range(2, 12)]  # 10 addresses x 30
            kept, refused = await open_idle(st.url, addrs, 30)
            try:
                by_addr = live_by_address(st)
                assert sum(by_addr.values()) <= lim.max_connections - lim.reserved_connections
                assert max(by_addr.values()) <= lim.max_connections_per_address
                return await good_client(st.url, "newcomer", attempts=1), refused
            finally:
                await close_all(kept)
        reply, refused = asyncio.run(asyncio.wait_for(main(), 200))
    assert reply["type"] == "result", reply
    assert set(refused) <= {503}


def test_one_address_cannot_hold_more_than_its_share(tmp_path: Path) -> None:
    lim = DEFAULT_LIMITS
    with ServerThread(tmp_path / "c.sqlite", workers=1) as st:
        async def main() -> dict[str, Any]:
            kept, _ = await open_idle(st.url, ["127.0.0.2"], 300)
            try:
                by_addr = live_by_address(st)
                assert by_addr.get("127.0.0.2", 0) <= lim.max_connections_per_address
                return await good_client(st.url, "neighbour", attempts=1)
            finally:
                await close_all(kept)
        assert asyncio.run(asyncio.wait_for(main(), 200))["type"] == "result"


def test_a_full_server_of_idle_connections_makes_room_for_a_new_client(tmp_path: Path) -> None:
    limits = Limits(max_connections=64, max_connections_per_address=8, reserved_connections=8,
                    evict_idle_after_s=0.5)
    with ServerThread(tmp_path / "c.sqlite", workers=1, limits=limits) as st:
        async def main() -> dict[str, Any]:
            # one connection from each of 80 addresses: every one is "new", so they fill
            # the reserve as well
            addrs = [f"127.0.1.{i}" for i in range(1, 81)]
            kept, refused = await open_idle(st.url, addrs, 1)
            try:
                assert sum(live_by_address(st).values()) <= limits.max_connections
                return await good_client(st.url, "late")
            finally:
                await close_all(kept)
        assert asyncio.run(asyncio.wait_for(main(), 200))["type"] == "result"


def test_connections_with_work_in_flight_are_never_evicted(tmp_path: Path) -> None:
    limits = Limits(max_connections=64, max_connections_per_address=3, reserved_connections=0,
                    evict_idle_after_s=0.05, max_in_flight_per_connection=8)
    with ServerThread(tmp_path / "c.sqlite", workers=1, limits=limits) as st:
        async def main() -> tuple[list[list[dict[str, Any]]], int]:
            busy = [await connect(st.url, local_addr=("127.0.0.3", 0)) for _ in range(3)]
            try:
                for i, ws in enumerate(busy):
                    for j in range(6):  # full races queued behind one worker
                        await ws.send(json.dumps(run_msg(f"b{i}-{j}", [1.0, 0.05 * j, 0.1 * i],
                                                         metrics=[], no_cache=True)))
                with pytest.raises(websockets.exceptions.InvalidStatus) as info:
                    async with connect(st.url, local_addr=("127.0.0.3", 0)):
                        pass
                answers = [[json.loads(await asyncio.wait_for(ws.recv(), 60))
                            for _ in range(6)] for ws in busy]
                return answers, info.value.response.status_code
            finally:
                await close_all(busy)
        answers, status = asyncio.run(asyncio.wait_for(main(), 200))
    assert status == 503
    assert all(a["type"] == "result" for conn in answers for a in conn)


def test_idle_timeout_closes_a_silent_connection_but_not_one_waiting_for_work(
        tmp_path: Path) -> None:
    limits = Limits(idle_timeout_s=0.5, max_in_flight_per_connection=16)
    with LogCapture() as logs, ServerThread(tmp_path / "c.sqlite", workers=1,
                                             limits=limits) as st:
        async def main() -> tuple[int | None, list[str]]:
            async with connect(st.url) as silent, connect(st.url) as working:
                for j in range(8):
                    await working.send(json.dumps(run_msg(f"w{j}", [1.0, 0.07 * j, 0.4],
                                                          metrics=[], features=True,
                                                          no_cache=True)))
                with pytest.raises(websockets.exceptions.ConnectionClosed) as info:
                    await asyncio.wait_for(silent.recv(), 20)
                got = [json.loads(await asyncio.wait_for(working.recv(), 60))["type"]
                       for _ in range(8)]
                return (info.value.rcvd.code if info.value.rcvd else None), got
        code, got = asyncio.run(asyncio.wait_for(main(), 120))
    assert code == 1000
    assert got == ["result"] * 8
    closes = [e for e in logs.events() if e["event"] == "connection_close"]
    assert [e["reason"] for e in closes].count("idle") >= 1
