"""The authors' surrogate pipeline as they ran it (AUTHORS_RULES.md section 5).

Per-round rows of the authors' table, z-scored (a constant column becomes 0); the
attacker's action index as a regression target; model selection by cross-validated
RMSE among a decision tree, a random forest, gradient boosting and XGBoost, all with
library defaults and seed 791; the winner refitted on all rows; path-dependent tree
SHAP evaluated on the **raw** rows (the authors' mistake: the model never saw inputs in
those units); mean |SHAP| per feature with the last column dropped; the entropy of the
normalised means.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import importance as imp
from sim.errors import unknown_name

from ..errors import AnalysisError
from ..features import RoundTable, authors_round_table
from .base import (FitCache, PipelineResult, RoundData, SelectionProtocol, SurrogatePipeline,
                   Tick, r2_score, seeded_rows)

#: The authors' seed (their PyCaret session id).
AUTHORS_SEED = 791
#: Candidate key -> shown name, in the authors' comparison order.
CANDIDATES: dict[str, str] = {"dt": "decision tree", "rf": "random forest",
                              "gbr": "gradient boosting", "xgb": "XGBoost"}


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
class AuthorsFit:
    """The authors' surrogate fitted on one table (shared by both readings)."""

    table: RoundTable
    Z: np.ndarray
    model: Any
    model_kind: str
    selection_rmse: dict[str, float]
    cv_r2: float
    validation: str
    seconds: dict[str, float] = field(default_factory=dict)


def select_and_fit(table: RoundTable, *, seed: int, protocol: SelectionProtocol,
                   tick: Tick | None = None) -> AuthorsFit:
    """z-score, pick the candidate with the lowest cross-validated RMSE (ties: the
    earlier candidate), refit it on all rows."""
    from sklearn.model_selection import KFold

    step = tick or (lambda _m: None)
    candidates = protocol.candidates
    y = table.y.astype(np.float64)
    if len(y) < max(2 * protocol.folds, 8):
        raise AnalysisError(f"need at least {max(2 * protocol.folds, 8)} rounds, got {len(y)}")
    if np.ptp(y) == 0:
        raise AnalysisError(f"the attacker chose action {int(y[0])} in every round")
    Z, _, _ = zscore(table.X)
    rows = seeded_rows(len(y), protocol.max_selection_rows, seed)
    folds = list(KFold(protocol.folds, shuffle=True, random_state=seed).split(rows))
    start = time.perf_counter()
    rmse: dict[str, float] = {}
    r2: dict[str, float] = {}
    for kind in candidates:
        errs, fits = [], []
        for train, test in folds:
            model = make_regressor(kind, seed).fit(Z[rows[train]], y[rows[train]])
            pred = model.predict(Z[rows[test]])
            errs.append(float(np.sqrt(np.mean((y[rows[test]] - pred) ** 2))))
            fits.append(r2_score(y[rows[test]], pred))
            step(f"{CANDIDATES[kind]} fold {len(errs)}/{len(folds)}")
        rmse[kind], r2[kind] = float(np.mean(errs)), float(np.nanmean(fits))
    best = min(candidates, key=lambda k: (rmse[k], candidates.index(k)))
    selected = time.perf_counter()
    model = make_regressor(best, seed).fit(Z, y)
    step(f"{CANDIDATES[best]} refitted on {len(y):,} rows")
    validation = (f"{protocol.folds}-fold CV R^2 of the selected model on "
                  f"{len(rows):,} rows (protocol {protocol.name})")
    return AuthorsFit(table, Z, model, best, rmse, r2[best], validation,
                      {"select": selected - start, "fit": time.perf_counter() - selected})


def tree_shap(model: Any, X: np.ndarray) -> np.ndarray:
    """Path-dependent tree SHAP values (rows, features) of a fitted tree regressor."""
    import shap

    return np.asarray(shap.TreeExplainer(model).shap_values(X, check_additivity=False),
                      dtype=np.float64)


class AsPublished(SurrogatePipeline):
    name = "as-published"
    description = ("the authors' pipeline: regression on the action index, z-scored inputs, "
                   "CV-RMSE selection among four tree models, SHAP on the raw rows, last "
                   "column dropped")
    #: SHAP explains the raw rows (True) or the z-scored rows the model was trained on.
    raw_rows = True
    #: the authors' aggregation drops the last feature column.
    drop_last = True

    def steps(self, protocol: SelectionProtocol, fitted: bool = False) -> int:
        return (0 if fitted else protocol.folds * len(protocol.candidates) + 1) + 1

    def explain(self, data: RoundData, *, seed: int = AUTHORS_SEED,
                protocol: SelectionProtocol | None = None, cache: FitCache | None = None,
                tick: Tick | None = None) -> PipelineResult:
        key = ("authors", data.label, seed, protocol)
        if cache is not None and key in cache:
            table = cache[key].table
        else:
            table = authors_round_table(data.features, data.races,
                                        objectives=data.objectives,
                                        experiment=data.experiment)
        res = self.explain_table(table, seed=seed, protocol=protocol, cache=cache,
                                 cache_key=key, tick=tick)
        res.rules, res.planner, res.experiment = data.rules, data.planner, data.experiment
        return res

    def explain_table(self, table: RoundTable, *, seed: int = AUTHORS_SEED,
                      protocol: SelectionProtocol | None = None,
                      cache: FitCache | None = None, cache_key: Any = None,
                      tick: Tick | None = None) -> PipelineResult:
        """The pipeline on a ready table (the authors' columns, or any other)."""
        from .base import FAST

        protocol = protocol or FAST
        step = tick or (lambda _m: None)
        if cache is not None and cache_key is not None and cache_key in cache:
            fit = cache[cache_key]
        else:
            fit = select_and_fit(table, seed=seed, protocol=protocol, tick=tick)
            if cache is not None and cache_key is not None:
                cache[cache_key] = fit
        rows = seeded_rows(len(table.y), protocol.max_explain_rows, seed + 1)
        inputs = table.X[rows] if self.raw_rows else fit.Z[rows]
        start = time.perf_counter()
        values = tree_shap(fit.model, inputs)
        shap_s = time.perf_counter() - start
        step(f"SHAP ({self.name}) on {len(rows):,} rows")
        explained_r2 = r2_score(table.y[rows], fit.model.predict(inputs))
        mean_abs = imp.mean_abs_shap(values)
        names, kept = imp.authors_aggregation(table.names, mean_abs, drop_last=self.drop_last)
        row_abs = imp.row_abs_shap(values)[:, :len(names)]
        return PipelineResult(
            self.name, "", "", 0, "R^2", fit.cv_r2, fit.validation, explained_r2,
            CANDIDATES[fit.model_kind], names, tuple(table.cars[:len(names)]), kept,
            dropped=table.names[-1] if self.drop_last else None,
            selection={CANDIDATES[k]: v for k, v in fit.selection_rmse.items()},
            n_rows=len(table.y), n_explained=len(rows),
            by_round=imp.importance_by_row_round(row_abs, table.rounds[rows]),
            seconds={**fit.seconds, "shap": shap_s})
