"""A per-round table the authors published: read back and checked, its states at the
round's start and its twins derived, its own twin choices read against racebound's, bad
files refused with one clear error; and the authors' vector table itself (the fixture):
racebound's table of the paper grid equals it column for column, and the authors'
pipeline on it gives the paper's 3.924.

The fixture is the authors' data/grid_search/vector/cost_stats_vec_cleaned.feather (their
repository toazbenj/scenario_visualization; docs/authors.md §6.2), copied unchanged to
tests/data/authors_grid_vector.feather (2.8 MB): held in the repository so that these
checks run on every machine and in CI, never skipped. $RACEBOUND_AUTHORS_TABLE points
them at another copy.
Everything else here runs on racebound's own small grid, written in the authors' layout.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from racebound.analysis.errors import AnalysisError, ImportFormatError
from racebound.analysis.explain.authors_table import (PLANNER_COLUMN, SCENARIO_COLUMN, TARGET_COLUMN,
                                            authors_round_table, authors_table_from_frame,
                                            published_rows, read_authors_table)
from racebound.analysis.explain.features import RoundTable
from racebound.analysis.explain.surrogates import PIPELINES, PUBLISHED, SelectionProtocol
from cli_support import racebound


def authors_frame(table: RoundTable) -> pd.DataFrame:
    """An experiment-2 table in the authors' published layout (section 5: ``action2``
    after ``Action_space1``, the planner flag as booleans), e.g. racebound's own table
    to be read back with :func:`authors_table_from_frame` or compared with theirs."""
    if not table.names or table.names[-1] != PLANNER_COLUMN:
        raise AnalysisError("only an experiment-2 table (with the scenario and the planner "
                            "flag) has the published layout")
    frame = pd.DataFrame(table.X, columns=list(table.names))
    frame.insert(table.names.index("Action_space1") + 1, TARGET_COLUMN, table.y)
    for column in ("action1", "Action_space1", "Action_space2", SCENARIO_COLUMN):
        frame[column] = frame[column].round().astype(np.int64)  # integers, as theirs
    frame[PLANNER_COLUMN] = frame[PLANNER_COLUMN].astype(bool)
    return frame


FIXTURE = Path(os.environ.get("RACEBOUND_AUTHORS_TABLE")
               or Path(__file__).parent / "data" / "authors_grid_vector.feather")


TWINS = {3: 6, 6: 3, 4: 7, 7: 4, 5: 8, 8: 5}
TREES = SelectionProtocol("trees", 3, None, 300, ("dt",), validation_folds=1)
F32 = {"rtol": 4.8e-7, "atol": 1e-6}


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A small vector grid under the authors' rules, its exp-2 table, and that table in
    the authors' published layout (written as Feather) as a solver that breaks twin ties
    upwards would have it (the authors' SCS does in some rounds): at the speed limit,
    hold becomes accelerate, the same motion."""
    from racebound import sim
    from racebound.analysis.campaigns.grid import GridSpec, run_grid
    from racebound.analysis.explain.surrogates.run import round_data

    folder = tmp_path_factory.mktemp("published")
    spec = GridSpec.paper(2, scenarios=("close_tail", "inside_edge"), planners=("vector",),
                          rules=("authors",))
    run_grid(folder / "run", spec, workers=1, progress=False)
    data = round_data(folder / "run")[1]
    assert data.label == "authors/vector/exp2"
    table = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2)
    start = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2, states="start")
    speed = start.X[:, start.names.index("State2_v")] / 10
    twinned = np.flatnonzero(np.isin(table.y, (3, 4, 5))
                             & (speed == sim.DEFAULT_CONFIG.attacker_v_max))
    assert len(twinned) > 10
    frame = authors_frame(table)
    frame.loc[twinned, TARGET_COLUMN] += 3
    frame.to_feather(folder / "table.feather")
    return folder, data, table, frame, twinned


