"""``racebound report``: one self-contained HTML file and a markdown summary from a run
directory (grid, explanations, explorations) and/or foreign files (the authors' sample
log, SEMBAS result JSON, our exploration records).

The HTML embeds every figure as a base64 PNG, so it can be mailed or archived alone.
"""

from __future__ import annotations

import base64
import html
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

import sim

from . import paper
from .boundary import (ExplorationView, edge_pairs, replay, view_from_record,
                       view_from_sample_log, view_from_sembas_result)
from .errors import AnalysisError, ImportFormatError
from .explain import (Explanation, SurrogateSettings, explain_run,
                      load_explanations, save_explanations)
from .progress import Progress
from .rundir import RunDir
from .surrogates import FAST, PipelineResult, SelectionProtocol
from .tables import Table, fmt, table_one

CAMPAIGN_DIR = "campaign"
METRIC_ORDER = ("pass", "bounds", "collision")

DEVIATIONS = (
    "Two rule sets stand side by side: authors reproduces the authors' code decision for "
    "decision (its 32 recorded reference races match round by round: states, actions, "
    "adjustments, counters and classes), so its figures are the ones comparable with the "
    "paper's; corrected follows the paper's mathematics where the code departs from it "
    "(docs/model.md, \"Rule sets\"): the departures are listed under each table. "
    "Collisions are checked at every simulation step in both (the authors' grid never moved "
    "the collision footprints, so the paper's 0 collisions is not evidence).",
    "SHAP entropy depends on the surrogate and on how it is explained: the report shows "
    "the authors' pipeline as published (SHAP on unscaled inputs of a model trained on "
    "z-scored ones), the same model explained on its own inputs, and racebound's "
    "surrogate, each with its validated accuracy (docs/results.md, \"SHAP "
    "feature-importance entropy\").",
)


@dataclass
class Report:
    """HTML and markdown built side by side."""

    title: str
    html_parts: list[str] = field(default_factory=list)
    md_parts: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    interactive: list[str] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.html_parts.append(f"<h{level}>{html.escape(text)}</h{level}>")
        self.md_parts.append(f"{'#' * level} {text}")

    def text(self, text: str) -> None:
        self.html_parts.append(f"<p>{html.escape(text)}</p>")
        self.md_parts.append(text)

    def table(self, table: Table) -> None:
        self.html_parts.append(table.to_html())
        self.md_parts.append(table.to_markdown())

    def figure(self, caption: str, png_bytes: bytes) -> None:
        data = base64.b64encode(png_bytes).decode()
        n = len(self.figures) + 1
        self.figures.append(caption)
        self.html_parts.append(
            f"<figure id='fig{n}'><img alt='{html.escape(caption, quote=True)}' "
            f"src='data:image/png;base64,{data}'/><figcaption>Figure {n}: "
            f"{html.escape(caption)}</figcaption></figure>")
        self.md_parts.append(f"*Figure {n}: {caption} (in the HTML report)*")

    def interactive_figure(self, caption: str, spec: dict[str, object]) -> None:
        """A plotly figure (a dict of data, layout and frames) drawn in the page; plotly's
        JavaScript is inlined once, so the file still works offline and alone."""
        n = len(self.interactive) + 1
        self.interactive.append(caption)
        payload = json.dumps(spec, allow_nan=False).replace("</", "<\\/")
        self.html_parts.append(
            f"<div class='interactive'><div id='iview{n}' style='height:560px'></div>"
            f"<p class='caption'>Interactive view {n}: {html.escape(caption)} (drag to "
            f"rotate)</p><script>(function(){{var f={payload};Plotly.newPlot('iview{n}',"
            "f.data,f.layout,{responsive:true,displaylogo:false}).then(function(){"
            "if(f.frames)Plotly.addFrames('iview" + str(n) + "',f.frames);});})();"
            "</script></div>")
        self.md_parts.append(f"*Interactive view {n}: {caption} (in the HTML report)*")

    def to_html(self) -> str:
        style = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
                 "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;"
                 "padding:2px 8px;text-align:right}td:first-child{text-align:left}"
                 "img{max-width:100%}figure{margin:1em 0}.notes{font-size:90%;color:#444}")
        script = ""
        if self.interactive:
            from plotly.offline import get_plotlyjs

            script = "<script>" + get_plotlyjs() + "</script>"
        return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>"
                f"{html.escape(self.title)}</title><style>{style}</style>{script}</head><body>"
                f"<h1>{html.escape(self.title)}</h1>" + "\n".join(self.html_parts)
                + "</body></html>\n")

    def to_markdown(self) -> str:
        return f"# {self.title}\n\n" + "\n\n".join(self.md_parts) + "\n"


