"""The authors' surrogate pipeline (docs/authors.md §5) in each of its readings
(:mod:`.readings`): as published, and with one correction at a time.

As published: per-round rows of the authors' table (states one step into the round),
z-scored (a constant column becomes 0); the attacker's action index as a regression
target; model selection by cross-validated RMSE among a decision tree, a random forest,
gradient boosting and XGBoost, all with library defaults and seed 791; the winner
refitted on all rows; path-dependent tree SHAP evaluated on the **raw** rows (the
authors' mistake: the model never saw inputs in those units); mean |SHAP| per feature
with the last column dropped; the entropy of the normalised means.

Readings that differ only in what SHAP explains share one fit, and no fit is made twice:
fits are cached under a digest of their training data (inputs and target) and the
selection protocol, SHAP values under the fit and the rows explained.
"""

from __future__ import annotations

import hashlib
import os
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from analysis.explain import importance as imp
from sim.errors import unknown_name

from analysis.explain.authors_table import PUBLISHED, AuthorsTable, authors_round_table
from analysis.errors import AnalysisError
from analysis.explain.features import RoundTable
from analysis.explain.surrogates.base import (CANDIDATES, FitCache, PipelineResult, RoundData,
                                              SelectionProtocol, SurrogatePipeline, Tick,
                                              r2_score, seeded_rows)
from analysis.explain.surrogates.readings import AS_PUBLISHED, Reading

#: The authors' seed (their PyCaret session id).
AUTHORS_SEED = 791
#: Candidate key -> shown name, in the authors' comparison order.
def make_regressor(kind: str, seed: int) -> Any:
    """A candidate regressor with its library's default hyperparameters (only the seed
    and the thread count are set; neither changes what a default model is)."""
    jobs = os.cpu_count() or 1
    if kind == "dt":
        from sklearn.tree import DecisionTreeRegressor
        return DecisionTreeRegressor(random_state=seed)
    if kind == "rf":
        from sklearn.ensemble import RandomForestRegressor
        return RandomForestRegressor(random_state=seed, n_jobs=jobs)
    if kind == "gbr":
        from sklearn.ensemble import GradientBoostingRegressor
        return GradientBoostingRegressor(random_state=seed)
    if kind == "xgb":
        try:
            from xgboost import XGBRegressor
        except ImportError:  # pragma: no cover - a declared dependency
            raise AnalysisError("the authors' pipeline needs xgboost (pip install "
                                "xgboost-cpu)") from None
        # one thread: on a shared 2-core machine XGBoost's OpenMP threads slow a fit
        # 4-6x (measured); results do not depend on the thread count
        return XGBRegressor(random_state=seed, n_jobs=1)
    raise AnalysisError(unknown_name("candidate model", kind, CANDIDATES))


def zscore(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Z, mean, scale): every column standardised with its population standard
    deviation; a constant column has scale 1 and so becomes 0."""
    mean = X.mean(axis=0)
    scale = X.std(axis=0)
    scale[scale == 0] = 1.0
    return (X - mean) / scale, mean, scale


@dataclass
class Selection:
    """The authors' model selection on one table: the winning kind, every candidate's
    cross-validated RMSE and its R^2 in each fold."""

    kind: str
    rmse: dict[str, float]
    fold_r2: dict[str, list[float]]
    seconds: float


@dataclass
class AuthorsFit:
    """The selected model fitted to one reading's inputs and target."""

    Z: np.ndarray
    model: Any
    model_kind: str
    selection_rmse: dict[str, float]
    cv_r2: float
    validation: str
    seconds: dict[str, float] = field(default_factory=dict)


def _prepared(X: np.ndarray, y: np.ndarray, protocol: SelectionProtocol, tick: Tick | None
              ) -> tuple[Tick, np.ndarray, np.ndarray]:
    """(tick, float target, z-scored inputs) of a table the protocol can fit.

    Raises:
        AnalysisError: too few rows, or a constant target.
    """
    y = np.asarray(y, dtype=np.float64)
    if len(y) < max(2 * protocol.folds, 8):
        raise AnalysisError(f"need at least {max(2 * protocol.folds, 8)} rounds, got {len(y)}")
    if np.ptp(y) == 0:
        raise AnalysisError(f"the attacker chose action {int(y[0])} in every round")
    return tick or (lambda _m: None), y, zscore(X)[0]


