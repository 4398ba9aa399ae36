"""The surrogate pipelines: the authors' aggregation against hand-computed values, the
unscaled-input mistake on a table where it provably changes the importances, the
states of the authors' table (one step into the round) and of the leak-free reading
(the round's start), each correction changing only what it names, the fit cache, and
determinism for a seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.explain import importance as imp
from analysis.errors import AnalysisError, OutOfDomainError
from analysis.explain.authors_table import (AUTHORS_CENTRE_PX, AUTHORS_SCENARIO_CODES,
                                            authors_feature_names, authors_round_table,
                                            in_authors_order, lowest_twins)
from analysis.explain.features import RoundTable
from analysis.explain.surrogates import PIPELINES, SelectionProtocol
from analysis.explain.surrogates.as_published import (AuthorsFit, fit_selected, select_model,
                                                      tree_shap, zscore)
from analysis.explain.surrogates.base import Tick

def select_and_fit(table: RoundTable, *, seed: int, protocol: SelectionProtocol,
                   tick: Tick | None = None, y: np.ndarray | None = None) -> AuthorsFit:
    """:func:`select_model` and :func:`fit_selected` on one table (``y`` replaces its
    target)."""
    y = table.y if y is None else y
    selection = select_model(table.X, y, seed=seed, protocol=protocol, tick=tick)
    fit = fit_selected(table.X, y, selection, seed=seed, protocol=protocol, tick=tick,
                       selected_here=True)
    fit.seconds["select"] = selection.seconds
    return fit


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
    with pytest.raises(OutOfDomainError):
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


def test_as_published_and_shap_on_training_rows_read_one_model_differently():
    table = offset_table()
    cache: dict = {}
    published = PIPELINES["as-published"].explain_table(  # type: ignore[attr-defined]
        table, protocol=QUICK, cache=cache)
    trained = PIPELINES["shap-on-training-rows"].explain_table(  # type: ignore[attr-defined]
        table, protocol=QUICK, cache=cache)
    kept = PIPELINES["last-column-kept"].explain_table(  # type: ignore[attr-defined]
        table, protocol=QUICK, cache=cache)
    fits = [v for k, v in cache.items() if k[0] == "fit"]
    assert len(fits) == 1 and published.fit_id == trained.fit_id == kept.fit_id
    fit = fits[0]
    # SHAP on the training rows: the mean |SHAP| of the model on the scaled inputs, the
    # last column dropped as published (that is another correction's)
    Z, _, _ = zscore(table.X)
    scaled = np.abs(tree_shap(fit.model, Z)).mean(axis=0)
    np.testing.assert_allclose(trained.importance, scaled[:2])
    assert trained.names == ("x0", "x1") and trained.dropped == "x2"
    # as published: the raw rows, last column dropped
    raw = np.abs(tree_shap(fit.model, table.X)).mean(axis=0)
    np.testing.assert_allclose(published.importance, raw[:2])
    assert published.names == ("x0", "x1") and published.dropped == "x2"
    # last column kept: the very SHAP values of as published, every column
    np.testing.assert_array_equal(kept.importance, raw)
    assert kept.names == ("x0", "x1", "x2") and kept.dropped is None
    # the predicted change: the offset feature x1 takes over the raw reading
    assert published.importance[1] > 10 * trained.importance[1]
    share = lambda r: imp.normalise(r.importance)[1]  # noqa: E731
    assert share(published) > 0.5 > share(trained)
    assert published.explained_r2 < 0 < 0.9 < trained.explained_r2
    assert published.cv_score == trained.cv_score and published.model == "decision tree"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    from analysis.campaigns.grid import GridSpec, run_grid

    path = tmp_path_factory.mktemp("pipelines") / "run"
    spec = GridSpec.paper(2, scenarios=("close_tail", "inside_edge"), rules=("authors",))
    run_grid(path, spec, workers=1, progress=False)
    return path


@pytest.fixture(scope="module")
def tables(small_run):
    from analysis.explain.surrogates.run import round_data

    return {t.label: t for t in round_data(small_run)}


SMALL = SelectionProtocol("small", 2, 200, 150, ("dt", "xgb"))
#: Decision trees only: the per-correction tests compare readings, not models.
TREES = SelectionProtocol("trees", 3, None, 300, ("dt",), validation_folds=1)


def test_each_pipeline_is_deterministic_for_a_seed(tables):
    assert list(tables) == ["authors/scalar/exp1", "authors/scalar/exp2",
                            "authors/vector/exp1", "authors/vector/exp2"]
    data = tables["authors/scalar/exp2"]
    for name, pipe in PIPELINES.items():
        if not pipe.applies(data):
            assert name == "authors-twins"  # needs the authors' published table
            continue
        a = pipe.explain(data, seed=5, protocol=SMALL)
        b = pipe.explain(data, seed=5, protocol=SMALL)
        np.testing.assert_array_equal(a.importance, b.importance, err_msg=name)
        assert (a.cv_score, a.explained_r2, a.model, a.entropy) == (
            b.cv_score, b.explained_r2, b.model, b.entropy), name
        assert a.names == b.names and 0 < a.entropy <= math.log(len(a.names))


def test_authors_table_columns_in_the_authors_order_named_by_car(tables):
    data = tables["authors/scalar/exp2"]
    table = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2)
    names = table.names
    assert names[:9] == ("Theta_a1", "Theta_b1", "Theta_c1", "Theta_a2", "Theta_b2",
                         "Theta_c2", "action1", "Action_space1", "Action_space2")
    assert names[9] == "A1_1_1" and names[9 + 81] == "B1_1_1" and names[9 + 3 * 81] == "A2_1_1"
    assert names[-12:] == ("State1_x", "State1_y", "State1_v", "State1_phi", "State1_b",
                           "State2_x", "State2_y", "State2_v", "State2_phi", "State2_b",
                           "Scenario", "P2 Vector Cost")
    assert table.label(names.index("State1_v")) == "State1_v (defender)"
    assert table.label(names.index("A2_3_4")) == "A2_3_4 (attacker)"
    assert len(names) == len(authors_feature_names(data.objectives, experiment=1)[0]) + 2
    # the defender's matrices are racebound's player 2, in the defender's own orientation
    i = names.index("A1_2_7")
    frame = in_authors_order(data.features, data.races)
    np.testing.assert_array_equal(table.X[:, i], frame["Prog2_2_7"].to_numpy(np.float64))
    # rows in the authors' order: their grid's (spawn, weights ascending, round)
    order = data.races.set_index("key").loc[table.keys]
    spawn = order["scenario"].map({"close_tail": 0, "inside_edge": 1}).to_numpy()
    ranks = np.column_stack([spawn, order[["theta1", "theta2", "theta3"]].to_numpy(),
                             table.rounds])
    assert (np.lexsort(ranks.T[::-1]) == np.arange(len(ranks))).all()
    # the authors' scenario codes: 0 close_tail, 1 far_tail, 2 inside_edge, 3 outside_edge
    assert AUTHORS_SCENARIO_CODES == ("close_tail", "far_tail", "inside_edge", "outside_edge")
    codes = table.X[:, names.index("Scenario")]
    np.testing.assert_array_equal(codes, np.where(frame["scenario"] == "inside_edge", 2, 0))
    # constant columns (sizes, defender weights, the planner flag) z-score to 0
    Z, _, _ = zscore(table.X)
    for name in ("Action_space1", "Theta_a1", "P2 Vector Cost"):
        assert (Z[:, names.index(name)] == 0).all()
    with pytest.raises(AnalysisError, match="three objectives"):
        authors_feature_names(("Prog", "Bound"), experiment=1)


#: float32 precision of px-sized values (and of values near 0).
F32 = {"rtol": 4.8e-7, "atol": 1e-6}


def _state(table: RoundTable, player: int) -> np.ndarray:
    first = table.names.index(f"State{player}_x")
    return table.X[:, first:first + 5]


def test_logged_states_are_one_step_into_the_round_and_the_leak_free_ones_its_start(tables):
    """The authors' table logs both cars after the round's first simulation step with
    their chosen actions (the attacker's speed and slip there reveal its action); the
    reading without the leak holds the states the decision was made from. (The features
    table stores float32, so states agree with the race's to float32 precision.)"""
    import sim
    from oracles import slip_angle, step
    from sim.dynamics import action_table

    config = sim.DEFAULT_CONFIG
    accel, steer = action_table(config)
    data = tables["authors/vector/exp2"]
    logged = authors_round_table(data.features, data.races, objectives=data.objectives,
                                 experiment=2)
    start = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2, states="start")
    checked = 0
    for key in np.unique(logged.keys)[:4]:
        race = data.races.set_index("key").loc[key]
        result = sim.run_race(str(race["scenario"]), str(race["planner"]),
                              (race["theta1"], race["theta2"], race["theta3"]),
                              rules="authors")
        rows = np.flatnonzero(logged.keys == key)
        spawn_a, spawn_d = sim.get_scenario(str(race["scenario"])).initial_states(config)
        px = lambda s: np.array([AUTHORS_CENTRE_PX[0] + 10 * s[0],  # noqa: E731
                                 AUTHORS_CENTRE_PX[1] + 10 * s[1], 10 * s[2], s[3], s[4]])
        np.testing.assert_allclose(_state(start, 2)[rows[0]], px(spawn_a), **F32)
        np.testing.assert_allclose(_state(start, 1)[rows[0]], px(spawn_d), **F32)
        for r, row in enumerate(rows):
            record = result.rounds[r]
            assert logged.y[row] == start.y[row] == record.attacker_action
            for player, state, action, v_max in (
                    (2, record.attacker_state, record.attacker_action, config.attacker_v_max),
                    (1, record.defender_state, record.defender_action, config.defender_v_max)):
                np.testing.assert_allclose(_state(start, player)[row], px(state), **F32)
                moved = step(np.array(state), accel[action], steer[action], v_max, config.dt,
                             config.vehicle)
                np.testing.assert_allclose(_state(logged, player)[row], px(moved), **F32)
            checked += 1
    assert checked == 4 * 30
    # the leak: one step in, the attacker's slip is its chosen steering's, and its speed
    # moved by the chosen acceleration (unless at a limit)
    slip = _state(logged, 2)[:, 4]
    expected = slip_angle(steer[logged.y], config.vehicle)
    np.testing.assert_allclose(slip, expected, atol=1e-7)
    assert not np.allclose(_state(start, 2)[:, 4], expected)
    # only the ten state columns differ between the two
    other = [i for i, n in enumerate(logged.names) if not n.startswith("State")]
    np.testing.assert_array_equal(logged.X[:, other], start.X[:, other])


def twin_rows(table: RoundTable) -> np.ndarray:
    """Rows of a round-start table where the attacker holds at the speed limit (actions
    3-5): accelerating (the index + 3) would drive the same motion."""
    import sim

    speed = _state(table, 2)[:, 2] / 10
    return np.flatnonzero(np.isin(table.y, (3, 4, 5))
                          & (speed == sim.DEFAULT_CONFIG.attacker_v_max))


def _si(table: RoundTable, rows: np.ndarray) -> np.ndarray:
    px = _state(table, 2)[rows]
    return np.column_stack([(px[:, 0] - AUTHORS_CENTRE_PX[0]) / 10,
                            (px[:, 1] - AUTHORS_CENTRE_PX[1]) / 10, px[:, 2] / 10, px[:, 3:]])


def test_twins_are_the_actions_whose_roll_outs_coincide(tables):
    """At the speed limit hold and accelerate drive one motion: the lowest twin of a
    chosen action is the lowest index whose roll-out is the same."""
    import sim
    from sim.dynamics import action_table, rollout

    config = sim.DEFAULT_CONFIG
    data = tables["authors/vector/exp2"]
    table = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2, states="start")
    # racebound's planners take the lowest index of twins themselves
    np.testing.assert_array_equal(table.lowest_twin, table.y)
    rows = twin_rows(table)
    assert len(rows) > 10
    states = _si(table, rows)
    np.testing.assert_array_equal(lowest_twins(states, table.y[rows] + 3, config.attacker_v_max),
                                  table.y[rows])
    accel, steer = action_table(config)
    roll = rollout(states[0], accel, steer, config.attacker_v_max, config.steps_per_round,
                   config.dt, config.vehicle)
    a = table.y[rows[0]]
    np.testing.assert_array_equal(roll.points[a], roll.points[a + 3])
    # below the limit nothing is twinned; a standstill twins slowing down with holding
    states = np.array([[0.0, 30.0, 1.0, 0.0, 0.0], [0.0, 30.0, 0.0, 0.0, 0.0]])
    assert lowest_twins(states, np.array([7, 4]), config.attacker_v_max).tolist() == [7, 1]


