"""The explanations a report shows: read from the run directory when they were fitted
for its races, else fitted now (SHAP on surrogates) and written back for the next
report."""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Callable

import pandas as pd

from ..explain import (Explanation, SurrogateSettings, explain_run, load_explanations,
                       save_explanations)
from ..rundir import RunDir
from ..surrogates import PipelineResult, SelectionProtocol

#: Race-level targets explained by :func:`analysis.explain.explain_run` in the report (the
#: action target is the surrogate pipelines' job).
RACE_TARGETS = ("pass", "out_of_bounds", "min_distance")


def race_explanations(run: RunDir, races: pd.DataFrame, *, explain: bool,
                      settings: SurrogateSettings, log: Callable[[str], None]
                      ) -> list[Explanation]:
    """The race-level explanations of ``run`` (empty when there are none and ``explain``
    is off, or the run has no features table)."""
    stored = load_explanations(run.path)
    if stored and stored[1]["races"] == len(races):
        return [e for e in stored[0] if e.target in RACE_TARGETS]
    if not (explain and run.has("features")):
        return []
    start = time.perf_counter()
    exps = explain_run(run.path, targets=RACE_TARGETS, settings=settings, log=log,
                       progress=True)
    save_explanations(run.path, exps, settings, len(races))
    log(f"race-level explanations: {time.perf_counter() - start:.1f} s")
    return exps


def action_explanations(run: RunDir, races: pd.DataFrame, *, explain: bool,
                        protocol: SelectionProtocol, log: Callable[[str], None]
                        ) -> list[PipelineResult]:
    """Every surrogate pipeline's explanation of the attacker's action, per rule set,
    planner and experiment (empty when there are none and ``explain`` is off, or the run
    has no features table)."""
    from ..surrogates import PIPELINES
    from ..surrogates.run import explain_tables, load_results, round_data, save_results

    if not run.has("features"):
        return []
    meta = {"races": len(races), "protocol": asdict(protocol), "pipelines": list(PIPELINES),
            "racebound": asdict(PIPELINES["racebound"].settings),  # type: ignore[attr-defined]
            "version": 1}
    results = load_results(run.path, meta)
    if results is not None:
        return results
    if not explain:
        return []
    start = time.perf_counter()
    results = explain_tables(round_data(run.path, progress=True), list(PIPELINES.values()),
                             protocol=protocol, log=log)
    save_results(run.path, results, meta)
    log(f"surrogate pipelines: {time.perf_counter() - start:.1f} s")
    return results