# ------------------------------------------------------------------ inputs

@dataclass
class Inputs:
    run_dirs: list[RunDir] = field(default_factory=list)
    views: list[ExplorationView] = field(default_factory=list)


def load_json_views(path: Path) -> list[ExplorationView]:
    """Views from one JSON file in any format we import (detected from its shape)."""
    from sembas_client.errors import FormatError
    from sembas_client.formats import parse_sample_log, parse_sembas_result
    from sembas_client.record import RECORD_FORMAT, ExplorationRecord

    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ImportFormatError(f"{path}: not readable JSON ({exc})") from None
    stem = path.stem
    try:
        if isinstance(data, dict) and data.get("format") == RECORD_FORMAT:
            meta = data.get("race", {}) if isinstance(data.get("race"), dict) else {}
            # our records from before rule sets followed today's "corrected" model
            rules = meta.get("rules", "corrected" if meta else None)
            return [view_from_record(ExplorationRecord.from_json(data, str(path)), stem,
                                     scenario=meta.get("scenario"),
                                     planner=meta.get("planner"), metric=meta.get("metric"),
                                     rules=rules)]
        if isinstance(data, dict) and "boundary" in data and "requests" not in data:
            return [view_from_sembas_result(parse_sembas_result(data, str(path)), stem)]
        if isinstance(data, (list, dict)):
            blocks = parse_sample_log(data, str(path))
            views = []
            for i, b in enumerate(blocks):
                v = view_from_sample_log(b, f"{stem} #{i + 1}")
                label = " ".join(x for x in (v.scenario, v.planner, v.metric) if x)
                views.append(view_from_sample_log(b, f"{stem} #{i + 1}" + (
                    f" ({label})" if label else "")))
            return views
    except FormatError as exc:
        raise ImportFormatError(f"{path}: {exc}") from None
    raise ImportFormatError(f"{path}: neither a sample log, a SEMBAS result nor an "
                            "exploration record")


def campaign_views(run: RunDir) -> list[ExplorationView]:
    folder = run.path / CAMPAIGN_DIR
    views: list[ExplorationView] = []
    if folder.is_dir():
        for file in sorted(folder.glob("*.json")):
            views.extend(load_json_views(file))
    return views


def gather(paths: Sequence[str | os.PathLike[str]]) -> Inputs:
    inputs = Inputs()
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            run = RunDir(path)
            inputs.run_dirs.append(run)
            inputs.views.extend(campaign_views(run))
        elif path.is_file():
            inputs.views.extend(load_json_views(path))
        else:
            raise AnalysisError(f"{path} does not exist")
    return inputs


# ------------------------------------------------------------------ sections

def _grid_sections(rep: Report, run: RunDir, *, explain: bool, settings: SurrogateSettings,
                   protocol: SelectionProtocol, log: Callable[[str], None]
                   ) -> tuple[pd.DataFrame | None, list[PipelineResult]]:
    from . import figures

    if not run.has("races"):
        return None, []
    races = run.read("races")
    rep.heading(f"Grid search: {run.path}")
    rep.table(table_one(races))
    results = _action_sections(rep, run, races, explain=explain, protocol=protocol, log=log)
    stored = load_explanations(run.path)
    exps: list[Explanation] = []
    if stored and stored[1]["races"] == len(races):
        exps = [e for e in stored[0] if e.target in RACE_TARGETS]
    elif explain and run.has("features"):
        start = time.perf_counter()
        exps = explain_run(run.path, targets=RACE_TARGETS, settings=settings, log=log,
                           progress=True)
        save_explanations(run.path, exps, settings, len(races))
        log(f"race-level explanations: {time.perf_counter() - start:.1f} s")
    if not exps:
        return races, results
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
    bar = Progress(2 * len(drawn) + 1, "race-level figures")
    for e in drawn:
        rep.figure(f"top features, {e.rules} / {e.planner} / {e.target}, experiment "
                   f"{e.experiment}", figures.top_features(e))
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
    return races, results


#: Race-level targets explained by :func:`analysis.explain.explain_run` in the report (the
#: action target is the surrogate pipelines' job).
RACE_TARGETS = ("pass", "out_of_bounds", "min_distance")


