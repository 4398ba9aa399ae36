"""The readings of the authors' pipeline: as published, and with one correction at a
time, so that each published entropy can be taken apart.

A reading fixes four things: where a row's states are taken (one step into the round as
the authors logged them, or at the round's start, where the decision was made), which
rows SHAP explains (the raw rows, the authors' slip, or the z-scored rows the model was
trained on), whether the last feature column is dropped from the aggregation (the
authors' other slip), and the target (the chosen action index; twins named once; or the
authors' own choices read from their published table). Everything else (the table's
columns, z-scoring, model selection, refit, the entropy) is the authors' pipeline
(docs/authors.md §5).
"""

from __future__ import annotations

from dataclasses import dataclass

from analysis.errors import AnalysisError

#: Target kinds: the action the attacker chose (racebound's in racebound's races, the
#: authors' in their table); the lowest index driving the same motion in that round; the
#: authors' own choice for the same race and round (from their published table).
TARGETS = ("chosen", "lowest-twin", "authors")


@dataclass(frozen=True)
class Reading:
    """One way of running the authors' pipeline.

    Attributes:
        name: the pipeline name (results, the report).
        title: a short title for tables.
        changes: what it changes against the pipeline as published ("" for that one).
        states: ``"logged"`` (one step into the round) or ``"start"`` (the round's start).
        shap_rows: ``"raw"`` (unscaled rows, as published) or ``"trained"`` (the
            z-scored rows the model was fitted on).
        drop_last: drop the last feature column from the aggregation (as published).
        target: one of :data:`TARGETS`.
    """

    name: str
    title: str
    changes: str
    states: str = "logged"
    shap_rows: str = "raw"
    drop_last: bool = True
    target: str = "chosen"

    def __post_init__(self) -> None:
        if self.states not in ("logged", "start") or self.shap_rows not in ("raw", "trained") \
                or self.target not in TARGETS:
            raise AnalysisError(f"reading {self.name!r}: states, shap_rows or target unknown")


AS_PUBLISHED = Reading("as-published", "as published", "")
WITHOUT_LEAK = Reading(
    "without-leak", "without the leak",
    "both cars' states at the round's start (what the decision was made from), not one "
    "step in, after the chosen action has started to move the attacker", states="start")
SHAP_ON_TRAINING_ROWS = Reading(
    "shap-on-training-rows", "SHAP on the training rows",
    "SHAP explains the z-scored rows the model was trained on, not the raw rows",
    shap_rows="trained")
LAST_COLUMN_KEPT = Reading(
    "last-column-kept", "last column kept",
    "the last feature column stays in the aggregation", drop_last=False)
TWINS_ONCE = Reading(
    "twins-once", "twins named once",
    "target: the lowest index among the actions whose roll-outs coincide in that round "
    "(hold and accelerate at the speed limit are one motion)", target="lowest-twin")
ALL_CORRECTIONS = Reading(
    "all-corrections", "all corrections",
    "every correction above at once: states at the round's start, SHAP on the training "
    "rows, every column, twins named once", states="start", shap_rows="trained",
    drop_last=False, target="lowest-twin")
AUTHORS_TWINS = Reading(
    "authors-twins", "the authors' twin choices",
    "target: the authors' own choice in the same race and round (from their published "
    "table), which differs from racebound's only between twins", target="authors")

#: The readings of every table, in report order.
READINGS: tuple[Reading, ...] = (AS_PUBLISHED, WITHOUT_LEAK, SHAP_ON_TRAINING_ROWS,
                                 LAST_COLUMN_KEPT, TWINS_ONCE, ALL_CORRECTIONS)
