"""The report's sections, each written into a :class:`~analysis.present.report.document.Report`
from what it reads: the grid and its explanations, the explorations, the boundary
samples of a sample log."""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from racebound.analysis import paper
from racebound.analysis.present.exploration import ExplorationView, edge_pairs
from racebound.analysis.present.replay import replay
from racebound.analysis.errors import AnalysisError
from racebound.analysis.explain.explanations import SurrogateSettings
from racebound.analysis.progress import Progress
from racebound.analysis.rundir import RunDir
from racebound.analysis.explain.authors_table import AuthorsTable
from racebound.analysis.explain.surrogates import PipelineResult, SelectionProtocol
from racebound.analysis.tables import Table, fmt, table_one
from racebound.analysis.present.report.document import Report
from racebound.analysis.present.report.explaining import action_explanations, race_explanations
from racebound.analysis.present.report.volumes import table_two


def grid_sections(rep: Report, run: RunDir, *, explain: bool, settings: SurrogateSettings,
                  protocol: SelectionProtocol, log: Callable[[str], None],
                  authors: AuthorsTable | None = None,
                  published: Sequence[PipelineResult] = (),
                  progress: bool = True) -> pd.DataFrame | None:
    """The grid's sections; returns its races table (None without a grid). ``authors``
    and ``published``: a table the authors published and its readings, shown beside the
    grid's (:func:`action_sections`)."""
    from racebound.analysis.present import figures

    if not run.has("races"):
        return None
    races = run.read("races")
    rep.heading(f"Grid search: {run.path}")
    rep.table(table_one(races))
    action_sections(rep, run, races, explain=explain, protocol=protocol, log=log,
                    authors=authors, published=published, progress=progress)
    exps = race_explanations(run, races, explain=explain, settings=settings, log=log,
                             progress=progress)
    if not exps:
        return races
    rep.heading("Explanations of race outcomes (SHAP on surrogate models)")
    rows = []
    for e in exps:
        top = ", ".join(n for n, _ in e.top(5))
        rows.append((e.rules, e.planner, e.target, str(e.experiment),
                     "skipped" if e.skipped else f"{e.score_name} {e.score:.3f}",
                     fmt(e.baseline, 3) if not e.skipped else "–",
                     f"{e.n_train}/{e.n_test}", fmt(e.entropy, 3),
                     e.skipped or top))
    rep.table(Table("Race-level surrogates: held-out score and top features",
                    ("rule set", "planner", "target", "exp", "held-out score", "baseline",
                     "train/test rows", "entropy (nats)", "top 5 features"), tuple(rows),
                    ("Baseline: the majority class share of the held-out rows "
                     "(classification) or 0 (R^2 of a constant). Features: the weights and "
                     "every per-round feature of every round, racebound's names "
                     "(1 = attacker).",
                     "Paper: " + " ".join(paper.FINDINGS))))
    drawn = [e for e in exps if not e.skipped]
    bar = Progress(2 * len(drawn) + 1, "race-level figures", enabled=progress)
    for e in drawn:
        rep.figure(f"top features, {e.rules} / {e.planner} / {e.target}, experiment "
                   f"{e.experiment}", figures.top_features_png(e))
        bar.update()
        rep.figure(f"9x9 cost-entry importance (log scale), {e.rules} / {e.planner} / "
                   f"{e.target}", figures.heatmaps(e))
        bar.update()
    for target in dict.fromkeys(e.target for e in exps):
        group = [e for e in exps if e.target == target and not e.skipped and e.by_round]
        if group:
            rep.figure(f"importance by round, target {target}", figures.by_round(group))
    bar.update()
    bar.close()
    return races


def action_sections(rep: Report, run: RunDir, races: pd.DataFrame, *, explain: bool,
                    protocol: SelectionProtocol, log: Callable[[str], None],
                    authors: AuthorsTable | None = None,
                    published: Sequence[PipelineResult] = (), progress: bool = True) -> bool:
    """The attacker's action explained by every reading of the authors' pipeline and by
    racebound's surrogate, per rule set, planner and experiment, beside the paper's
    figures and the readings of the authors' own table (``published``). Returns whether
    a section was written."""
    from racebound.analysis.present.report.entropies import write_action_sections

    results = action_explanations(run, races, explain=explain, protocol=protocol, log=log,
                                  authors=authors, progress=progress)
    if not results and not published:
        return False
    write_action_sections(rep, results, published, protocol=protocol,
                          published_source=authors.source if authors is not None else None,
                          progress=progress)
    return True


def _overlay(view: ExplorationView, races: pd.DataFrame | None
             ) -> tuple[np.ndarray, np.ndarray] | None:
    if races is None or not view.replayable:
        return None
    sub = races[(races["scenario"].astype(str) == view.scenario)
                & (races["planner"].astype(str) == view.planner)]
    if sub.empty:
        return None
    cols = sorted(c for c in sub.columns if c.startswith("theta"))
    if len(cols) != view.domain.dims:
        return None
    pts = view.domain.from_weights(sub[cols].to_numpy(float))
    return pts, sub[f"success_{view.metric}"].to_numpy(bool)


