"""The grid search: its spec, tables, resumption after interruption, Table I, the CLI."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

import sim
from analysis.errors import AnalysisError, RunDirError
from analysis.explain.features import round_features, wide_features
from analysis.explain.importance import parse_feature_name
from analysis.campaigns.grid import GridSpec, load_races, race_key, run_grid
from analysis.rundir import RunDir
from analysis.tables import table_one, table_one_values
from cli_support import racebound
from sim.case import RaceCase

FP = {r: sim.DEFAULT_CONFIG.fingerprint(r) for r in sim.RULE_SETS}
SMALL = GridSpec.paper(2, scenarios=("close_tail", "inside_edge"), planners=("scalar",),
                       rules=("authors",))


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("grid") / "run"
    report = run_grid(path, SMALL, workers=1, chunk_size=5, progress=False)
    return path, report


def test_paper_grid_is_125_weights_by_4_scenarios_by_2_planners():
    spec = GridSpec.paper()
    weights = spec.weights()
    assert len(weights) == 125 and len(set(weights)) == 125
    assert spec.thetas[0] == tuple(np.linspace(0.001, 1, 5))
    assert spec.thetas[1] == spec.thetas[2] == tuple(np.linspace(0, 1, 5))
    tasks = spec.tasks()
    # both rule sets by default: 1000 races each
    assert spec.rules == ("authors", "corrected")
    assert len(tasks) == 2000 and len({race_key(t, FP) for t in tasks}) == 2000
    assert sum(t.planner == "scalar" and t.rules == "authors" for t in tasks) == 500
    assert len(GridSpec.paper(rules=("authors",)).tasks()) == 1000


def test_race_key_depends_on_every_input_and_the_model():
    base = RaceCase("close_tail", "scalar", (1.0, 0.25, 0.25))
    variants = [RaceCase("far_tail", "scalar", (1.0, 0.25, 0.25)),
                RaceCase("close_tail", "vector", (1.0, 0.25, 0.25)),
                RaceCase("close_tail", "scalar", (1.0, 0.25, 0.5)),
                RaceCase("close_tail", "scalar", (1.0, 0.25, 0.25), "linear"),
                RaceCase("close_tail", "scalar", (1.0, 0.25, 0.25), solver="cvxpy"),
                RaceCase("close_tail", "scalar", (1.0, 0.25, 0.25), rules="corrected")]
    other_model = {r: "other-model" for r in FP}
    keys = {race_key(base, FP)} | {race_key(v, FP) for v in variants} | {
        race_key(base, other_model)}
    assert len(keys) == 8
    assert race_key(base, FP) == race_key(RaceCase("close_tail", "scalar", (1, 0.25, 0.25)), FP)
    # the vector planner's default solver named or left out: one race, one key
    assert race_key(RaceCase("close_tail", "vector", (1, 0.25, 0.25)), FP) == race_key(
        RaceCase("close_tail", "vector", (1, 0.25, 0.25), solver="fast"), FP)
    # the grid's key is the sample store's cache key of the same race; whether a run
    # directory records the features does not change which race a row is
    assert race_key(base, FP) == base.key(FP["authors"])
    assert race_key(base.with_(features=True), FP) == race_key(base, FP)


@pytest.mark.parametrize("kwargs,message", [
    ({"thetas": ((1.0,), (0.5,))}, "3 objectives but 2 weight axes"),
    ({"scenarios": ("moon",)}, "unknown scenario 'moon'; known: close_tail, "),
    ({"planners": ("scalar", "oracle")}, "unknown planner 'oracle'; known: scalar, vector"),
    ({"thetas": ((1.0,), (-0.5,), (0.5,))}, ">= 0"),
    ({"planners": ()}, "at least one"),
    ({"rules": ("mine",)}, "unknown rule set 'mine'; known: authors, corrected"),
    ({"rules": ()}, "at least one"),
])
def test_bad_grid_specs_are_refused(kwargs, message):
    with pytest.raises(AnalysisError, match=message):
        GridSpec(**kwargs)


def test_reduced_grid_writes_one_row_per_race_and_round(small_run):
    path, report = small_run
    assert (report.total, report.ran, report.skipped) == (16, 16, 0)
    run = RunDir(path)
    races = run.read("races")
    assert len(races) == 16 and races["key"].is_unique
    assert set(races["scenario"]) == {"close_tail", "inside_edge"}
    assert (races["success_bounds"] == ~races["out_of_bounds"]).all()
    assert (races["success_collision"] == ~races["collision"]).all()
    assert (races["success_pass"] == races["passed"]).all()
    feats = run.read("features")
    assert len(feats) == 16 * 30
    assert feats.groupby("key").size().eq(30).all()
    assert set(feats["key"]) == set(races["key"])
    assert len(run.parts("races")) == 4  # chunks of 5: 5, 5, 5, 1


def test_stored_races_equal_a_direct_run(small_run):
    path, _ = small_run
    races = load_races(path)
    row = races.iloc[7]
    weights = tuple(row[f"theta{i}"] for i in (1, 2, 3))
    direct = sim.run_race(row["scenario"], row["planner"], weights, features=True)
    o = direct.outcome
    assert (row["passed"], row["out_of_bounds"], row["collision"]) == (
        o.passed, o.out_of_bounds, o.collision)
    assert row["min_distance"] == o.min_distance
    assert row["realised_Prog"] == o.realised_costs[0]
    stored = round_features(RunDir(path), keys=[row["key"]])
    names, table = direct.features.round_table()
    assert stored.names == names
    np.testing.assert_array_equal(stored.X, table.astype(np.float32))
    np.testing.assert_array_equal(stored.actions, direct.features.actions[:, 0])


def test_feature_names_follow_model_md_section_5(small_run):
    path, _ = small_run
    wide = wide_features(RunDir(path))
    assert wide.X.shape == (16, 14880) and len(wide.names) == 14880
    assert wide.names == sim.run_race("close_tail", features=True).features.names()
    pattern = re.compile(r"^((Prog|Bound|Prox)[12]_[1-9]_[1-9]|State[12]_(x|y|v|phi|beta))"
                         r"_([1-9]|[12][0-9]|30)$")
    assert all(pattern.match(n) for n in wide.names)
    assert "Prox2_9_1_30" in wide.names and "State1_v_1" in wide.names
    assert parse_feature_name("Bound1_2_7_13") == {
        "kind": "cost", "objective": "Bound", "player": 1, "n": 2, "m": 7, "round": 13}
    assert parse_feature_name("State2_beta_4")["field"] == "beta"
    assert parse_feature_name("theta1") is None


def test_parallel_workers_give_the_same_races_as_one_process(small_run, tmp_path):
    path, _ = small_run
    spec = GridSpec.paper(2, scenarios=("close_tail",), planners=("scalar",), rules=("authors",))
    run_grid(tmp_path / "par", spec, workers=2, chunk_size=3, progress=False)
    par = load_races(tmp_path / "par").drop(columns="elapsed_ms").set_index("key").sort_index()
    one = load_races(path).drop(columns="elapsed_ms").set_index("key").loc[par.index]
    pd.testing.assert_frame_equal(par, one)
    a = round_features(RunDir(tmp_path / "par"))
    b = round_features(RunDir(path), keys=list(par.index))
    order_a, order_b = np.lexsort((a.rounds, a.keys)), np.lexsort((b.rounds, b.keys))
    np.testing.assert_array_equal(a.X[order_a], b.X[order_b])


def test_resume_after_a_limit_adds_nothing_twice(tmp_path):
    spec = GridSpec.paper(2, scenarios=("far_tail",), planners=("scalar",), rules=("authors",))
    first = run_grid(tmp_path, spec, workers=1, chunk_size=3, limit=5, progress=False)
    # nothing was there; 3 are left for later (issue 24: it said "3 already there")
    assert (first.ran, first.skipped, first.left) == (5, 0, 3)
    second = run_grid(tmp_path, spec, workers=1, chunk_size=3, progress=False)
    assert (second.ran, second.skipped) == (3, 5)
    third = run_grid(tmp_path, spec, workers=1, progress=False)
    assert third.ran == 0
    races = load_races(tmp_path)
    assert len(races) == 8 and races["key"].is_unique
    assert len(RunDir(tmp_path).read("features")) == 8 * 30


def test_a_killed_run_resumes_without_duplicates(tmp_path):
    args = [sys.executable, "-m", "analysis", "grid", str(tmp_path), "--size", "2",
            "--planners", "scalar", "--rules", "authors", "--chunk", "2", "--workers", "2",
            "--no-progress"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    races_dir = tmp_path / "races"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if races_dir.is_dir() and len(list(races_dir.glob("part-*.parquet"))) >= 2:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole group: the grid and its workers
    proc.wait()
    before = len(load_races(tmp_path))
    assert 4 <= before < 32, "the kill should land mid-run"
    # a half-written chunk, as a kill between the two renames would leave it
    run = RunDir(tmp_path)
    orphan = run.next_part()
    (tmp_path / "features" / f"part-{orphan:05d}.parquet").write_bytes(b"partial")
    out = racebound("grid", str(tmp_path), "--size", "2", "--planners", "scalar",
                    "--rules", "authors", "--workers", "1", "--no-progress")
    assert out.returncode == 0, out.stderr
    assert f"{32 - before} races run" in out.stdout and f"{before} already there" in out.stdout
    races = load_races(tmp_path)
    assert len(races) == 32 and races["key"].is_unique
    feats = run.read("features", columns=["key", "round"])
    assert len(feats) == 32 * 30 and not feats.duplicated().any()
    assert set(run.parts("features")) <= set(run.parts("races"))


def test_run_dir_of_another_model_is_refused(tmp_path):
    RunDir.open(tmp_path).write_manifest({"fingerprints": {"authors": "0123456789abcdef"}})
    with pytest.raises(RunDirError, match="another model version \\(rule sets authors\\)"):
        run_grid(tmp_path, SMALL, workers=1, progress=False)


def test_run_dir_from_before_rule_sets_is_refused(tmp_path):
    RunDir.open(tmp_path).write_manifest({"fingerprint": "0123456789abcdef"})
    with pytest.raises(RunDirError, match="model 0123456789abcdef written before rule sets"):
        run_grid(tmp_path, SMALL, workers=1, progress=False)


def test_lock_refuses_a_live_owner_and_takes_over_a_dead_one(tmp_path):
    run = RunDir.open(tmp_path)
    (tmp_path / ".lock").write_text(str(os.getppid()))
    with pytest.raises(RunDirError, match="in use"):
        with run.lock():
            pass
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / ".lock").write_text(str(dead.pid))
    with run.lock():
        assert (tmp_path / ".lock").read_text() == str(os.getpid())
    assert not (tmp_path / ".lock").exists()


def test_table_one_values_on_known_races():
    races = pd.DataFrame({
        "planner": ["scalar", "scalar", "vector"], "passed": [True, False, True],
        "out_of_bounds": [True, True, False], "collision": [False, True, False],
        "min_distance": [1.0, 3.0, 5.0], "realised_Prog": [2.0, 4.0, -1.0],
        "realised_Bound": [0.0, 1.0, 2.0], "realised_Prox": [0.5, 0.5, 0.0],
        "lead_fraction": [0.2, 0.4, 1.0], "adjustments": [0, 0, 15], "rounds": [30, 30, 30],
        "elapsed_ms": [5.0, 7.0, 20.0], "rules": ["authors", "authors", "authors"]})
    s, v_ = ("scalar", "authors"), ("vector", "authors")
    v = table_one_values(races)
    assert v["passes"] == {s: 1, v_: 1}
    assert v["out of bounds"] == {s: 2, v_: 0}
    assert v["collisions"] == {s: 1, v_: 0}
    assert v["average minimum distance (m)"][s] == 2.0
    assert v["average progress cost"] == {s: 3.0, v_: -1.0}
    assert v["proportion in lead (%)"][s] == pytest.approx(30.0)
    assert v["adjusted rounds (%)"][v_] == 50.0
    table = table_one(races)
    text = table.to_text()
    assert "318" in text and "448" in text  # the paper's passes beside ours
    assert table.columns == ("metric", "scalar paper", "scalar authors", "vector paper",
                             "vector authors")
    assert "2 scalar (authors), 1 vector (authors) races" in text
    assert "corrected differs" not in text  # only one rule set shown


def test_table_one_sets_both_rule_sets_beside_the_paper_with_the_departures():
    base = {"planner": ["scalar"] * 2, "passed": [True, False], "out_of_bounds": [False] * 2,
            "collision": [False] * 2, "min_distance": [1.0, 2.0], "realised_Prog": [1.0, 3.0],
            "lead_fraction": [0.5, 0.5], "adjustments": [0, 0], "rounds": [30, 30],
            "elapsed_ms": [1.0, 1.0]}
    races = pd.DataFrame({**base, "rules": ["corrected", "authors"]})
    table = table_one(races)
    assert table.columns == ("metric", "scalar paper", "scalar authors", "scalar corrected")
    passes = dict((r[0], r[1:]) for r in table.rows)["passes"]
    assert passes == ("318", "0", "1")
    departures = [n for n in table.notes if n.startswith("corrected differs")]
    assert len(departures) == len(sim.RULE_SETS["corrected"].departures) >= 5
    old = table_one(pd.DataFrame(base))  # a table from before rule sets: corrected
    assert old.columns == ("metric", "scalar paper", "scalar corrected")


def test_grid_command_prints_table_one_and_resumes(tmp_path):
    args = ("grid", str(tmp_path), "--theta1", "0.001,1", "--theta2", "0.5", "--theta3",
            "0,1", "--scenarios", "close_tail", "--planners", "scalar", "--workers", "1")
    out = racebound(*args)
    assert out.returncode == 0, out.stderr
    # both rule sets by default, each beside the paper
    assert "8 races run" in out.stdout and "Table I" in out.stdout
    assert re.search(r"passes\s+318\s+\d+\s+\d+", out.stdout)
    assert "scalar authors" in out.stdout and "scalar corrected" in out.stdout
    assert "corrected differs" in out.stdout
    assert "grid 8/8" in out.stderr  # the progress line
    again = racebound(*args, "--no-progress")
    assert "0 races run" in again.stdout and "8 already there" in again.stdout
    assert again.stderr == ""


@pytest.mark.parametrize("args,message", [
    (["--theta1", "a,b"], "comma-separated numbers"),
    (["--theta2", "-1"], "-1.0 is not a weight in [0, 100]"),
    (["--scenarios", "moon"], "unknown scenario 'moon'"),
    (["--planners", "random"], "unknown planner 'random'"),
    (["--size", "0"], "at least 1"),
    (["--rules", "mine"], "unknown rule set 'mine'; known: authors, corrected"),
])
def test_grid_bad_arguments_exit_2_with_one_line(tmp_path, args, message):
    out = racebound("grid", str(tmp_path / "r"), "--planners", "scalar", *args)
    assert out.returncode == 2 and message in out.stderr
    assert "Traceback" not in out.stderr


def test_an_interrupt_during_a_chunk_write_commits_it_once(tmp_path, monkeypatch):
    spec = GridSpec.paper(2, scenarios=("far_tail",), planners=("scalar",), rules=("authors",))
    real = RunDir.write_chunk
    calls = []

    def write_then_interrupt(self, races, features=None):
        seq = real(self, races, features)
        calls.append(seq)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C just after the second chunk landed
        return seq

    monkeypatch.setattr(RunDir, "write_chunk", write_then_interrupt)
    report = run_grid(tmp_path, spec, workers=1, chunk_size=3, progress=False)
    assert report.interrupted and report.ran == 6
    races = load_races(tmp_path)
    assert len(races) == 6 and races["key"].is_unique
    monkeypatch.undo()
    again = run_grid(tmp_path, spec, workers=1, chunk_size=3, progress=False)
    assert (again.ran, again.skipped) == (2, 6)
    assert load_races(tmp_path)["key"].is_unique