def _cv(Z: np.ndarray, y: np.ndarray, kind: str, *, seed: int,
        protocol: SelectionProtocol, step: Tick, folds: int | None = None
        ) -> tuple[list[float], list[float]]:
    """Per fold (RMSE, R^2) of ``kind`` in the protocol's K-fold CV on its (sampled)
    rows; ``folds``: only the first that many folds."""
    from sklearn.model_selection import KFold

    rows = seeded_rows(len(y), protocol.max_selection_rows, seed)
    splits = list(KFold(protocol.folds, shuffle=True, random_state=seed).split(rows))
    errs, fits = [], []
    for train, test in splits[:folds]:
        model = make_regressor(kind, seed).fit(Z[rows[train]], y[rows[train]])
        pred = model.predict(Z[rows[test]])
        errs.append(float(np.sqrt(np.mean((y[rows[test]] - pred) ** 2))))
        fits.append(r2_score(y[rows[test]], pred))
        step(f"{CANDIDATES[kind]} fold {len(errs)}/{protocol.folds}")
    return errs, fits


def select_model(X: np.ndarray, y: np.ndarray, *, seed: int, protocol: SelectionProtocol,
                 tick: Tick | None = None) -> Selection:
    """The authors' selection: z-score, the candidate with the lowest cross-validated
    RMSE wins (ties: the earlier candidate).

    Raises:
        AnalysisError: as :func:`_prepared`.
    """
    step, y, Z = _prepared(X, y, protocol, tick)
    start = time.perf_counter()
    rmse: dict[str, float] = {}
    fold_r2: dict[str, list[float]] = {}
    for kind in protocol.candidates:
        errs, fold_r2[kind] = _cv(Z, y, kind, seed=seed, protocol=protocol, step=step)
        rmse[kind] = float(np.mean(errs))
    best = min(protocol.candidates, key=lambda k: (rmse[k], protocol.candidates.index(k)))
    return Selection(best, rmse, fold_r2, time.perf_counter() - start)


def fit_selected(X: np.ndarray, y: np.ndarray, selection: Selection, *, seed: int,
                 protocol: SelectionProtocol, tick: Tick | None = None,
                 selected_here: bool = False) -> AuthorsFit:
    """The selected kind scored on one reading's rows (its R^2 in the protocol's
    validation folds of the selection's cross-validation: taken from ``selection`` when
    ``selected_here``, i.e. the selection ran on these very rows) and refitted on all of
    them.

    Raises:
        AnalysisError: as :func:`_prepared`.
    """
    step, y, Z = _prepared(X, y, protocol, tick)
    kind, scored = selection.kind, protocol.scored_folds
    start = time.perf_counter()
    if selected_here:
        fold_r2 = selection.fold_r2[kind][:scored]
        for _ in range(scored):
            step("validation shared with the selection")
    else:
        fold_r2 = _cv(Z, y, kind, seed=seed, protocol=protocol, step=step, folds=scored)[1]
    validated = time.perf_counter()
    model = make_regressor(kind, seed).fit(Z, y)
    step(f"{CANDIDATES[kind]} refitted on {len(y):,} rows")
    rows = len(seeded_rows(len(y), protocol.max_selection_rows, seed))
    if scored == protocol.folds:
        validation = (f"{protocol.folds}-fold CV R^2 of the selected model on {rows:,} "
                      f"rows (protocol {protocol.name})")
    else:
        held = rows // protocol.folds
        validation = (f"R^2 of the selected model on ~{held:,} held-out rows of a "
                      f"{rows:,}-row sample, trained on the other ~{rows - held:,} "
                      f"({scored} of {protocol.folds} folds; protocol {protocol.name})")
    return AuthorsFit(Z, model, kind, selection.rmse, float(np.nanmean(fold_r2)), validation,
                      {"validate": validated - start, "fit": time.perf_counter() - validated})


def tree_shap(model: Any, X: np.ndarray) -> np.ndarray:
    """Path-dependent tree SHAP values (rows, features) of a fitted tree regressor."""
    import shap

    return np.asarray(shap.TreeExplainer(model).shap_values(X, check_additivity=False),
                      dtype=np.float64)


