"""The report's sections on the attacker's action: each published SHAP entropy set
beside what racebound's races and the authors' own table give, and taken apart one
correction at a time, every entropy beside its surrogate's accuracy."""

from __future__ import annotations

from typing import Sequence

from racebound.analysis import paper
from racebound.analysis.explain.authors_table import PUBLISHED_TABLES
from racebound.analysis.explain.surrogates import PUBLISHED, READINGS, PipelineResult, SelectionProtocol
from racebound.analysis.explain.surrogates.readings import AUTHORS_TWINS, Reading
from racebound.analysis.tables import Table, fmt
from racebound.analysis.present.report.document import Report

#: A published figure counts as given by a table when the table, read as published,
#: comes within this many nats of it: about 2.5 times the range (0.04 nats) that the fast
#: protocol's SHAP sample alone gives over five seeds on the authors' own table
#: (``bench/surrogates.py --authors-table``).
REPRODUCED_WITHIN = 0.1

_READINGS: dict[str, Reading] = {r.name: r for r in (*READINGS, AUTHORS_TWINS)}


def _title(name: str) -> str:
    reading = _READINGS.get(name)
    return reading.title if reading else "racebound's surrogate" if name == "racebound" else name


def _find(results: Sequence[PipelineResult], rules: str, planner: str, experiment: int,
          pipeline: str) -> PipelineResult | None:
    for r in results:
        if (r.rules, r.planner, r.experiment, r.pipeline) == (rules, planner, experiment,
                                                              pipeline):
            return r
    return None


def _delta(value: float | None, reference: float | None) -> str:
    if value is None or reference is None:
        return "–"
    return f"{value - reference:+.3f}"


def verdict(planner: str, experiment: int, ours: float | None, theirs: float | None,
            published_given: bool) -> str:
    """What the evidence says about one published figure (see :data:`REPRODUCED_WITHIN`)."""
    figure = paper.ENTROPY[(planner, experiment)]
    near = lambda v: v is not None and abs(v - figure) <= REPRODUCED_WITHIN  # noqa: E731
    if ours is None:  # the authors' table alone
        return ("the authors' table reproduces it" if near(theirs) else
                "the authors' own table does not give it") + " (no racebound races given)"
    if near(ours):
        return ("racebound's races reproduce it" + (
            " (and so does the authors' table)" if near(theirs) else ""))
    if near(theirs):
        return "only the authors' data reproduces it; racebound's races do not"
    if published_given and theirs is not None:
        return ("it comes out of no data available: neither racebound's races nor the "
                "authors' own table gives it")
    where = PUBLISHED_TABLES.get(planner)
    return ("racebound's races do not reproduce it; " + (
        f"the authors' table ({where}; racebound report --authors-table FILE) was not "
        "given" if where else "the authors published no table of this planner"))


def _verdict_of(results: Sequence[PipelineResult], planner: str, experiment: int,
                published_given: bool) -> str:
    """:func:`verdict` on the as-published readings of racebound's races (authors' rules)
    and of the authors' table among ``results``; the authors' table counts as given only
    where it has this figure's experiment and planner."""
    ours = _find(results, "authors", planner, experiment, "as-published")
    theirs = _find(results, PUBLISHED, planner, experiment, "as-published")
    return verdict(planner, experiment, ours.entropy if ours is not None else None,
                   theirs.entropy if theirs is not None else None,
                   published_given and theirs is not None)


def sources_table(run_results: Sequence[PipelineResult],
                  published: Sequence[PipelineResult], published_given: bool) -> Table:
    """One row per published entropy: the paper's figure, racebound's races (authors'
    rules) and the authors' table, both read as published, and what that supports."""
    rows = []
    for (planner, experiment), figure in paper.ENTROPY.items():
        ours = _find(run_results, "authors", planner, experiment, "as-published")
        theirs = _find(published, PUBLISHED, planner, experiment, "as-published")
        e_ours = ours.entropy if ours is not None else None
        e_theirs = theirs.entropy if theirs is not None else None
        if ours is None and theirs is None:
            continue
        rows.append((planner, str(experiment), f"{figure:.3f}",
                     fmt(e_ours, 3), _delta(e_ours, figure),
                     "not given" if theirs is None else fmt(e_theirs, 3),
                     _delta(e_theirs, figure),
                     _verdict_of([*published, *run_results], planner, experiment,
                                 published_given)))
    return Table("Where each published SHAP entropy comes from (nats; the authors' pipeline "
                 "as published)",
                 ("planner", "experiment", "paper", "racebound's races (authors rules)",
                  "difference", "the authors' table", "difference", "what the evidence says"),
                 tuple(rows),
                 (f"A figure counts as reproduced within {REPRODUCED_WITHIN} nats: about 2.5 "
                  "times the range (0.04 nats) the fast protocol's SHAP sample alone gives "
                  "over five seeds on the authors' table.",
                  "The authors published their vector table only: "
                  f"{PUBLISHED_TABLES['vector']}.",
                  "The readings below take each figure apart."))


