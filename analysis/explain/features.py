"""Feature matrices for the surrogates, read from a run directory's features table.

Per-round rows (action target) come straight from the long table; race-level rows
(pass, out of bounds, minimum distance) are the same numbers reshaped to one row per
race, with the paper's full names ``{column}_{round}`` (docs/model.md §5). The authors' own
per-round table is built in :mod:`analysis.explain.authors_table`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd

from analysis.errors import AnalysisError
from analysis.explain.importance import parse_feature_name
from analysis.rundir import FEATURE_ID_COLUMNS, RunDir

@dataclass(frozen=True)
class FeatureMatrix:
    """Rows of features with their names; ``keys`` are the race keys of the rows and
    ``rounds`` (per-round matrices only) the 1-based round of each row."""

    X: np.ndarray
    names: tuple[str, ...]
    keys: np.ndarray
    rounds: np.ndarray | None = None
    actions: np.ndarray | None = None


def round_features(run: RunDir, keys: Sequence[str] | None = None) -> FeatureMatrix:
    """One row per (race, round), sorted by race key then round, so that anything fitted
    on it does not depend on the order in which parallel workers finished."""
    frame = run.read("features", keys=keys).sort_values(["key", "round"], kind="stable",
                                                        ignore_index=True)
    columns = [c for c in frame.columns if c not in FEATURE_ID_COLUMNS]
    return FeatureMatrix(frame[columns].to_numpy(np.float32), tuple(columns),
                         frame["key"].to_numpy(), frame["round"].to_numpy(np.int64),
                         frame["attacker_action"].to_numpy(np.int64))


def wide_features(run: RunDir, keys: Sequence[str] | None = None) -> FeatureMatrix:
    """One row per race (every round side by side, the paper's ~15k names), for races
    that all ran the same number of rounds; rows follow ``keys`` when given."""
    long = round_features(run, keys)
    assert long.rounds is not None
    order = np.lexsort((long.rounds, long.keys))
    race_keys, starts, counts = np.unique(long.keys[order], return_index=True,
                                          return_counts=True)
    if len(set(counts.tolist())) > 1:
        raise AnalysisError("races ran different numbers of rounds; a wide matrix needs "
                            "full races (run the grid without early stopping)")
    rounds = int(counts[0]) if len(counts) else 0
    X = long.X[order].reshape(len(race_keys), rounds * long.X.shape[1])
    names = wide_names(long.names, rounds)
    if keys is not None:
        index = {k: i for i, k in enumerate(race_keys)}
        missing = [k for k in keys if k not in index]
        if missing:
            raise AnalysisError(f"{len(missing)} race(s) have no features, e.g. {missing[0]}")
        pick = np.array([index[k] for k in keys], dtype=np.int64)
        X, race_keys = X[pick], race_keys[pick]
    return FeatureMatrix(X, names, race_keys)


def wide_names(columns: Sequence[str], rounds: int) -> tuple[str, ...]:
    """``{column}_{r}`` for r = 1..rounds, round-major (the order of a reshaped table and
    of :meth:`sim.FeatureRecord.names`)."""
    return tuple(f"{c}_{r}" for r in range(1, rounds + 1) for c in columns)


# ------------------------------------------------------------------ per-round tables

DEFENDER, ATTACKER = "defender", "attacker"


@dataclass(frozen=True)
class RoundTable:
    """Per-round rows for an action surrogate.

    Attributes:
        X: (rows, features) float64 inputs, columns in ``names`` order.
        names: feature names (the table's own naming scheme).
        cars: per feature, the car it describes (``"attacker"``, ``"defender"``) or
            ``None`` (e.g. the scenario).
        y: the attacker's chosen action (0-8) per row.
        keys: race key per row (rows of one race share it).
        rounds: 1-based round per row.
        lowest_twin: per row, the lowest action index that drives the same motion as
            ``y`` in that round (:func:`analysis.explain.authors_table.lowest_twins`), or None
            when the table cannot tell.
    """

    X: np.ndarray
    names: tuple[str, ...]
    cars: tuple[str | None, ...]
    y: np.ndarray
    keys: np.ndarray
    rounds: np.ndarray
    lowest_twin: np.ndarray | None = None

    def label(self, index: int) -> str:
        """A feature's name with its car, e.g. ``State1_v (defender)``."""
        car = self.cars[index]
        return f"{self.names[index]} ({car})" if car else self.names[index]


def racebound_round_table(features: pd.DataFrame, races: pd.DataFrame) -> RoundTable:
    """racebound's own per-round rows: the attacker's weights ``theta*`` (from the races
    table), then every per-round feature with racebound's names (1 = attacker, SI units),
    sorted by race key then round."""
    frame = features.sort_values(["key", "round"], kind="stable", ignore_index=True)
    theta_cols = sorted(c for c in races.columns if c.startswith("theta"))
    weights = races.set_index("key").loc[frame["key"], theta_cols].to_numpy(np.float64)
    columns = [c for c in frame.columns if c not in FEATURE_ID_COLUMNS]
    names = (*theta_cols, *columns)
    cars: list[str | None] = [ATTACKER] * len(theta_cols)
    for c in columns:
        parts = parse_feature_name(c)
        cars.append(None if parts is None else (ATTACKER if parts["player"] == 1 else DEFENDER))
    X = np.hstack([weights, frame[columns].to_numpy(np.float64)])
    return RoundTable(X, names, tuple(cars), frame["attacker_action"].to_numpy(np.int64),
                      frame["key"].to_numpy(), frame["round"].to_numpy(np.int64))
