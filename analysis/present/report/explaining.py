"""The explanations a report shows: read from the run directory when they were fitted
for its races, else fitted now (SHAP on surrogates) and written back for the next
report."""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Callable

import pandas as pd

from racebound.analysis.explain.authors_table import AuthorsTable
from racebound.analysis.explain.explanations import (Explanation, SurrogateSettings, explain_run,
                                           load_explanations, save_explanations)
from racebound.analysis.rundir import RunDir
from racebound.analysis.explain.surrogates import PipelineResult, SelectionProtocol

#: Race-level targets explained by :func:`racebound.analysis.explain.explanations.explain_run` in
#: the report (the action target is the surrogate pipelines' job; explanations stored
#: by older versions may hold it too).
RACE_TARGETS = ("pass", "out_of_bounds", "min_distance")


def race_explanations(run: RunDir, races: pd.DataFrame, *, explain: bool,
                      settings: SurrogateSettings, log: Callable[[str], None],
                      progress: bool = True) -> list[Explanation]:
    """The race-level explanations of ``run`` (empty when there are none and ``explain``
    is off, or the run has no features table)."""
    stored = load_explanations(run.path)
    if stored and stored[1]["races"] == len(races):
        return [e for e in stored[0] if e.target in RACE_TARGETS]
    if not (explain and run.has("features")):
        return []
    start = time.perf_counter()
    exps = explain_run(run.path, targets=RACE_TARGETS, settings=settings, log=log,
                       progress=progress)
    save_explanations(run.path, exps, settings, len(races))
    log(f"race-level explanations: {time.perf_counter() - start:.1f} s")
    return exps


def action_explanations(run: RunDir, races: pd.DataFrame, *, explain: bool,
                        protocol: SelectionProtocol, log: Callable[[str], None],
                        authors: AuthorsTable | None = None,
                        progress: bool = True) -> list[PipelineResult]:
    """Every surrogate pipeline's explanation of the attacker's action, per rule set,
    planner and experiment (empty when there are none and ``explain`` is off, or the run
    has no features table). With ``authors`` (a table the authors published) the
    tables of its planner under the authors' rules are also read with the authors' own
    twin choices; those results are stored apart, under the table's digest, so giving
    the table later fits only them."""
    from racebound.analysis.explain.surrogates import AUTHORS_TWINS, PIPELINES
    from racebound.analysis.explain.surrogates.run import (explain_tables, load_results, round_data,
                                                 save_results)

    if not run.has("features"):
        return []
    base = [p for name, p in PIPELINES.items() if name != AUTHORS_TWINS.name]
    meta = {"races": len(races), "protocol": asdict(protocol),
            "pipelines": [p.name for p in base],
            "racebound": asdict(PIPELINES["racebound"].settings),  # type: ignore[attr-defined]
            "version": 3}
    results = load_results(run.path, meta)
    extra: list[PipelineResult] | None = []
    if authors is not None:
        extra_meta = {**meta, "published": authors.digest}
        extra_file = f"surrogates-published-{authors.digest}.json"
        extra = load_results(run.path, extra_meta, extra_file)
    if results is not None and extra is not None:
        return _in_table_order(results + extra)
    if not explain:
        return _in_table_order((results or []) + (extra or []))
    start = time.perf_counter()
    pipelines = ([] if results is not None else base) + (
        [PIPELINES[AUTHORS_TWINS.name]] if extra is None else [])
    tables = round_data(run.path, progress=progress,
                        authors=authors if extra is None else None)
    fresh = explain_tables(tables, pipelines, protocol=protocol, log=log, progress=progress)
    if results is None:
        results = [r for r in fresh if r.pipeline != AUTHORS_TWINS.name]
        save_results(run.path, results, meta)
    if extra is None:
        assert authors is not None
        extra = [r for r in fresh if r.pipeline == AUTHORS_TWINS.name]
        save_results(run.path, extra, extra_meta, extra_file)
    log(f"surrogate pipelines: {time.perf_counter() - start:.1f} s")
    return _in_table_order(results + extra)


def _in_table_order(results: list[PipelineResult]) -> list[PipelineResult]:
    """Results grouped by table (rule set, planner, experiment) in their first order,
    the pipelines of each in registry order."""
    from racebound.analysis.explain.surrogates import PIPELINES

    tables = list(dict.fromkeys((r.rules, r.planner, r.experiment) for r in results))
    order = list(PIPELINES)
    return sorted(results, key=lambda r: (tables.index((r.rules, r.planner, r.experiment)),
                                          order.index(r.pipeline) if r.pipeline in order
                                          else len(order)))


def published_explanations(authors: AuthorsTable, *, protocol: SelectionProtocol,
                           log: Callable[[str], None], progress: bool = True
                           ) -> list[PipelineResult]:
    """Every reading of the authors' pipeline on a table they published (experiments 1
    and 2, SHAP on every row)."""
    from racebound.analysis.explain.surrogates import PIPELINES
    from racebound.analysis.explain.surrogates.run import explain_published

    start = time.perf_counter()
    results = explain_published(authors, list(PIPELINES.values()), protocol=protocol,
                                log=log, progress=progress)
    log(f"the authors' published table: {time.perf_counter() - start:.1f} s")
    return results
