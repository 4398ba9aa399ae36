"""Importance maths on synthetic SHAP values with known answers, surrogates on planted
relationships, and the explanation of a small real grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.explain import importance as imp
from analysis.errors import AnalysisError, OutOfDomainError
from analysis.explain.explanations import (Explanation, SurrogateSettings, explain_run,
                                           fit_and_explain, load_explanations, save_explanations)
from analysis.campaigns.grid import GridSpec, run_grid

FAST = SurrogateSettings(n_estimators=20, max_depth=6, max_explain_rows=200, n_jobs=1)


def test_entropy_of_known_distributions():
    assert imp.shannon_entropy(np.array([0.0, 3.0, 0.0])) == 0.0
    assert f"{imp.shannon_entropy(np.array([0.0, 3.0, 0.0])):.3f}" == "0.000"  # not -0.000
    assert imp.shannon_entropy(np.ones(7)) == pytest.approx(math.log(7))
    assert imp.shannon_entropy(np.array([2.0, 2.0, 0.0])) == pytest.approx(math.log(2))
    p = np.array([0.5, 0.25, 0.25])
    assert imp.shannon_entropy(p * 10) == pytest.approx(1.5 * math.log(2))
    with pytest.raises(OutOfDomainError):
        imp.shannon_entropy(np.zeros(3))
    with pytest.raises(OutOfDomainError):
        imp.shannon_entropy(np.array([1.0, -1.0]))


def test_mean_abs_shap_averages_rows_and_classes():
    values = np.array([[[1.0, -3.0], [0.0, 0.0]], [[-1.0, 1.0], [2.0, -2.0]]])  # (2, 2, 2)
    np.testing.assert_allclose(imp.mean_abs_shap(values), [1.5, 1.0])
    as_list = [values[:, :, 0], values[:, :, 1]]
    np.testing.assert_allclose(imp.mean_abs_shap(as_list), [1.5, 1.0])
    np.testing.assert_allclose(imp.mean_abs_shap(values[:, :, 0]), [1.0, 1.0])
    np.testing.assert_allclose(imp.row_abs_shap(values), [[2.0, 0.0], [1.0, 2.0]])


def test_cost_entry_heatmap_sums_rounds_per_entry_and_ignores_others():
    names = ["Prog1_1_1_1", "Prog1_1_1_2", "Prog1_9_3_1", "Bound1_2_2_5", "Prog2_1_1_1",
             "State1_v_1", "theta1", "Prox1_4_5"]
    values = np.array([1.0, 2.0, 5.0, 7.0, 100.0, 50.0, 60.0, 0.5])
    maps = imp.cost_entry_importance(names, values, objectives=("Prog", "Bound", "Prox"))
    assert set(maps) == {"Prog", "Bound", "Prox"}
    expected = np.zeros((9, 9))
    expected[0, 0], expected[8, 2] = 3.0, 5.0
    np.testing.assert_array_equal(maps["Prog"], expected)
    assert maps["Bound"][1, 1] == 7.0 and maps["Bound"].sum() == 7.0
    assert maps["Prox"][3, 4] == 0.5
    defender = imp.cost_entry_importance(names, values, player=2)
    assert defender["Prog"][0, 0] == 100.0 and set(defender) == {"Prog"}


def test_importance_by_round_and_by_row_round():
    names = ["Prog1_1_1_1", "State1_v_1", "Prog1_1_1_3", "theta2"]
    assert imp.importance_by_round(names, np.array([1.0, 2.0, 4.0, 8.0])) == {1: 3.0, 3: 4.0}
    rows = np.array([[1.0, 1.0], [3.0, 1.0], [0.5, 0.5]])
    assert imp.importance_by_row_round(rows, np.array([2, 2, 5])) == {2: 3.0, 5: 1.0}


def test_top_indices_rank_largest_first_ties_by_name():
    names = ["a", "State1_v_2", "Prog1_1_1_1", "Prog1_2_2_1"]
    values = np.array([0.1, 0.5, 0.2, 0.2])
    assert imp.top_indices(names, values, 3) == [1, 2, 3]


def test_surrogate_finds_a_planted_classification_feature():
    rng = np.random.default_rng(3)
    X = rng.uniform(size=(600, 30))
    y = (X[:, 17] > 0.4).astype(int)
    fit = fit_and_explain(X, y, "classification", settings=FAST)
    assert int(np.argmax(fit.importance)) == 17
    assert fit.score > 0.9 and fit.baseline == pytest.approx(0.6, abs=0.1)
    assert fit.importance[17] > 5 * np.delete(fit.importance, 17).max()


def test_surrogate_finds_planted_regression_features_in_order():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(800, 12))
    y = 3.0 * X[:, 2] + 1.0 * X[:, 9] + 0.01 * rng.normal(size=800)
    fit = fit_and_explain(X, y, "regression", settings=FAST)
    assert list(np.argsort(fit.importance)[::-1][:2]) == [2, 9]
    assert fit.score > 0.6  # a shallow 20-tree forest; far above the 0 of a constant


def test_groups_never_straddle_train_and_test():
    rng = np.random.default_rng(5)
    groups = np.repeat(np.arange(40), 5)
    X = rng.normal(size=(200, 3))
    y = groups % 2  # memorisable per group, so leakage would show as perfect accuracy
    X[:, 0] = groups + 0.01 * rng.normal(size=200)
    fit = fit_and_explain(X, y, "classification", groups=groups, settings=FAST)
    assert fit.n_test % 5 == 0 and fit.score < 0.9


def test_single_class_target_is_refused():
    with pytest.raises(AnalysisError, match="single class"):
        fit_and_explain(np.zeros((20, 2)), np.ones(20), "classification", settings=FAST)


@pytest.fixture(scope="module")
def explained(tmp_path_factory):
    path = tmp_path_factory.mktemp("explain") / "run"
    spec = GridSpec.paper(2, scenarios=("close_tail", "inside_edge"), planners=("scalar",))
    run_grid(path, spec, workers=1, progress=False)
    return path, explain_run(path, settings=FAST)


def test_explaining_a_small_grid_covers_every_race_level_target(explained):
    path, exps = explained
    got = {(e.planner, e.target, e.experiment) for e in exps}
    assert got == {("scalar", "pass", 2), ("scalar", "out_of_bounds", 2),
                   ("scalar", "min_distance", 2)}
    dist = next(e for e in exps if e.target == "min_distance")
    assert dist.names[:3] == ("theta1", "theta2", "theta3") and len(dist.names) == 14883
    assert dist.skipped is None  # 16 races vary enough to be explained
    assert set(dist.by_round) == set(range(1, 31))
    assert dist.heatmaps()["Prog"].shape == (9, 9)
    assert 0 < dist.entropy <= math.log(14883)


def test_explanations_round_trip_through_the_run_dir(explained):
    path, exps = explained
    save_explanations(path, exps, FAST, races=16)
    loaded, meta = load_explanations(path)
    assert meta["races"] == 16 and meta["settings"]["n_estimators"] == 20
    for a, b in zip(exps, loaded):
        assert (a.planner, a.target, a.experiment, a.names) == (b.planner, b.target,
                                                                b.experiment, b.names)
        np.testing.assert_array_equal(a.importance, b.importance)
        assert a.by_round == b.by_round and a.skipped == b.skipped
    assert isinstance(loaded[0], Explanation)


def test_explanations_do_not_depend_on_worker_completion_order(explained, tmp_path):
    """The same races committed in another order explain identically."""
    from analysis.rundir import RunDir

    path, exps = explained
    src = RunDir(path)
    races, feats = src.read("races"), src.read("features")
    import pyarrow as pa

    dst = RunDir.open(tmp_path)
    for keys in (races["key"][::-1].tolist()[:8], races["key"][::-1].tolist()[8:]):
        dst.write_chunk(pa.Table.from_pandas(races[races["key"].isin(keys)].iloc[::-1],
                                             preserve_index=False),
                        pa.Table.from_pandas(feats[feats["key"].isin(keys)].iloc[::-1],
                                             preserve_index=False))
    again = explain_run(tmp_path, settings=FAST)
    for a, b in zip(exps, again):
        np.testing.assert_array_equal(a.importance, b.importance)
        assert a.score == b.score or (math.isnan(a.score) and math.isnan(b.score))
