"""The sample store interface, the cache key and ``racebound samples export``."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import pandas as pd
import pytest

import sim
from analysis.cli import main as racebound
from server import SampleStore, StoreError, open_store
from server.export import samples_frame
from server.store import Sample, cache_key, decode_features, encode_features

pytestmark = pytest.mark.timeout(60)


def sample(i: int, features: bytes | None = None, cached_from: str | None = None,
           key: str = "k") -> Sample:
    return Sample(id=f"s{i}", created_at=1000.0 + i, cache_key=key, fingerprint="fp",
                  client="127.0.0.1:1", request_id=f"r{i}", exploration="e1", phase="surface",
                  scenario="inside_edge", planner="scalar", solver=None, cost_structure="radial",
                  weights=(1.0, 0.1 * i, 0.25), metrics=("pass",), features_requested=True,
                  cls_pass=True, cls_bounds=False, cls_collision=True, decided=("pass",),
                  stopped_early=True, passed=True, out_of_bounds=True, collision=False,
                  min_distance=3.5, lead_fraction=0.25, realised_costs=(1.0, 2.0, 3.0),
                  adjustments=0, duration_ms=1.5, cached_from=cached_from, features=features)


def test_record_get_lookup_round_trip_exactly(tmp_path: Path) -> None:
    with open_store(tmp_path / "a.sqlite") as store:
        assert isinstance(store, SampleStore) and store.count() == 0
        store.record([sample(1), sample(2, key="other")])
        store.record([sample(3, cached_from="s1")])
        assert store.get("s1") == sample(1) and store.count() == 3
        assert store.lookup("k") == sample(1)  # the cached row is never a cache source
        assert store.lookup("missing") is None
        assert [s.id for s in store.samples()] == ["s1", "s2", "s3"]
        assert store.integrity_check() == "ok"  # type: ignore[attr-defined]


def test_cached_rows_read_their_origins_features(tmp_path: Path) -> None:
    blob = encode_features(sim.run_race(features=True, stop_when_decided=["pass"])
                           .features.to_arrays())  # type: ignore[union-attr]
    with open_store(f"sqlite:///{tmp_path / 'b.sqlite'}") as store:
        store.record([sample(1, features=blob), sample(2, cached_from="s1")])
        got = store.get("s2")
        assert got is not None and got.features == blob and got.cached_from == "s1"


def test_duplicate_id_rolls_back_the_whole_batch(tmp_path: Path) -> None:
    with open_store(tmp_path / "c.sqlite") as store:
        store.record([sample(1)])
        with pytest.raises(StoreError):
            store.record([sample(2), sample(1)])
        assert store.count() == 1


def test_open_store_dispatch(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="PostgreSQL"):
        open_store("postgresql://localhost/racebound")
    with pytest.raises(StoreError, match="unsupported"):
        open_store("mysql://x/y")
    (tmp_path / "a-file").write_text("x")
    with pytest.raises(StoreError, match="cannot open"):
        open_store(tmp_path / "a-file" / "s.sqlite")  # parent is a file


def test_cache_key_is_exact_and_canonical() -> None:
    base = cache_key("fp", "s", "scalar", None, "radial", (1.0, 0.25, 0.25), ("pass", "bounds"),
                     False)
    assert base == cache_key("fp", "s", "scalar", None, "radial", [1, 0.25, 0.25],
                             ["bounds", "pass"], False)
    for changed in [("fp2", "s", "scalar", None, "radial", (1.0, 0.25, 0.25), ("pass", "bounds"), False),
                    ("fp", "s", "scalar", None, "radial", (1.0, 0.25, 0.25 + 1e-16), ("pass", "bounds"), False),
                    ("fp", "s", "vector", "fast", "radial", (1.0, 0.25, 0.25), ("pass", "bounds"), False),
                    ("fp", "s", "scalar", None, "linear", (1.0, 0.25, 0.25), ("pass", "bounds"), False),
                    ("fp", "s", "scalar", None, "radial", (1.0, 0.25, 0.25), ("pass",), False),
                    ("fp", "s", "scalar", None, "radial", (1.0, 0.25, 0.25), ("pass", "bounds"), True)]:
        assert cache_key(*changed) != base  # type: ignore[arg-type]


def test_features_are_compact_and_lossless() -> None:
    rec = sim.run_race(features=True).features
    assert rec is not None
    blob = encode_features(rec.to_arrays())
    assert len(blob) < 8 * len(rec.flat()) / 3  # well under the raw float64 size
    assert decode_features(blob) == rec


@pytest.fixture()
def filled(tmp_path: Path) -> Path:
    path = tmp_path / "export.sqlite"
    full = sim.run_race(features=True).features
    short = sim.run_race(features=True, stop_when_decided=["pass"]).features
    with open_store(path) as store:
        store.record([sample(1, features=encode_features(full.to_arrays())),  # type: ignore[union-attr]
                      sample(2, features=encode_features(short.to_arrays())),  # type: ignore[union-attr]
                      sample(3), sample(4, cached_from="s1")])
    return path


def test_export_frame_has_paper_named_feature_columns(filled: Path) -> None:
    with open_store(filled) as store:
        frame = samples_frame(store, features=True)
    assert len(frame) == 4 and list(frame["sample_id"]) == ["s1", "s2", "s3", "s4"]
    assert {"Prog1_1_1_1", "Bound2_9_9_30", "State1_x_1", "State2_beta_30", "w1", "w3",
            "pass", "phase"} <= set(frame.columns)
    assert frame.loc[0, "Prog1_1_1_1"] == frame.loc[3, "Prog1_1_1_1"]  # cached: origin's
    assert pd.isna(frame.loc[1, "Prog1_1_1_30"]) and pd.isna(frame.loc[2, "Prog1_1_1_1"])
    assert list(frame["cached"]) == [False, False, False, True]


@pytest.mark.parametrize("fmt", ["parquet", "csv", "jsonl"])
def test_samples_export_cli(filled: Path, tmp_path: Path, fmt: str) -> None:
    out = tmp_path / f"out.{fmt}"
    assert racebound(["samples", "export", "--store", str(filled), "--format", fmt,
                      "--out", str(out), "--features"]) == 0
    if fmt == "parquet":
        frame = pd.read_parquet(out)
    elif fmt == "csv":
        frame = pd.read_csv(out)
    else:
        frame = pd.read_json(out, lines=True)
    assert len(frame) == 4 and "Prox2_3_4_5" in frame.columns
    assert frame["Prog1_1_1_1"].notna().sum() == 3


def test_samples_export_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                            ) -> None:
    with pytest.raises(SystemExit) as info:
        racebound(["samples", "export", "--store", str(tmp_path / "none.sqlite"),
                   "--format", "csv"])
    assert info.value.code == 2 and "no sample log" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        racebound(["samples", "export", "--store", str(tmp_path / "x"), "--format", "parquet"])


def test_serve_schema_prints_every_message(capsys: pytest.CaptureFixture[str]) -> None:
    assert racebound(["serve", "--schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert set(schema["client"]) == {"describe", "run", "stats", "ping"}
    assert "busy" in schema["error_codes"]


def test_group_commit_write_cost_is_small(tmp_path: Path) -> None:
    """Measure: one committed row (WAL, synchronous=FULL) costs well under a race."""
    with open_store(tmp_path / "w.sqlite") as store:
        t0 = time.perf_counter()
        for i in range(50):
            store.record([sample(i)])
        per_row_ms = (time.perf_counter() - t0) / 50 * 1e3
    assert per_row_ms < 20, per_row_ms
