"""The sample log as a pandas table: one row per sample, features as named columns."""

from __future__ import annotations

import json
from typing import IO, Any

import numpy as np
import pandas as pd

from sim.wire import Outcome

from .errors import ServerError, StoreError
from .store import SampleStore, sample_features

#: Columns of the exported table before any feature columns.
BASE_COLUMNS = (
    "sample_id", "created_at", "client", "request_id", "exploration", "phase", "scenario",
    "planner", "solver", "cost_structure", "weights", "metrics", "pass", "bounds",
    "collision", "decided", "stopped_early", "passed", "out_of_bounds", "collided",
    "min_distance", "lead_fraction", "realised_costs", "adjustments", "duration_ms",
    "cached", "cached_from", "fingerprint", "rules")


def _outcome_columns(o: Outcome) -> dict[str, Any]:
    """The outcome's wire fields as export columns: ``collision`` (the outcome) is
    ``collided`` here, beside the classification columns pass / bounds / collision."""
    columns = o.to_wire()
    return {"passed": columns["passed"], "out_of_bounds": columns["out_of_bounds"],
            "collided": columns["collision"], "min_distance": columns["min_distance"],
            "lead_fraction": columns["lead_fraction"],
            "realised_costs": json.dumps(columns["realised_costs"]),
            "adjustments": columns["adjustments"]}


def samples_frame(store: SampleStore, features: bool = False,
                  exploration: str | None = None) -> pd.DataFrame:
    """The log as a DataFrame. Weights are also split into ``w1..wg`` columns; with
    ``features`` each recorded feature is a float column named as in the paper
    (``Prog1_1_1_1`` ...), NaN where a sample has no such feature (early stop). Features
    the log did not keep are recomputed from the logged sample (see
    :func:`~server.store.sample_features`); ``frame.attrs["features_unavailable"]``
    counts the samples whose features could not be recomputed (another model version)."""
    rows: list[dict[str, Any]] = []
    feature_blocks: list[tuple[int, tuple[str, ...], np.ndarray]] = []
    unavailable = 0
    for i, s in enumerate(store.samples(exploration)):
        row = {"sample_id": s.id, "created_at": pd.Timestamp(s.created_at, unit="s", tz="UTC"),
               "client": s.client, "request_id": s.request_id, "exploration": s.exploration,
               "phase": s.phase, "scenario": s.scenario, "planner": s.planner,
               "solver": s.solver, "cost_structure": s.cost_structure,
               "weights": json.dumps(list(s.weights)), "metrics": ",".join(s.metrics),
               **s.classifications, "decided": ",".join(s.decided),
               "stopped_early": s.stopped_early, **_outcome_columns(s.outcome),
               "duration_ms": s.duration_ms,
               "cached": s.cached_from is not None, "cached_from": s.cached_from,
               "fingerprint": s.fingerprint, "rules": s.rules}
        for j, w in enumerate(s.weights, 1):
            row[f"w{j}"] = w
        rows.append(row)
        if features:
            try:
                rec = sample_features(s)
            except StoreError:
                unavailable += 1
                continue
            feature_blocks.append((i, rec.names(), rec.flat()))
    frame = pd.DataFrame(rows, columns=None if rows else list(BASE_COLUMNS))
    frame.attrs["features_unavailable"] = unavailable
    if not features or not feature_blocks:
        return frame
    # Group rows by their feature name tuple (same rounds run) to build dense blocks.
    groups: dict[tuple[str, ...], list[tuple[int, np.ndarray]]] = {}
    for i, names, values in feature_blocks:
        groups.setdefault(names, []).append((i, values))
    parts = []
    for names, members in sorted(groups.items(), key=lambda kv: -len(kv[0])):
        index = [i for i, _ in members]
        parts.append(pd.DataFrame(np.stack([v for _, v in members]), index=index,
                                  columns=list(names)))
    feats = pd.concat(parts, axis=0, sort=False).reindex(range(len(frame)))
    out = pd.concat([frame, feats], axis=1)
    out.attrs["features_unavailable"] = unavailable
    return out


def export_table(frame: pd.DataFrame, fmt: str, out: str | IO[str]) -> None:
    """Write ``frame`` as parquet (path only), csv or jsonl (path or text stream)."""
    if fmt == "parquet":
        frame.to_parquet(out, index=False)
    elif fmt == "csv":
        frame.to_csv(out, index=False)
    elif fmt == "jsonl":
        frame.to_json(out, orient="records", lines=True, date_format="iso")
    else:
        raise ServerError(f"unknown export format {fmt!r}; use parquet, csv or jsonl")


__all__ = ["BASE_COLUMNS", "export_table", "samples_frame"]
