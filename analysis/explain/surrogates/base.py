"""The one interface every surrogate pipeline implements, and what it returns."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np
import pandas as pd

from sim.errors import unknown_name

from analysis.errors import AnalysisError
from analysis.explain.explanations import Explanation
from analysis.explain.result import ShapResult

#: The candidate models of the authors' model selection: kind -> name in words.
CANDIDATES: dict[str, str] = {"dt": "decision tree", "rf": "random forest",
                              "gbr": "gradient boosting", "xgb": "XGBoost"}


@dataclass(frozen=True)
class SelectionProtocol:
    """How the authors' model selection and fit are run.

    The model kind is selected once per table, on the table as published (the authors'
    selection: lowest cross-validated RMSE among ``candidates``); every reading of that
    table fits that kind to its own rows, so a correction changes only what it names.

    Attributes:
        name: shown in the report.
        folds: K of the selection's K-fold cross-validation (shuffled rows, seeded).
        max_selection_rows: the selection runs on a seeded sample of this many rows
            (``None``: all rows).
        max_explain_rows: SHAP values are computed for a seeded sample of this many rows
            (``None``: all rows).
        candidates: the models compared (keys of
            :data:`CANDIDATES`).
        validation_folds: each reading's validated score is the R^2 of the selected kind
            in this many of the selection's folds (same rows, same folds), ``None``: all
            of them. Every reading's model is then refitted on all its rows (the authors).
    """

    name: str
    folds: int
    max_selection_rows: int | None
    max_explain_rows: int | None
    candidates: tuple[str, ...] = ("dt", "rf", "gbr", "xgb")
    validation_folds: int | None = None

    def __post_init__(self) -> None:
        if self.folds < 2:
            raise AnalysisError(f"protocol {self.name!r}: at least 2 folds, got {self.folds}")
        if not self.candidates:
            raise AnalysisError(f"protocol {self.name!r}: no candidate models")
        if self.validation_folds is not None and not 1 <= self.validation_folds <= self.folds:
            raise AnalysisError(f"protocol {self.name!r}: validation_folds must lie in "
                                f"1..{self.folds}")

    @property
    def scored_folds(self) -> int:
        """Folds a reading's validated score is measured in."""
        return self.folds if self.validation_folds is None else self.validation_folds

    def selection_steps(self) -> int:
        """Model fits of one selection."""
        return self.folds * len(self.candidates)

    def fit_steps(self) -> int:
        """Model fits of one reading: its validation folds and the refit."""
        return self.scored_folds + 1

    def describe(self) -> str:
        rows = ("all rows" if self.max_selection_rows is None
                else f"a seeded sample of {self.max_selection_rows:,} rows")
        shap = ("all rows" if self.max_explain_rows is None
                else f"a seeded sample of {self.max_explain_rows:,} rows")
        models = ", ".join(CANDIDATES.get(c, c) for c in self.candidates)
        if self.scored_folds == self.folds:
            score = "its cross-validated R^2 on each reading's rows"
        else:
            score = (f"its R^2 in {self.scored_folds} of those folds on each reading's rows "
                     f"(trained on the other folds)")
        return (f"protocol {self.name!r}: {self.folds}-fold cross-validated RMSE on {rows} "
                f"of the table as published picks the model among {models} (library "
                f"defaults); validated score: {score}; the model is refitted on all of a "
                f"reading's rows; SHAP on {shap}")


#: The authors' protocol: four candidates, 10-fold CV on every row, the winner refitted
#: on every row, SHAP on every row.
EXACT = SelectionProtocol("exact", 10, None, None)
#: The default: the two models the authors' own selection ended with (XGBoost, a
#: decision tree), library defaults, selected on a sample, each reading scored in one
#: of the selection's folds. A random forest or gradient boosting with library defaults
#: (100 unbounded trees over ~500 features) costs minutes per fit on 2 cores; an XGBoost
#: fit costs ~4 s even on a few hundred rows (its split search runs over features x
#: bins), so the number of fits, not the rows, sets the cost.
FAST = SelectionProtocol("fast", 3, 600, 1_500, ("dt", "xgb"), validation_folds=1)
PROTOCOLS = {p.name: p for p in (EXACT, FAST)}


def get_protocol(name: str) -> SelectionProtocol:
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise AnalysisError(unknown_name("selection protocol", name, PROTOCOLS)) from None


