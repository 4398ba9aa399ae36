"""Running the surrogate pipelines over a run directory (one table per rule set x
planner x experiment) or over a table the authors published (one per experiment): a
progress bar over every fit and SHAP pass, tables explained in worker processes, the
readings of one table sharing its fits, results stored in the run directory so a second
report does not refit."""

from __future__ import annotations

import json
import multiprocessing
import os
import queue
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Sequence, Union

import numpy as np
import pandas as pd

from analysis.explain.authors_table import AuthorsTable, authors_actions_for
from analysis.errors import AnalysisError
from analysis.explain.explanations import EXPERIMENTS, EXPLAIN_DIR
from analysis.progress import Progress
from analysis.rundir import RunDir, write_atomic
from analysis.tables import race_rules, rule_set_order
from analysis.explain.surrogates.as_published import AuthorsPipeline, PublishedSource
from analysis.explain.surrogates.base import (FitCache, PipelineResult, RoundData,
                                              SelectionProtocol, SurrogatePipeline)

RESULTS_FILE = "surrogates.json"

#: One unit of work: a table of racebound's races, or (a published table, experiment).
Unit = Union[RoundData, tuple[AuthorsTable, int]]


def round_data(run_dir: str | os.PathLike[str], progress: bool = False,
               authors: AuthorsTable | None = None) -> list[RoundData]:
    """Every (rule set, planner, experiment) table of a run directory, in that order;
    ``progress`` draws a bar on stderr (reading a paper grid's features takes seconds).
    ``authors``: a table the authors published; the tables of its planner under the
    ``authors`` rules carry the authors' own choices of the attacker's action
    (``RoundData.published_actions``)."""
    run = RunDir.open(run_dir, create=False)
    if not run.has("races"):
        raise AnalysisError(f"{run.path} has no races table")
    if not run.has("features"):
        raise AnalysisError(f"{run.path} has no features table (was the grid run with "
                            "--no-features?)")
    bar = Progress(3, "loading grid tables", enabled=progress)
    races = run.read("races")
    bar.update()
    features = run.read("features")
    bar.update()
    objectives = tuple(run.manifest().get("objectives", ("Prog", "Bound", "Prox")))
    rules = race_rules(races)
    out = []
    for rule_set in rule_set_order(rules):
        for planner in dict.fromkeys(races["planner"].astype(str)):
            for experiment, scenarios in EXPERIMENTS.items():
                mask = (rules == rule_set) & (races["planner"].astype(str) == planner)
                if scenarios is not None:
                    mask &= races["scenario"].astype(str).isin(scenarios)
                sub = races[mask]
                if sub.empty:
                    continue
                rows = features[features["key"].isin(set(sub["key"]))]
                published = None
                if authors is not None and rule_set == "authors" and planner == authors.planner:
                    published = _published_actions(rows, sub, authors)
                out.append(RoundData(rule_set, planner, experiment, rows, sub, objectives,
                                     published))
    bar.update()
    bar.close()
    return out


def _published_actions(rows: pd.DataFrame, races: pd.DataFrame, authors: AuthorsTable
                       ) -> pd.DataFrame | str:
    frame = rows[["key", "round"]].reset_index(drop=True)
    try:
        actions = authors_actions_for(frame["key"].to_numpy(), frame["round"].to_numpy(),
                                      races, authors)
    except AnalysisError as exc:
        return str(exc)
    return frame.assign(attacker_action=actions)


def explain_unit(unit: Unit, pipelines: Sequence[SurrogatePipeline], *,
                 protocol: SelectionProtocol, seed: int | None = None,
                 tick: Callable[[str], None] | None = None,
                 log: Callable[[str], None] | None = None) -> list[PipelineResult]:
    """Every pipeline that applies on one table, sharing its fits (one cache per table).
    A table a pipeline cannot explain gives a result with ``skipped`` set."""
    say = log or (lambda _m: None)
    cache: FitCache = {}
    out: list[PipelineResult] = []
    data: RoundData | None = None
    source: PublishedSource | None = None
    where: RoundData | PublishedSource
    if isinstance(unit, RoundData):
        data = where = unit
    else:
        source = where = PublishedSource(*unit)
    for pipe in pipelines:
        if data is not None and not pipe.applies(data):
            continue
        start = time.perf_counter()
        kwargs: dict[str, Any] = {"protocol": protocol, "cache": cache, "tick": tick}
        if seed is not None:
            kwargs["seed"] = seed
        try:
            if data is not None:
                res = pipe.explain(data, **kwargs)
            elif isinstance(pipe, AuthorsPipeline) and source is not None:
                res = pipe.explain_source(source, **kwargs)
            else:
                raise AnalysisError(f"{pipe.name} reads racebound's races only")
        except AnalysisError as exc:
            out.append(PipelineResult(pipe.name, where.rules, where.planner, where.experiment,
                                      "", float("nan"), "", None, "", (), (), np.zeros(0),
                                      skipped=str(exc)))
            say(f"{pipe.name} {where.label}: skipped ({exc})")
            continue
        out.append(res)
        extra = (f", R^2 on the explained inputs {res.explained_r2:.3f}"
                 if res.explained_r2 is not None else "")
        # a model that predicts one value has no SHAP importance, so no entropy
        entropy = (f"entropy {res.entropy:.3f} nats" if res.entropy is not None
                   else "no SHAP importance (no entropy)")
        say(f"{pipe.name} {where.label}: {res.model}, {res.score_name} {res.cv_score:.3f}"
            f"{extra}, {entropy}, {time.perf_counter() - start:.1f} s")
    return out