def test_a_published_table_reads_back_with_its_start_states_and_twins(small):
    folder, data, table, frame, twinned = small
    authors = read_authors_table(folder / "table.feather")
    assert authors.planner == "vector" and len(np.unique(authors.race)) == 16
    assert (np.bincount(authors.race) == 30).all()
    theirs = authors.round_table(2)
    assert theirs.names == table.names
    np.testing.assert_array_equal(theirs.X, table.X)
    np.testing.assert_array_equal(theirs.y, frame[TARGET_COLUMN].to_numpy())
    # states at the round's start: derived from the logged ones (the previous row's,
    # rolled to the end of its round; the spawn in round 1), equal to racebound's
    start = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2, states="start")
    np.testing.assert_allclose(authors.round_table(2, "start").X, start.X, **F32)
    # their twins named once are racebound's own choices (the lowest index)
    np.testing.assert_array_equal(theirs.lowest_twin, table.y)
    assert (theirs.lowest_twin != theirs.y).sum() == len(twinned)
    # experiment 1: the centerline spawn's rows, without the scenario and planner flag
    one = authors.round_table(1)
    assert one.names == table.names[:-2] and len(one.y) == len(table.y) // 2


def test_the_authors_twin_choices_change_only_the_target(small):
    """A published table whose attacker took the other twin in some rounds: the
    reading of the authors' own choices moves exactly those targets."""
    from dataclasses import replace

    from racebound.analysis.explain.surrogates.run import _published_actions

    folder, data, table, frame, twinned = small
    authors = authors_table_from_frame(frame, "twins upwards")
    published = _published_actions(data.features, data.races, authors)
    assert isinstance(published, pd.DataFrame)
    with_choices = replace(data, published_actions=published)
    cache: dict = {}
    pub = PIPELINES["as-published"].explain(with_choices, protocol=TREES, cache=cache)
    theirs = PIPELINES["authors-twins"].explain(with_choices, protocol=TREES, cache=cache)
    assert theirs.target_changed == len(twinned) and theirs.fit_id != pub.fit_id
    assert theirs.names == pub.names and theirs.model == pub.model
    assert PIPELINES["authors-twins"].applies(with_choices)
    assert not PIPELINES["authors-twins"].applies(data)
    positions = published_rows(table.keys, table.rounds, data.races, authors)
    np.testing.assert_array_equal(authors.frame[TARGET_COLUMN].to_numpy()[positions],
                                  frame[TARGET_COLUMN].to_numpy())
    # a table of other races cannot give the authors' choices for these
    others = authors_table_from_frame(frame.assign(Theta_c2=frame["Theta_c2"] + 0.1))
    assert "has no row" in str(_published_actions(data.features, data.races, others))


def test_every_reading_of_a_published_table(small):
    """explain_published: every reading of the authors' pipeline (not their own twin
    choices, which the table's target already is), both experiments, SHAP on all rows."""
    from racebound.analysis.explain.surrogates.run import explain_published

    folder, _, table, _, twinned = small
    authors = read_authors_table(folder / "table.feather")
    results = explain_published(authors, list(PIPELINES.values()), protocol=TREES,
                                progress=False, workers=1)
    names = [n for n in PIPELINES if n not in ("authors-twins", "racebound")]
    assert [(r.experiment, r.pipeline) for r in results] == [
        (e, n) for e in (1, 2) for n in names]
    assert {r.rules for r in results} == {PUBLISHED} and not any(r.skipped for r in results)
    assert all(r.n_explained == r.n_rows for r in results)  # SHAP on every row
    by = {(r.experiment, r.pipeline): r for r in results}
    assert by[(2, "twins-once")].target_changed == len(twinned)
    assert by[(2, "as-published")].dropped == PLANNER_COLUMN
    assert by[(1, "as-published")].dropped == "State2_b"


def _broken(frame: pd.DataFrame, tmp_path: Path, name: str) -> Path:
    path = tmp_path / name
    frame.reset_index(drop=True).to_feather(path)
    return path


