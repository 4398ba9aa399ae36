"""Feature logging as a cache: every logged sample stays explainable after its feature
blob is gone (the race is recomputed when the fingerprint matches), and the default log
keeps at most 2 kB per sample."""

from __future__ import annotations

import asyncio
import sqlite3
from functools import partial

import numpy as np
import pandas as pd
import pytest

from analysis.explain.boundary_explain import explain_store
from analysis.campaigns.explore import ExplorationSpec, explore_many
from sembas_client.config import ExplorerConfig
from server import open_store
from server.errors import StoreError
from server.export import samples_frame
from server.runners.pool import ProcessRunner
from server.store import check_replay
from sim import DEFAULT_CONFIG
from cli_support import racebound

pytestmark = pytest.mark.timeout(300)

SPEC = ExplorationSpec.of("inside_edge", "scalar", "pass",
                       config=ExplorerConfig.with_lookahead(4, boundary_points=25,
                                                            max_global_samples=100))


def _store_bytes(path) -> int:
    return sum(p.stat().st_size for p in path.parent.glob(path.name + "*"))


def test_default_log_is_small_and_blobs_are_only_a_cache(tmp_path):
    light, blobs = tmp_path / "light", tmp_path / "blobs"
    result, _ = asyncio.run(explore_many([SPEC], light, workers=2))
    asyncio.run(explore_many([SPEC.with_case(features=True)], blobs, workers=2))
    with open_store(light / "samples.sqlite") as store:
        rows = list(store.samples())
    assert rows and all(s.features is None for s in rows)
    per_sample = _store_bytes(light / "samples.sqlite") / len(rows)
    assert per_sample <= 2048, f"{per_sample:.0f} bytes per sample"
    with open_store(blobs / "samples.sqlite") as store:
        with_blobs = list(store.samples())
    assert all(s.features is not None for s in with_blobs)
    # Same races either way: the features the export recomputes equal the stored ones
    # exactly. The record's samples are in both logs (the record depends on the seed and
    # K only); a request the explorer abandoned in flight may have raced in one run only.
    with open_store(light / "samples.sqlite") as store:
        recomputed = samples_frame(store, features=True)
    with open_store(blobs / "samples.sqlite") as store:
        decoded = samples_frame(store, features=True)
    assert recomputed.attrs["features_unavailable"] == 0
    record = result.records[SPEC.name]
    points = [tuple(float(w) for w in SPEC.domain.to_weights(s.point))
              for s in record.samples][:40]

    def at_points(frame: pd.DataFrame) -> pd.DataFrame:
        keyed = frame.assign(point=[tuple(w) for w in frame["weights"]])
        return keyed.drop_duplicates("point", keep="last").set_index("point").loc[points]

    feature_cols = [c for c in decoded.columns if c.startswith(("Prog", "Bound", "Prox"))]
    assert feature_cols
    pd.testing.assert_frame_equal(at_points(recomputed)[feature_cols],
                                  at_points(decoded)[feature_cols])


def test_explain_a_store_after_its_feature_blobs_are_gone(tmp_path):
    asyncio.run(explore_many([SPEC.with_case(features=True)], tmp_path, workers=2))
    path = tmp_path / "samples.sqlite"
    with open_store(path) as store:
        before = samples_frame(store, features=True)
    explained_before = explain_store(path)
    with sqlite3.connect(path) as conn:
        assert conn.execute("SELECT COUNT(*) FROM samples WHERE features IS NOT NULL"
                            ).fetchone()[0] > 0
        conn.execute("UPDATE samples SET features = NULL")
    with sqlite3.connect(path) as conn:
        conn.execute("VACUUM")
        assert conn.execute("SELECT COUNT(*) FROM samples WHERE features IS NOT NULL"
                            ).fetchone()[0] == 0
    with open_store(path) as store:
        after = samples_frame(store, features=True)
        pooled = samples_frame(store, features=True, runner=partial(ProcessRunner, 2))
    assert after.attrs["features_unavailable"] == 0
    feature_cols = [c for c in before.columns if c.startswith("Prog")]
    assert feature_cols
    pd.testing.assert_frame_equal(before[feature_cols], after[feature_cols])
    pd.testing.assert_frame_equal(pooled, after)  # recomputed on 2 worker processes
    exported = tmp_path / "export.parquet"
    done = racebound("samples", "export", "--store", str(path), "--features", "--workers", "2",
                     "--out", str(exported))
    assert done.returncode == 0, done.stderr
    table = pd.read_parquet(exported)
    np.testing.assert_array_equal(table[feature_cols].to_numpy(), after[feature_cols].to_numpy())
    bad = racebound("samples", "export", "--store", str(path), "--features", "--workers", "0",
                    "--out", str(exported))
    assert bad.returncode == 2 and "--workers" in bad.stderr and "Traceback" not in bad.stderr
    explained_after = explain_store(path)
    assert [e.exploration for e in explained_after] == [e.exploration
                                                        for e in explained_before]
    for a, b in zip(explained_before, explained_after):
        assert a.samples == b.samples and a.rounds == b.rounds
        assert a.features is not None and b.features is not None
        assert a.features.names == b.features.names and not b.features.skipped
        # the surrogates see the same data, so (seeded) they explain it identically
        np.testing.assert_array_equal(a.features.importance, b.features.importance)


def test_a_sample_of_another_model_version_is_reported_not_guessed(tmp_path):
    asyncio.run(explore_many([SPEC], tmp_path, workers=1))
    path = tmp_path / "samples.sqlite"
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE samples SET fingerprint = '0000000000000000' WHERE rowid = 1")
    with open_store(path) as store:
        rows = list(store.samples())
        odd = next(s for s in rows if s.fingerprint == "0000000000000000")
        with pytest.raises(StoreError, match="another model version"):
            check_replay(odd, DEFAULT_CONFIG.fingerprint(odd.case.rules))
        frame = samples_frame(store, features=True)
    assert frame.attrs["features_unavailable"] == 1
