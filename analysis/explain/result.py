"""What every explanation result shares, written once: mean |SHAP| per named feature,
its entropy, the top features and the JSON form the run directory stores.

:class:`analysis.explain.explanations.Explanation` (a forest on the grid's features) and
:class:`analysis.explain.surrogates.base.PipelineResult` (a surrogate pipeline on one
table of rounds) are dataclasses on this base; each adds only what it alone records.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any, ClassVar, TypeVar

import numpy as np

from analysis.explain import importance as imp

R = TypeVar("R", bound="ShapResult")


class ShapResult:
    """Mean |SHAP| ``importance`` per feature in ``names`` (a dataclass subclass holds
    the fields), ``by_round`` the importance summed per round, ``skipped`` why nothing
    was fitted (then there is no entropy and no top feature)."""

    names: tuple[str, ...]
    importance: np.ndarray
    by_round: dict[int, float]
    skipped: str | None
    #: Fields held as tuples, stored as JSON lists.
    TUPLE_FIELDS: ClassVar[tuple[str, ...]] = ("names",)

    @property
    def entropy(self) -> float | None:
        """Shannon entropy (nats) of the importances; None when skipped or all zero."""
        if self.skipped or not self.importance.size or self.importance.sum() <= 0:
            return None
        return imp.shannon_entropy(self.importance)

    def label(self, index: int) -> str:
        """How feature ``index`` is named in tables and figures."""
        return self.names[index]

    def top(self, k: int = 10) -> list[tuple[str, float]]:
        """The ``k`` most important features (label, mean |SHAP|), largest first, ties by
        name; none when skipped."""
        if self.skipped:
            return []
        return [(self.label(i), float(self.importance[i]))
                for i in imp.top_indices(self.names, self.importance, k)]

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)  # type: ignore[call-overload]  # subclasses are dataclasses
        for name in self.TUPLE_FIELDS:
            data[name] = list(getattr(self, name))
        data["importance"] = self.importance.tolist()
        data["by_round"] = {str(k): v for k, v in self.by_round.items()}
        return data  # type: ignore[no-any-return]

    @classmethod
    def from_json(cls: type[R], data: dict[str, Any]) -> R:
        data = dict(data)
        for name in cls.TUPLE_FIELDS:
            data[name] = tuple(data[name])
        data["importance"] = np.asarray(data["importance"], dtype=float)
        data["by_round"] = {int(k): float(v) for k, v in data["by_round"].items()}
        return cls(**data)