def _action_sections(rep: Report, run: RunDir, races: pd.DataFrame, *, explain: bool,
                     protocol: SelectionProtocol, log: Callable[[str], None]
                     ) -> list[PipelineResult]:
    """The attacker's action explained by every surrogate pipeline, per rule set, planner
    and experiment: entropy beside each surrogate's validated accuracy."""
    from dataclasses import asdict

    from . import figures
    from .surrogates import PIPELINES, as_explanation
    from .surrogates.run import explain_tables, load_results, round_data, save_results

    if not run.has("features"):
        return []
    meta = {"races": len(races), "protocol": asdict(protocol), "pipelines": list(PIPELINES),
            "racebound": asdict(PIPELINES["racebound"].settings),  # type: ignore[attr-defined]
            "version": 1}
    results = load_results(run.path, meta)
    if results is None:
        if not explain:
            return []
        start = time.perf_counter()
        results = explain_tables(round_data(run.path, progress=True), list(PIPELINES.values()),
                                 protocol=protocol, log=log)
        save_results(run.path, results, meta)
        log(f"surrogate pipelines: {time.perf_counter() - start:.1f} s")
    rep.heading("Explanations of the attacker's action: three surrogate pipelines")
    rep.text("Each pipeline explains the attacker's chosen action per round. as-published "
             "is the authors' pipeline (AUTHORS_RULES.md section 5): the authors' feature "
             "table (their 1 = defender, 2 = attacker; states in screen pixels), regression "
             "on the action index, z-scored inputs, model selection by cross-validated "
             "RMSE, then tree SHAP evaluated on the raw, unscaled rows the model never saw "
             "and the last column dropped. as-published-fixed explains the same model on "
             "the z-scored inputs it was trained on, every column kept. racebound is "
             "racebound's own surrogate: a classifier on racebound's features, scored on "
             "held-out races. Selection: " + protocol.describe() + ".")
    rows = []
    for r in results:
        paper_value = (paper.ENTROPY.get((r.planner, r.experiment))
                       if r.pipeline == "as-published" and r.rules == "authors" else None)
        rows.append((r.rules, r.planner, str(r.experiment), r.pipeline,
                     r.skipped and "skipped" or r.model,
                     "–" if r.skipped else f"{r.score_name} {r.cv_score:.3f}",
                     fmt(r.explained_r2, 3), fmt(r.entropy, 3), fmt(paper_value, 3)))
    rep.table(Table("SHAP feature-importance entropy, target: the attacker's action (nats)",
                    ("rule set", "planner", "experiment", "pipeline", "model",
                     "validated score", "R^2 on the inputs SHAP explained", "entropy (nats)",
                     "paper (nats)"), tuple(rows),
                    ("Experiment 1: centerline spawns (close_tail, far_tail); experiment 2: "
                     "all four spawns.",
                     "Validated score: for the authors' model the cross-validated R^2 of the "
                     "selected regressor (rows of a race may fall in different folds, as in "
                     "the authors' shuffled folds); for racebound the accuracy on held-out "
                     "races. R^2 on the inputs SHAP explained: the fitted model scored on the "
                     "very rows SHAP was given (raw rows for as-published).",
                     "The paper's figure stands beside the as-published rows of the authors "
                     "rule set only: that is the one comparable reading.")))
    top_rows = tuple((r.rules, r.planner, str(r.experiment), r.pipeline,
                      r.skipped or ", ".join(n for n, _ in r.top(5)),
                      r.dropped or "–") for r in results)
    rep.table(Table("Top 5 features per pipeline (by mean |SHAP|; each named by its car)",
                    ("rule set", "planner", "experiment", "pipeline", "top 5 features",
                     "column dropped"), top_rows))
    for name in PIPELINES:
        mine = [r for r in results if r.pipeline == name and not r.skipped]
        if mine:
            rep.text(f"Top features, {name}: " + "; ".join(
                f"{r.rules}/{r.planner}/exp{r.experiment}: "
                + ", ".join(n for n, _ in r.top(3)) for r in mine) + ".")
    drawn = [r for r in results if not r.skipped and r.experiment == 2]
    bar = Progress(len(drawn) + 1, "action figures")
    for r in drawn:
        rep.figure(f"top features, {r.pipeline}, {r.rules} / {r.planner}, experiment 2",
                   figures.top_features(as_explanation(r), title=(
                       f"{r.pipeline}: {r.rules} / {r.planner} (experiment 2)")))
        bar.update()
    group = [as_explanation(r) for r in results
             if r.pipeline == "racebound" and not r.skipped and r.by_round]
    if group:
        rep.figure("importance by round, target action (racebound pipeline)",
                   figures.by_round(group))
    bar.update()
    bar.close()
    return results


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


