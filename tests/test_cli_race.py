"""``racebound race``: happy path and each bad-argument case, as a user runs it."""

import json
import subprocess
import sys

import pytest

from cli_support import racebound


def test_race_summary_and_json():
    out = racebound("race", "--scenario", "inside_edge", "--planner", "scalar",
                    "--weights", "1,0.25,0.25")
    assert out.returncode == 0, out.stderr
    assert "pass" in out.stdout and "min distance" in out.stdout and "ms" in out.stdout
    js = racebound("race", "--scenario", "close_tail", "--weights", "1,0.25,0.25", "--json")
    record = json.loads(js.stdout)
    assert record["scenario"] == "close_tail" and set(record["classifications"]) == {
        "pass", "bounds", "collision"}


def test_race_with_another_cost_structure():
    out = racebound("race", "--json", "--cost-structure", "linear")
    assert out.returncode == 0 and json.loads(out.stdout)["cost_structure"] == "linear"


def test_list():
    out = racebound("race", "--list")
    assert out.returncode == 0
    for word in ("inside_edge", "far_tail", "scalar", "vector", "radial", "linear",
                 "authors", "corrected"):
        assert word in out.stdout


def test_rules_select_the_model_and_default_to_the_authors():
    runs = {rules: json.loads(racebound("race", "--planner", "vector", "--json",
                                        *(("--rules", rules) if rules else ())).stdout)
            for rules in ("", "authors", "corrected")}
    assert runs[""]["rules"] == "authors" and runs["corrected"]["rules"] == "corrected"
    assert runs[""] == runs["authors"]
    assert runs["corrected"]["outcome"]["adjustments"] > runs["authors"]["outcome"]["adjustments"]
    text = racebound("race", "--rules", "corrected").stdout
    assert "rules corrected" in text.splitlines()[0]


@pytest.mark.parametrize("args,message", [
    (["--scenario", "moon"], "unknown scenario 'moon'"),
    (["--weights", "1,0.25"], "2 weights given for 3 objectives"),
    (["--weights", "1,-0.25,0.25"], "weights[1] = -0.25 is outside [0, 100]"),
    # a leading minus is taken as the option's value, then refused by the bounds rule
    (["--weights", "-1,0,0"], "weights[0] = -1.0 is outside [0, 100]"),
    (["--weights", "200,0,0"], "weights[0] = 200.0 is outside [0, 100]"),
    (["--weights", "1e308,0,0"], "outside [0, 100]"),
    (["--bogus"], "unrecognized arguments: --bogus"),
    (["--weights", "1,nan,0.25"], "finite"),
    (["--weights", "1,inf,0.25"], "finite"),
    (["--weights", "a,b,c"], "comma-separated numbers"),
    (["--planner", "random"], "unknown planner"),
    (["--cost-structure", "cubic"], "unknown cost structure"),
    (["--stop-when", "speed"], "unknown metric"),
    (["--rules", "mine"], "unknown rule set 'mine'; known: authors, corrected"),
])
def test_bad_arguments_give_one_line_and_exit_2(args, message):
    out = racebound("race", *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1  # one line, not the whole usage
    assert out.stderr.startswith("racebound race: error:")


def test_vector_planner_with_reference_solver_from_the_cli():
    out = racebound("race", "--scenario", "close_tail", "--planner", "vector", "--solver",
                    "cvxpy", "--stop-when", "pass")
    assert out.returncode == 0, out.stderr
    assert "(cvxpy)" in out.stdout and "adjustments" in out.stdout
    bad = racebound("race", "--planner", "vector", "--solver", "gurobi")
    assert bad.returncode == 2 and "unknown solver" in bad.stderr


def test_output_cut_short_by_the_reader_is_not_a_traceback():
    # a race record with features is ~1 MB, far more than a pipe buffers
    proc = subprocess.Popen([sys.executable, "-m", "racebound", "race", "--json", "--features"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.read(10)
    proc.stdout.close()  # like `| head`
    _, err = proc.communicate(timeout=60)
    assert b"Traceback" not in err
