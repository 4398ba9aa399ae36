"""What a new user trips over (issue 24), each through a subprocess as a user runs it:
every error is one line on stderr naming the option typed, exit 2."""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cli_support import racebound
from server_support import ServerThread

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parents[1]
SMALL = ("--planner", "scalar", "--boundary-points", "12", "--max-gs", "60")
CAMPAIGN = ("--scenarios", "inside_edge", "--planners", "scalar", "--metrics", "pass",
            "--rules", "authors", "--boundary-points", "6", "--max-gs", "60", "--quiet")
NAME = "inside_edge-scalar-pass-authors"


def one_line_error(out: subprocess.CompletedProcess[str], command: str,
                   option: str | None = None) -> str:
    """The one error line (exit 2, no traceback); it names ``option`` when given."""
    assert out.returncode == 2, out
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"racebound {command}: error:"), lines
    if option is not None:
        assert option in lines[0], (option, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def explored(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small exploration as `racebound explore` writes it (scalar, 12 boundary points)."""
    out = tmp_path_factory.mktemp("explored") / "out"
    done = racebound("explore", *SMALL, "--quiet", "--out", str(out))
    assert done.returncode == 0, done.stderr
    return out


# ------------------------------------------------------- silent wrong or empty results


def test_report_on_an_explore_out_reports_it_and_names_what_a_directory_lacks(
        explored: Path, tmp_path: Path) -> None:
    out = racebound("report", str(explored), "--out", str(tmp_path / "r"), "--no-explain",
                    "--edge-cases", "0", "--quiet")
    assert out.returncode == 0, out.stderr
    figures = int(re.search(r"\((\d+) figures\)", out.stdout).group(1))
    assert figures > 0
    text = (tmp_path / "r" / "report.md").read_text()
    assert "Table II" in text and NAME in text
    # its JSON files listed one by one: the .meta.json is skipped with a line saying so
    files = sorted(str(p) for p in explored.glob("*.json"))
    listed = racebound("report", *files, "--out", str(tmp_path / "f"), "--no-explain",
                       "--edge-cases", "0")
    assert listed.returncode == 0, listed.stderr
    assert re.search(r"skipping \S+\.meta\.json: an exploration's parameters", listed.stderr)
    # a directory with nothing to report: one line that says what it lacks
    (tmp_path / "empty").mkdir()
    line = one_line_error(racebound("report", str(tmp_path / "empty")), "report")
    assert "nothing to report" in line and "exploration records" in line
    only_meta = racebound("report", files[[f.endswith(".meta.json") for f in files].index(True)])
    assert "nothing to report" in one_line_error(only_meta, "report")


def test_campaign_and_grid_refuse_a_run_directory_made_with_other_options(tmp_path: Path
                                                                           ) -> None:
    run = str(tmp_path / "run")
    base = [*CAMPAIGN, "--max-samples", "20"]

    def changed(option: str, value: str) -> list[str]:
        if option not in base:
            return [*base, option, value]
        args = list(base)
        args[args.index(option) + 1] = value
        return args

    first = racebound("campaign", run, *base)
    assert first.returncode == 0, first.stderr
    for option, value, said in (("--max-samples", "30", "--max-samples 20 there, 30 asked"),
                                ("--seed", "3", "--seed 42 there, 3 asked"),
                                ("--boundary-points", "7",
                                 "--boundary-points 6 there, 7 asked")):
        line = one_line_error(racebound("campaign", run, *changed(option, value)), "campaign",
                              said)
        assert "choose another RUN_DIR" in line and "global_batch" not in line
    # the same options: finished, nothing run
    same = racebound("campaign", run, *base)
    assert same.returncode == 0 and "1 already finished" in same.stdout
    grid = str(tmp_path / "grid")
    small = ("--scenarios", "inside_edge", "--planners", "scalar", "--rules", "authors",
             "--no-features", "--no-progress")
    assert racebound("grid", grid, "--size", "2", *small).returncode == 0
    one_line_error(racebound("grid", grid, "--size", "3", *small), "grid", "--size")
    other = racebound("grid", grid, "--size", "2", *small[:2], "--planners", "vector",
                      *small[4:])
    one_line_error(other, "grid", "--planners scalar there, vector asked")


def _record(out_dir: Path) -> dict:
    return json.loads((out_dir / "inside_edge-vector-pass-authors.exploration.json")
                      .read_text())


def _counted(record: dict) -> list:
    return [(s["id"], s["point"], s["cls"]) for s in record["samples"]]


def test_a_capped_exploration_is_a_function_of_seed_k_and_cap_resumed_or_not(tmp_path: Path
                                                                            ) -> None:
    cap = ("--boundary-points", "400", "--max-samples", "150")
    a, b, c = (tmp_path / x for x in "abc")
    for out_dir in (a, b):
        done = racebound("explore", *cap, "--quiet", "--out", str(out_dir))
        assert done.returncode == 0, done.stderr
        assert re.search(r"success volume  not estimated: --max-samples stopped the "
                         r"exploration at \d+ of 400 boundary points", done.stdout)
    assert _record(a)["done_reason"] == "sample_budget"
    assert len(_record(a)["samples"]) == 150  # the cap counts the record's samples
    assert _counted(_record(a)) == _counted(_record(b))
    assert _record(a)["boundary"] == _record(b)["boundary"]
    # interrupted (Ctrl-C to its process group) as soon as samples come in, then resumed
    proc = subprocess.Popen([sys.executable, "-m", "analysis", "explore", *cap, "--out",
                             str(c)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    assert proc.stderr is not None
    for line in proc.stderr:
        if "| samples " in line:
            break
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    saved = re.search(r"interrupted \((\d+) samples, (\d+) boundary points saved\)", err)
    assert saved, err
    assert int(saved.group(1)) == len(_record(c)["samples"])  # what the record holds
    resumed = racebound("explore", *cap, "--out", str(c))
    assert resumed.returncode == 0, resumed.stderr
    assert (f"resuming: {saved.group(1)} samples, {saved.group(2)} boundary points done"
            in resumed.stderr.splitlines()[0])
    counts = [int(n) for n in re.findall(r"\| samples (\d+) \|", resumed.stderr)]
    assert counts and min(counts) >= int(saved.group(1))  # counts on from there
    assert _counted(_record(c)) == _counted(_record(a))
    assert _record(c)["boundary"] == _record(a)["boundary"]
    # resumed with another cap: refused, naming it
    other = racebound("explore", "--boundary-points", "400", "--max-samples", "151",
                      "--out", str(c))
    one_line_error(other, "explore", "--max-samples 150 there, 151 asked")


def test_table_two_shows_no_figure_for_an_exploration_the_cap_cut(tmp_path: Path) -> None:
    out = racebound("campaign", str(tmp_path / "run"), *CAMPAIGN, "--max-samples", "20")
    assert out.returncode == 0, out.stderr
    row = next(line.split() for line in out.stdout.splitlines()
               if line.startswith("inside_edge") and " scalar " in line)
    assert row[-1] == "cut", row
    assert "cut by --max-samples" in out.stdout and NAME in out.stdout


def test_grid_limit_on_a_new_directory_says_what_it_did_and_what_is_left(tmp_path: Path
                                                                         ) -> None:
    out = racebound("grid", str(tmp_path / "g"), "--limit", "5", "--scenarios", "inside_edge",
                    "--planners", "scalar", "--rules", "authors", "--no-features")
    assert out.returncode == 0, out.stderr
    assert ("5 races run" in out.stdout and "0 already there" in out.stdout
            and "120 not run yet" in out.stdout), out.stdout
    first = out.stderr.splitlines()[0]  # said before any race ran
    assert "125 races in this grid (125 weights x 1 scenario x 1 planner x 1 rule set)" in first
    assert "running 5 now, 120 left for later (--limit)" in first
    assert "grid 5/5" in out.stderr and "/125" not in out.stderr


def test_samples_export_nulls_undecided_outcomes_and_keeps_lists_and_floats_exact(
        explored: Path, tmp_path: Path) -> None:
    from server import open_store

    store = str(explored / "samples.sqlite")
    with open_store(store) as opened:
        logged = {s.id: s for s in opened.samples()}
    for fmt in ("jsonl", "csv", "parquet"):
        target = tmp_path / f"x.{fmt}"
        done = racebound("samples", "export", "--store", store, "--format", fmt, "--out",
                         str(target))
        assert done.returncode == 0, done.stderr
    rows = [json.loads(line) for line in (tmp_path / "x.jsonl").read_text().splitlines()]
    parquet = pd.read_parquet(tmp_path / "x.parquet").set_index("sample_id")
    csv = pd.read_csv(tmp_path / "x.csv").set_index("sample_id")
    undecided = 0
    for row in rows:
        s = logged[row["sample_id"]]
        assert row["weights"] == list(s.case.weights)  # shortest round-trip: exact
        assert row["realised_costs"] == list(s.outcome.realised_costs)
        assert list(parquet.loc[row["sample_id"], "weights"]) == list(s.case.weights)
        assert json.loads(csv.loc[row["sample_id"], "weights"]) == list(s.case.weights)
        for metric, outcome in (("pass", "passed"), ("bounds", "out_of_bounds"),
                                ("collision", "collided")):
            if metric in s.decided:
                assert row[metric] is not None and row[outcome] is not None
                continue
            undecided += 1
            assert row[metric] is None and row[outcome] is None
            assert pd.isna(parquet.loc[row["sample_id"], metric])
            assert pd.isna(parquet.loc[row["sample_id"], outcome])
            assert pd.isna(csv.loc[row["sample_id"], metric])
    assert undecided > 0  # a pass exploration stops races once pass is decided
    help_text = " ".join(racebound("samples", "export", "--help").stdout.split())
    assert "csv as JSON text" in help_text and "null" in help_text


def test_race_stopped_early_says_not_decided() -> None:
    out = racebound("race", "--stop-when", "pass")
    assert out.returncode == 0, out.stderr
    lines = {ln.split()[0]: ln for ln in out.stdout.splitlines()[1:4]}
    assert "not decided" not in lines["pass"]
    assert "not decided" in lines["on"] and "not decided" in lines["collision"]
    full = racebound("race")
    assert "not decided" not in full.stdout
    # and in the JSON record: what was not decided is null, what was is a boolean
    record = json.loads(racebound("race", "--stop-when", "pass", "--json").stdout)
    assert record["decided"] == ["pass"]
    assert record["classifications"]["bounds"] is None
    assert record["classifications"]["collision"] is None
    assert isinstance(record["classifications"]["pass"], bool)
    whole = json.loads(racebound("race", "--json").stdout)["classifications"]
    assert all(isinstance(v, bool) for v in whole.values())


# ---------------------------------------------------------- paths, ports, URLs, counts


@pytest.mark.parametrize("args,option", [
    (("explore", "--out", "/dev/null/x"), "--out"),
    (("explore", "--out", "{file}"), "--out"),
    (("campaign", "/dev/null/c"), "RUN_DIR"),
    (("grid", "/dev/null/g"), "RUN_DIR"),
    (("report", "{dir}", "--out", "/dev/null/x"), "--out"),
    (("report", "{dir}/nope.json"), "RUN_DIR_OR_JSON"),
    (("report", "{dir}", "--store", "{dir}/none.sqlite"), "--store"),
    (("samples", "export", "--store", "{dir}/none.sqlite", "--format", "csv"), "--store"),
    (("samples", "export", "--store", "{file}", "--format", "csv", "--out", "/dev/null/x.csv"),
     "--out"),
    (("samples", "export", "--store", "{file}", "--format", "csv", "--out", "{dir}"), "--out"),
    (("bridge", "--port", "70000"), "--port"),
    (("bridge", "--port", "0"), "--port"),
    (("bridge", "--out", "/dev/null/x"), "--out"),
    (("serve", "--port", "70000"), "--port"),
    (("serve", "--port", "-1"), "--port"),
    (("serve", "--store", "/dev/null/x/s.sqlite"), "--store"),
    (("view", "--port", "65536"), "--port"),
    (("view", "{dir}/nope"), "RUN_DIR"),
    (("farm", "up", "--base-port", "70000"), "--base-port"),
    (("farm", "up", "--dir", "/dev/null/x"), "--dir"),
    (("farm", "up", "--store", "/dev/null/x/s.sqlite"), "--store"),
    (("farm", "check", "{dir}/nope"), "RUN_DIR"),
    (("farm", "check", "{dir}", "--same-as", "{dir}/nope"), "--same-as"),
    (("farm", "campaign", "/dev/null/r"), "RUN_DIR"),
    (("explore", "--server", "http://localhost:1/v1"), "--server"),
    (("grid", "{dir}/g", "--server", "ws://localhost:99999/v1"), "--server"),
])
def test_bad_paths_ports_and_urls_are_one_line_naming_the_option(tmp_path: Path, args,
                                                                 option) -> None:
    file = tmp_path / "a-file"
    file.write_text("x")
    argv = [a.format(file=file, dir=tmp_path) for a in args]
    command = " ".join(argv[:2]) if argv[0] in ("samples", "farm") else argv[0]
    one_line_error(racebound(*argv, cwd=tmp_path), command, f"argument {option}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]  # nothing written


def _parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    from analysis.cli import COMMANDS, build_parser

    found = []
    for command in COMMANDS:
        root = build_parser(command)
        sub = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[command]
        inner = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if inner:
            found += [(f"{command} {name}", p) for name, p in inner[0].choices.items()]
        else:
            found.append((command, parser))
    return found


PATH_DESTS = {"out", "run_dir", "inputs", "store", "dir", "same_as"}
PORT_DESTS = {"port", "base_port"}


def test_every_path_port_and_count_option_is_checked_by_the_shared_types() -> None:
    from analysis.cli import args as shared

    path_types = {shared.out_dir, shared.out_file, shared.in_path, shared.in_dir,
                  shared.store_to_read, shared.store_to_write, shared.store_url}
    seen = set()
    for command, parser in _parsers():
        for action in parser._actions:
            if action.dest in PATH_DESTS:
                assert action.type in path_types, (command, action.dest)
                seen.add("path")
            if action.dest in PORT_DESTS:
                assert action.type in (shared.port, shared.remote_port), (command, action.dest)
                seen.add("port")
            if action.dest == "server" and action.option_strings:
                assert action.type is shared.server_url, command
            # every whole-number option has a stated range (no bare int)
            assert action.type is not int, (command, action.dest)
            if action.type is float:
                raise AssertionError((command, action.dest, "float without a range"))
    assert seen == {"path", "port"}


def _option_helps(text: str) -> dict[str, str]:
    """``--option`` -> its help paragraph, from an argparse --help."""
    helps: dict[str, str] = {}
    current = None
    for line in text.split("options:", 1)[1].splitlines():
        match = re.match(r"^  (-\w, )?(--[\w-]+)", line)
        if match:
            current = match.group(2)
            helps[current] = line
        elif current and line.startswith("      "):
            helps[current] += " " + line.strip()
    return helps


@pytest.mark.parametrize("command", ["race", "explore", "campaign", "grid", "report",
                                     "samples export", "serve", "bridge", "view", "farm up",
                                     "farm campaign", "farm check"])
def test_every_option_help_shows_its_default_and_every_count_its_bounds(command) -> None:
    out = racebound(*command.split(), "--help")
    assert out.returncode == 0, out.stderr
    from analysis.cli.args import _Typed

    parser = dict(_parsers())[command]
    flags = {o for a in parser._actions if a.nargs == 0 or a.required for o in a.option_strings}
    counted = {o: a.type.bounds for a in parser._actions if isinstance(a.type, _Typed)
               for o in a.option_strings}
    for option, text in _option_helps(out.stdout).items():
        text = " ".join(text.split())
        if option in flags:
            continue
        assert "default" in text, (command, option, text)
        if option in counted:
            assert counted[option] in text, (command, option, text)


def test_counts_are_bounded_and_a_large_grid_is_refused_before_it_starts(tmp_path: Path
                                                                          ) -> None:
    line = one_line_error(racebound("explore", "--workers", "1000000"), "explore",
                          "argument --workers")
    assert "cores" in line
    one_line_error(racebound("explore", "--lookahead", "100000000"), "explore", "--lookahead")
    one_line_error(racebound("explore", "--boundary-points", "1e20"), "explore",
                   "--boundary-points")
    one_line_error(racebound("explore", "--seed", "-1"), "explore", "--seed")
    one_line_error(racebound("explore", "--jump-distance", "1"), "explore", "--jump-distance")
    one_line_error(racebound("grid", str(tmp_path / "g"), "--size", "1000"), "grid", "--size")
    assert not (tmp_path / "g").exists()
    one_line_error(racebound("serve", "--workers", "1000000"), "serve", "--workers")
    one_line_error(racebound("serve", "--race-timeout", "0"), "serve", "--race-timeout")
    one_line_error(racebound("farm", "up", "--servers", "100000"), "farm up", "--servers")


# ------------------------------------------------------------------ saying what happened


def test_messages_name_the_options_the_user_typed(explored: Path) -> None:
    # a finished --out with another look-ahead: by its option, not global_batch
    other = racebound("explore", *SMALL, "--lookahead", "4", "--out", str(explored))
    line = one_line_error(other, "explore", "--lookahead 8 there, 4 asked")
    assert "global_batch" not in line and "parallel_paths" not in line
    # serve's limits that do not fit together: by their options, not Limits fields
    line = one_line_error(racebound("serve", "--max-in-flight", "4",
                                    "--max-in-flight-per-connection", "8"), "serve",
                          "--max-in-flight")
    assert "Limits." not in line and "max_in_flight_total" not in line
    # a planner without solvers says so, not "known: " and nothing
    for command in ("race", "explore"):
        line = one_line_error(racebound(command, "--planner", "scalar", "--solver", "cvxpy"),
                              command, "argument --solver")
        assert "has no solver" in line and not line.rstrip().endswith("known:")
    line = one_line_error(racebound("race", "--planner", "vector", "--solver", "gurobi"),
                          "race", "argument --solver")
    assert "known: fast, cvxpy" in line


def test_a_frame_without_a_type_says_it_needs_one() -> None:
    from server.limits import DEFAULT_LIMITS
    from server.protocol import ProtocolError, parse_message

    with pytest.raises(ProtocolError) as info:
        parse_message('{"id": "x"}', DEFAULT_LIMITS)
    assert "None" not in info.value.message and '"type" field' in info.value.message
    assert "run" in info.value.message


def test_a_bad_server_is_refused_before_any_file_is_written(tmp_path: Path) -> None:
    out_dir = tmp_path / "out"
    line = one_line_error(racebound("explore", *SMALL, "--server", "ws://127.0.0.1:9/v1",
                                    "--out", str(out_dir)), "explore", "--server")
    assert "cannot reach" in line
    assert not out_dir.exists()
    run = tmp_path / "run"
    one_line_error(racebound("campaign", str(run), *CAMPAIGN, "--server",
                             "ws://127.0.0.1:9/v1"), "campaign", "--server")
    assert not run.exists()
    bridged = tmp_path / "bridged"
    one_line_error(racebound("bridge", "--server", "ws://127.0.0.1:9/v1", "--out",
                             str(bridged)), "bridge", "--server")
    assert not bridged.exists()


def test_get_v1_answers_json(tmp_path: Path) -> None:
    with ServerThread(tmp_path / "s.sqlite", workers=1) as server:
        http = server.url.replace("ws://", "http://")
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(http, timeout=10)
    assert info.value.code == 426
    assert info.value.headers.get_all("Content-Type") == ["application/json"]
    body = json.loads(info.value.read())
    assert body["error"] == "upgrade_required" and "websocket" in body["message"]


def test_campaign_eta_comes_from_samples_to_come() -> None:
    from analysis.campaigns.campaign import CampaignProgress

    bar = CampaignProgress(3, boundary_points=100, enabled=False)
    assert bar.remaining_samples() is None  # nothing to project from yet
    # 10 global/surface samples for the root, then 3 samples per boundary point
    bar.explored("a", 10 + 3 * 19, 3 * 19, 20, False)
    assert bar.remaining_samples() == pytest.approx(3 * 80 + 2 * (10 + 3 * 99))
    bar.explored("b", 400, 300, 100, True)
    left = bar.remaining_samples()
    typical = (10 + 3 * 99 + 400) / 2
    assert left == pytest.approx(3 * 80 + typical)
    capped = CampaignProgress(1, boundary_points=100, max_samples=100, enabled=False)
    capped.explored("a", 50, 30, 11, False)
    assert capped.remaining_samples() == pytest.approx(50)  # never past the cap


def test_one_name_per_exploration_and_old_campaign_directories_stay_readable(
        tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert racebound("campaign", str(run), *CAMPAIGN).returncode == 0
    published = sorted(p.name for p in (run / "campaign").glob("*.json"))
    assert published == [f"{NAME}.json"]
    # a directory written before: its record under the old __ name
    (run / "campaign" / f"{NAME}.json").rename(
        run / "campaign" / "inside_edge__scalar__pass__authors.json")
    report = racebound("report", str(run), "--no-explain", "--edge-cases", "0", "--quiet")
    assert report.returncode == 0, report.stderr
    text = (run / "report.md").read_text()
    assert "inside_edge__scalar" not in text and NAME in text
    again = racebound("campaign", str(run), *CAMPAIGN)  # read as finished, republished
    assert again.returncode == 0 and "1 already finished" in again.stdout
    assert sorted(p.name for p in (run / "campaign").glob("*.json")) == [f"{NAME}.json"]


# ------------------------------------------------------------------ the viewer, the report


def test_the_viewer_names_the_axes_and_counts_as_the_explore_summary(explored: Path) -> None:
    from analysis.present.view.app import Viewer

    viewer = Viewer(str(explored / "samples.sqlite"), explored)
    try:
        response = viewer.handle("/api/exploration", {"id": NAME}, {})
    finally:
        viewer.close()
    assert response.status == 200
    ex = json.loads(response.body)
    record = json.loads((explored / f"{NAME}.exploration.json").read_text())
    stages = record["samples_per_stage"]
    # the record's count and phases, as racebound explore's summary counts them
    assert ex["record"]["samples"] == len(record["samples"]) == sum(stages.values())
    assert ex["record"]["phases"] == {
        "GS": stages["global_search"],
        "SS": stages["surface_search"] + stages["surface_refinement"],
        "BE": stages["boundary_exploration"]}
    assert ex["samples"] >= ex["record"]["samples"]  # the log also holds unused answers
    scene = ex["figures"]["space3d"]["layout"]["scene"]
    assert [scene[f"{a}axis"]["title"]["text"] for a in "xyz"] == [
        "θ1 progress", "θ2 bounds", "θ3 proximity"]
    assert ex["figures"]["projections"]["layout"]["xaxis"]["title"]["text"] == "θ1 progress"
    volume = ex["figures"]["volume"]
    # a short title, clear of the toolbar; the dashed SEMBAS line is named in the legend
    assert volume["layout"]["title"]["text"] == "running volume estimate"
    assert any(t["name"].startswith("SEMBAS estimate") for t in volume["data"])
    page = (ROOT / "analysis" / "present" / "view" / "static" / "view.js").read_text()
    assert "the exploration record counts" in page


def test_the_viewer_shows_no_volume_for_a_capped_exploration(tmp_path: Path) -> None:
    from analysis.present.view.app import Viewer

    out = tmp_path / "out"
    assert racebound("explore", *SMALL, "--max-samples", "20", "--quiet", "--out",
                     str(out)).returncode == 0
    viewer = Viewer(str(out / "samples.sqlite"), out)
    try:
        ex = json.loads(viewer.handle("/api/exploration", {"id": NAME}, {}).body)
        overview = json.loads(viewer.handle("/api/overview", {}, {}).body)
    finally:
        viewer.close()
    assert ex["volume"]["stated"] is None
    assert "--max-samples" in ex["volume"]["not_estimated"]
    assert [e["volume"] for e in overview["explorations"]] == [None]


def test_every_legend_names_the_rule_set_where_more_than_one_is_drawn() -> None:
    from analysis.explain.explanations import Explanation
    from analysis.present.figures import by_round, series_labels

    def explanation(planner: str, rules: str) -> Explanation:
        return Explanation(planner, "pass", 2, "classification", "accuracy", 0.9, 0.5, 10,
                           5, 5, ("a",), np.ones(1), {1: 0.1, 2: 0.2}, 0.1,
                           None, rules)

    both = [explanation("scalar", "authors"), explanation("vector", "authors"),
            explanation("scalar", "corrected"), explanation("vector", "corrected")]
    labels = series_labels(both)
    assert len(set(labels)) == 4 and all(r in label for label, r in
                                         zip(labels, ["authors", "authors", "corrected",
                                                      "corrected"]))
    assert series_labels(both[:2]) == ["scalar exp2", "vector exp2"]  # one rule set
    assert by_round(both)[:8] == b"\x89PNG\r\n\x1a\n"
