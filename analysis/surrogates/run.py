"""Running the surrogate pipelines over a run directory: one table per rule set x
planner x experiment, a progress bar over every fit and SHAP pass, results stored in
the run directory so a second report does not refit."""

from __future__ import annotations

import json
import multiprocessing
import os
import queue
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from ..errors import AnalysisError
from ..explain import EXPERIMENTS, EXPLAIN_DIR
from ..progress import Progress
from ..rundir import RunDir, write_atomic
from ..tables import race_rules, rule_set_order
from .base import FitCache, PipelineResult, RoundData, SelectionProtocol, SurrogatePipeline

RESULTS_FILE = "surrogates.json"


def round_data(run_dir: str | os.PathLike[str], progress: bool = False) -> list[RoundData]:
    """Every (rule set, planner, experiment) table of a run directory, in that order;
    ``progress`` draws a bar on stderr (reading a paper grid's features takes seconds)."""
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
                out.append(RoundData(rule_set, planner, experiment, rows, sub, objectives))
    bar.update()
    bar.close()
    return out


def explain_table(data: RoundData, pipelines: Sequence[SurrogatePipeline], *,
                  protocol: SelectionProtocol, seed: int | None = None,
                  tick: Callable[[str], None] | None = None,
                  log: Callable[[str], None] | None = None) -> list[PipelineResult]:
    """Every pipeline on one table, sharing fits (as-published and its fix share a
    model). A table a pipeline cannot explain gives a result with ``skipped`` set."""
    say = log or (lambda _m: None)
    cache: FitCache = {}
    out: list[PipelineResult] = []
    for pipe in pipelines:
        start = time.perf_counter()
        kwargs: dict[str, Any] = {"protocol": protocol, "cache": cache, "tick": tick}
        if seed is not None:
            kwargs["seed"] = seed
        try:
            res = pipe.explain(data, **kwargs)
        except AnalysisError as exc:
            out.append(PipelineResult(pipe.name, data.rules, data.planner, data.experiment,
                                      "", float("nan"), "", None, "", (), (), np.zeros(0),
                                      skipped=str(exc)))
            say(f"{pipe.name} {data.label}: skipped ({exc})")
            continue
        out.append(res)
        extra = (f", R^2 on the explained inputs {res.explained_r2:.3f}"
                 if res.explained_r2 is not None else "")
        say(f"{pipe.name} {data.label}: {res.model}, {res.score_name} {res.cv_score:.3f}"
            f"{extra}, entropy {res.entropy:.3f} nats, {time.perf_counter() - start:.1f} s")
    return out


def _worker_table(data: RoundData, names: Sequence[str], protocol: SelectionProtocol,
                  seed: int | None, ticks: Any) -> tuple[list[PipelineResult], list[str]]:
    from . import PIPELINES

    lines: list[str] = []
    res = explain_table(data, [PIPELINES[n] for n in names], protocol=protocol, seed=seed,
                        tick=lambda _m: ticks.put(1), log=lines.append)
    return res, lines


def table_steps(pipelines: Sequence[SurrogatePipeline], protocol: SelectionProtocol) -> int:
    """Progress steps of one table: the shared authors' fit is counted once."""
    fitted = False
    total = 0
    for p in pipelines:
        shares = hasattr(p, "raw_rows")
        total += p.steps(protocol, fitted=shares and fitted)
        fitted = fitted or shares
    return total


def explain_tables(tables: Sequence[RoundData], pipelines: Sequence[SurrogatePipeline], *,
                   protocol: SelectionProtocol, seed: int | None = None,
                   progress: bool = True, log: Callable[[str], None] | None = None,
                   workers: int | None = None) -> list[PipelineResult]:
    """Run every pipeline on every table (``seed`` None: each pipeline's own default), in
    table order. ``workers`` > 1 explains that many tables at once in worker processes
    (default: the CPU count; the fits are single-threaded, so this is where a second core
    helps); pipelines not registered in ``PIPELINES`` always run here."""
    from concurrent.futures import ProcessPoolExecutor

    from . import PIPELINES

    say = log or (lambda _m: None)
    per_table = table_steps(pipelines, protocol)
    bar = Progress(per_table * len(tables), "surrogates", enabled=progress)
    count = min(workers or os.cpu_count() or 1, len(tables))
    registered = all(PIPELINES.get(p.name) is p for p in pipelines)
    out: list[PipelineResult] = []
    try:
        if count <= 1 or not registered:
            for data in tables:
                out.extend(explain_table(data, pipelines, protocol=protocol, seed=seed,
                                         tick=lambda _m: bar.update(), log=say))
            return out
        names = [p.name for p in pipelines]
        # spawned, not forked: a fork of a process whose OpenMP threads (XGBoost,
        # scikit-learn) have run can hang in the child (seen under pytest)
        context = multiprocessing.get_context("spawn")
        with context.Manager() as manager, ProcessPoolExecutor(
                count, mp_context=context) as pool:
            ticks = manager.Queue()
            futures = [pool.submit(_worker_table, data, names, protocol, seed, ticks)
                       for data in tables]
            for future in futures:
                while True:  # move the bar with every fit the workers finish
                    try:
                        bar.update(ticks.get(timeout=0.5))
                    except queue.Empty:
                        if future.done():
                            break
                res, lines = future.result()
                out.extend(res)
                for line in lines:
                    say(line)
        return out
    finally:
        bar.close()


def save_results(run_dir: str | os.PathLike[str], results: Sequence[PipelineResult],
                 meta: dict[str, Any]) -> Path:
    folder = Path(run_dir) / EXPLAIN_DIR
    folder.mkdir(exist_ok=True)
    return write_atomic(folder / RESULTS_FILE,
                        json.dumps({"meta": meta, "results": [r.to_json() for r in results]}))


def load_results(run_dir: str | os.PathLike[str], meta: dict[str, Any]
                 ) -> list[PipelineResult] | None:
    """Stored results made with exactly ``meta`` (races, protocol, seed...), else None."""
    path = Path(run_dir) / EXPLAIN_DIR / RESULTS_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if data.get("meta") != json.loads(json.dumps(meta)):
        return None
    return [PipelineResult.from_json(r) for r in data["results"]]
