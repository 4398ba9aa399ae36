"""The sample log as a pandas table: one row per sample, features as named columns."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import IO, Any

import numpy as np
import pandas as pd

from racebound.sim.wire import Outcome

from .errors import RaceError, ServerError, StoreError
from .runners.base import RaceRunner
from .store import Sample, SampleStore, check_replay, decode_features, replay_case

#: Columns of the exported table before any feature columns.
BASE_COLUMNS = (
    "sample_id", "created_at", "client", "request_id", "exploration", "phase", "scenario",
    "planner", "solver", "cost_structure", "weights", "metrics", "pass", "bounds",
    "collision", "decided", "stopped_early", "passed", "out_of_bounds", "collided",
    "min_distance", "lead_fraction", "realised_costs", "adjustments", "duration_ms",
    "cached", "cached_from", "fingerprint", "rules")


#: The outcome column that each classification is read from.
OUTCOME_OF = {"pass": "passed", "bounds": "out_of_bounds", "collision": "collided"}
#: Columns that hold a list of numbers: lists in Parquet and JSONL, JSON text in CSV.
LIST_COLUMNS = ("weights", "realised_costs")
#: Columns that are true, false or null (an outcome the race stopped before deciding).
DECIDED_COLUMNS = (*OUTCOME_OF, *OUTCOME_OF.values())


def _outcome_columns(o: Outcome, decided: tuple[str, ...]) -> dict[str, Any]:
    """The outcome's wire fields as export columns: ``collision`` (the outcome) is
    ``collided`` here, beside the classification columns pass / bounds / collision.
    A classification the race stopped before deciding is None, and so is its outcome
    (what it was when the race stopped says nothing)."""
    columns = o.to_wire()
    out = {"passed": columns["passed"], "out_of_bounds": columns["out_of_bounds"],
           "collided": columns["collision"], "min_distance": columns["min_distance"],
           "lead_fraction": columns["lead_fraction"],
           "realised_costs": [float(c) for c in columns["realised_costs"]],
           "adjustments": columns["adjustments"]}
    for metric, column in OUTCOME_OF.items():
        if metric not in decided:
            out[column] = None
    return out


def samples_frame(store: SampleStore, features: bool = False,
                  exploration: str | None = None,
                  runner: Callable[[], RaceRunner] | None = None) -> pd.DataFrame:
    """The log as a DataFrame. Weights are also split into ``w1..wg`` columns; with
    ``features`` each recorded feature is a float column named as in the paper
    (``Prog1_1_1_1`` ...), NaN where a sample has no such feature (early stop). Features
    the log did not keep are recomputed by racing the logged sample again (races are
    deterministic) on ``runner`` (a function building a
    :class:`~server.runners.base.RaceRunner`; default: this process, one race at a time);
    ``frame.attrs["features_unavailable"]`` counts the samples whose features could not
    be recomputed (another model version, or inputs the running code refuses)."""
    rows: list[dict[str, Any]] = []
    feature_blocks: list[tuple[int, tuple[str, ...], np.ndarray]] = []
    replays: list[tuple[int, Sample]] = []
    for i, s in enumerate(store.samples(exploration)):
        case = s.case
        row = {"sample_id": s.id, "created_at": pd.Timestamp(s.created_at, unit="s", tz="UTC"),
               "client": s.client, "request_id": s.request_id, "exploration": s.exploration,
               "phase": s.phase, "scenario": case.scenario, "planner": case.planner,
               "solver": case.solver, "cost_structure": case.cost_structure,
               "weights": [float(w) for w in case.weights], "metrics": ",".join(case.metrics),
               **{m: (c if m in s.decided else None) for m, c in s.classifications.items()},
               "decided": ",".join(s.decided),
               "stopped_early": s.stopped_early, **_outcome_columns(s.outcome, s.decided),
               "duration_ms": s.duration_ms,
               "cached": s.cached_from is not None, "cached_from": s.cached_from,
               "fingerprint": s.fingerprint, "rules": case.rules}
        for j, w in enumerate(case.weights, 1):
            row[f"w{j}"] = w
        rows.append(row)
        if features:
            if s.features is not None:
                rec = decode_features(s.features)
                feature_blocks.append((i, rec.names(), rec.flat()))
            else:
                replays.append((i, s))
    recomputed, unavailable = _recompute(replays, runner)
    feature_blocks.extend(recomputed)
    feature_blocks.sort(key=lambda block: block[0])
    frame = pd.DataFrame(rows, columns=None if rows else list(BASE_COLUMNS))
    for column in DECIDED_COLUMNS:  # true / false / null, not object
        if column in frame:
            frame[column] = frame[column].astype("boolean")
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


def _recompute(replays: list[tuple[int, Sample]], runner: Callable[[], RaceRunner] | None
               ) -> tuple[list[tuple[int, tuple[str, ...], np.ndarray]], int]:
    """Race the samples of ``replays`` (row index, sample) again for their features:
    the feature blocks of those that reproduce, and how many do not."""
    from racebound.sim import ConfigError, DEFAULT_CONFIG

    from .runners.batch import run_cases
    from .runners.cluster import ClusterLost

    blocks: list[tuple[int, tuple[str, ...], np.ndarray]] = []
    todo: list[tuple[int, Sample]] = []
    unavailable = 0
    for i, s in replays:
        try:  # a sample of another model version is not raced in vain
            check_replay(s, DEFAULT_CONFIG.fingerprint(s.case.rules))
        except (StoreError, ConfigError):
            unavailable += 1
            continue
        todo.append((i, s))
    if runner is None:
        from .runners.inline import InlineRunner

        runner = InlineRunner
    for index, answer in run_cases(runner, [replay_case(s) for _, s in todo],
                                   features="record"):
        i, s = todo[index]
        if isinstance(answer, ClusterLost):
            raise answer  # the cluster is gone: no feature is unavailable for that
        if isinstance(answer, RaceError):
            unavailable += 1
            continue
        try:
            check_replay(s, answer.fingerprint)
        except StoreError:
            unavailable += 1
            continue
        rec = answer.feature_record()
        assert rec is not None
        blocks.append((i, rec.names(), rec.flat()))
    return blocks, unavailable


def export_table(frame: pd.DataFrame, fmt: str, out: str | os.PathLike[str] | IO[str]
                 ) -> None:
    """Write ``frame`` as parquet (path only), csv or jsonl (path or text stream).

    Parquet and JSONL hold :data:`LIST_COLUMNS` as lists of numbers, CSV as JSON text;
    an undecided outcome is null in all three (empty in CSV). JSONL writes each float
    as the shortest text that reads back as the same float (``repr``), so the weights
    are exact."""
    if fmt == "parquet":
        frame.to_parquet(out, index=False)
    elif fmt == "csv":
        text = frame.copy()
        for column in LIST_COLUMNS:
            if column in text:
                text[column] = [json.dumps(v) for v in text[column]]
        text.to_csv(out, index=False)
    elif fmt == "jsonl":
        if isinstance(out, (str, os.PathLike)):
            with open(out, "w", encoding="utf-8") as handle:
                _write_jsonl(frame, handle)
        else:
            _write_jsonl(frame, out)
    else:
        raise ServerError(f"unknown export format {fmt!r}; use parquet, csv or jsonl")


def _write_jsonl(frame: pd.DataFrame, out: IO[str]) -> None:
    # pandas' to_json rounds floats to 10 digits; json.dumps writes repr (shortest
    # round-trip). NaN (a feature a round never had) and NA become null.
    columns = list(frame.columns)
    for row in frame.itertuples(index=False, name=None):
        out.write(json.dumps({c: _json_value(v) for c, v in zip(columns, row)},
                             allow_nan=False) + "\n")


def _json_value(value: Any) -> Any:
    if isinstance(value, pd.Timestamp):
        return value.isoformat(timespec="milliseconds").replace("+00:00", "Z")
    if isinstance(value, (list, tuple)):
        return [_json_value(v) for v in value]
    if value is None or value is pd.NA or value is pd.NaT:
        return None
    if isinstance(value, (float, np.floating)):
        return None if not np.isfinite(value) else float(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    return value


__all__ = ["BASE_COLUMNS", "export_table", "samples_frame"]
