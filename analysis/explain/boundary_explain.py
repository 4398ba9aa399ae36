"""What separates success from failure near each boundary: surrogates on the samples that
explorations logged in the validation server's sample store.

For every exploration in a store, the samples of the boundary stages (surface search and
boundary exploration: the pairs the method placed across the boundary) are the rows; the
target is the exploration's own classification (pass, bounds or collision). Two
surrogates are fitted and explained with SHAP: one on the weights alone (which weight
moves a sample across the boundary) and one on the weights plus the per-round features
of the rounds every sample ran (races that stop early once decided run fewer rounds).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd

from analysis.explain import importance as imp
from analysis.errors import AnalysisError
from analysis.explain.explanations import Explanation, Fit, SurrogateSettings, fit_and_explain

#: Phase labels of the samples placed across a boundary.
BOUNDARY_PHASES = ("SS", "BE")
#: Surrogate bounds for these (small) sample sets.
SETTINGS = SurrogateSettings(n_estimators=60, max_depth=6, min_samples_leaf=2,
                             max_explain_rows=300, n_jobs=1)


@dataclass(frozen=True)
class BoundaryExplanation:
    """Surrogates of one exploration's boundary samples."""

    exploration: str
    metric: str
    samples: int
    successes: int
    phases: tuple[str, ...]
    weights: Explanation
    features: Explanation | None
    rounds: int


def boundary_rows(frame: pd.DataFrame, phases: Sequence[str] = BOUNDARY_PHASES,
                  minimum: int = 16) -> pd.DataFrame:
    """The boundary-stage rows of one exploration's samples (all rows when too few),
    without answers served from the cache twice for one point."""
    rows = frame[frame["phase"].isin(phases)] if "phase" in frame else frame
    if len(rows) < minimum:
        rows = frame
    weight_cols = [c for c in rows.columns if c.startswith("w") and c[1:].isdigit()]
    return rows.drop_duplicates(subset=weight_cols)


def common_feature_columns(frame: pd.DataFrame) -> list[str]:
    """Feature columns (paper names) that every row has (no NaN)."""
    names = [c for c in frame.columns if c[:4] in ("Prog", "Boun", "Prox", "Stat")
             and c.rsplit("_", 1)[-1].isdigit()]
    return [c for c in names if not frame[c].isna().any()]


def _explanation(name: str, metric: str, fit: Fit, names: Sequence[str], seconds: float
                 ) -> Explanation:
    return Explanation(planner=name, target=f"{metric} near the boundary", experiment=0,
                       kind="classification", score_name=fit.score_name, score=fit.score,
                       baseline=fit.baseline, n_train=fit.n_train, n_test=fit.n_test,
                       n_explained=len(fit.explained_rows), names=tuple(names),
                       importance=fit.importance,
                       by_round=imp.importance_by_round(names, fit.importance),
                       seconds=seconds)


def _skipped(name: str, metric: str, names: Sequence[str], reason: str) -> Explanation:
    return Explanation(planner=name, target=f"{metric} near the boundary", experiment=0,
                       kind="classification", score_name="accuracy", score=float("nan"),
                       baseline=float("nan"), n_train=0, n_test=0, n_explained=0,
                       names=tuple(names), importance=np.zeros(len(names)), by_round={},
                       seconds=0.0, skipped=reason)


def explain_exploration(name: str, frame: pd.DataFrame,
                        settings: SurrogateSettings = SETTINGS) -> BoundaryExplanation:
    """Both surrogates for one exploration's samples (a ``samples_frame`` with features)."""
    import time

    if frame.empty:
        raise AnalysisError(f"exploration {name!r} has no samples")
    metrics = [m for m in str(frame["metrics"].iloc[0]).split(",") if m]
    metric = metrics[0] if metrics else "pass"
    rows = boundary_rows(frame)
    y = rows[metric].astype(bool).to_numpy()
    weight_cols = sorted((c for c in rows.columns if c.startswith("w") and c[1:].isdigit()),
                         key=lambda c: int(c[1:]))
    weight_names = [f"theta{c[1:]}" for c in weight_cols]
    features = common_feature_columns(rows)
    rounds = max((int(c.rsplit("_", 1)[1]) for c in features), default=0)
    phases = tuple(sorted(set(rows["phase"].dropna()))) if "phase" in rows else ()
    results: list[Explanation | None] = []
    for names, cols in ((weight_names, weight_cols),
                        (weight_names + features, weight_cols + features)):
        if cols is not weight_cols and not features:
            results.append(None)
            continue
        start = time.perf_counter()
        try:
            fit = fit_and_explain(rows[cols].to_numpy(dtype=np.float64), y, "classification",
                                  settings=settings)
        except AnalysisError as exc:
            results.append(_skipped(name, metric, names, str(exc)))
            continue
        results.append(_explanation(name, metric, fit, names, time.perf_counter() - start))
    weights, feats = results
    assert weights is not None
    return BoundaryExplanation(name, metric, len(rows), int(y.sum()), phases, weights, feats,
                               rounds)


def explain_store(store: str | os.PathLike[str], explorations: Sequence[str] | None = None,
                  settings: SurrogateSettings = SETTINGS) -> list[BoundaryExplanation]:
    """Explanations for every exploration logged in ``store`` (or the named ones)."""
    from server.export import samples_frame
    from server import open_store

    with open_store(store) as opened:
        names = explorations
        if names is None:
            labels = {s.exploration for s in opened.samples()}
            names = sorted(n for n in labels if n)
        out = []
        for name in names:
            frame = samples_frame(opened, features=True, exploration=name)
            if not frame.empty:
                out.append(explain_exploration(name, frame, settings))
    return out