def digest(*arrays: np.ndarray) -> str:
    """A short hash of arrays' shapes, types and bytes (the fit cache's key)."""
    h = hashlib.blake2b(digest_size=12)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.shape}{a.dtype}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


# ------------------------------------------------------------------ where tables come from

class TableSource(ABC):
    """The authors' table of one (rule set, planner, experiment) in each of its variants:
    states one step into the round or at its start; built once, shared by the readings."""

    label: str
    rules: str
    planner: str
    experiment: int

    def __init__(self) -> None:
        self._tables: dict[str, RoundTable] = {}

    def table(self, states: str) -> RoundTable:
        """The table with states ``"logged"`` (one step in) or ``"start"``.

        Raises:
            AnalysisError: this source cannot give those states.
        """
        if states not in self._tables:
            self._tables[states] = self._build(states)
        return self._tables[states]

    @abstractmethod
    def _build(self, states: str) -> RoundTable: ...

    def authors_target(self, table: RoundTable) -> np.ndarray:
        """The authors' own choice for each row of ``table`` (their published table).

        Raises:
            AnalysisError: there is none for these races.
        """
        raise AnalysisError("the authors' own choices come from their published table "
                            "(racebound report --authors-table FILE)")


class RunSource(TableSource):
    """The authors' table of racebound's races of one :class:`RoundData`."""

    def __init__(self, data: RoundData) -> None:
        super().__init__()
        self.data = data
        self.label, self.rules = data.label, data.rules
        self.planner, self.experiment = data.planner, data.experiment

    def _build(self, states: str) -> RoundTable:
        d = self.data
        return authors_round_table(d.features, d.races, objectives=d.objectives,
                                   experiment=d.experiment, states=states)

    def authors_target(self, table: RoundTable) -> np.ndarray:
        published = self.data.published_actions
        if published is None:
            return super().authors_target(table)
        if isinstance(published, str):
            raise AnalysisError(published)
        ours = pd.DataFrame({"key": table.keys, "round": table.rounds})
        merged = ours.merge(published, how="left", on=["key", "round"])
        if merged["attacker_action"].isna().any():
            raise AnalysisError("the authors' published table lacks some of these rounds")
        return merged["attacker_action"].to_numpy(np.int64)


class PublishedSource(TableSource):
    """One experiment of a table the authors published."""

    def __init__(self, authors: AuthorsTable, experiment: int) -> None:
        super().__init__()
        self.authors = authors
        self.rules, self.planner, self.experiment = PUBLISHED, authors.planner, experiment
        self.label = f"{PUBLISHED}/{authors.planner}/exp{experiment}"

    def _build(self, states: str) -> RoundTable:
        return self.authors.round_table(self.experiment, states)

    def authors_target(self, table: RoundTable) -> np.ndarray:
        return table.y  # the table's own target is the authors' choice


# ------------------------------------------------------------------ the pipeline

