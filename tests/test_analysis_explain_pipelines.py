"""The surrogate pipelines: the authors' aggregation against hand-computed values, the
unscaled-input mistake on a table where it provably changes the importances, the
leakage check on per-round states, and determinism for a seed."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from analysis import importance as imp
from analysis.errors import AnalysisError
from analysis.features import (AUTHORS_CENTRE_PX, RoundTable, authors_feature_names,
                               authors_round_table)
from analysis.surrogates import PIPELINES, SelectionProtocol
from analysis.surrogates.as_published import select_and_fit, tree_shap, zscore
from analysis.surrogates.base import RoundData

QUICK = SelectionProtocol("quick", 3, None, None, ("dt",))


def test_entropy_normalisation_and_dropped_column_against_hand_computed_values():
    names = ("a", "b", "c")
    mean_abs = np.array([1.0, 1.0, 2.0])
    kept_names, kept = imp.authors_aggregation(names, mean_abs, drop_last=True)
    assert kept_names == ("a", "b") and kept.tolist() == [1.0, 1.0]
    assert imp.shannon_entropy(kept) == pytest.approx(math.log(2))
    np.testing.assert_allclose(imp.normalise(mean_abs), [0.25, 0.25, 0.5])
    # -(2 * 0.25 ln 0.25 + 0.5 ln 0.5) = 1.5 ln 2
    full_names, full = imp.authors_aggregation(names, mean_abs, drop_last=False)
    assert full_names == names
    assert imp.shannon_entropy(full) == pytest.approx(1.5 * math.log(2))
    # dropping the only important column leaves the spread of the rest
    _, rest = imp.authors_aggregation(("x", "y", "z"), np.array([0.1, 0.3, 10.0]),
                                      drop_last=True)
    assert imp.shannon_entropy(rest) == pytest.approx(-(0.25 * math.log(0.25)
                                                        + 0.75 * math.log(0.75)))
    with pytest.raises(ValueError):
        imp.authors_aggregation(("a",), np.array([1.0]), drop_last=True)


def test_zscore_maps_a_constant_column_to_zero():
    X = np.array([[1.0, 5.0], [3.0, 5.0], [5.0, 5.0]])
    Z, mean, scale = zscore(X)
    np.testing.assert_allclose(Z[:, 0], [-math.sqrt(1.5), 0.0, math.sqrt(1.5)])
    assert (Z[:, 1] == 0).all() and scale[1] == 1.0 and mean.tolist() == [3.0, 5.0]


def offset_table(rows: int = 900, seed: int = 0) -> RoundTable:
    """x0: plain N(0, 1); x1: N(0, 1) + 1000 (a large offset, like a screen position);
    x2: last column, informative. Target: a step in x0, a rare step in the top tail of
    x1 and a step in x2. On the z-scored inputs x1 matters for ~2 % of the rows; on the
    raw rows every x1 lies beyond every threshold the model learnt, so every raw row
    looks like one of that rare 2 %."""
    rng = np.random.default_rng(seed)
    x0, x1, x2 = rng.normal(size=rows), rng.normal(size=rows), rng.normal(size=rows)
    y = np.round(2 * (x0 > 0) + 6 * (x1 > 2.0) + 1 * (x2 > 0)).astype(np.int64)
    X = np.column_stack([x0, x1 + 1000.0, x2])
    return RoundTable(X, ("x0", "x1", "x2"), (None, None, None), y,
                      np.repeat(np.arange(rows // 3), 3).astype(str),
                      np.tile([1, 2, 3], rows // 3))


def test_unscaled_shap_changes_the_importances_as_predicted():
    table = offset_table()
    fit = select_and_fit(table, seed=791, protocol=QUICK)
    scaled = np.abs(tree_shap(fit.model, fit.Z)).mean(axis=0)
    raw = np.abs(tree_shap(fit.model, table.X)).mean(axis=0)
    # the raw reading inflates the offset feature ~ (1 - p) / (2 p (1 - p)) ~ 25-fold
    assert raw[1] > 10 * scaled[1]
    # the features without an offset are read (nearly) alike
    assert raw[0] == pytest.approx(scaled[0], rel=0.25)
    # so the spread the authors' entropy measures changes: one feature dominates raw
    assert imp.shannon_entropy(raw) < imp.shannon_entropy(scaled) - 0.3
    # and R^2 on the inputs SHAP explained collapses on raw rows
    assert fit.model.score(fit.Z, table.y) > 0.9 > 0.0 > fit.model.score(table.X, table.y)


def _data_from_table(table: RoundTable) -> RoundData:
    """A RoundData whose authors' table is ``table`` is not constructible directly, so the
    pipelines are run through :func:`select_and_fit` in these tests; see below."""
    raise NotImplementedError