@dataclass(frozen=True)
class RoundData:
    """The rounds of one table: a rule set, a planner, an experiment.

    ``features`` is the run directory's long features table restricted to these races,
    ``races`` their races-table rows, ``objectives`` the cost structure's objective
    names (feature prefixes). ``published_actions``: the authors' own choice of the
    attacker's action in these races (columns ``key``, ``round``, ``attacker_action``),
    from a table they published; a message when that table cannot give them; None when
    no table was given or it is not of these races' planner and rules.
    """

    rules: str
    planner: str
    experiment: int
    features: pd.DataFrame
    races: pd.DataFrame
    objectives: tuple[str, ...]
    published_actions: pd.DataFrame | str | None = None

    @property
    def label(self) -> str:
        return f"{self.rules}/{self.planner}/exp{self.experiment}"


#: What the readings of one table share: its table variants, fits (keyed by a digest of
#: the training data and the selection protocol) and SHAP values (keyed by the fit and
#: the rows explained).
FitCache = dict[tuple[Any, ...], Any]
#: Called after every unit of work (a fit, a SHAP pass) with a short description.
Tick = Callable[[str], None]


@dataclass
class PipelineResult(ShapResult):
    """What a pipeline says about one table.

    Attributes:
        importance: mean |SHAP| per feature in ``names`` (after any column the pipeline
            drops, which is then named in ``dropped``).
        cars: the car each feature describes (or None).
        score_name, cv_score, validation: the surrogate's validated accuracy ("R^2" or
            "accuracy") and how it was measured.
        explained_r2: R^2 of the fitted model on the very inputs SHAP explained (None
            for classifiers).
        model: the fitted model's kind; ``selection`` each candidate's CV RMSE.
        seconds: wall time per stage (0 for a stage whose result was shared).
        fit_id: the digest of the training data (inputs and target) of the fitted model;
            readings with equal ids explain one fit.
        target_changed: rows whose target the reading changed (e.g. twins named once).
    """

    pipeline: str
    rules: str
    planner: str
    experiment: int
    score_name: str
    cv_score: float
    validation: str
    explained_r2: float | None
    model: str
    names: tuple[str, ...]
    cars: tuple[str | None, ...]
    importance: np.ndarray
    dropped: str | None = None
    selection: dict[str, float] = field(default_factory=dict)
    n_rows: int = 0
    n_explained: int = 0
    by_round: dict[int, float] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    skipped: str | None = None
    fit_id: str = ""
    target_changed: int = 0

    TUPLE_FIELDS: ClassVar[tuple[str, ...]] = ("names", "cars")

    def label(self, index: int) -> str:
        car = self.cars[index]
        return f"{self.names[index]} ({car})" if car else self.names[index]


class SurrogatePipeline(ABC):
    """A named way from a table of rounds to SHAP importances and their entropy."""

    name: str
    description: str

    @abstractmethod
    def explain(self, data: RoundData, *, seed: int, protocol: SelectionProtocol,
                cache: FitCache | None = None, tick: Tick | None = None) -> PipelineResult:
        """Fit (or reuse from ``cache``) and explain one table.

        Raises:
            AnalysisError: the table cannot be explained (too few rows, one action).
        """

    @abstractmethod
    def steps(self, protocol: SelectionProtocol) -> int:
        """How many times :meth:`explain` calls ``tick`` (for progress), shared fits
        included."""

    def applies(self, data: RoundData) -> bool:
        """Whether this pipeline reads ``data`` at all (a reading of the authors' own
        choices needs their table)."""
        return True


def seeded_rows(n: int, limit: int | None, seed: int) -> np.ndarray:
    """All of ``range(n)`` or a sorted seeded sample of ``limit`` of them."""
    if limit is None or n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, limit, replace=False))


def r2_score(y: np.ndarray, pred: np.ndarray) -> float:
    y, pred = np.asarray(y, dtype=float), np.asarray(pred, dtype=float)
    ss = float(((y - y.mean()) ** 2).sum())
    return 1.0 - float(((y - pred) ** 2).sum()) / ss if ss > 0 else float("nan")


def as_explanation(res: PipelineResult) -> Explanation:
    """The result as an :class:`analysis.explain.explanations.Explanation` of the action target (for
    the report's figures); features are named with their car."""
    labels = tuple(res.label(i) for i in range(len(res.names)))
    return Explanation(res.planner, "action", res.experiment,
                       "regression" if res.score_name == "R^2" else "classification",
                       res.score_name, res.cv_score, float("nan"), res.n_rows, 0,
                       res.n_explained, labels, res.importance, res.by_round,
                       sum(res.seconds.values()), res.skipped, res.rules)
