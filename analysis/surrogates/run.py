"""Running the surrogate pipelines over a run directory: one table per rule set x
planner x experiment, a progress bar over every fit and SHAP pass, results stored in
the run directory so a second report does not refit."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from ..errors import AnalysisError
from ..explain import race_rules
from ..progress import Progress
from ..rundir import RunDir
from .base import FitCache, PipelineResult, RoundData, SelectionProtocol, SurrogatePipeline

#: Experiment number -> scenarios (None: all). MODEL.md section 6.
EXPERIMENT_SCENARIOS: dict[int, tuple[str, ...] | None] = {
    1: ("close_tail", "far_tail"), 2: None}
RESULTS_FILE = "surrogates.json"


def round_data(run_dir: str | os.PathLike[str]) -> list[RoundData]:
    """Every (rule set, planner, experiment) table of a run directory, in that order."""
    run = RunDir.open(run_dir, create=False)
    if not run.has("races"):
        raise AnalysisError(f"{run.path} has no races table")
    if not run.has("features"):
        raise AnalysisError(f"{run.path} has no features table (was the grid run with "
                            "--no-features?)")
    races = run.read("races")
    features = run.read("features")
    objectives = tuple(run.manifest().get("objectives", ("Prog", "Bound", "Prox")))
    rules = race_rules(races)
    out = []
    for rule_set in sorted(set(rules), key=lambda r: (r != "authors", r)):
        for planner in dict.fromkeys(races["planner"].astype(str)):
            for experiment, scenarios in EXPERIMENT_SCENARIOS.items():
                mask = (rules == rule_set) & (races["planner"].astype(str) == planner)
                if scenarios is not None:
                    mask &= races["scenario"].astype(str).isin(scenarios)
                sub = races[mask]
                if sub.empty:
                    continue
                rows = features[features["key"].isin(set(sub["key"]))]
                out.append(RoundData(rule_set, planner, experiment, rows, sub, objectives))
    return out


def explain_tables(tables: Sequence[RoundData], pipelines: Sequence[SurrogatePipeline], *,
                   protocol: SelectionProtocol, seed: int | None = None,
                   progress: bool = True, log: Callable[[str], None] | None = None
                   ) -> list[PipelineResult]:
    """Run every pipeline on every table (``seed`` None: each pipeline's own default).
    A table a pipeline cannot explain gives a result with ``skipped`` set."""
    say = log or (lambda _m: None)
    authors_like = [p for p in pipelines if hasattr(p, "raw_rows")]
    per_table = sum(p.steps(protocol, fitted=p is not authors_like[0] and p in authors_like)
                    for p in pipelines)
    bar = Progress(per_table * len(tables), "surrogates", enabled=progress)
    cache: FitCache = {}
    out: list[PipelineResult] = []
    try:
        for data in tables:
            for pipe in pipelines:
                start = time.perf_counter()
                kwargs: dict[str, Any] = {"protocol": protocol, "cache": cache,
                                          "tick": lambda _m: bar.update()}
                if seed is not None:
                    kwargs["seed"] = seed
                try:
                    res = pipe.explain(data, **kwargs)
                except AnalysisError as exc:
                    res = PipelineResult(pipe.name, data.rules, data.planner, data.experiment,
                                         "", float("nan"), "", None, "", (), (), np.zeros(0),
                                         skipped=str(exc))
                    say(f"{pipe.name} {data.label}: skipped ({exc})")
                    out.append(res)
                    continue
                out.append(res)
                extra = (f", R^2 on the explained inputs {res.explained_r2:.3f}"
                         if res.explained_r2 is not None else "")
                say(f"{pipe.name} {data.label}: {res.model}, {res.score_name} "
                    f"{res.cv_score:.3f}{extra}, entropy {res.entropy:.3f} nats, "
                    f"{time.perf_counter() - start:.1f} s")
    finally:
        bar.close()
    return out


def save_results(run_dir: str | os.PathLike[str], results: Sequence[PipelineResult],
                 meta: dict[str, Any]) -> Path:
    folder = Path(run_dir) / "explain"
    folder.mkdir(exist_ok=True)
    path = folder / RESULTS_FILE
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"meta": meta, "results": [r.to_json() for r in results]}))
    os.replace(tmp, path)
    return path


def load_results(run_dir: str | os.PathLike[str], meta: dict[str, Any]
                 ) -> list[PipelineResult] | None:
    """Stored results made with exactly ``meta`` (races, protocol, seed...), else None."""
    path = Path(run_dir) / "explain" / RESULTS_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if data.get("meta") != json.loads(json.dumps(meta)):
        return None
    return [PipelineResult.from_json(r) for r in data["results"]]