class AuthorsPipeline(SurrogatePipeline):
    """The authors' pipeline in one :class:`~.readings.Reading`."""

    def __init__(self, reading: Reading = AS_PUBLISHED) -> None:
        self.reading = reading
        self.name = reading.name
        self.description = (f"the authors' pipeline, {reading.changes}" if reading.changes
                            else "the authors' pipeline as published: regression on the "
                            "action index, z-scored inputs, CV-RMSE selection among four "
                            "tree models, SHAP on the raw rows, last column dropped")

    def steps(self, protocol: SelectionProtocol) -> int:
        return protocol.selection_steps() + protocol.fit_steps() + 1

    def applies(self, data: RoundData) -> bool:
        return self.reading.target != "authors" or data.published_actions is not None

    def explain(self, data: RoundData, *, seed: int = AUTHORS_SEED,
                protocol: SelectionProtocol | None = None, cache: FitCache | None = None,
                tick: Tick | None = None) -> PipelineResult:
        cache = {} if cache is None else cache
        source = cache.setdefault(("source", data.label), RunSource(data))
        return self.explain_source(source, seed=seed, protocol=protocol, cache=cache,
                                   tick=tick)

    def explain_source(self, source: TableSource, *, seed: int = AUTHORS_SEED,
                       protocol: SelectionProtocol | None = None,
                       cache: FitCache | None = None, tick: Tick | None = None
                       ) -> PipelineResult:
        """This reading of one table source (racebound's races or a published table)."""
        table = source.table(self.reading.states)
        target = self.reading.target
        if target == "chosen":
            y = table.y
        elif target == "lowest-twin":
            if table.lowest_twin is None:
                raise AnalysisError("twins cannot be named: the rounds' start states are "
                                    "not known")
            y = table.lowest_twin
        else:
            y = source.authors_target(table)
        published = source.table("logged")  # the model kind is selected on this
        res = self.explain_table(table, y=y, seed=seed, protocol=protocol, cache=cache,
                                 tick=tick, selection_on=(published.X, published.y))
        res.rules, res.planner, res.experiment = source.rules, source.planner, source.experiment
        return res

    def explain_table(self, table: RoundTable, *, y: np.ndarray | None = None,
                      seed: int = AUTHORS_SEED, protocol: SelectionProtocol | None = None,
                      cache: FitCache | None = None, tick: Tick | None = None,
                      selection_on: tuple[np.ndarray, np.ndarray] | None = None
                      ) -> PipelineResult:
        """This reading on a ready table (states as the table holds them); ``y``
        replaces the table's target (default: its own). The model kind is selected on
        ``selection_on`` (inputs, target: the table as published), default this table.

        Raises:
            AnalysisError: too few rows, or a constant target.
        """
        from analysis.explain.surrogates.base import FAST

        protocol = protocol or FAST
        cache = {} if cache is None else cache
        step = tick or (lambda _m: None)
        y = table.y if y is None else np.asarray(y, dtype=np.int64)
        sel_X, sel_y = selection_on if selection_on is not None else (table.X, y)
        sel_id = digest(sel_X, sel_y)
        sel_key = ("select", sel_id, seed, protocol.folds, protocol.max_selection_rows,
                   protocol.candidates)
        seconds: dict[str, float] = {}
        if sel_key in cache:
            selection = cache[sel_key]
            for _ in range(protocol.selection_steps()):
                step("selection shared with another reading")
        else:
            selection = cache[sel_key] = select_model(sel_X, sel_y, seed=seed,
                                                      protocol=protocol, tick=tick)
            seconds["select"] = selection.seconds
        data_id = digest(table.X, y)
        fit_key = ("fit", data_id, selection.kind, seed, protocol.folds,
                   protocol.max_selection_rows, protocol.scored_folds)
        if fit_key in cache:
            fit = cache[fit_key]
            for _ in range(protocol.fit_steps()):
                step("fit shared with another reading")
        else:
            fit = cache[fit_key] = fit_selected(table.X, y, selection, seed=seed,
                                                protocol=protocol, tick=tick,
                                                selected_here=data_id == sel_id)
            seconds.update(fit.seconds)
        rows = seeded_rows(len(y), protocol.max_explain_rows, seed + 1)
        shap_key = ("shap", fit_key, self.reading.shap_rows, protocol.max_explain_rows)
        inputs = table.X[rows] if self.reading.shap_rows == "raw" else fit.Z[rows]
        if shap_key in cache:
            values = cache[shap_key]
        else:
            start = time.perf_counter()
            values = cache[shap_key] = tree_shap(fit.model, inputs)
            seconds["shap"] = time.perf_counter() - start
        step(f"SHAP ({self.name}) on {len(rows):,} rows")
        explained_r2 = r2_score(y[rows], fit.model.predict(inputs))
        mean_abs = imp.mean_abs_shap(values)
        drop = self.reading.drop_last
        names, kept = imp.authors_aggregation(table.names, mean_abs, drop_last=drop)
        row_abs = imp.row_abs_shap(values)[:, :len(names)]
        return PipelineResult(
            self.name, "", "", 0, "R^2", fit.cv_r2, fit.validation, explained_r2,
            CANDIDATES[fit.model_kind], names, tuple(table.cars[:len(names)]), kept,
            dropped=table.names[-1] if drop else None,
            selection={CANDIDATES[k]: v for k, v in selection.rmse.items()},
            n_rows=len(y), n_explained=len(rows),
            by_round=imp.importance_by_row_round(row_abs, table.rounds[rows]),
            seconds=seconds, fit_id=data_id, target_changed=int((y != table.y).sum()))