def _worker_unit(unit: Unit, names: Sequence[str], protocol: SelectionProtocol,
                 seed: int | None, ticks: Any) -> tuple[list[PipelineResult], list[str]]:
    from analysis.explain.surrogates import PIPELINES

    lines: list[str] = []
    res = explain_unit(unit, [PIPELINES[n] for n in names], protocol=protocol, seed=seed,
                       tick=lambda _m: ticks.put(1), log=lines.append)
    return res, lines


def unit_steps(unit: Unit, pipelines: Sequence[SurrogatePipeline],
               protocol: SelectionProtocol) -> int:
    """Progress steps of one table: every pipeline that applies ticks its own steps,
    shared fits included."""
    if isinstance(unit, RoundData):
        return sum(p.steps(protocol) for p in pipelines if p.applies(unit))
    return sum(p.steps(protocol) for p in pipelines if isinstance(p, AuthorsPipeline))


def _rows(unit: Unit) -> int:
    if isinstance(unit, RoundData):
        return len(unit.features)
    return len(unit[0].rows(unit[1]))


def explain_tables(tables: Sequence[Unit], pipelines: Sequence[SurrogatePipeline], *,
                   protocol: SelectionProtocol, seed: int | None = None,
                   progress: bool = True, log: Callable[[str], None] | None = None,
                   workers: int | None = None) -> list[PipelineResult]:
    """Run every pipeline on every table (``seed`` None: each pipeline's own default);
    results in table order. ``workers`` > 1 explains that many tables at once in worker
    processes (default: the CPU count; the fits are single-threaded, so this is where a
    second core helps), the largest tables first so that the workers finish together;
    pipelines not registered in ``PIPELINES`` always run here."""
    from concurrent.futures import ProcessPoolExecutor

    from analysis.explain.surrogates import PIPELINES

    say = log or (lambda _m: None)
    total = sum(unit_steps(t, pipelines, protocol) for t in tables)
    bar = Progress(total, "surrogates", enabled=progress)
    count = min(workers or os.cpu_count() or 1, len(tables))
    registered = all(PIPELINES.get(p.name) is p for p in pipelines)
    out: dict[int, list[PipelineResult]] = {}
    try:
        if count <= 1 or not registered:
            for i, unit in enumerate(tables):
                out[i] = explain_unit(unit, pipelines, protocol=protocol, seed=seed,
                                      tick=lambda _m: bar.update(), log=say)
            return [r for i in range(len(tables)) for r in out[i]]
        names = [p.name for p in pipelines]
        order = sorted(range(len(tables)), key=lambda i: (-unit_steps(tables[i], pipelines,
                                                                      protocol)
                                                          * _rows(tables[i]), i))
        # spawned, not forked: a fork of a process whose OpenMP threads (XGBoost,
        # scikit-learn) have run can hang in the child (seen under pytest)
        context = multiprocessing.get_context("spawn")
        with context.Manager() as manager, ProcessPoolExecutor(
                count, mp_context=context) as pool:
            ticks = manager.Queue()
            futures = {i: pool.submit(_worker_unit, tables[i], names, protocol, seed, ticks)
                       for i in order}
            for i in order:
                future = futures[i]
                while True:  # move the bar with every fit the workers finish
                    try:
                        bar.update(ticks.get(timeout=0.5))
                    except queue.Empty:
                        if future.done():
                            break
                res, lines = future.result()
                out[i] = res
                for line in lines:
                    say(line)
            while True:  # ticks of tables that finished before the one waited for
                try:
                    bar.update(ticks.get_nowait())
                except queue.Empty:
                    break
        return [r for i in range(len(tables)) for r in out[i]]
    finally:
        bar.close()


def explain_published(authors: AuthorsTable, pipelines: Sequence[SurrogatePipeline], *,
                      protocol: SelectionProtocol, seed: int | None = None,
                      progress: bool = True, log: Callable[[str], None] | None = None,
                      workers: int | None = None) -> list[PipelineResult]:
    """Every reading of the authors' pipeline on a table they published, experiments 1
    and 2, SHAP on **every** row (one table is cheap, and the published figures came from
    all rows); pipelines other than the authors' readings are left out."""
    readings = [p for p in pipelines if isinstance(p, AuthorsPipeline)
                and p.reading.target != "authors"]  # the table's own choices are those
    units: list[Unit] = [(authors, e) for e in (1, 2) if len(authors.rows(e))]
    return explain_tables(units, readings, protocol=replace(protocol, max_explain_rows=None),
                          seed=seed, progress=progress, log=log, workers=workers)


def save_results(run_dir: str | os.PathLike[str], results: Sequence[PipelineResult],
                 meta: dict[str, Any], name: str = RESULTS_FILE) -> Path:
    folder = Path(run_dir) / EXPLAIN_DIR
    folder.mkdir(exist_ok=True)
    return write_atomic(folder / name,
                        json.dumps({"meta": meta, "results": [r.to_json() for r in results]}))


def load_results(run_dir: str | os.PathLike[str], meta: dict[str, Any],
                 name: str = RESULTS_FILE) -> list[PipelineResult] | None:
    """Stored results made with exactly ``meta`` (races, protocol, seed...), else None."""
    path = Path(run_dir) / EXPLAIN_DIR / name
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if data.get("meta") != json.loads(json.dumps(meta)):
        return None
    try:
        return [PipelineResult.from_json(r) for r in data["results"]]
    except (KeyError, TypeError, ValueError):  # written by an older version
        return None