@pytest.fixture(scope="module")
def flipped(tables):
    """The vector table as a solver that breaks twin ties upwards would have it (the
    authors' SCS does so in some rounds): at the speed limit, hold becomes accelerate."""
    from dataclasses import replace

    data = tables["authors/vector/exp2"]
    start = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2, states="start")
    rows = twin_rows(start)
    frame = data.features.reset_index(drop=True)
    twins = set(zip(start.keys[rows], start.rounds[rows].tolist()))
    frame.loc[[(k, r) in twins for k, r in zip(frame["key"], frame["round"])],
              "attacker_action"] += 3
    return replace(data, features=frame), rows


def _readings(data, names, protocol=TREES):
    cache: dict = {}
    return {n: PIPELINES[n].explain(data, protocol=protocol, cache=cache) for n in names}, cache


def test_without_the_leak_changes_only_the_states(tables):
    data = tables["authors/vector/exp2"]
    res, cache = _readings(data, ("as-published", "without-leak"))
    logged, start = cache[("source", data.label)].table("logged"), \
        cache[("source", data.label)].table("start")
    states = [i for i, n in enumerate(logged.names) if n.startswith("State")]
    differs = np.flatnonzero((logged.X != start.X).any(axis=0))
    assert set(differs) <= set(states) and len(differs) >= 8
    np.testing.assert_array_equal(logged.y, start.y)
    pub, fixed = res["as-published"], res["without-leak"]
    assert pub.fit_id != fixed.fit_id and pub.target_changed == fixed.target_changed == 0
    assert (pub.names, pub.dropped, pub.model) == (fixed.names, fixed.dropped, fixed.model)
    # one selection (on the table as published) serves both
    assert len([k for k in cache if k[0] == "select"]) == 1


