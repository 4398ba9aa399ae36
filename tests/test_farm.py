"""``racebound farm up`` as real processes: a small campaign over three servers on one
PostgreSQL store spreads its work over all three, and killing one mid-campaign still
completes it with the same boundaries and volumes as an undisturbed run."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psycopg
import pytest
import yaml

from racebound.analysis.campaigns.explore import ExplorationSpec
from racebound.sembas_client.config import ExplorerConfig
from racebound.sembas_client.explorer import Explorer
from racebound.sembas_client.remote import (ExplorationProgress, RemoteExploration, RemoteResult,
                                  explore_remote)
from racebound.server.pg_local import free_port
from cli_support import racebound

# A guard against a hang, not a time limit: farms of real server processes and a report
# ran past 180 s on 2 cores at load ~10 with nothing hung.
pytestmark = pytest.mark.timeout(600)

#: A small campaign: 8 short explorations (every scenario, two outcomes, scalar planner).
CAMPAIGN = [ExplorationSpec.of(scenario=sc, planner="scalar", metric=m, features=False,
                            config=ExplorerConfig(boundary_points=16, max_global_samples=60,
                                                  max_samples=160, seed=7))
            for sc in ("inside_edge", "outside_edge", "close_tail", "far_tail")
            for m in ("pass", "bounds")]


@dataclass
class RunningFarm:
    process: subprocess.Popen[str]
    urls: list[str]
    pids: list[int]
    lines: list[str]

    def stop(self) -> tuple[int, list[str]]:
        """SIGTERM the farm (as Ctrl-C would); its exit code and remaining output."""
        self.process.send_signal(signal.SIGTERM)
        out, _ = self.process.communicate(timeout=90)
        return self.process.returncode, self.lines + out.splitlines()


def farm_up(*args: str, cwd: Path) -> RunningFarm:
    """Start ``racebound farm up`` and read its output up to the ``ready`` line (a
    blocking read: the farm prints it once every server answers /healthz)."""
    proc = subprocess.Popen([sys.executable, "-m", "racebound", "farm", "up", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=cwd)
    assert proc.stdout is not None
    lines, pids = [], []
    for line in proc.stdout:
        lines.append(line.rstrip("\n"))
        if line.startswith("farm: server ") and " pid " in line:
            pids.append(int(line.split(" pid ")[1].split()[0]))
        if line.startswith("farm: ready "):
            return RunningFarm(proc, line.split()[2:], pids, lines)
    proc.wait(30)
    raise RuntimeError("farm did not come up:\n" + "\n".join(lines))


@pytest.fixture
def farm(pg_dsn: str, tmp_path: Path) -> Iterator[RunningFarm]:
    running = farm_up("--servers", "3", "--workers-per-server", "1", "--store", pg_dsn,
                      "--dir", str(tmp_path / "farm"), cwd=tmp_path)
    try:
        yield running
    finally:
        if running.process.poll() is None:
            try:  # SIGTERM: a SIGKILLed farm would orphan its servers
                running.stop()
            except subprocess.TimeoutExpired:
                running.process.kill()
                running.process.wait(30)


def campaign(urls: list[str], kill: tuple[int, int] | None = None) -> RemoteResult:
    """Run :data:`CAMPAIGN` over ``urls`` with caching off (every sample is a real race,
    so a second run is as long as the first). ``kill=(pid, n)``: SIGKILL that server
    once ``n`` samples are answered, with requests of it in flight."""
    explorations = [RemoteExploration(s.name, _explorer(s),
                                      {**s.request_fields(), "no_cache": True}, s.metric)
                    for s in CAMPAIGN]

    def on_progress(p: ExplorationProgress) -> None:
        if kill is not None and p.total_samples == kill[1]:
            os.kill(kill[0], signal.SIGKILL)

    return asyncio.run(asyncio.wait_for(
        explore_remote(explorations, urls, window=4, on_progress=on_progress), 120))


def _explorer(spec: ExplorationSpec) -> Explorer:
    return Explorer(spec.config, spec.domain)


def summary(result: RemoteResult) -> dict[str, tuple[int, float, np.ndarray]]:
    return {name: (r.sample_count, r.volume, np.asarray([(*b.b, *b.n) for b in r.boundary]))
            for name, r in result.records.items()}


def test_campaign_spreads_over_three_servers_and_survives_one_killed(
        farm: RunningFarm, pg_dsn: str) -> None:
    assert len(farm.urls) == 3 and len(farm.pids) == 3
    calm = campaign(farm.urls)
    assert calm.failures == {}
    answered = {s.url: s.answered for s in calm.servers}
    total = sum(r.sample_count for r in calm.records.values())
    assert sorted(answered) == sorted(farm.urls)
    assert all(n >= total // 10 for n in answered.values()), answered  # all three worked
    assert sum(answered.values()) == total

    victim_url, victim_pid = farm.urls[1], farm.pids[1]
    hit = campaign(farm.urls, kill=(victim_pid, total // 4))
    assert hit.failures == {}
    reports = {s.url: s for s in hit.servers}
    assert not reports[victim_url].alive and reports[victim_url].answered >= 1
    assert all(reports[u].alive for u in farm.urls if u != victim_url)
    assert sum(s.answered for s in hit.servers) >= total

    calm_summary, hit_summary = summary(calm), summary(hit)
    assert calm_summary.keys() == hit_summary.keys()
    for name, (count, volume, boundary) in calm_summary.items():
        h_count, h_volume, h_boundary = hit_summary[name]
        assert (h_count, h_volume) == (count, volume), name
        np.testing.assert_array_equal(h_boundary, boundary, err_msg=name)

    with psycopg.connect(pg_dsn) as db:
        (stored,) = db.execute("SELECT count(*) FROM samples").fetchone() or (0,)
    assert stored >= 2 * total  # every answer of both runs is in the shared store

    code, lines = farm.stop()
    assert code == 0, lines
    assert any(line == "farm: server 2 exited with code -9" for line in lines), lines
    assert lines[-1].startswith("farm: stopped (exit codes [0, -9, 0])"), lines


#: The subcommand the compose ``campaign`` service runs (test_farm_compose checks it).
FARM_CAMPAIGN = ("farm", "campaign")
#: What the compose ``campaign`` service runs, minus discovery, with tiny budgets.
TINY_CAMPAIGN = ("--scenarios inside_edge --planners scalar --metrics pass,bounds "
                 "--boundary-points 6 --max-gs 30 --max-samples 60 --quiet")


def test_farm_campaign_over_a_farm_with_its_own_postgres_writes_the_report(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``farm up --postgres`` then the compose campaign's command, ``farm campaign``,
    with a handshake token as in compose: the campaign runs over both servers (a client
    without the token is refused), its samples land in the farm's PostgreSQL, the report
    is written, ``farm check`` passes and catches a lost sample and a changed result,
    and the farm stops cleanly and removes its database."""
    monkeypatch.setenv("RACEBOUND_TOKEN", "farm-test-token")  # servers and clients
    running = farm_up("--servers", "2", "--workers-per-server", "1", "--postgres",
                      "--dir", str(tmp_path / "farm"), cwd=tmp_path)
    try:
        assert len(running.urls) == 2 and all(u.startswith("ws://127.0.0.1:")
                                              for u in running.urls)
        store_line = next(line for line in running.lines if line.startswith("farm: store "))
        dsn = store_line.split()[2]
        assert dsn.startswith("postgresql://")
        ports = [u.rsplit(":", 1)[1].split("/")[0] for u in running.urls]
        for port in ports:  # the compose and Dockerfile health checks, verbatim
            assert health_check(port, compose=True) == 0
            assert health_check(port, compose=False) == 0
        assert health_check(str(free_port()), compose=True) != 0
        run_dir = tmp_path / "results" / "campaign"
        # one server found through DNS, as compose finds its replicas, one by URL
        servers = ["--server-dns", f"localhost:{ports[0]}", "--server", running.urls[1]]
        refused = racebound(*FARM_CAMPAIGN, str(tmp_path / "no-token"), *servers,
                            "--campaign-args", TINY_CAMPAIGN,
                            env={**os.environ, "RACEBOUND_TOKEN": ""})
        assert refused.returncode == 2 and "HTTP 401" in refused.stderr, refused.stderr
        done = racebound(*FARM_CAMPAIGN, str(run_dir), *servers, "--campaign-args",
                         TINY_CAMPAIGN)
        assert done.returncode == 0, done.stdout + done.stderr
        answered = {line.split()[1].rstrip(":"): int(line.split()[2])
                    for line in done.stdout.splitlines()
                    if line.startswith("  server ws://") and "samples answered" in line}
        assert sorted(answered) == sorted(running.urls) and min(answered.values()) > 0
        assert (run_dir / "report.md").is_file() and (run_dir / "report.html").is_file()
        with psycopg.connect(dsn) as db:
            (stored,) = db.execute("SELECT count(*) FROM samples").fetchone() or (0,)
        assert stored == sum(answered.values())
        check_farm_run(run_dir, dsn, tmp_path)
    finally:
        code, lines = running.stop()
    assert code == 0 and lines[-1] == "farm: stopped (exit codes [0, 0])", lines


