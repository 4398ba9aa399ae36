"""The store as the event loop sees it (a real SQLite file): a record returns only once
its row is committed, under concurrency, while another writer holds the lock, and when a
write fails; the write-ahead log stays bounded while the loop commits; through a real
server, exactly the acknowledged results are stored and a failed write is answered."""

from __future__ import annotations

import asyncio
import json
import sqlite3
from dataclasses import replace
from pathlib import Path

import pytest
from server_support import ServerThread, run_msg
from test_server_store import make_sample
from websockets.asyncio.client import connect

from racebound.server.async_store import AsyncStore
from racebound.server.errors import StoreError
from racebound.server.store import Sample, SQLiteStore

pytestmark = pytest.mark.timeout(60)


def stored(path: Path, sample_id: str) -> bool:
    """Whether another connection (as another process would) sees the row committed."""
    with sqlite3.connect(path) as conn:
        return conn.execute("SELECT 1 FROM samples WHERE id = ?", (sample_id,)).fetchone() \
            is not None


async def record_and_check(store: AsyncStore, path: Path, sample: Sample) -> bool:
    """Record; True if it returned (acknowledged), False if it raised StoreError. An
    acknowledged row must be visible to another connection when record returns."""
    try:
        await store.record(sample)
    except StoreError:
        return False
    assert stored(path, sample.id), "acknowledged before it was committed"
    return True


def unstorable(i: int) -> Sample:
    return replace(make_sample(i), client="\ud800")  # a lone surrogate: not UTF-8