def exploration_sections(rep: Report, views: Sequence[ExplorationView],
                          races: pd.DataFrame | None, edge_cases: int,
                          log: Callable[[str], None],
                          checks: Mapping[tuple[str, str, str, str], Any] | None = None
                          ) -> None:
    from racebound.analysis.present import figures

    if not views:
        return
    rep.heading("Boundary explorations")
    rows = []
    for v in views:
        gs = v.global_search_share()
        phases = {p: v.phases.count(p) for p in dict.fromkeys(v.phases)}
        rows.append((v.name, v.source, v.scenario or "?", v.planner or "?", v.metric or "?",
                     str(len(v.points)), " ".join(f"{k}:{n}" for k, n in phases.items()) or "–",
                     str(int(v.classes.sum())) if len(v.classes) else "–",
                     str(len(v.boundary_points)), fmt(v.volume_reported, 3),
                     fmt(v.volume_from_boundary(), 3), fmt(v.volume_from_samples(), 3),
                     f"{gs[0]:.3f} (n={gs[1]})" if gs else "–"))
    rep.table(Table("What each exploration contains",
                    ("exploration", "source", "scenario", "planner", "metric", "samples",
                     "by phase", "successes", "boundary pts", "volume stated",
                     "volume from boundary", "volume from samples (1-NN)",
                     "success share of GS samples"), tuple(rows),
                    ("Volume from boundary: the SEMBAS estimate re-computed from the "
                     "halfspaces (1000 seeded points, k = 1). From samples: share of 1000 "
                     "uniform points whose nearest classified sample is a success. GS "
                     "samples are uniform draws, so their success share is an unbiased but "
                     "small-sample estimate.",
                     "Sample logs have no surface vectors: their boundary points are the "
                     "boundary-exploration successes.")))
    for table in table_two(views, checks):
        rep.table(table)
    for v in views:
        rep.figure(f"boundary view: {v.name}", figures.boundary_view(v, _overlay(v, races)))
        if v.dims == 3:
            rep.interactive_figure(f"weight space of {v.name}: samples, boundary points "
                                   "and surface normals", figures.boundary_view_3d(v))
        if not v.replayable or edge_cases <= 0:
            continue
        for k, pair in enumerate(edge_pairs(v.points, v.classes, edge_cases), start=1):
            ok, bad = replay(v, pair.success), replay(v, pair.failure)
            metric = v.metric or "pass"
            agree = ok.classification(metric) and not bad.classification(metric)
            rep.figure(f"edge case {k} of {v.name}: samples {pair.distance:.4f} apart "
                       f"(normalised){'' if agree else '; replay disagrees with the log'}",
                       figures.edge_case(f"{v.name}: edge case {k}", ok, bad, metric))
            log(f"edge case {k} of {v.name} replayed")


def boundary_sample_sections(rep: Report, store: str, log: Callable[[str], None]) -> None:
    from racebound.analysis.present import figures
    from racebound.analysis.explain.boundary_explain import explain_store

    from racebound.server.errors import ServerError

    try:
        found = explain_store(store)
    except (ServerError, AnalysisError) as exc:  # reported, not fatal
        rep.heading("Boundary samples explained")
        rep.text(f"The sample log {store} could not be read: {exc}")
        return
    if not found:
        return
    rep.heading("Boundary samples explained")
    rep.text(f"From the sample log {store}: for each exploration, the samples of its "
             "boundary stages (surface search and boundary exploration), classified by the "
             "exploration's own outcome. One surrogate sees only the weights; the other "
             "also sees the per-round features of the rounds every sample ran.")
    rows = []
    for b in found:
        w, f = b.weights, b.features
        rows.append((b.exploration, b.metric, str(b.samples), str(b.successes),
                     "skipped: " + w.skipped if w.skipped else f"{w.score:.3f}",
                     ", ".join(n for n, _ in w.top(3)),
                     "–" if f is None else ("skipped" if f.skipped else f"{f.score:.3f}"),
                     str(b.rounds), "–" if f is None or f.skipped else
                     ", ".join(n for n, _ in f.top(5))))
    rep.table(Table("What separates success from failure near each boundary",
                    ("exploration", "outcome", "samples", "successes",
                     "accuracy (weights)", "weights by importance",
                     "accuracy (+ features)", "rounds", "top features"), tuple(rows),
                    ("Accuracy on held-out samples; the boundary samples sit on both sides "
                     "of the boundary within one jump distance, so this is the hard case.",)))
    for b in found:
        f = b.features if b.features is not None and not b.features.skipped else None
        if f is not None:
            rep.figure(f"boundary samples of {b.exploration}: top features",
                       figures.top_features_png(f, title=f"{b.exploration}: {b.metric} near "
                                                     "the boundary"))
        log(f"boundary samples of {b.exploration} explained")