def test_twins_named_once_changes_only_the_target_and_only_between_twins(tables, flipped):
    data, rows = flipped
    res, cache = _readings(data, ("as-published", "twins-once"))
    table = cache[("source", data.label)].table("logged")
    pub, twins = res["as-published"], res["twins-once"]
    # the one-step states of twins are one state: the inputs are racebound's own
    original = tables["authors/vector/exp2"]
    np.testing.assert_array_equal(
        table.X, authors_round_table(original.features, original.races,
                                     objectives=original.objectives, experiment=2).X)
    moved = np.flatnonzero(table.lowest_twin != table.y)
    np.testing.assert_array_equal(moved, rows)
    np.testing.assert_array_equal(table.lowest_twin[moved], table.y[moved] - 3)
    assert twins.target_changed == len(rows) > 0 and pub.target_changed == 0
    assert twins.fit_id != pub.fit_id and twins.names == pub.names
    assert len([k for k in cache if k[0] == "fit"]) == 2
    # where the planner took the lowest index itself, one fit serves both
    res, cache = _readings(original, ("as-published", "twins-once"))
    assert res["twins-once"].target_changed == 0
    assert res["twins-once"].fit_id == res["as-published"].fit_id
    np.testing.assert_array_equal(res["twins-once"].importance, res["as-published"].importance)
    assert len([k for k in cache if k[0] == "fit"]) == 1


