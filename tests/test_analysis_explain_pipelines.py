"""The surrogate pipelines: the authors' aggregation against hand-computed values, the
unscaled-input mistake on a table where it provably changes the importances, the
leakage check on per-round states, and determinism for a seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis import importance as imp
from analysis.errors import AnalysisError, InvalidInputError
from analysis.features import (AUTHORS_CENTRE_PX, RoundTable, authors_feature_names,
                               authors_round_table)
from analysis.surrogates import PIPELINES, SelectionProtocol
from analysis.surrogates.as_published import select_and_fit, tree_shap, zscore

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
    with pytest.raises(InvalidInputError):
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


def test_as_published_and_fixed_pipelines_read_the_same_model_differently():
    table = offset_table()
    cache: dict = {}
    published = PIPELINES["as-published"].explain_table(  # type: ignore[attr-defined]
        table, protocol=QUICK, cache=cache, cache_key="t")
    fixed = PIPELINES["as-published-fixed"].explain_table(  # type: ignore[attr-defined]
        table, protocol=QUICK, cache=cache, cache_key="t")
    fit = cache["t"]
    # fixed: exactly the mean |SHAP| of the model on the scaled inputs, every column
    Z, _, _ = zscore(table.X)
    np.testing.assert_allclose(fixed.importance, np.abs(tree_shap(fit.model, Z)).mean(axis=0))
    assert fixed.names == ("x0", "x1", "x2") and fixed.dropped is None
    # as published: the raw rows, last column dropped
    raw = np.abs(tree_shap(fit.model, table.X)).mean(axis=0)
    np.testing.assert_allclose(published.importance, raw[:2])
    assert published.names == ("x0", "x1") and published.dropped == "x2"
    # the predicted change: the offset feature x1 dominates the raw reading
    assert published.importance[1] > 10 * fixed.importance[1]
    assert published.entropy < fixed.entropy - 0.3
    assert published.explained_r2 < 0 < 0.9 < fixed.explained_r2
    assert published.cv_score == fixed.cv_score and published.model == "decision tree"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    from analysis.grid import GridSpec, run_grid

    path = tmp_path_factory.mktemp("pipelines") / "run"
    spec = GridSpec.paper(2, scenarios=("close_tail", "inside_edge"), planners=("scalar",),
                          rules=("authors",))
    run_grid(path, spec, workers=1, progress=False)
    return path


SMALL = SelectionProtocol("small", 2, 200, 150, ("dt", "xgb"))


def test_each_pipeline_is_deterministic_for_a_seed(small_run):
    from analysis.surrogates.run import round_data

    tables = round_data(small_run)
    assert [(t.rules, t.planner, t.experiment) for t in tables] == [
        ("authors", "scalar", 1), ("authors", "scalar", 2)]
    data = tables[1]
    for name, pipe in PIPELINES.items():
        a = pipe.explain(data, seed=5, protocol=SMALL)
        b = pipe.explain(data, seed=5, protocol=SMALL)
        np.testing.assert_array_equal(a.importance, b.importance, err_msg=name)
        assert (a.cv_score, a.explained_r2, a.model, a.entropy) == (
            b.cv_score, b.explained_r2, b.model, b.entropy), name
        assert a.names == b.names and 0 < a.entropy <= math.log(len(a.names))


def test_authors_table_columns_in_the_authors_order_named_by_car(small_run):
    from analysis.surrogates.run import round_data

    data = round_data(small_run)[1]
    table = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2)
    names = table.names
    assert names[:9] == ("Theta_a1", "Theta_b1", "Theta_c1", "Theta_a2", "Theta_b2",
                         "Theta_c2", "action1", "Action_space1", "Action_space2")
    assert names[9] == "A1_1_1" and names[9 + 81] == "B1_1_1" and names[9 + 3 * 81] == "A2_1_1"
    assert names[-12:] == ("State1_x", "State1_y", "State1_v", "State1_phi", "State1_b",
                           "State2_x", "State2_y", "State2_v", "State2_phi", "State2_b",
                           "scenario", "planner")
    assert table.label(names.index("State1_v")) == "State1_v (defender)"
    assert table.label(names.index("A2_3_4")) == "A2_3_4 (attacker)"
    assert len(names) == len(authors_feature_names(data.objectives, experiment=1)[0]) + 2
    # the defender's matrices are racebound's player 2, in the defender's own orientation
    i = names.index("A1_2_7")
    frame = data.features.sort_values(["key", "round"], ignore_index=True)
    np.testing.assert_array_equal(table.X[:, i], frame["Prog2_2_7"].to_numpy(np.float64))
    # constant columns (sizes, defender weights, the planner flag) z-score to 0
    Z, _, _ = zscore(table.X)
    for name in ("Action_space1", "Theta_a1", "planner"):
        assert (Z[:, names.index(name)] == 0).all()
    with pytest.raises(AnalysisError, match="three objectives"):
        authors_feature_names(("Prog", "Bound"), experiment=1)


def test_every_state_feature_is_taken_at_the_rounds_start_before_the_action_moves_the_car(
        small_run):
    """Leakage check: the state in a round's row is where the car stood when it chose,
    not where the chosen action took it."""
    import sim
    from sim.dynamics import action_table, rollout
    from analysis.surrogates.run import round_data

    config = sim.DEFAULT_CONFIG
    data = round_data(small_run)[1]
    table = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2)
    accel, steer = action_table(config)
    cols = {f: table.names.index(f"State2_{f}") for f in ("x", "y", "v", "phi", "b")}
    dcols = {f: table.names.index(f"State1_{f}") for f in ("x", "y", "v", "phi", "b")}
    checked = 0
    for key in np.unique(table.keys):
        race = data.races.set_index("key").loc[key]
        rows = np.flatnonzero(table.keys == key)
        result = sim.run_race(str(race["scenario"]), str(race["planner"]),
                              (race["theta1"], race["theta2"], race["theta3"]),
                              rules="authors")
        spawn_a, spawn_d = sim.get_scenario(str(race["scenario"])).initial_states(config)
        first = table.X[rows[0]]
        # round 1: the spawn, in the authors' pixels, before any action
        assert first[cols["x"]] == pytest.approx(AUTHORS_CENTRE_PX[0] + 10 * spawn_a[0])
        assert first[cols["y"]] == pytest.approx(AUTHORS_CENTRE_PX[1] + 10 * spawn_a[1])
        assert first[dcols["x"]] == pytest.approx(AUTHORS_CENTRE_PX[0] + 10 * spawn_d[0])
        for r, row in enumerate(rows[:-1]):
            record = result.rounds[r]
            state = np.array(record.attacker_state)
            got = table.X[row]
            assert got[cols["x"]] == pytest.approx(AUTHORS_CENTRE_PX[0] + 10 * state[0])
            assert got[cols["v"]] == pytest.approx(10 * state[2])
            assert got[cols["phi"]] == pytest.approx(state[3])
            assert table.y[row] == record.attacker_action
            # the next row's state is this state moved by this round's chosen action
            moved = rollout(state, accel, steer, config.attacker_v_max,
                            config.steps_per_round, config.dt, config.vehicle
                            ).final[record.attacker_action]
            nxt = table.X[rows[r + 1]]
            assert nxt[cols["x"]] == pytest.approx(AUTHORS_CENTRE_PX[0] + 10 * moved[0])
            assert nxt[cols["y"]] == pytest.approx(AUTHORS_CENTRE_PX[1] + 10 * moved[1])
            if abs(moved[0] - state[0]) > 1e-6:
                assert got[cols["x"]] != pytest.approx(nxt[cols["x"]])
            checked += 1
    assert checked >= 8 * 29


def test_the_exact_protocol_compares_all_four_models_by_ten_fold_rmse():
    """`--selection exact`: the authors' own protocol (four regressors with library
    defaults, 10-fold cross-validated RMSE on every row, SHAP on every row), run end to
    end on a table small enough for a test."""
    from analysis.surrogates import EXACT

    table = offset_table(rows=300)
    folds: list[str] = []
    fit = select_and_fit(table, seed=791, protocol=EXACT, tick=folds.append)
    assert (EXACT.folds, EXACT.max_selection_rows, EXACT.max_explain_rows) == (10, None, None)
    assert set(fit.selection_rmse) == {"dt", "rf", "gbr", "xgb"}
    assert len([f for f in folds if " fold " in f]) == 4 * 10  # then one refit tick
    best = min(fit.selection_rmse, key=lambda k: (fit.selection_rmse[k],
                                                  EXACT.candidates.index(k)))
    assert fit.model_kind == best
    again = select_and_fit(table, seed=791, protocol=EXACT)
    assert again.selection_rmse == fit.selection_rmse  # deterministic for the seed
    result = PIPELINES["as-published"].explain_table(  # type: ignore[attr-defined]
        table, protocol=EXACT, cache={}, cache_key="exact")
    assert result.names == ("x0", "x1") and math.isfinite(result.entropy)