def _exploration_sections(rep: Report, views: Sequence[ExplorationView],
                          races: pd.DataFrame | None, edge_cases: int,
                          log: Callable[[str], None],
                          checks: Mapping[tuple[str, str, str, str], Any] | None = None
                          ) -> None:
    from . import figures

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
    _table_two(rep, views, checks)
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


def _table_two(rep: Report, views: Sequence[ExplorationView],
               checks: Mapping[tuple[str, str, str, str], Any] | None = None) -> None:
    for table in table_two(views, checks):
        rep.table(table)


def _boundary_sample_sections(rep: Report, store: str, log: Callable[[str], None]) -> None:
    from . import figures
    from .boundary_explain import explain_store

    try:
        found = explain_store(store)
    except Exception as exc:  # a store we cannot read is reported, not fatal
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
                       figures.top_features(f, title=f"{b.exploration}: {b.metric} near "
                                                     "the boundary"))
        log(f"boundary samples of {b.exploration} explained")


#: Column label of explorations whose rule set is unknown (imported from elsewhere).
IMPORTED = "imported"


def _volume(v: ExplorationView) -> float | None:
    vol = v.volume_reported
    if vol is None:
        vol = v.volume_from_boundary()
    if vol is None:
        vol = v.volume_from_samples()
    return vol


def table_two(views: Sequence[ExplorationView],
              checks: Mapping[tuple[str, str, str, str], Any] | None = None) -> list[Table]:
    """Table II (the paper's figure beside each rule set's) and the planners' envelope
    comparison per rule set; a note names explorations a sample cap cut short.
    ``checks`` (:mod:`analysis.volume_check`, by (scenario, metric, planner, rules)) add
    a column per rule set with the directly measured success share."""
    from .tables import departure_notes

    checks = checks or {}
    known = [v for v in views if v.scenario and v.planner and v.metric]
    if not known:
        return []
    truncated = [v.name for v in known if v.extra.get("done_reason") == "sample_budget"]
    order = [r for r in sim.RULE_SETS if any(v.rules == r for v in known)]
    order += sorted({v.rules for v in known if v.rules and v.rules not in sim.RULE_SETS})
    if any(v.rules is None for v in known):
        order.append(IMPORTED)
    ours: dict[tuple[str, str, str], dict[str, float | None]] = {}
    for v in known:
        key = (str(v.scenario), str(v.metric), str(v.planner))
        ours.setdefault(key, {})[v.rules or IMPORTED] = _volume(v)
    keys = sorted(ours, key=lambda k: (k[0], METRIC_ORDER.index(k[1])
                                       if k[1] in METRIC_ORDER else 9, k[2]))
    checked = [r for r in order if any(k[3] == r for k in checks)]

    def check_cell(key: tuple[str, str, str], rules: str) -> str:
        found = checks.get((*key, rules))
        return found.label() if found is not None else "–"

    rows = tuple((*key, fmt(paper.TABLE_II.get(key), 3),
                  *(fmt(ours[key].get(r), 3) for r in order),
                  *(check_cell(key, r) for r in checked)) for key in keys)
    notes = ["1.0 means no failure region's boundary was found.",
             "authors reproduces the authors' code decision for decision; corrected follows "
             "the paper's mathematics (docs/model.md, \"Rule sets\"). Nothing is tuned.",
             *departure_notes(order)]
    if IMPORTED in order:
        notes.append("imported: explorations read from files that do not say which rule set "
                     "produced them.")
    if truncated:
        notes.append(f"{len(truncated)} exploration(s) were cut short by a sample cap "
                     f"(--max-samples), so their volumes are provisional: "
                     f"{', '.join(sorted(truncated)[:4])}{' ...' if len(truncated) > 4 else ''}")
    if checked:
        n = max(c.samples for c in checks.values())
        notes.append(f"uniform check: the success share of {n} seeded uniform weight vectors "
                     "raced directly, with its 95 % Wilson interval (racebound campaign "
                     "--check-volume); where it disagrees with the SEMBAS estimate, the "
                     "explored boundary misses part of the failure region (or over-reaches).")
    tables = [Table("Table II: estimated success volume",
                    ("scenario", "outcome", "planner", "paper", *order,
                     *(f"{r} uniform check" for r in checked)), rows, tuple(notes))]
    comparison = envelope_comparison(known)
    if comparison:
        rows = tuple((s, m, r, fmt(b, 3), fmt(a, 3), fmt(c, 3)) for (s, m, r), (b, a, c)
                     in sorted(comparison.items(),
                               key=lambda kv: (kv[0][0], kv[0][1], order.index(kv[0][2])
                                               if kv[0][2] in order else 99)))
        tables.append(Table("Envelope comparison of the two planners (share of weight space)",
                            ("scenario", "outcome", "rules", "both succeed", "only scalar",
                             "only vector"), rows))
    return tables