def test_all_corrections_is_the_leak_free_twins_once_fit_read_on_its_training_rows(flipped):
    data, rows = flipped
    res, cache = _readings(data, ("without-leak", "twins-once", "all-corrections"))
    every = res["all-corrections"]
    assert every.dropped is None and every.names[-1] == "P2 Vector Cost"
    assert every.target_changed == res["twins-once"].target_changed == len(rows)
    assert every.fit_id not in (res["without-leak"].fit_id, res["twins-once"].fit_id)
    assert every.explained_r2 > 0.9  # SHAP read the rows the model was trained on


def test_a_fit_is_made_once_per_training_data(flipped, monkeypatch):
    """Every reading of one table: one selection, one refit per distinct (inputs,
    target), one SHAP pass per distinct (fit, rows)."""
    from analysis.explain.surrogates import as_published as ap

    made: list[str] = []
    real = ap.make_regressor

    def counting(kind, seed):
        made.append(kind)
        return real(kind, seed)

    monkeypatch.setattr(ap, "make_regressor", counting)
    data = flipped[0]
    names = [n for n in PIPELINES if n not in ("racebound", "authors-twins")]
    ticks: list[str] = []
    cache: dict = {}
    results = [PIPELINES[n].explain(data, protocol=TREES, cache=cache, tick=ticks.append)
               for n in names]
    distinct = {r.fit_id for r in results}
    # as published, SHAP on the training rows, last column kept share a fit; twins named
    # once moves targets here, so: as published, without the leak, twins, all corrections
    assert len(distinct) == 4
    # one selection (3 folds, whose first fold scores as published) and one refit, then
    # per other distinct fit one validation fold and one refit
    assert len(made) == 3 + 1 + (len(distinct) - 1) * 2
    # the progress bar's count is exact, shared steps included
    assert len(ticks) == sum(PIPELINES[n].steps(TREES) for n in names)
    shap_passes = [k for k in cache if k[0] == "shap"]
    assert len(shap_passes) == 5  # as published raw, its training rows, three other fits


