"""``racebound grid --server``: the grid through real validation servers (subprocesses
sharing one SQLite sample store) gives exactly the local pool's races and features
tables, survives one server being killed mid-run, resumes without duplicates, and
refuses bad server URLs with one line."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

import sim
from analysis.cli import main
from analysis.campaigns.grid import GridSpec, answer_row, race_key, run_grid
from analysis.campaigns.grid_server import (GridServerError, ServerInfo, ServerRunner, check_server,
                                            reply_row, run_message)
from analysis.rundir import RunDir
from server.runners.worker import race
from sim.case import RaceCase
from sim.wire import parse_reply
from server_support import start_subprocess
from cli_support import racebound

pytestmark = pytest.mark.timeout(60)

FP = {r: sim.DEFAULT_CONFIG.fingerprint(r) for r in sim.RULE_SETS}
#: 2 x 2 x 2 weights x 1 scenario x both planners x both rule sets = 32 races.
SPEC = GridSpec.paper(2, scenarios=("inside_edge",))
GRID_ARGS = ("--size", "2", "--scenarios", "inside_edge")
TIMING = ["elapsed_ms"]


def races_of(path: Path) -> pd.DataFrame:
    frame = RunDir(path).read("races").drop(columns=TIMING)
    return frame.sort_values("key").reset_index(drop=True)


def features_of(path: Path) -> pd.DataFrame:
    return RunDir(path).read("features").sort_values(["key", "round"]).reset_index(drop=True)


def assert_same_tables(path: Path, local: Path, features: bool = True) -> None:
    pd.testing.assert_frame_equal(races_of(path), races_of(local))
    assert races_of(path)["key"].is_unique
    if features:
        pd.testing.assert_frame_equal(features_of(path), features_of(local))
        assert RunDir(path).schema("features").equals(RunDir(local).schema("features"))
    else:
        assert not RunDir(path).has("features")


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (its race pool), read from /proc."""
    out, todo = [], [pid]
    while todo:
        parent = todo.pop()
        for task in Path(f"/proc/{parent}/task").glob("*"):
            try:
                kids = [int(k) for k in (task / "children").read_text().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


class Servers:
    """Two ``racebound serve`` subprocesses logging to one SQLite store, started at
    once (each has its own log file; the trailing ``--store`` is the one they use)."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.store = folder / "samples.sqlite"
        self.procs: list[subprocess.Popen[bytes]] = []
        self.pool: dict[int, list[int]] = {}
        self.urls: list[str] = []
        with ThreadPoolExecutor(2) as pool:
            starts = [pool.submit(start_subprocess, folder / f"server{i}.sqlite", "--workers",
                                  "1", "--store", str(self.store)) for i in range(2)]
            failed = [start.exception() for start in starts if start.exception()]
            for start in starts:
                if start.exception() is None:
                    proc, info, _ = start.result()
                    self.procs.append(proc)
                    self.urls.append(info["url"])
                    self.pool[proc.pid] = descendants(proc.pid)
        if failed:
            self.stop()
            raise failed[0]  # type: ignore[misc]

    def kill(self, i: int) -> None:
        proc = self.procs[i]
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        for pid in self.pool[proc.pid]:  # the orphaned race workers, by id
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()  # graceful: the server stops its own pool
        for proc in self.procs:
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    path = tmp_path_factory.mktemp("local") / "run"
    run_grid(path, SPEC, workers=1, chunk_size=5, progress=False)
    return path


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    pair = Servers(tmp_path_factory.mktemp("servers"))
    yield pair
    pair.stop()


def answered(stdout: str) -> dict[str, int]:
    return {m[0]: int(m[1]) for m in re.findall(r"server (\S+): (\d+) answered", stdout)}


def test_two_servers_give_the_local_tables_and_resume_adds_nothing(servers, local, tmp_path,
                                                                    capsys):
    run = tmp_path / "run"
    base = ["grid", str(run), *GRID_ARGS, "--chunk", "5", "--server", servers.urls[0],
            "--server", servers.urls[1], "--store", str(servers.store), "--window", "4"]
    first = racebound(*base, "--limit", "10")  # from the shell: the real entry point
    assert first.returncode == 0, first.stderr
    assert "10 races run" in first.stdout and "2 servers" in first.stdout
    assert "grid 10/10 100.0%" in first.stderr  # the progress of what --limit runs
    assert "32 races in this grid" in first.stderr and "22 left for later" in first.stderr
    assert main(base) == 0  # resumed (in-process, to keep the suite short)
    second = capsys.readouterr().out
    assert "22 races run" in second and "10 already there" in second
    counts = answered(second)
    assert set(counts) == set(servers.urls) and sum(counts.values()) == 22
    assert all(n > 0 for n in counts.values()), counts  # both servers did work
    assert main([*base, "--no-progress"]) == 0
    third = capsys.readouterr().out
    assert "0 races run" in third and "32 already there" in third
    assert_same_tables(run, local)
    assert len(RunDir(run).read("features")) == 32 * 30


def test_killing_one_server_mid_run_gives_the_same_tables(local, tmp_path):
    pair = Servers(tmp_path / "servers")
    try:
        runner = ServerRunner(pair.urls, pair.store, window=4)
        killed: list[int] = []

        def kill_after_four(tasks, fingerprint, features):
            for n, row in enumerate(runner(tasks, fingerprint, features), 1):
                if n == 4:
                    pair.kill(1)
                    killed.append(n)
                yield row

        report = run_grid(tmp_path / "run", SPEC, runner=kill_after_four, chunk_size=5,
                          progress=False)
    finally:
        pair.stop()
    assert killed and (report.ran, report.skipped) == (32, 0)
    victim, survivor = runner.reports[pair.urls[1]], runner.reports[pair.urls[0]]
    assert not victim.alive and victim.retried > 0  # its races in flight went elsewhere
    assert survivor.alive and survivor.answered > 0
    assert victim.answered + survivor.answered >= 32
    assert_same_tables(tmp_path / "run", local)


def test_without_store_the_races_table_only_and_one_line_says_why(servers, local, tmp_path,
                                                                   capsys):
    code = main(["grid", str(tmp_path / "run"), *GRID_ARGS, "--server", servers.urls[0],
                 "--server", servers.urls[1], "--no-progress"])
    out = capsys.readouterr()
    assert code == 0, out.err
    notes = out.err.strip().splitlines()
    assert len(notes) == 1 and "--store" in notes[0] and "features table" in notes[0]
    assert "32 races run" in out.out
    assert_same_tables(tmp_path / "run", local, features=False)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("url,message", [
    ("http://127.0.0.1:8765/v1", "expected ws://HOST:PORT/v1"),
    ("ws://127.0.0.1:99999/v1", "argument --server: 'ws://127.0.0.1:99999/v1': Port out"),
    ("127.0.0.1:8765", "expected ws://HOST:PORT/v1"),
    (None, "cannot reach server ws://127.0.0.1:"),
    ("wrong-path", "HTTP 404"),
    ("missing-store", "argument --store: no sample store at"),
])
def test_bad_server_exits_2_with_one_line(servers, tmp_path, capsys, url, message):
    extra: tuple[str, ...] = ()
    if url is None:
        url = f"ws://127.0.0.1:{_free_port()}/v1"
    elif url == "wrong-path":
        url = servers.urls[0].rsplit("/", 1)[0] + "/nope"
    elif url == "missing-store":
        url, extra = servers.urls[0], ("--store", str(tmp_path / "typo.sqlite"))
    with pytest.raises(SystemExit) as exit_:  # in-process: the CLI's own exit path
        main(["grid", str(tmp_path / "run"), *GRID_ARGS, "--server", url, *extra])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert lines[0].startswith("racebound grid: error: ")
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_bad_server_url_from_the_shell(tmp_path):
    out = racebound("grid", str(tmp_path / "run"), "--server", "localhost:8765")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines() == [
        "racebound grid: error: argument --server: 'localhost:8765': expected "
        "ws://HOST:PORT/v1 (or wss://) (see racebound grid --help)"]


# ---------------------------------------------------------------- the I/O-free core


def _describe(**changes):
    msg = {"type": "describe", "protocol": 1, "server_version": "test",
           "fingerprint": FP["authors"], "fingerprints": FP, "rules": {r: "" for r in FP},
           "scenarios": {s: "" for s in sim.SCENARIOS},
           "planners": {"scalar": {"solvers": [], "default_solver": None},
                        "vector": {"solvers": ["fast", "cvxpy"], "default_solver": "fast"}},
           "cost_structures": {"radial": {"objectives": ["a", "b", "c"], "g": 3,
                                          "description": ""}},
           "metrics": list(sim.METRICS), "weight_bounds": [0.0, 100.0], "defaults": {},
           "limits": {"max_in_flight_per_connection": 32}, "error_codes": {}}
    msg.update(changes)
    return ServerInfo.from_describe("ws://x/v1", parse_reply(json.dumps(msg)))


def test_servers_of_another_model_or_catalogue_are_refused():
    tasks = SPEC.tasks()
    check_server(_describe(), tasks, FP)
    with pytest.raises(GridServerError, match="runs model 0000 under rule set 'corrected'"):
        check_server(_describe(fingerprints={**FP, "corrected": "0000"}), tasks, FP)
    with pytest.raises(GridServerError, match="does not offer rule set 'authors'"):
        check_server(_describe(fingerprints={"corrected": FP["corrected"]}), tasks, FP)
    with pytest.raises(GridServerError, match="scenario 'inside_edge'"):
        check_server(_describe(scenarios={"close_tail": ""}), tasks, FP)
    with pytest.raises(GridServerError, match=r"weights in \[0, 0.5\]"):
        check_server(_describe(weight_bounds=[0.0, 0.5]), tasks, FP)


def test_a_result_message_fills_every_column_the_local_path_writes():
    task = RaceCase("inside_edge", "vector", (0.5, 0.25, 1.0))
    answer = race(task)
    result = sim.run_case(task)
    o = result.outcome
    reply = parse_reply(json.dumps({
        "type": "result", "id": "x", "classifications": result.classifications,
        "decided": list(sim.METRICS), "stopped_early": False, "fingerprint": FP["authors"],
        "elapsed_ms": 3.0, "cached": False, "sample_id": "s", "rules": "authors",
        "outcome": {"passed": o.passed, "out_of_bounds": o.out_of_bounds,
                    "collision": o.collision, "min_distance": o.min_distance,
                    "lead_fraction": o.lead_fraction, "realised_costs": list(o.realised_costs),
                    "adjustments": o.adjustments}}))
    key = race_key(task, FP)
    row = reply_row(task, key, reply, _describe().solver_for(task), FP)
    assert row == answer_row(key, task, replace(answer, duration_ms=3.0)).row
    message = run_message(task, True)
    assert message["metrics"] == [] and message["features"] is True
    assert "solver" not in message and "exploration" not in message
    assert message["rules"] == "authors"


def test_a_postgresql_store_gives_the_same_tables(pg_dsn, local, tmp_path):
    """The servers' log may be PostgreSQL: --store takes the same DSN they log to."""
    proc, info, _ = start_subprocess(tmp_path / "server.sqlite", "--workers", "1",
                                     "--store", pg_dsn)
    try:
        # 2 weights x 2 planners x 2 rule sets: 8 of the local grid's races
        spec = GridSpec(((0.001, 1.0), (0.0,), (0.0,)), ("inside_edge",))
        report = run_grid(tmp_path / "run", spec, runner=ServerRunner([info["url"]], pg_dsn),
                          progress=False)
    finally:
        proc.terminate()
        proc.wait(30)
    assert report.ran == 8
    ours = races_of(tmp_path / "run")
    pd.testing.assert_frame_equal(ours, races_of(local).query("key in @ours.key")
                                  .reset_index(drop=True))
    theirs = features_of(local).query("key in @ours.key").reset_index(drop=True)
    pd.testing.assert_frame_equal(features_of(tmp_path / "run"), theirs,
                                  check_categorical=False)
