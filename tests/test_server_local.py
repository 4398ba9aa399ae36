"""The in-process transport (server.local): the embedded server's connection to a driver
on the same loop carries the same frames, under the same rules, as a websocket."""

from __future__ import annotations

import asyncio
import json

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, ConnectionClosedError, ConnectionClosedOK

from racebound.sembas_client.pipeline import Job, describe, drive
from racebound.server import Limits, running_server
from racebound.server.errors import ServerError
from racebound.server.local import pair
from racebound.server.store import SQLiteStore
from server_support import go, run_msg
from racebound.sim.wire import DescribeReply, ResultMessage

pytestmark = pytest.mark.timeout(120)

#: what differs between two answers to the same run
_PER_ANSWER = ("id", "sample_id", "elapsed_ms", "cached", "cached_from")


def _same_answer(frame: dict) -> dict:
    return {k: v for k, v in frame.items() if k not in _PER_ANSWER}


def test_a_pair_carries_text_frames_in_order_and_a_close_ends_both_ends():
    async def main():
        client, server = pair()
        for text in ("one", "two", "three"):
            await client.send(text)
        assert [await server.recv() for _ in range(3)] == ["one", "two", "three"]
        await server.send("back")
        assert await client.recv() == "back"
        with pytest.raises(TypeError, match="text frames"):
            await client.send(b"bytes")  # type: ignore[arg-type]
        waiting = asyncio.create_task(server.recv())
        await asyncio.sleep(0)
        await client.close(1000, "bye")
        await client.close()  # idempotent
        with pytest.raises(ConnectionClosedOK) as seen:
            await waiting
        assert seen.value.rcvd is not None and seen.value.rcvd.code == 1000
        assert seen.value.sent is None  # the server's end did not close: it was closed
        with pytest.raises(ConnectionClosed):
            await server.send("late")
        with pytest.raises(ConnectionClosed):
            await client.recv()
        assert client.remote_address == server.remote_address
        assert client.remote_address[0] == "local"

    go(main())


def test_an_abnormal_close_code_is_an_error_close():
    async def main():
        client, server = pair()
        await server.close(1011, "internal error")
        with pytest.raises(ConnectionClosedError) as seen:
            await client.recv()
        assert seen.value.rcvd is not None and seen.value.rcvd.code == 1011

    go(main())


def test_local_and_websocket_connections_get_the_same_answers(tmp_path):
    run = run_msg("r1", [1.0, 0.4, 0.1], no_cache=True)
    frames = [run, run_msg("bad", scenario="nowhere"), "{not json",
              {"type": "ping", "id": "p"}]

    async def exchange(send, recv):
        out = []
        for f in frames:
            await send(f if isinstance(f, str) else json.dumps(f))
            out.append(json.loads(await asyncio.wait_for(recv(), 60)))
        return out

    async def main():
        async with running_server(tmp_path / "s.sqlite", workers=1) as srv:
            end = srv.connect_local()
            local = await exchange(end.send, end.recv)
            await end.close()
            async with connect(srv.url) as ws:
                remote = await exchange(ws.send, ws.recv)
            stats = srv.stats()
        return local, remote, stats

    local, remote, stats = go(main())
    assert [f["type"] for f in local] == ["result", "error", "error", "pong"]
    assert [_same_answer(f) for f in local] == [_same_answer(f) for f in remote]
    assert local[1]["code"] == "unknown_scenario" and local[2]["code"] == "invalid_json"
    with SQLiteStore(tmp_path / "s.sqlite") as store:
        rows = list(store.samples())
    assert {r.id for r in rows} == {local[0]["sample_id"], remote[0]["sample_id"]}
    assert {r.client.split(":")[0] for r in rows} == {"local", "127.0.0.1"}
    assert stats.results == 2 and stats.errors == 4


def test_connect_local_is_refused_before_start_and_closed_at_shutdown(tmp_path):
    async def main():
        async with running_server(tmp_path / "s.sqlite", workers=1) as srv:
            end = srv.connect_local()
            reply = await describe(end, srv.url)
            assert isinstance(reply, DescribeReply)
            waiting = asyncio.create_task(end.recv())
            await asyncio.sleep(0)
            await srv.shutdown()
            with pytest.raises(ConnectionClosedOK) as seen:
                await waiting
            assert seen.value.rcvd is not None and seen.value.rcvd.code == 1001
            with pytest.raises(ServerError, match="shutting down"):
                srv.connect_local()

    go(main())


