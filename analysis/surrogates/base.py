"""The one interface every surrogate pipeline implements, and what it returns."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np
import pandas as pd

from .. import importance as imp
from sim.errors import unknown_name

from ..errors import AnalysisError


@dataclass(frozen=True)
class SelectionProtocol:
    """How the authors' model selection is run.

    Attributes:
        name: shown in the report.
        folds: K of the K-fold cross-validation (shuffled rows, seeded).
        max_selection_rows: the cross-validation runs on a seeded sample of this many
            rows (``None``: all rows). The winner is always refitted on all rows.
        max_explain_rows: SHAP values are computed for a seeded sample of this many rows
            (``None``: all rows).
        candidates: the models compared (keys of
            :data:`analysis.surrogates.as_published.CANDIDATES`).
    """

    name: str
    folds: int
    max_selection_rows: int | None
    max_explain_rows: int | None
    candidates: tuple[str, ...] = ("dt", "rf", "gbr", "xgb")

    def describe(self) -> str:
        from .as_published import CANDIDATES

        rows = ("all rows" if self.max_selection_rows is None
                else f"a seeded sample of {self.max_selection_rows:,} rows")
        shap = ("all rows" if self.max_explain_rows is None
                else f"a seeded sample of {self.max_explain_rows:,} rows")
        models = ", ".join(CANDIDATES.get(c, c) for c in self.candidates)
        return (f"protocol {self.name!r}: {self.folds}-fold cross-validated RMSE on {rows} "
                f"picks among {models} (library defaults), the winner is refitted on all "
                f"rows; SHAP on {shap}")


#: The authors' protocol: four candidates, 10-fold CV on every row, SHAP on every row.
EXACT = SelectionProtocol("exact", 10, None, None)
#: The default: the two models the authors' own selection ended with (XGBoost, a
#: decision tree), with library defaults, selected on a sample. A random forest or
#: gradient boosting with library defaults (100 unbounded trees over ~500 features)
#: costs minutes per table on 2 cores, and the report's budget is 3 minutes in all.
FAST = SelectionProtocol("fast", 3, 600, 1_500, ("dt", "xgb"))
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
    names (feature prefixes).
    """

    rules: str
    planner: str
    experiment: int
    features: pd.DataFrame
    races: pd.DataFrame
    objectives: tuple[str, ...]

    @property
    def label(self) -> str:
        return f"{self.rules}/{self.planner}/exp{self.experiment}"


#: Fits shared between pipelines of one report (as-published and its fix share a model).
FitCache = dict[tuple[Any, ...], Any]
#: Called after every unit of work (a fit, a SHAP pass) with a short description.
Tick = Callable[[str], None]


@dataclass
class PipelineResult:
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
        seconds: wall time per stage.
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

    @property
    def entropy(self) -> float | None:
        if self.skipped or not self.importance.size or self.importance.sum() <= 0:
            return None
        return imp.shannon_entropy(self.importance)

    def label(self, index: int) -> str:
        car = self.cars[index]
        return f"{self.names[index]} ({car})" if car else self.names[index]

    def top(self, k: int = 5) -> list[tuple[str, float]]:
        """The ``k`` most important features, each named with its car."""
        if self.skipped:
            return []
        order = sorted(range(len(self.names)),
                       key=lambda i: (-float(self.importance[i]), self.names[i]))[:k]
        return [(self.label(i), float(self.importance[i])) for i in order]

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["names"], data["cars"] = list(self.names), list(self.cars)
        data["importance"] = self.importance.tolist()
        data["by_round"] = {str(k): v for k, v in self.by_round.items()}
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "PipelineResult":
        data = dict(data)
        data["names"], data["cars"] = tuple(data["names"]), tuple(data["cars"])
        data["importance"] = np.asarray(data["importance"], dtype=float)
        data["by_round"] = {int(k): float(v) for k, v in data["by_round"].items()}
        return cls(**data)


class SurrogatePipeline(ABC):
    """A named way from a table of rounds to SHAP importances and their entropy."""

    name: ClassVar[str]
    description: ClassVar[str]

    @abstractmethod
    def explain(self, data: RoundData, *, seed: int, protocol: SelectionProtocol,
                cache: FitCache | None = None, tick: Tick | None = None) -> PipelineResult:
        """Fit (or reuse from ``cache``) and explain one table.

        Raises:
            AnalysisError: the table cannot be explained (too few rows, one action).
        """

    @abstractmethod
    def steps(self, protocol: SelectionProtocol, fitted: bool = False) -> int:
        """How many times :meth:`explain` calls ``tick`` (for progress); ``fitted``: the
        cache already holds this pipeline's model (as-published and its fix share one)."""


def seeded_rows(n: int, limit: int | None, seed: int) -> np.ndarray:
    """All of ``range(n)`` or a sorted seeded sample of ``limit`` of them."""
    if limit is None or n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, limit, replace=False))


def r2_score(y: np.ndarray, pred: np.ndarray) -> float:
    y, pred = np.asarray(y, dtype=float), np.asarray(pred, dtype=float)
    ss = float(((y - y.mean()) ** 2).sum())
    return 1.0 - float(((y - pred) ** 2).sum()) / ss if ss > 0 else float("nan")


def as_explanation(res: PipelineResult) -> Any:
    """The result as an :class:`analysis.explain.Explanation` of the action target (for
    the report's figures); features are named with their car."""
    from ..explain import Explanation

    labels = tuple(res.label(i) for i in range(len(res.names)))
    return Explanation(res.planner, "action", res.experiment,
                       "regression" if res.score_name == "R^2" else "classification",
                       res.score_name, res.cv_score, float("nan"), res.n_rows, 0,
                       res.n_explained, labels, res.importance, res.by_round,
                       sum(res.seconds.values()), res.skipped, res.rules)
