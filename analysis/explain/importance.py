"""Pure maths on SHAP values: mean |SHAP| importances, their entropy, and aggregations
by cost-matrix entry and by round, read from the paper's feature names.

Everything here is a function of arrays and names; nothing fits a model.
"""

from __future__ import annotations

import re
from typing import Sequence

import numpy as np

from analysis.errors import OutOfDomainError

#: Paper feature name: objective or state, player, indices, round.
FEATURE_NAME = re.compile(
    r"^(?:(?P<obj>[A-Z][A-Za-z]*?)(?P<player>[12])_(?P<n>\d+)_(?P<m>\d+)"
    r"|State(?P<splayer>[12])_(?P<field>x|y|v|phi|beta))(?:_(?P<round>\d+))?$")


def parse_feature_name(name: str) -> dict[str, object] | None:
    """The parts of a paper feature name, or ``None`` for other names (e.g. weights).

    Returns ``{"kind": "cost", "objective", "player", "n", "m", "round"}`` (1-based
    indices; ``round`` None when the name has no round suffix) or
    ``{"kind": "state", "player", "field", "round"}``.
    """
    match = FEATURE_NAME.match(name)
    if not match:
        return None
    rnd = int(match["round"]) if match["round"] else None
    if match["field"]:
        return {"kind": "state", "player": int(match["splayer"]), "field": match["field"],
                "round": rnd}
    return {"kind": "cost", "objective": match["obj"], "player": int(match["player"]),
            "n": int(match["n"]), "m": int(match["m"]), "round": rnd}


def mean_abs_shap(values: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    """Mean |SHAP| per feature.

    Accepts (rows, features) for a regression or single output, (rows, features,
    outputs) for a classifier, or a list of (rows, features) arrays (one per class, the
    older SHAP layout). Multiple outputs are averaged, so each class counts equally.
    """
    if isinstance(values, (list, tuple)):
        arr = np.stack([np.asarray(v, dtype=float) for v in values], axis=-1)
    else:
        arr = np.asarray(values, dtype=float)
    if arr.ndim == 2:
        return np.abs(arr).mean(axis=0)
    if arr.ndim == 3:
        return np.abs(arr).mean(axis=(0, 2))
    raise OutOfDomainError(f"SHAP values must have 2 or 3 dimensions, got shape {arr.shape}")


def row_abs_shap(values: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    """|SHAP| per (row, feature), outputs averaged: (rows, features)."""
    if isinstance(values, (list, tuple)):
        arr = np.stack([np.asarray(v, dtype=float) for v in values], axis=-1)
    else:
        arr = np.asarray(values, dtype=float)
    return np.abs(arr) if arr.ndim == 2 else np.abs(arr).mean(axis=2)


def normalise(importance: np.ndarray) -> np.ndarray:
    """A probability distribution proportional to ``importance`` (>= 0, not all 0)."""
    imp = np.asarray(importance, dtype=float)
    if imp.ndim != 1 or (imp < 0).any() or not np.isfinite(imp).all():
        raise OutOfDomainError("importances must be a finite, non-negative vector")
    total = imp.sum()
    if total <= 0:
        raise OutOfDomainError("importances are all zero; the distribution is undefined")
    return imp / total


def shannon_entropy(importance: np.ndarray) -> float:
    """Entropy (nats) of the normalised importance distribution: 0 when one feature
    carries everything, ln(F) when F features share it equally."""
    p = normalise(importance)
    p = p[p > 0]
    # + 0.0: one feature gives -(1 ln 1) = -0.0, which tables would print as "-0.000"
    return float(-(p * np.log(p)).sum()) + 0.0


def top_indices(names: Sequence[str], importance: np.ndarray, k: int = 10) -> list[int]:
    """Indices of the ``k`` most important features, largest first (ties by name)."""
    imp = np.asarray(importance, dtype=float)
    return sorted(range(len(names)), key=lambda i: (-float(imp[i]), names[i]))[:k]


def cost_entry_importance(names: Sequence[str], importance: np.ndarray, *, player: int = 1,
                          objectives: Sequence[str] | None = None, n: int = 9, m: int = 9
                          ) -> dict[str, np.ndarray]:
    """Importance of each cost-matrix entry: objective -> (n, m) array whose (k, l) is the
    summed importance of ``{objective}{player}_{k+1}_{l+1}`` over all rounds (or of the
    round-less name in per-round tables). Features of other kinds are ignored."""
    out: dict[str, np.ndarray] = {}
    imp = np.asarray(importance, dtype=float)
    for name, value in zip(names, imp):
        parts = parse_feature_name(name)
        if not parts or parts["kind"] != "cost" or parts["player"] != player:
            continue
        obj = str(parts["objective"])
        if objectives is not None and obj not in objectives:
            continue
        grid = out.setdefault(obj, np.zeros((n, m)))
        grid[int(parts["n"]) - 1, int(parts["m"]) - 1] += value  # type: ignore[call-overload]
    if objectives is not None:
        for obj in objectives:
            out.setdefault(obj, np.zeros((n, m)))
    return out


def importance_by_round(names: Sequence[str], importance: np.ndarray) -> dict[int, float]:
    """Summed importance of all features of each round (from the ``_{r}`` suffix);
    features without a round (weights, per-round tables) are left out."""
    out: dict[int, float] = {}
    for name, value in zip(names, np.asarray(importance, dtype=float)):
        parts = parse_feature_name(name)
        if parts and parts["round"] is not None:
            r = int(parts["round"])  # type: ignore[call-overload]
            out[r] = out.get(r, 0.0) + float(value)
    return dict(sorted(out.items()))


def importance_by_row_round(row_importance: np.ndarray, rounds: np.ndarray) -> dict[int, float]:
    """For per-round rows: mean over the rows of each round of their summed |SHAP|
    (``row_importance`` is (rows, features) from :func:`row_abs_shap`)."""
    totals = np.asarray(row_importance, dtype=float).sum(axis=1)
    rounds = np.asarray(rounds)
    return {int(r): float(totals[rounds == r].mean()) for r in np.unique(rounds)}


def authors_aggregation(names: Sequence[str], mean_abs: np.ndarray, *, drop_last: bool
                        ) -> tuple[tuple[str, ...], np.ndarray]:
    """The authors' aggregation of mean |SHAP| (docs/authors.md §5.8): with
    ``drop_last`` the last feature column is left out (their slip), the rest kept in
    order. Entropy then comes from :func:`shannon_entropy` of what is returned."""
    values = np.asarray(mean_abs, dtype=float)
    if values.ndim != 1 or len(values) != len(names):
        raise OutOfDomainError(f"{len(names)} names for importances of shape {values.shape}")
    if drop_last:
        if len(names) < 2:
            raise OutOfDomainError("dropping the last column needs at least two features")
        return tuple(names[:-1]), values[:-1].copy()
    return tuple(names), values.copy()
