"""The sample log's contract, on every backend (SQLite file and real PostgreSQL): rows
round-trip exactly, batches are atomic and committed when ``record`` returns, cache
look-ups, insertion order and labels, export, and several writers on one store."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from server_support import SMALL, ServerThread, run_msg
from websockets.asyncio.client import connect

from racebound.server import open_store
from racebound.server.errors import StoreError
from racebound.server.export import BASE_COLUMNS, samples_frame
from racebound.server.store import Sample, encode_features
from racebound.sim import FeatureRecord
from racebound.sim.case import RaceCase
from racebound.sim.wire import Outcome

pytestmark = pytest.mark.timeout(120)


def make_sample(i: int, *, key: str | None = None, exploration: str | None = "ex",
                features: bool = False, created_at: float | None = None) -> Sample:
    weights = (1.0, 0.1 * i + 1e-17, 1 / 3)  # values that do not survive a decimal trip
    case = RaceCase("inside_edge", "scalar", weights, metrics=("pass",), features=features)
    return Sample(
        id=Sample.new_id(), created_at=1.7e9 + i if created_at is None else created_at,
        cache_key=key or case.key("fp"), fingerprint="fp", client="127.0.0.1:1",
        request_id=f"r{i}", exploration=exploration, phase="GS", case=case,
        decided=("pass",), stopped_early=True,
        outcome=Outcome(passed=i % 2 == 0, out_of_bounds=False, collision=i % 3 == 0,
                        min_distance=0.123456789012345 * i, lead_fraction=0.5,
                        realised_costs=(1.5, -2.25), adjustments=i),
        duration_ms=12.75, cached_from=None,
        features=encode_features(feature_record(i).to_arrays()) if features else None)


def feature_record(i: int) -> FeatureRecord:
    """A two-round record of the real shapes (3 objectives, 9 x 9 actions)."""
    rng = np.random.default_rng(i)
    return FeatureRecord(("Prog", "Bound", "Prox"), rng.normal(size=(2, 3, 9, 9)),
                         rng.normal(size=(2, 3, 9, 9)), rng.normal(size=(2, 2, 5)),
                         rng.integers(0, 9, size=(2, 2)))


def test_record_then_get_round_trips_every_field_exactly(store_url: str) -> None:
    samples = [make_sample(i, features=i == 2) for i in range(4)]
    with open_store(store_url) as store:
        store.record(samples)
        for s in samples:
            assert store.get(s.id) == s
        assert store.get("nope") is None
        assert store.count() == 4


def test_record_commits_before_returning_so_another_connection_sees_it(store_url: str
                                                                       ) -> None:
    with open_store(store_url) as writer, open_store(store_url) as reader:
        assert reader.count() == 0
        s = make_sample(1)
        writer.record([s])
        assert reader.get(s.id) == s  # a separate connection: only committed rows show


def test_a_batch_is_atomic_a_failing_row_records_none(store_url: str) -> None:
    with open_store(store_url) as store:
        first = make_sample(0)
        store.record([first])
        batch = [make_sample(1), make_sample(2), replace(make_sample(3), id=first.id)]
        with pytest.raises(StoreError):
            store.record(batch)
        assert store.count() == 1
        store.record([make_sample(4)])  # the store stays usable after a failed batch
        assert store.count() == 2


def test_lookup_returns_the_latest_raced_row_never_a_cached_copy(store_url: str) -> None:
    with open_store(store_url) as store:
        old = make_sample(1, key="k", created_at=1.0, features=True)
        new = make_sample(2, key="k", created_at=2.0, features=True)
        copy = replace(new, id=Sample.new_id(), created_at=3.0, cached_from=new.id,
                       features=None)
        store.record([old, new, copy])
        assert store.lookup("k") == new
        assert store.lookup("missing") is None


def test_samples_in_insertion_order_filtered_by_exploration_with_origin_features(
        store_url: str) -> None:
    with open_store(store_url) as store:
        origin = make_sample(0, exploration="a", features=True)
        cached = replace(origin, id=Sample.new_id(), created_at=origin.created_at + 5,
                         exploration="b", cached_from=origin.id, features=None)
        other = make_sample(3, exploration="a")
        store.record([origin, other])
        store.record([cached])
        assert [s.id for s in store.samples()] == [origin.id, other.id, cached.id]
        assert [s.id for s in store.samples("a")] == [origin.id, other.id]
        (b,) = store.samples("b")
        assert b.cached_from == origin.id and b.features == origin.features
        assert store.get(cached.id).features == origin.features  # type: ignore[union-attr]


def test_export_frame_is_the_same_on_every_backend(store_url: str, tmp_path: Path) -> None:
    with open_store(store_url) as store:
        store.record([make_sample(i, features=i == 1) for i in range(3)])
        frame = samples_frame(store, features=True)
    assert tuple(frame.columns[:len(BASE_COLUMNS)]) == BASE_COLUMNS
    assert list(frame["request_id"]) == ["r0", "r1", "r2"]
    assert frame["Prog1_1_1_1"].notna().sum() == 1
    assert frame.loc[1, "Prog1_1_1_1"] == feature_record(1).attacker_costs[0, 0, 0, 0]
    assert frame.loc[1, "w2"] == make_sample(1).case.weights[1]
    out = tmp_path / "samples.parquet"
    done = subprocess.run([sys.executable, "-m", "racebound", "samples", "export", "--store",
                           store_url, "--format", "parquet", "--out", str(out), "--features"],
                          check=False, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    exported = pd.read_parquet(out)
    assert list(exported["sample_id"]) == list(frame["sample_id"])
    assert exported.shape == frame.shape


def test_concurrent_openers_and_writers_share_one_store(store_url: str) -> None:
    """Schema creation is idempotent under concurrency and ids stay unique: 6 stores
    opened at once (as 6 server processes would), each writing 40 rows in batches."""
    start = threading.Barrier(6)

    def writer(w: int) -> list[str]:
        start.wait()
        with open_store(store_url) as store:
            ids = []
            for b in range(8):
                batch = [make_sample(w * 100 + b * 5 + j) for j in range(5)]
                store.record(batch)
                ids += [s.id for s in batch]
            return ids

    with ThreadPoolExecutor(6) as pool:
        written = [i for ids in pool.map(writer, range(6)) for i in ids]
    with open_store(store_url) as store:
        stored = [s.id for s in store.samples()]
    assert len(written) == 240 and sorted(stored) == sorted(written)


def test_identical_request_on_a_second_server_is_served_from_the_shared_store(
        store_url: str) -> None:
    async def ask(url: str, rid: str) -> dict[str, Any]:
        async with connect(url) as ws:
            await ws.send(json.dumps(run_msg(rid, [1.0, 0.35, 0.15])))
            return dict(json.loads(await asyncio.wait_for(ws.recv(), 60)))

    with ServerThread(store_url, limits=SMALL, workers=1) as a, \
            ServerThread(store_url, limits=SMALL, workers=1) as b:
        first = asyncio.run(ask(a.url, "on-a"))
        second = asyncio.run(ask(b.url, "on-b"))
    assert first["type"] == second["type"] == "result"
    assert not first["cached"] and second["cached"]
    assert second["cached_from"] == first["sample_id"]
    assert second["classifications"] == first["classifications"]
    with open_store(store_url) as store:
        assert store.count() == 2


def test_unreachable_postgres_is_a_store_error_naming_it_without_password() -> None:
    t0 = time.monotonic()
    with pytest.raises(StoreError) as err:
        open_store("postgresql://u:secret@127.0.0.1:1/db")
    assert "secret" not in str(err.value) and "127.0.0.1:1" in str(err.value)
    assert time.monotonic() - t0 < 15


def test_many_openers_of_a_new_sqlite_store_at_once_all_succeed(tmp_path: Path) -> None:
    """Switching a new file to WAL while another connection does can fail at once with
    "database is locked" (SQLite skips its busy handler there); opening retries it.
    (Without the retry about one round in 150 fails here.)"""
    for trial in range(200):
        path = tmp_path / f"new{trial}.sqlite"
        start = threading.Barrier(8)

        def opener() -> int:
            start.wait()
            with open_store(path) as store:
                return store.count()
        with ThreadPoolExecutor(8) as pool:
            assert list(pool.map(lambda _: opener(), range(8))) == [0] * 8