def test_local_connections_count_against_the_per_address_limit(tmp_path):
    limits = Limits(max_connections_per_address=2)

    async def main():
        async with running_server(tmp_path / "s.sqlite", workers=1, limits=limits) as srv:
            ends = [srv.connect_local(), srv.connect_local()]
            for end in ends:  # let both handlers open (busy: not evictable)
                await describe(end, srv.url)
                await end.send(json.dumps(run_msg(f"slow-{id(end)}", no_cache=True)))
            with pytest.raises(ServerError):
                srv.connect_local()
            for end in ends:
                await asyncio.wait_for(end.recv(), 60)
                await end.close()

    go(main())


def test_the_driver_runs_a_queue_over_a_local_connection(tmp_path):
    class Three:
        def __init__(self):
            self.todo = [Job(i, {k: v for k, v in run_msg(str(i), [1.0, 0.1 * i, 0.2]).items()
                                 if k not in ("type", "id")}) for i in range(3)]
            self.results: dict[int, ResultMessage] = {}

        def next(self):
            return self.todo.pop(0) if self.todo else None

        def answered(self, job, result, server):
            self.results[job.ref] = result

        def failed(self, job, reason):
            raise AssertionError(reason)

        @property
        def done(self):
            return len(self.results) == 3

    async def main():
        queue = Three()
        async with running_server(tmp_path / "s.sqlite", workers=2) as srv:
            async def local(url):
                end = srv.connect_local()
                return end, await describe(end, url)

            reports = await drive(queue, [srv.url], connect=local)
        return queue, reports

    queue, reports = go(main())
    assert sorted(queue.results) == [0, 1, 2] and reports[0].answered == 3
    assert all(r.fingerprint for r in queue.results.values())


def test_at_info_the_log_has_progress_lines_not_a_line_per_sample(tmp_path):
    from server_support import LogCapture

    async def main():
        async with running_server(tmp_path / "s.sqlite", workers=1,
                                  limits=Limits(progress_log_s=0.001)) as srv:
            end = srv.connect_local()
            for i in range(3):
                await end.send(json.dumps(run_msg(f"p{i}", [1.0, 0.1 * i, 0.3])))
                assert json.loads(await asyncio.wait_for(end.recv(), 60))["type"] == "result"
                await asyncio.sleep(0.002)
            await end.send(json.dumps(run_msg("p0", [1.0, 0.0, 0.3])))  # a cache hit
            await asyncio.wait_for(end.recv(), 60)
            await end.close()

    with LogCapture() as logs:  # INFO, as `racebound serve` by default
        go(main())
    events = logs.events()
    assert not [e for e in events if e["event"] == "sample"]
    progress = [e for e in events if e["event"] == "progress"]
    assert [p["results"] for p in progress] == [1, 2, 3, 4]
    assert progress[-1]["cached_results"] == 1 and progress[-1]["results_per_s"] > 0
    stopped = [e for e in events if e["event"] == "server_stopped"]
    assert stopped[0]["results"] == 4 and stopped[0]["errors"] == 0


def test_results_never_wait_the_whole_group_commit_when_the_pool_runs_short(tmp_path):
    """group_commit_s is a bound, not a delay: a lone run, and the last runs of a batch
    (once the pool holds fewer queued races than workers), commit at once."""
    async def main():
        limits = Limits(group_commit_s=60.0, max_in_flight_per_connection=16)
        async with running_server(tmp_path / "s.sqlite", workers=1, limits=limits) as srv:
            end = srv.connect_local()
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            await end.send(json.dumps(run_msg("lone", [1.0, 0.2, 0.3], no_cache=True)))
            assert json.loads(await asyncio.wait_for(end.recv(), 60))["type"] == "result"
            lone = loop.time() - t0
            t0 = loop.time()
            for i in range(8):
                await end.send(json.dumps(run_msg(f"b{i}", [1.0, 0.05 * i, 0.3],
                                                  no_cache=True)))
            got = [json.loads(await asyncio.wait_for(end.recv(), 60)) for _ in range(8)]
            batch = loop.time() - t0
            await end.close()
        return lone, batch, got

    lone, batch, got = go(main(), timeout=120)
    assert lone < 10 and batch < 30
    assert sorted(g["id"] for g in got) == [f"b{i}" for i in range(8)]