def readings_table(results: Sequence[PipelineResult], published_given: bool = False
                   ) -> Table:
    """Every reading of every table, one correction at a time, each entropy beside its
    surrogate's accuracy and its change against the table read as published; beside
    the paper's figure, what the evidence says of it (:func:`verdict`)."""
    rows = []
    for r in results:
        base = _find(results, r.rules, r.planner, r.experiment, "as-published")
        base_e = base.entropy if base is not None else None
        figure = (paper.ENTROPY.get((r.planner, r.experiment))
                  if r.pipeline == "as-published" and r.rules in ("authors", PUBLISHED)
                  else None)
        note = r.skipped or ""
        if figure is not None and not r.skipped:
            note = _verdict_of(results, r.planner, r.experiment, published_given)
        moved = f"; {r.target_changed:,} targets moved" if r.target_changed else ""
        rows.append((_source(r.rules), r.planner, str(r.experiment), _title(r.pipeline),
                     r.skipped and "skipped" or r.model + moved,
                     "–" if r.skipped else f"{r.score_name} {r.cv_score:.3f}",
                     fmt(r.explained_r2, 3), fmt(r.entropy, 3),
                     "–" if r.pipeline == "as-published" else _delta(r.entropy, base_e),
                     fmt(figure, 3), note))
    return Table("SHAP feature-importance entropy of the attacker's action, one correction "
                 "at a time (nats)",
                 ("data", "planner", "experiment", "reading", "model", "validated score",
                  "R^2 on the rows SHAP explained", "entropy (nats)",
                  "change against as published", "paper (nats)", "note"),
                 tuple(rows),
                 ("Experiment 1: centerline spawns (close_tail, far_tail); experiment 2: "
                  "all four spawns.",
                  "Each reading changes one thing against as published: "
                  + "; ".join(f"{r.title}: {r.changes}" for r in (*READINGS, AUTHORS_TWINS)
                              if r.changes)
                  + "; racebound's surrogate: racebound's own classifier (below).",
                  "Validated score: for the authors' model its R^2 on held-out rows of the "
                  "selection sample (shuffled rows, as the authors' folds: rounds of one "
                  "race fall on both sides); for racebound's surrogate the accuracy on "
                  "held-out races. R^2 on the rows SHAP explained: the fitted model scored "
                  "on the very rows given to SHAP (the raw rows where SHAP reads them).",
                  "Readings with the same fit (same rows and target) share one model: "
                  "as published, SHAP on the training rows and last column kept always "
                  "do; twins named once does where no target moved.",
                  "The paper's figure stands beside the as-published rows of the authors' "
                  "rules and of the authors' table only."))


def _source(rules: str) -> str:
    return "the authors' table" if rules == PUBLISHED else f"racebound, {rules} rules"


def top_features_table(results: Sequence[PipelineResult],
                       pipelines: Sequence[str] = ("as-published", "without-leak",
                                                   "all-corrections", "authors-twins",
                                                   "racebound")) -> Table:
    rows = tuple((_source(r.rules), r.planner, str(r.experiment), _title(r.pipeline),
                  r.skipped or ", ".join(n for n, _ in r.top(5)), r.dropped or "–")
                 for r in results if r.pipeline in pipelines)
    return Table("Top 5 features per reading (by mean |SHAP|; each named by its car)",
                 ("data", "planner", "experiment", "reading", "top 5 features",
                  "column dropped"), rows)


def write_action_sections(rep: Report, run_results: Sequence[PipelineResult],
                          published: Sequence[PipelineResult], *,
                          protocol: SelectionProtocol, published_source: str | None,
                          progress: bool = True) -> None:
    """The sections on the attacker's action: where each published figure comes from,
    every reading with its accuracy, and the top features."""
    from racebound.analysis.present import figures
    from racebound.analysis.progress import Progress
    from racebound.analysis.explain.surrogates import as_explanation

    results = [*published, *run_results]
    if not results:
        return
    rep.heading("The attacker's action: the published SHAP entropies taken apart")
    rep.text(
        "The paper's entropies come from the authors' pipeline (docs/authors.md "
        "§5): their per-round table (their 1 = defender, 2 = attacker; both cars' states "
        "logged one simulation step into the round, after the chosen action has started, "
        "in screen pixels), regression on the action index, z-scored inputs, model "
        "selection by cross-validated RMSE, SHAP on the raw rows the model never saw, the "
        "last column dropped. Each reading below changes one of these; racebound's "
        "surrogate is racebound's own classifier on racebound's features, scored on "
        "held-out races. Selection: " + protocol.describe() + "."
        + (f" The authors' table: {published_source} (read with the winner refitted on "
           "all rows and SHAP on every row, as the authors did)." if published_source
           else ""))
    rep.table(sources_table(run_results, published, published_source is not None))
    rep.table(readings_table(results, published_source is not None))
    rep.table(top_features_table(results))
    for name in ("as-published", "all-corrections", "racebound"):
        mine = [r for r in results if r.pipeline == name and not r.skipped]
        if mine:
            rep.text(f"Top features, {_title(name)}: " + "; ".join(
                f"{_source(r.rules)}/{r.planner}/exp{r.experiment}: "
                + ", ".join(n for n, _ in r.top(3)) for r in mine) + ".")
    drawn = [r for r in results if not r.skipped and r.experiment == 2
             and r.pipeline in ("as-published", "racebound")]
    bar = Progress(len(drawn) + 1, "action figures", enabled=progress)
    for r in drawn:
        rep.figure(f"top features, {_title(r.pipeline)}: {_source(r.rules)} / {r.planner}, "
                   "experiment 2",
                   figures.top_features_png(as_explanation(r), title=(
                       f"{_title(r.pipeline)}: {_source(r.rules)} / {r.planner} "
                       "(experiment 2)")))
        bar.update()
    group = [as_explanation(r) for r in results
             if r.pipeline == "racebound" and not r.skipped and r.by_round]
    if group:
        rep.figure("importance by round, target action (racebound pipeline)",
                   figures.by_round(group))
    bar.update()
    bar.close()