@pytest.mark.parametrize("change,message", [
    (lambda f: f.drop(columns=["C2_9_9"]), "no column 'C2_9_9'"),
    (lambda f: f.assign(action2=f[TARGET_COLUMN].where(f.index > 0, 9)), "'action2' holds 9"),
    (lambda f: f.assign(Scenario=f[SCENARIO_COLUMN].where(f.index > 0, 4)),
     "'Scenario' holds 4"),
    (lambda f: f.assign(A1_1_1=f["A1_1_1"].where(f.index > 0, np.nan)), "'A1_1_1' holds a missing"),
    (lambda f: f.assign(**{PLANNER_COLUMN: f.index % 2 == 0}), "rows of both planners"),
    (lambda f: f.assign(State1_x="left"), "must be numeric"),
    (lambda f: f.iloc[:0], "has no rows"),
])
def test_a_bad_published_table_gets_one_clear_error(small, tmp_path, change, message):
    frame = small[3]
    with pytest.raises(ImportFormatError, match=message):
        read_authors_table(_broken(change(frame), tmp_path, "bad.feather"))


def test_files_that_are_not_a_table(tmp_path):
    with pytest.raises(ImportFormatError, match="does not exist"):
        read_authors_table(tmp_path / "missing.feather")
    (tmp_path / "table.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ImportFormatError, match="not a readable Feather table"):
        read_authors_table(tmp_path / "table.csv")
    with pytest.raises(ImportFormatError, match="not a readable Feather table"):
        read_authors_table(tmp_path)


def test_a_table_of_another_race_model_reads_but_cannot_give_start_states(small, tmp_path):
    """Round-1 states that are not one step from the spawn: the logged readings work,
    the states at the round's start cannot be derived and the reading says why."""
    frame = small[3]
    moved = frame.assign(State2_x=frame["State2_x"] + 5.0)
    authors = read_authors_table(_broken(moved, tmp_path, "moved.feather"))
    assert authors.round_table(2).lowest_twin is None
    with pytest.raises(AnalysisError, match="not made with racebound's race model"):
        authors.round_table(2, "start")
    from racebound.analysis.explain.surrogates.run import explain_unit

    results = explain_unit((authors, 2), [PIPELINES["as-published"],
                                          PIPELINES["without-leak"], PIPELINES["twins-once"]],
                           protocol=TREES)
    assert results[0].skipped is None
    assert "race model" in (results[1].skipped or "")
    assert "twins cannot be named" in (results[2].skipped or "")


def test_report_of_a_published_table_alone(small, tmp_path):
    from racebound.analysis.present.report import build_report

    folder = small[0]
    html_path, md_path, rep = build_report([], tmp_path / "out",
                                           authors_table=folder / "table.feather",
                                           protocol=TREES)
    md = md_path.read_text()
    assert "Where each published SHAP entropy comes from" in md
    rows = [line for line in md.splitlines()
            if line.startswith("| the authors' table |") and "| R^2 " in line]
    assert len(rows) == 2 * 6  # six readings of each experiment
    assert any("| as published |" in r and "| 3.924 |" in r for r in rows)
    assert any("| twins named once |" in r and "targets moved" in r for r in rows)
    published = [r for r in rows if "| as published |" in r]
    assert len(published) == 2 and all("no racebound races given) |" in r for r in published)
    sources = [line for line in md.splitlines() if line.startswith("| vector | ")]
    assert len(sources) == 2 and all("no racebound races given" in r for r in sources)


def test_report_cli_explains_a_published_table_with_one_command(small, tmp_path):
    """`racebound report --authors-table FILE`, the default (fast) protocol, on the
    first two races of each spawn of a table in the authors' layout: exit 0, and the
    report holds the table's readings and what the evidence says of its figures (the
    one command that reproduces the published vector figure from the authors' file)."""
    frame = small[3]
    path = tmp_path / "part.feather"
    frame.groupby(SCENARIO_COLUMN, sort=False).head(60).reset_index(drop=True).to_feather(path)
    done = racebound("report", "--authors-table", str(path), "--out", str(tmp_path / "out"),
                     "--quiet", timeout=600)
    assert done.returncode == 0, done.stderr
    assert "report.md" in done.stdout and "Traceback" not in done.stderr
    # --quiet: no progress line ("surrogates 3/12 25% | ..."), no timing line
    assert not re.search(r"\d+/\d+ +[\d.]+%|: \d+\.\d s$", done.stderr, re.M), done.stderr
    md = (tmp_path / "out" / "report.md").read_text()
    rows = [line for line in md.splitlines()
            if line.startswith("| the authors' table |") and "| R^2 " in line]
    assert len(rows) == 2 * 6 and all("| XGBoost" in r or "| decision tree" in r
                                      for r in rows)
    assert sum("no racebound races given) |" in r for r in rows) == 2
    # on these rows experiment 1's tree splits on the dropped column alone: as published
    # has no SHAP importance, so no entropy, and says so rather than failing
    assert any("| 1 | as published |" in r and "| – | – | 4.516 |" in r for r in rows)


def test_report_cli_refuses_a_missing_or_bad_authors_table(tmp_path):
    done = racebound("report")
    assert done.returncode == 2 and "--authors-table" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    done = racebound("report", "--authors-table", str(tmp_path / "nope.feather"))
    assert done.returncode == 2 and "--authors-table" in done.stderr
    assert "does not exist" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    (tmp_path / "x.feather").write_text("not arrow")
    done = racebound("report", "--authors-table", str(tmp_path / "x.feather"))
    assert done.returncode == 2 and "not a readable Feather table" in done.stderr
    assert "--authors-table" in done.stderr and "Traceback" not in done.stderr
    done = racebound("report", str(tmp_path / "x.feather"))
    assert done.returncode == 2 and "--authors-table" in done.stderr


# ------------------------------------------------------------------ the authors' own table

@pytest.fixture(scope="module")
def fixture_table():
    return read_authors_table(FIXTURE)


@pytest.fixture(scope="module")
def paper_vector(tmp_path_factory):
    """racebound's paper grid of the vector planner under the authors' rules."""
    from racebound.analysis.campaigns.grid import GridSpec, run_grid
    from racebound.analysis.explain.surrogates.run import round_data

    folder = tmp_path_factory.mktemp("paper") / "run"
    run_grid(folder, GridSpec.paper(planners=("vector",), rules=("authors",)), workers=2,
             progress=False)
    return [t for t in round_data(folder) if t.experiment == 2][0]


def _within_float32(ours: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    """Per column, whether every row agrees to float32 precision: four float32 epsilons
    of the larger of |value| and 1 (the authors store matrices as float32 and states to
    six decimals)."""
    scale = np.maximum(np.abs(theirs), 1.0)
    return (np.abs(ours - theirs) <= 4 * np.finfo(np.float32).eps * scale).all(axis=0)


def test_racebound_builds_the_authors_table_of_the_paper_grid(paper_vector, fixture_table):
    """Every column of racebound's vector table (paper grid, authors' rules) equals the
    authors' within float32 precision, but action2 on twin rows; every difference there
    is a twin pair, and both name the same motion once."""
    data = paper_vector
    ours = authors_round_table(data.features, data.races, objectives=data.objectives,
                               experiment=2)
    rows = published_rows(ours.keys, ours.rounds, data.races, fixture_table)
    assert len(np.unique(rows)) == len(fixture_table.frame) == 15_000
    theirs = fixture_table.round_table(2)
    assert theirs.names == ours.names
    ok = _within_float32(ours.X, theirs.X[rows])
    assert ok.all(), [n for n, good in zip(ours.names, ok) if not good][:5]
    differ = np.flatnonzero(ours.y != theirs.y[rows])
    assert 0 < len(differ) < 0.2 * len(rows)
    assert all(TWINS.get(int(a)) == int(b) for a, b in zip(ours.y[differ],
                                                           theirs.y[rows][differ]))
    np.testing.assert_array_equal(ours.lowest_twin, theirs.lowest_twin[rows])
    # and the states at the round's start derived from their table are racebound's (49
    # steps on from states stored to six decimals: within 2e-4 px, px/s, rad)
    start = authors_round_table(data.features, data.races, objectives=data.objectives,
                                experiment=2, states="start")
    np.testing.assert_allclose(fixture_table.round_table(2, "start").X[rows], start.X,
                               rtol=0, atol=2e-4)


def test_the_authors_pipeline_on_their_table_gives_the_published_vector_figure(
        fixture_table):
    """XGBoost (the model the authors' selection picked), refitted on every row, SHAP on
    every raw row, the last column dropped: 3.924 nats (paper: 3.924), and the explained
    model scores R^2 of about -0.6 on the raw rows."""
    xgb = SelectionProtocol("xgb", 2, 300, None, ("xgb",), validation_folds=1)
    res = PIPELINES["as-published"].explain_source(  # type: ignore[attr-defined]
        _published(fixture_table, 2), protocol=xgb)
    assert res.model == "XGBoost" and res.n_explained == res.n_rows == 15_000
    assert res.dropped == PLANNER_COLUMN
    assert res.entropy == pytest.approx(3.924, abs=0.005)
    assert -0.7 < res.explained_r2 < -0.5


def _published(table, experiment):
    from racebound.analysis.explain.surrogates import PublishedSource

    return PublishedSource(table, experiment)


def test_what_the_report_says_of_each_published_figure():
    """A figure is reproduced by a table within 0.1 nats; one that neither racebound's
    races nor the authors' table gives comes out of no data available."""
    from racebound.analysis.present.report.entropies import REPRODUCED_WITHIN, verdict

    assert REPRODUCED_WITHIN == 0.1
    assert verdict("scalar", 2, 1.409 + 0.09, None, False) == "racebound's races reproduce it"
    assert "published no table" in verdict("scalar", 1, 1.233 + 0.11, None, False)
    assert "only the authors' data" in verdict("vector", 2, 2.0, 3.924, True)
    assert "no data available" in verdict("vector", 1, 1.7, 2.57, True)
    assert "was not given" in verdict("vector", 1, 1.7, None, False)
    assert verdict("vector", 2, None, 3.95, True) == (
        "the authors' table reproduces it (no racebound races given)")


def _reading(pipeline: str, rules: str, experiment: int, importance) -> object:
    from racebound.analysis.explain.surrogates import PipelineResult

    weights = np.asarray(importance, dtype=float)
    return PipelineResult(pipeline, rules, "vector", experiment, "R^2", 0.5, "5-fold CV",
                          0.4, "XGBoost", tuple(f"f{i}" for i in range(len(weights))),
                          (None,) * len(weights), weights)


def test_the_readings_table_shows_each_published_figures_verdict():
    """Beside the paper's figure (the as-published rows of the authors' rules and of the
    authors' table) the note says what the evidence says of it, as the sources table
    does; the other readings carry no verdict."""
    from racebound.analysis.present.report.entropies import readings_table, sources_table

    uniform = lambda n: np.ones(n)  # noqa: E731  (entropy ln n)
    ours = [_reading("as-published", "authors", 2, uniform(7)),       # 1.946: far
            _reading("without-leak", "authors", 2, uniform(50)),
            _reading("as-published", "authors", 1, uniform(5))]       # 1.609: far
    theirs = [_reading("as-published", PUBLISHED, 2, uniform(51)),    # 3.932: 3.924
              _reading("as-published", PUBLISHED, 1, uniform(13))]    # 2.565: far
    table = readings_table([*theirs, *ours], published_given=True)
    notes = {(r[0], r[2], r[3]): r[-1] for r in table.rows}
    only = "only the authors' data reproduces it; racebound's races do not"
    assert notes[("the authors' table", "2", "as published")] == only
    assert notes[("racebound, authors rules", "2", "as published")] == only
    assert notes[("racebound, authors rules", "2", "without the leak")] == ""
    assert "no data available" in notes[("the authors' table", "1", "as published")]
    assert "no data available" in notes[("racebound, authors rules", "1", "as published")]
    # the same verdict as the sources table's
    sources = {(r[0], r[1]): r[-1] for r in sources_table(ours, theirs, True).rows}
    assert sources[("vector", "2")] == only
    assert sources[("vector", "1")] == notes[("the authors' table", "1", "as published")]
    # without the authors' table: racebound's races against the figure alone
    alone = {(r[2], r[3]): r[-1] for r in readings_table(ours).rows}
    assert "was not given" in alone[("1", "as published")]