def test_the_exact_protocol_compares_all_four_models_by_ten_fold_rmse():
    """`--selection exact`: the authors' own protocol (four regressors with library
    defaults, 10-fold cross-validated RMSE on every row, SHAP on every row), run end to
    end on a table small enough for a test."""
    from analysis.explain.surrogates import EXACT

    table = offset_table(rows=300)
    folds: list[str] = []
    fit = select_and_fit(table, seed=791, protocol=EXACT, tick=folds.append)
    assert (EXACT.folds, EXACT.max_selection_rows, EXACT.max_explain_rows) == (10, None, None)
    assert set(fit.selection_rmse) == {"dt", "rf", "gbr", "xgb"}
    assert len([f for f in folds if " fold " in f]) == 4 * 10
    assert folds[-1].endswith("refitted on 300 rows")
    best = min(fit.selection_rmse, key=lambda k: (fit.selection_rmse[k],
                                                  EXACT.candidates.index(k)))
    assert fit.model_kind == best
    again = select_and_fit(table, seed=791, protocol=EXACT)
    assert again.selection_rmse == fit.selection_rmse  # deterministic for the seed
    result = PIPELINES["as-published"].explain_table(  # type: ignore[attr-defined]
        table, protocol=EXACT, cache={})
    assert result.names == ("x0", "x1") and math.isfinite(result.entropy)
    assert result.n_explained == 300 and "10-fold CV" in result.validation


def test_protocols_refuse_what_they_cannot_run():
    with pytest.raises(AnalysisError, match="at least 2 folds"):
        SelectionProtocol("one", 1, None, None)
    with pytest.raises(AnalysisError, match="validation_folds"):
        SelectionProtocol("v", 3, None, None, ("dt",), validation_folds=4)
    with pytest.raises(AnalysisError, match="no candidate"):
        SelectionProtocol("none", 3, None, None, ())