def test_concurrent_records_are_each_committed_before_they_return(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"

    async def main() -> list[bool]:
        store = AsyncStore(SQLiteStore(path))
        try:
            return await asyncio.gather(*(record_and_check(store, path, make_sample(i))
                                          for i in range(60)))
        finally:
            await store.close()
    assert all(asyncio.run(main()))
    with SQLiteStore(path) as store:
        assert store.count() == 60


def test_lingering_records_share_a_commit_and_return_only_once_it_is_done(
        tmp_path: Path) -> None:
    """Records that may linger wait for the commit of their group (never longer than the
    linger, here 0.2 s, plus the commit), return only once it is done, and come out as
    one transaction: another connection sees none of them, then all of them."""
    path = tmp_path / "s.sqlite"

    async def main() -> tuple[float, list[float], list[bool]]:
        store = AsyncStore(SQLiteStore(path))
        loop = asyncio.get_running_loop()
        try:
            t0 = loop.time()
            await store.record(make_sample(0), linger_s=0.0)  # alone: committed at once
            alone = loop.time() - t0
            seen: list[bool] = []
            samples = [make_sample(i) for i in range(6)]

            async def one(i: int) -> float:
                await store.record(samples[i], linger_s=0.2)
                assert stored(path, samples[i].id), "returned before its commit"
                return loop.time() - t0

            async def peek() -> None:  # what another process sees meanwhile
                await asyncio.sleep(0.1)
                seen.extend(stored(path, samples[i].id) for i in range(1, 6))

            t0 = loop.time()
            done, _ = await asyncio.gather(asyncio.gather(*(one(i) for i in range(1, 6))),
                                           peek())
            return alone, list(done), seen
        finally:
            await store.close()

    alone, done, seen = asyncio.run(main())
    assert alone < 0.15
    assert seen == [False] * 5  # not committed while lingering
    assert all(0.2 <= t < 1.0 for t in done)
    with SQLiteStore(path) as store:
        assert store.count() == 6


def test_a_record_that_may_not_wait_commits_the_lingering_ones_with_it(
        tmp_path: Path) -> None:
    """The server lingers only while its pool keeps the workers busy; the first result
    that finds the pool short (linger 0) commits at once, and every lingering result
    with it, however long they were allowed to wait."""
    path = tmp_path / "s.sqlite"

    async def main() -> float:
        store = AsyncStore(SQLiteStore(path))
        loop = asyncio.get_running_loop()
        try:
            t0 = loop.time()
            lingering = [asyncio.create_task(store.record(make_sample(i), linger_s=30.0))
                         for i in range(4)]
            await asyncio.sleep(0.05)
            assert not any(t.done() for t in lingering)
            await store.record(make_sample(9), linger_s=0.0)
            await asyncio.gather(*lingering)
            return loop.time() - t0
        finally:
            await store.close()

    assert asyncio.run(main()) < 5.0
    with SQLiteStore(path) as store:
        assert store.count() == 5


def test_records_wait_for_another_writer_then_commit_and_lose_nothing(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    SQLiteStore(path).close()
    samples = [make_sample(i) for i in range(20)] + [unstorable(20)]

    async def main() -> tuple[list[bool], int]:
        store = AsyncStore(SQLiteStore(path))
        other = sqlite3.connect(path, isolation_level=None)
        other.execute("BEGIN IMMEDIATE")  # another process is writing
        try:
            tasks = [asyncio.create_task(record_and_check(store, path, s)) for s in samples]
            await asyncio.sleep(0.5)
            waiting = sum(not t.done() for t in tasks)
            other.execute("COMMIT")
            return await asyncio.gather(*tasks), waiting
        finally:
            other.close()
            await store.close()
    acked, waiting = asyncio.run(main())
    assert waiting == len(samples), "a record returned while another writer held the lock"
    # they went as one batch; the sample that cannot be stored fails alone
    assert acked == [True] * 20 + [False]
    with SQLiteStore(path) as store:
        assert {s.id for s in store.samples()} == {s.id for s in samples[:20]}


def test_a_failed_write_raises_for_its_sample_and_later_records_commit(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"

    async def main() -> list[bool]:
        store = AsyncStore(SQLiteStore(path))
        try:
            return [await record_and_check(store, path, s)
                    for s in (make_sample(0), unstorable(1), make_sample(2))]
        finally:
            await store.close()
    assert asyncio.run(main()) == [True, False, True]
    with SQLiteStore(path) as store:
        assert store.count() == 2


def test_the_write_ahead_log_stays_bounded_while_the_loop_commits(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    wal = path.with_name(path.name + "-wal")

    async def main() -> tuple[int, int]:
        store = AsyncStore(SQLiteStore(path), checkpoint_every=50)
        try:
            await store.record(make_sample(0))
            one = wal.stat().st_size
            for i in range(1, 600):
                await store.record(make_sample(i))
                await asyncio.sleep(0)  # a server's loop serves others between answers
            return one, wal.stat().st_size
        finally:
            await store.close()
    one, final = asyncio.run(main())
    assert final < 100 * one, (one, final)  # without checkpoints: ~600 commits' worth
    with SQLiteStore(path) as store:
        assert store.count() == 600


def test_a_server_stores_exactly_the_results_it_sends_when_writes_fail(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    SQLiteStore(path).close()
    with sqlite3.connect(path) as conn:  # a real write failure, for some requests only
        conn.execute("CREATE TRIGGER refuse BEFORE INSERT ON samples WHEN NEW.request_id "
                     "LIKE 'victim%' BEGIN SELECT RAISE(ABORT, 'injected'); END")
    ids = [f"{'victim' if i % 4 == 1 else 'ok'}{i}" for i in range(24)]

    async def main(url: str) -> dict[str, dict[str, object]]:
        async with connect(url) as ws:
            for i, rid in enumerate(ids):  # all in flight at once, distinct races
                await ws.send(json.dumps(run_msg(rid, [1.0, 0.01 * i, 0.25])))
            answers = [json.loads(await asyncio.wait_for(ws.recv(), 60)) for _ in ids]
        return {str(a["id"]): a for a in answers}
    with ServerThread(str(path), workers=2) as st:
        answers = asyncio.run(main(st.url))
    assert sorted(answers) == sorted(ids)  # every request answered
    for rid, a in answers.items():
        if rid.startswith("victim"):
            assert a["type"] == "error" and a["code"] == "internal_error", a
        else:
            assert a["type"] == "result", a
    with SQLiteStore(path) as store:
        rows = {s.id: s.request_id for s in store.samples()}
    assert sorted(rows.values()) == sorted(r for r in ids if not r.startswith("victim"))
    assert set(rows) == {a["sample_id"] for a in answers.values() if a["type"] == "result"}
