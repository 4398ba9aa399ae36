"""racebound's own surrogate for the attacker's action: a classifier (the action index
is a label, not a quantity: 3 is not "between" 2 and 4), on racebound's features (the
attacker's weights and every per-round cost entry and state, SI units, 1 = attacker),
validated on held-out races (rows of one race never straddle training and test), and
explained by tree SHAP on the inputs it was trained on. The model is a bounded random
forest (:class:`analysis.explain.explanations.SurrogateSettings`); why this one is in
docs/results.md ("Choosing racebound's surrogate") and ``bench/surrogates.py``.
"""

from __future__ import annotations

import time
from dataclasses import replace

from analysis.explain import importance as imp
from analysis.explain.explanations import SurrogateSettings, fit_and_explain
from analysis.explain.features import racebound_round_table
from analysis.explain.surrogates.base import (FitCache, PipelineResult, RoundData,
                                              SelectionProtocol, SurrogatePipeline, Tick)


class RaceboundDefault(SurrogatePipeline):
    name = "racebound"
    description = ("a bounded random forest classifier on racebound's features, accuracy on "
                   "held-out races, SHAP on its own inputs")

    def __init__(self, settings: SurrogateSettings = SurrogateSettings()) -> None:
        self.settings = settings

    def steps(self, protocol: SelectionProtocol) -> int:
        return 1

    def explain(self, data: RoundData, *, seed: int = 0,
                protocol: SelectionProtocol | None = None, cache: FitCache | None = None,
                tick: Tick | None = None) -> PipelineResult:
        start = time.perf_counter()
        table = racebound_round_table(data.features, data.races)
        settings = replace(self.settings, seed=seed)
        fit = fit_and_explain(table.X, table.y, "classification", groups=table.keys,
                              settings=settings)
        if tick is not None:
            tick(f"racebound forest on {fit.n_train:,} rows")
        held_out = 1 - settings.test_fraction
        return PipelineResult(
            self.name, data.rules, data.planner, data.experiment, "accuracy", fit.score,
            f"accuracy on {fit.n_test:,} rows of held-out races ({settings.test_fraction:.0%} "
            f"of the races; majority class {fit.baseline:.3f}); trained on "
            f"{fit.n_train:,} rows ({held_out:.0%})", None,
            f"random forest classifier ({settings.n_estimators} trees, depth "
            f"{settings.max_depth})", table.names, table.cars, fit.importance,
            n_rows=len(table.y), n_explained=len(fit.explained_rows),
            by_round=imp.importance_by_row_round(fit.row_importance,
                                                 table.rounds[fit.explained_rows]),
            seconds={"fit+shap": time.perf_counter() - start})