def envelope_comparison(views: Sequence[ExplorationView]
                        ) -> dict[tuple[str, str, str], tuple[float, float, float]]:
    """(scenario, metric, rules) -> (both, only scalar, only vector) success volumes, for
    pairs of scalar and vector explorations of one rule set with halfspaces (or a
    no-boundary verdict)."""
    from sembas_client.structs import Halfspace
    from sembas_client.volume import Envelope, compare_envelopes

    def envelope(v: ExplorationView) -> Envelope | None:
        if len(v.surface):
            hs = [Halfspace(b, n) for b, n in zip(v.boundary_points, v.surface)]
            return Envelope.from_halfspaces(hs, v.dims)
        if v.volume_reported in (0.0, 1.0) and not len(v.boundary_points):
            return Envelope.from_halfspaces([], v.dims, empty_is_target=v.volume_reported == 1.0)
        return None

    index = {(v.scenario, v.metric, v.planner, v.rules or IMPORTED): v for v in views}
    out = {}
    for (scen, metric, planner, rules), v in index.items():
        if planner != "scalar" or (scen, metric, "vector", rules) not in index:
            continue
        a, b = envelope(v), envelope(index[(scen, metric, "vector", rules)])
        if a is None or b is None:
            continue
        cmp = compare_envelopes(a, b)
        out[(str(scen), str(metric), str(rules))] = (float(cmp.both), float(cmp.only_a),
                                                     float(cmp.only_b))
    return out


def build_report(paths: Sequence[str | os.PathLike[str]], out_dir: str | os.PathLike[str],
                 *, title: str = "racebound report", explain: bool = True,
                 settings: SurrogateSettings = SurrogateSettings(), edge_cases: int = 2,
                 stores: Sequence[str | os.PathLike[str]] = (),
                 log: Callable[[str], None] | None = None,
                 protocol: SelectionProtocol = FAST) -> tuple[Path, Path, Report]:
    """Write ``report.html`` and ``report.md`` into ``out_dir``; returns their paths and
    the report (its figure captions). ``stores`` are sample logs (SQLite paths or
    PostgreSQL DSNs) whose exploration samples are explained; a run directory's campaign
    store is found by itself. ``protocol`` is the authors' pipeline's model selection
    (``FAST`` by default, ``EXACT`` for the authors' own)."""
    say = log or (lambda _m: None)
    inputs = gather(paths)
    rep = Report(title)
    rep.text("Generated by racebound. Paper figures are from Toaz et al. (2025) and are "
             "shown for comparison only.")
    races = None
    for run in inputs.run_dirs:
        got, _ = _grid_sections(rep, run, explain=explain, settings=settings,
                                protocol=protocol, log=say)
        races = got if got is not None else races
    from .volume_check import load_checks

    checks: dict[tuple[str, str, str, str], Any] = {}
    for run in inputs.run_dirs:
        checks.update(load_checks(run.path / CAMPAIGN_DIR / "checks" / "volume.json"))
    _exploration_sections(rep, inputs.views, races, edge_cases, say, checks)
    sample_stores = [str(p) for p in stores] + [
        str(run.path / CAMPAIGN_DIR / "explorations" / "samples.sqlite")
        for run in inputs.run_dirs
        if (run.path / CAMPAIGN_DIR / "explorations" / "samples.sqlite").exists()]
    if explain:
        for store in sample_stores:
            _boundary_sample_sections(rep, store, say)
    if not rep.figures and not inputs.run_dirs and not inputs.views and not sample_stores:
        raise AnalysisError("nothing to report")
    rep.heading("The two rule sets")
    for note in DEVIATIONS:
        rep.text(note)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    html_path, md_path = out / "report.html", out / "report.md"
    for path, text in ((html_path, rep.to_html()), (md_path, rep.to_markdown())):
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return html_path, md_path, rep