def farm_check(*args: str) -> subprocess.CompletedProcess[str]:
    return racebound("farm", "check", *args)


def check_farm_run(run_dir: Path, dsn: str, tmp_path: Path) -> None:
    """``racebound farm check`` (what .ci/farm runs in the containers) on a finished farm
    campaign: it passes, then fails once a recorded sample is deleted from the store, and
    ``--same-as`` fails once a copy of the run has one classification flipped."""
    ok = farm_check(str(run_dir), "--store", dsn, "--expect-servers", "2",
                    "--same-as", str(run_dir))
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "farm check: ok" in ok.stdout and "recorded samples found" in ok.stdout
    assert farm_check(str(run_dir), "--store", dsn, "--expect-servers", "3").returncode == 1

    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    record_path = next((copy / "campaign" / "explorations").glob("*.exploration.json"))
    data = json.loads(record_path.read_text())
    data["samples"][0]["cls"] = not data["samples"][0]["cls"]
    record_path.write_text(json.dumps(data))
    changed = farm_check(str(copy), "--same-as", str(run_dir))
    assert changed.returncode == 1, changed.stdout + changed.stderr
    assert "classifications differ" in changed.stderr
    lost = farm_check(str(copy), "--store", dsn)
    assert lost.returncode == 1 and "recorded samples not in the store" in lost.stderr

    with psycopg.connect(dsn) as db:
        db.execute("DELETE FROM samples WHERE weights = (SELECT weights FROM samples LIMIT 1)")
    gone = farm_check(str(run_dir), "--store", dsn)
    assert gone.returncode == 1 and "not in the store" in gone.stderr, gone.stderr


def health_check(port: str, *, compose: bool) -> int:
    """Run the server health check of docker-compose.yml (port rewritten) or of the
    Dockerfile (port from RACEBOUND_PORT) against a local server; its exit code."""
    root = Path(__file__).resolve().parents[1]
    if compose:
        test = yaml.safe_load((root / "docker-compose.yml").read_text())[
            "services"]["server"]["healthcheck"]["test"]
        argv = [sys.executable, *test[2:-1], test[-1].replace(":8765/", f":{port}/")]
    else:
        line = (root / "Dockerfile").read_text().split("HEALTHCHECK", 1)[1].split(
            "CMD ", 1)[1].splitlines()[0]
        argv = [sys.executable, *json.loads(line)[1:]]
    return subprocess.run(argv, env={**os.environ, "RACEBOUND_PORT": port},
                          capture_output=True, timeout=30, check=False).returncode


def test_server_dns_gives_one_url_per_address() -> None:
    from racebound.analysis.farm.topology import resolve_servers

    assert "ws://127.0.0.1:8765/v1" in resolve_servers("localhost:8765")
    assert resolve_servers("127.0.0.1:9") == ["ws://127.0.0.1:9/v1"]
