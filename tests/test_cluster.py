"""Races on a real Dask cluster (``--cluster``): a ``dask scheduler`` and ``dask worker``
subprocesses with racebound's preload, shared by the module's tests; no mocks.

The same seeds give the same records and tables locally and on the cluster; a worker
killed with ``kill -9`` mid-run changes no result and loses or doubles no row; a race
past its limit is stopped on the cluster; a scheduler lost mid-run ends the run with
one line and a directory that resumes; a worker of another version is refused naming
both; bad, unreachable and unencrypted-beyond-loopback addresses are one line, exit 2."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import pandas as pd
import pytest
from websockets.asyncio.client import connect

from cli_support import racebound
from cluster_support import Cluster
from server_support import run_msg, start_subprocess
from racebound import sim
from racebound.sim.case import RaceCase

pytestmark = pytest.mark.timeout(300)

#: A race far over 0.1 s on any machine: a full race of the vector planner on the cvxpy
#: solver under the corrected rules, with features (0.35-0.8 s here, warm or not;
#: tests/test_server_workers.py); the short races of the suite take 1-2 ms, far under
#: 0.1 s even on a loaded machine.
SLOW_RACE: dict[str, Any] = {"planner": "vector", "solver": "cvxpy", "rules": "corrected",
                             "metrics": [], "features": True, "no_cache": True}
#: The serve test's --race-timeout (s): a tenth of the slow race, fifty scalar races.
RACE_TIMEOUT_S = 0.1
SLOW = RaceCase("close_tail", "vector", (1.0, 0.25, 0.25), solver="cvxpy", rules="corrected")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    with Cluster(tmp_path_factory.mktemp("cluster"), workers=2) as c:
        yield c


def one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1, proc.stderr
    return lines[0]


# --- addresses -----------------------------------------------------------------------

@pytest.mark.parametrize("address, said", [
    ("bogus", "is not a Dask scheduler address"),
    ("http://127.0.0.1:8786", "is not a Dask scheduler address"),
    ("tcp://127.0.0.1:99999", "port 99999"),
    ("local:0", "local:N takes N from 1"),
])
def test_a_bad_address_is_one_line_naming_the_option(tmp_path: Path, address: str,
                                                     said: str) -> None:
    line = one_line_error(racebound("grid", str(tmp_path / "g"), "--size", "2",
                                    "--cluster", address))
    assert "--cluster" in line and said in line


def test_tcp_beyond_loopback_needs_insecure(tmp_path: Path) -> None:
    for command in (["grid", str(tmp_path / "g"), "--size", "2"],
                    ["serve", "--port", "0", "--store", str(tmp_path / "s.sqlite")],
                    ["explore", "--out", str(tmp_path / "e")]):
        t0 = time.monotonic()
        line = one_line_error(racebound(*command, "--cluster", "tcp://192.0.2.10:8786"))
        assert "beyond loopback" in line and "--insecure" in line and "tls://" in line
        assert time.monotonic() - t0 < 60  # refused before any connection is tried
    assert not (tmp_path / "g").exists() or not any((tmp_path / "g").iterdir())


def test_an_unreachable_scheduler_fails_within_the_stated_bound(tmp_path: Path) -> None:
    from racebound.server.runners.cluster import CONNECT_TIMEOUT_S

    t0 = time.monotonic()
    line = one_line_error(racebound("grid", str(tmp_path / "g"), "--size", "2",
                                    "--cluster", "tcp://127.0.0.1:9", "--no-progress"))
    assert "cannot reach the Dask scheduler" in line or "no Dask scheduler answered" in line
    # the bound the help states, plus the start of two Python processes on a busy machine
    assert time.monotonic() - t0 < CONNECT_TIMEOUT_S + 30
    help_text = racebound("grid", "--help").stdout
    assert f"fails within {CONNECT_TIMEOUT_S:g} s" in " ".join(help_text.split())


def test_tls_without_certificates_says_which_settings(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}
    line = one_line_error(racebound("grid", str(tmp_path / "g"), "--size", "2",
                                    "--cluster", "tls://127.0.0.1:8786", env=env))
    assert "DASK_DISTRIBUTED__COMM__TLS__CA_FILE" in line


def certificates(folder: Path, name: str) -> tuple[str, str, str]:
    """A throwaway CA and one certificate it signs (for 127.0.0.1 and localhost, as
    server and client: the scheduler, the workers and the client may share it, as
    docs/cluster.md's example does): the (CA, certificate, key) PEM files, named
    ``NAME-ca.pem``, ``NAME.pem``, ``NAME-key.pem``."""
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.timezone.utc)

    def cert(subject: str, key: Any, issuer: str, signer: Any, ca: bool) -> Any:
        b = (x509.CertificateBuilder()
             .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
             .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer)]))
             .public_key(key.public_key()).serial_number(x509.random_serial_number())
             .not_valid_before(now - datetime.timedelta(minutes=5))
             .not_valid_after(now + datetime.timedelta(days=1))
             .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
        if not ca:
            b = (b.add_extension(x509.SubjectAlternativeName(
                    [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                    critical=False)
                 .add_extension(x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                    critical=False))
        return b.sign(signer, hashes.SHA256())

    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca = cert(f"{name} CA", ca_key, f"{name} CA", ca_key, True)
    leaf = cert("racebound", key, f"{name} CA", ca_key, False)
    paths = (folder / f"{name}-ca.pem", folder / f"{name}.pem", folder / f"{name}-key.pem")
    paths[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths[1].write_bytes(leaf.public_bytes(serialization.Encoding.PEM))
    paths[2].write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    paths[2].chmod(0o600)
    return str(paths[0]), str(paths[1]), str(paths[2])


def tls_env(ca: str, cert: str, key: str) -> dict[str, str]:
    """The environment docs/cluster.md names for the client side of ``tls://``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}
    return {**env, "DASK_DISTRIBUTED__COMM__TLS__CA_FILE": ca,
            "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT": cert,
            "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY": key}


def test_tls_with_real_certificates_races_and_a_wrong_one_is_one_line(tmp_path: Path
                                                                      ) -> None:
    from racebound.server.runners.cluster import CONNECT_TIMEOUT_S

    good = certificates(tmp_path, "good")
    other = certificates(tmp_path, "other")  # a CA the cluster does not know
    local, remote = tmp_path / "local", tmp_path / "remote"
    assert racebound("grid", str(local), *GRID, "--workers", "1").returncode == 0
    with Cluster(tmp_path / "c", workers=1, tls=good) as secure:
        assert secure.address.startswith("tls://127.0.0.1:")
        with secure.client() as c:  # the worker speaks TLS too (and so does its race stream)
            assert all(a.startswith("tls://") for a in c.scheduler_info()["workers"])
        done = racebound("grid", str(remote), *GRID, "--cluster", secure.address,
                         env=tls_env(*good))
        assert done.returncode == 0, done.stderr
        assert f"cluster {secure.address}: 1 worker" in done.stderr
        pd.testing.assert_frame_equal(races(local), races(remote))
        # the races were streamed to the worker (none went through the scheduler), and
        # its race stream speaks TLS only: a plain connection gets no answer
        assert run_races_tasks(secure) == 0
        (port,) = [i["stream_port"] for i in secure.identities().values()]
        assert not plain_stream_answers(port)
        # a client certificate of another CA: the scheduler refuses the handshake
        for env, said in [(tls_env(other[0], other[1], other[2]), "Dask scheduler"),
                          (tls_env(good[0], other[1], other[2]), "Dask scheduler"),
                          (tls_env(good[0], str(tmp_path / "none.pem"), good[2]),
                           "none.pem")]:
            t0 = time.monotonic()
            line = one_line_error(racebound("grid", str(tmp_path / "g"), *GRID,
                                            "--cluster", secure.address, env=env))
            assert "--cluster" in line and said in line, line
            assert time.monotonic() - t0 < CONNECT_TIMEOUT_S + 30


def plain_stream_answers(port: int) -> bool:
    """Whether a worker's race stream on ``port`` answers a race sent in the clear."""
    import pickle
    import socket

    from racebound.server.runners.worker import FRAME
    from racebound.sim.case import DEFAULT_CASE

    data = pickle.dumps([(0, DEFAULT_CASE, 30.0, "blob")])
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        try:
            sock.sendall(FRAME.pack(len(data)) + data)
            return len(sock.recv(FRAME.size)) > 0  # b"": the worker closed it
        except OSError:  # reset by the TLS listener
            return False


# --- the same results ----------------------------------------------------------------

GRID = ("--size", "2", "--scenarios", "close_tail,inside_edge", "--rules", "authors",
        "--no-progress")


def races(run_dir: Path) -> pd.DataFrame:
    frame = pd.read_parquet(run_dir / "races").drop(columns=["elapsed_ms"])
    return frame.sort_values("key").reset_index(drop=True)


def test_grid_on_the_cluster_equals_the_local_grid_and_resumes(cluster: Cluster,
                                                               tmp_path: Path) -> None:
    local, remote = tmp_path / "local", tmp_path / "remote"
    assert racebound("grid", str(local), *GRID, "--workers", "1").returncode == 0
    first = racebound("grid", str(remote), *GRID, "--cluster", cluster.address, "--limit", "5")
    assert first.returncode == 0, first.stderr
    assert f"cluster {cluster.address}: 2 workers" in first.stderr
    assert len(races(remote)) == 5
    rest = racebound("grid", str(remote), *GRID, "--cluster", cluster.address)
    assert rest.returncode == 0, rest.stderr
    assert "5 already there" in rest.stdout
    a, b = races(local), races(remote)
    assert b["key"].is_unique and len(b) == 32
    pd.testing.assert_frame_equal(a, b)
    table = [ln for ln in rest.stdout.splitlines() if ln.startswith(("metric", "Success"))]
    assert table  # Table I printed from the same rows


def record_of(run_dir: Path, name: str) -> dict[str, Any]:
    data = json.loads((run_dir / "campaign" / f"{name}.json").read_text())
    data.pop("unused_samples")  # answers that came after they were needed: timing
    return data  # type: ignore[no-any-return]


CAMPAIGN = ("--scenarios", "close_tail", "--planners", "scalar,vector", "--metrics", "pass",
            "--rules", "authors", "--boundary-points", "12", "--max-gs", "30", "--quiet")


def test_campaign_on_the_cluster_gives_the_local_records(cluster: Cluster,
                                                         tmp_path: Path) -> None:
    local, remote = tmp_path / "local", tmp_path / "remote"
    a = racebound("campaign", str(local), *CAMPAIGN, "--workers", "1")
    b = racebound("campaign", str(remote), *CAMPAIGN, "--cluster", cluster.address,
                  "--check-volume", "20")
    assert a.returncode == 0 and b.returncode == 0, b.stderr
    for name in ("close_tail-scalar-pass-authors", "close_tail-vector-pass-authors"):
        assert record_of(local, name) == record_of(remote, name)
    assert "uniform volume checks: 2 run" in b.stdout
    assert (remote / "campaign" / "checks" / "volume.json").exists()
    # each exploration ran as one task; its every answered request is one row of the
    # run's log, a key raced before answered from it (pointing at that row), as the
    # embedded server stores them
    for name in ("close_tail-scalar-pass-authors", "close_tail-vector-pass-authors"):
        data = json.loads((remote / "campaign" / f"{name}.json").read_text())
        rows = log_rows(remote, name)
        assert rows["request_id"].is_unique
        assert len(rows) == len(data["samples"]) + data["unused_samples"]
        ran = rows[rows["cached_from"].isna()]
        assert ran["cache_key"].is_unique
        cached = rows[rows["cached_from"].notna()]
        assert set(cached["cached_from"]) <= set(ran["id"])
        assert set(cached["cache_key"]) <= set(ran["cache_key"])


def log_rows(run_dir: Path, exploration: str) -> pd.DataFrame:
    import sqlite3

    db = run_dir / "campaign" / "explorations" / "samples.sqlite"
    with sqlite3.connect(db) as conn:
        return pd.read_sql_query("select id, request_id, cache_key, cached_from from samples "
                                 "where exploration = ?", conn, params=(exploration,))


# --- local:N ---------------------------------------------------------------------------

def test_local_cluster_races_the_local_records_and_leaves_no_process(tmp_path: Path
                                                                     ) -> None:
    local, remote = tmp_path / "local", tmp_path / "remote"
    assert racebound("grid", str(local), *GRID, "--workers", "1").returncode == 0
    done = racebound("grid", str(remote), *GRID, "--cluster", "local:1")
    assert done.returncode == 0, done.stderr
    assert "cluster tcp://127.0.0.1:" in done.stderr and "1 worker" in done.stderr
    pd.testing.assert_frame_equal(races(local), races(remote))


def test_local_cluster_dies_with_its_command_even_killed(tmp_path: Path) -> None:
    import psutil

    proc, _, _ = start_subprocess(tmp_path / "s.sqlite", "--cluster", "local:1")
    try:
        # the scheduler and the worker's nanny: processes of their own (the gateway's
        # CPU is its own), the worker and its race process under the nanny
        family = psutil.Process(proc.pid).children(recursive=True)
        assert len(family) >= 4, family
    finally:
        proc.kill()  # kill -9: no chance to stop its cluster
        proc.wait(30)
    gone, alive = psutil.wait_procs(family, timeout=30)
    assert not alive, alive


# --- the server as a gateway ---------------------------------------------------------

def test_serve_on_the_cluster_two_clients_fairly_and_a_race_past_its_limit(
        cluster: Cluster, tmp_path: Path) -> None:
    proc, listening, log = start_subprocess(
        tmp_path / "s.sqlite", "--cluster", cluster.address, "--race-timeout", str(RACE_TIMEOUT_S),
        "--max-in-flight-per-connection", "200")
    try:
        url = listening["url"]

        async def client(name: str, n: int, order: list[str],
                         answered: asyncio.Event | None = None) -> list[dict[str, Any]]:
            async with connect(url) as ws:
                for i in range(n):
                    await ws.send(json.dumps(run_msg(f"{name}{i}", [1.0, 0.01 * i, 0.3],
                                                     no_cache=True)))
                out = []
                for _ in range(n):
                    reply = json.loads(await asyncio.wait_for(ws.recv(), 120))
                    order.append(reply["id"])
                    out.append(reply)
                    if answered is not None:
                        answered.set()
                return out

        async def main() -> tuple[list[Any], list[Any], list[str], dict[str, Any]]:
            order: list[str] = []
            # far more than the runner takes at once (2 slots x 8 streamed races): once a
            # is answered its first, the rest of a's wait in the server's fair queue, and
            # b's arrive then
            first = asyncio.Event()
            big = asyncio.ensure_future(client("a", 100, order, first))
            await asyncio.wait_for(first.wait(), 120)
            small = await client("b", 4, order)
            async with connect(url) as ws:
                await ws.send(json.dumps(run_msg("slow", **SLOW_RACE)))
                slow = json.loads(await asyncio.wait_for(ws.recv(), 120))
            return await big, small, order, slow

        big, small, order, slow = asyncio.run(asyncio.wait_for(main(), 240))
        assert all(r["type"] == "result" for r in big + small)
        # b was not starved behind a's queue: its answers come before a's last ones
        assert max(order.index(f"b{i}") for i in range(4)) < order.index(big[-1]["id"])
        assert slow["type"] == "error" and slow["code"] == "timeout"
        from racebound.server import open_store

        with open_store(str(tmp_path / "s.sqlite")) as store:
            assert store.count() == 104  # each answered run stored once; the timeout not
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    text = log.read_text()
    assert '"cluster_ready"' in text and cluster.address in text


def test_a_race_past_its_limit_frees_its_slot(cluster: Cluster) -> None:
    from racebound.server.errors import RaceTimeout
    from racebound.server.runners.cluster import DaskRunner
    from racebound.sim.case import DEFAULT_CASE

    async def main() -> Any:
        runner = DaskRunner(cluster.address)
        await runner.start()
        try:
            slow = runner.submit([SLOW, SLOW], timeout_s=0.001)
            with pytest.raises(RaceTimeout):
                await slow[0]
            with pytest.raises(RaceTimeout):
                await slow[1]
            return await asyncio.gather(*runner.submit([DEFAULT_CASE] * 4, timeout_s=30))
        finally:
            await runner.close()

    answers = asyncio.run(asyncio.wait_for(main(), 120))
    assert len(answers) == 4 and len({a.outcome for a in answers}) == 1


# --- faults --------------------------------------------------------------------------

class Events(logging.Handler):
    """The runner's structured log lines (``log_event``), kept."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[tuple[str, dict[str, Any]]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.seen.append((record.getMessage(), getattr(record, "fields", {})))


def run_races_tasks(cluster: Cluster) -> int:
    """How many ``run_races`` tasks (batches sent through the scheduler) it has seen
    done (counted on reaching memory: its cumulative transition counts)."""
    def count(dask_scheduler: Any) -> int:
        prefix = dask_scheduler.task_prefixes.get("run_races")
        return 0 if prefix is None else prefix.state_counts["memory"]

    with cluster.client() as c:
        return int(c.run_on_scheduler(count))


def test_races_go_straight_to_the_workers_and_a_killed_worker_s_run_again(
        cluster: Cluster) -> None:
    from racebound.server.logs import LOGGER_NAME
    from racebound.server.runners.cluster import DaskRunner

    cases = [RaceCase("close_tail", "vector", (1.0, 0.1 * i, 0.25), solver="cvxpy",
                      rules="corrected", features=True) for i in range(6)]
    events = Events()
    logger = logging.getLogger(LOGGER_NAME)
    logger.addHandler(events)
    before = run_races_tasks(cluster)

    async def main(victim: tuple[str, int] | None = None) -> list[Any]:
        runner = DaskRunner(cluster.address)
        await runner.start()
        try:
            if victim is not None:  # frozen before its call arrives: it cannot finish it
                os.kill(victim[1], signal.SIGSTOP)
            futures = runner.submit(cases, timeout_s=60)  # two calls, one per worker
            if victim is not None:
                deadline = time.monotonic() + 30
                while not runner.describe()["streams"].get(victim[0]) \
                        and time.monotonic() < deadline:
                    await asyncio.sleep(0.01)  # until its call is out, bounded
                os.kill(victim[1], signal.SIGKILL)
            return await asyncio.gather(*futures)
        finally:
            await runner.close()

    try:
        calm = asyncio.run(asyncio.wait_for(main(), 120))
        # no batch went through the scheduler: each was a call to its worker
        assert run_races_tasks(cluster) == before
        with cluster.client() as c:
            victim = sorted(c.run(os.getpid).items())[0]  # (address, pid)
        killed = asyncio.run(asyncio.wait_for(main(victim), 120))
        assert [a.outcome for a in killed] == [a.outcome for a in calm]
        lost = [fields for name, fields in events.seen if name == "cluster_call_lost"]
        assert len(lost) == 1 and lost[0]["races"] == 3, events.seen
        assert lost[0]["worker"] == victim[0]
        # the lost call's races went again as a task, which the scheduler placed
        assert run_races_tasks(cluster) == before + 1
    finally:
        logger.removeHandler(events)
        cluster.wait_for_workers(2)  # the nanny restarts it: the next tests have two


def test_a_race_process_hung_past_the_backstop_or_killed_is_replaced(cluster: Cluster
                                                                     ) -> None:
    """On a worker, a race process silent past its race's limit plus the backstop is
    killed and replaced, the race answered RaceTimeout; one killed in a race fails that
    race WorkerCrashed and is replaced; one killed while idle is replaced, and the races
    after run as if nothing happened (tests/test_server_workers.py: the pool sends no
    race to one it finds dead)."""
    from racebound.server.errors import RaceTimeout, WorkerCrashed
    from racebound.server.runners.cluster import DaskRunner
    from racebound.server.runners.pool import BACKSTOP_S
    from racebound.sim.case import DEFAULT_CASE

    def signal_all(pids: list[int], sig: signal.Signals) -> None:
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)

    async def one(runner: DaskRunner, timeout_s: float,
                  then: Callable[[], None] | None = None) -> Any:
        (fut,) = runner.submit([DEFAULT_CASE], timeout_s=timeout_s)
        if then is not None:
            deadline = time.monotonic() + 30
            while not any(runner.describe()["streams"].values()) \
                    and time.monotonic() < deadline:
                await asyncio.sleep(0.01)  # until it is out, bounded
            await asyncio.sleep(1.0)  # and in its (stopped) race process's socket
            then()
        try:
            return await fut
        except Exception as exc:  # the failure is the answer here
            return exc

    async def main() -> None:
        runner = DaskRunner(cluster.address)
        await runner.start()
        try:
            # hung: every race process stopped, so the race's process never answers
            before = [p for ps in cluster.race_pids().values() for p in ps]
            signal_all(before, signal.SIGSTOP)
            t0 = time.monotonic()
            try:
                hung = await one(runner, 0.2)
            finally:
                signal_all(before, signal.SIGCONT)
            assert isinstance(hung, RaceTimeout), hung
            assert 0.2 + BACKSTOP_S <= time.monotonic() - t0 < 0.2 + BACKSTOP_S + 30
            # its replacement serves (the races of both workers answered)
            await asyncio.gather(*runner.submit([DEFAULT_CASE] * 4, timeout_s=30))
            after = [p for ps in cluster.race_pids().values() for p in ps]
            assert len(set(before) - set(after)) == 1 and len(after) == 2
            # killed: mid-race (stopped with the race in its socket), and idle
            signal_all(after, signal.SIGSTOP)
            died = await one(runner, 30.0, then=lambda: signal_all(after, signal.SIGKILL))
            assert isinstance(died, WorkerCrashed) and "died" in str(died), died
            # the idle one's death seen (its process reaped: a race written to it while
            # it was dying, not yet dead, fails as its crash, as in the local pool)
            deadline = time.monotonic() + 60
            while set(after) & {p for ps in cluster.race_pids().values() for p in ps} \
                    and time.monotonic() < deadline:
                await asyncio.sleep(0.05)  # bounded
            answers = await asyncio.gather(*runner.submit([DEFAULT_CASE] * 4, timeout_s=30))
            assert len({a.outcome for a in answers}) == 1
            assert not set(after) & {p for ps in cluster.race_pids().values() for p in ps}
            assert runner.describe()["tasks_only"] == []  # the workers themselves lived
        finally:
            await runner.close()

    asyncio.run(asyncio.wait_for(main(), 240))


def test_a_worker_without_its_race_stream_gets_tasks(tmp_path: Path) -> None:
    """A worker whose stream port cannot be opened (taken) races what it is sent as
    Dask tasks, with the same answers."""
    import socket

    from racebound.server.runners.cluster import DaskRunner
    from racebound.sim.case import DEFAULT_CASE

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        with Cluster(tmp_path / "c", workers=0) as c:
            c.add_workers(1, env={"RACEBOUND_STREAM_PORT": str(taken.getsockname()[1])})
            c.wait_for_workers(1)
            assert [i.get("stream_port") for i in c.identities().values()] == [None]

            async def main() -> tuple[list[Any], dict[str, Any]]:
                runner = DaskRunner(c.address)
                await runner.start()
                try:
                    cases = [DEFAULT_CASE.with_(weights=(1.0, 0.1 * i, 0.25))
                             for i in range(4)]
                    return await asyncio.gather(*runner.submit(cases)), runner.describe()
                finally:
                    await runner.close()

            answers, described = asyncio.run(asyncio.wait_for(main(), 120))
            assert described["tasks_only"] == sorted(c.identities()) and not described["streams"]
            assert run_races_tasks(c) >= 1
    for i, a in enumerate(answers):
        assert a.outcome == sim.run_case(DEFAULT_CASE.with_(weights=(1.0, 0.1 * i, 0.25))).outcome


SLOW_GRID = ("--size", "2", "--scenarios", "close_tail,far_tail", "--planners", "vector",
             "--solver", "cvxpy", "--rules", "corrected", "--no-features", "--chunk", "2")


def test_a_worker_killed_mid_grid_changes_nothing(cluster: Cluster, tmp_path: Path) -> None:
    remote = tmp_path / "remote"
    proc = subprocess.Popen([sys.executable, "-m", "racebound", "grid", str(remote), *SLOW_GRID,
                             "--cluster", cluster.address, "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victims = cluster.worker_pids()
    # kill a worker once races are landing (the first chunk is in), mid-run
    deadline = time.monotonic() + 120
    while not list((remote / "races").glob("*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the run directory, bounded
    os.kill(victims[0], signal.SIGKILL)
    try:
        out, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err
        local = tmp_path / "local"
        assert racebound("grid", str(local), *SLOW_GRID, "--workers", "2").returncode == 0
        a, b = races(local), races(remote)
        assert b["key"].is_unique and len(b) == 16
        pd.testing.assert_frame_equal(a, b)
    finally:
        cluster.wait_for_workers(2)  # the nanny restarts it: the next tests have two


SLOW_CAMPAIGN = ("--scenarios", "close_tail", "--planners", "vector", "--solver", "cvxpy",
                 "--metrics", "pass,bounds", "--rules", "authors", "--boundary-points", "12",
                 "--max-gs", "30", "--quiet")


def test_a_worker_killed_mid_campaign_changes_nothing_and_stores_nothing_twice(
        cluster: Cluster, tmp_path: Path) -> None:
    remote = tmp_path / "remote"
    proc = subprocess.Popen([sys.executable, "-m", "racebound", "campaign", str(remote),
                             *SLOW_CAMPAIGN, "--cluster", cluster.address],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victims = cluster.worker_pids()
    assert proc.stderr is not None
    line = proc.stderr.readline()  # the cluster is reached: the explorations go out
    assert f"cluster {cluster.address}" in line, line
    time.sleep(2.0)  # each exploration's task takes several seconds: both are running
    os.kill(victims[0], signal.SIGKILL)
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    local = tmp_path / "local"
    assert racebound("campaign", str(local), *SLOW_CAMPAIGN, "--workers", "2").returncode == 0
    for name in ("close_tail-vector-cvxpy-pass-authors", "close_tail-vector-cvxpy-bounds-authors"):
        assert record_of(local, name) == record_of(remote, name)
        data = json.loads((remote / "campaign" / f"{name}.json").read_text())
        rows = log_rows(remote, name)
        assert rows["request_id"].is_unique  # the lost run stored nothing
        assert len(rows) == len(data["samples"]) + data["unused_samples"]
    cluster.wait_for_workers(2)  # the nanny restarted it: the next tests have two


def test_a_worker_of_another_version_is_refused_naming_both(tmp_path: Path) -> None:
    from racebound import sim

    with Cluster(tmp_path / "c", workers=0) as other:
        other.add_workers(1, ("other_version_preload", "racebound.server.runners.dask_preload"),
                          env={"PYTHONPATH": str(Path(__file__).parent / "data")})
        other.wait_for_workers(1)
        line = one_line_error(racebound("grid", str(tmp_path / "g"), "--size", "2",
                                        "--cluster", other.address, "--no-progress"))
    assert "refused" in line and f"racebound 0.0.0-other there, {sim.__version__} here" in line
    assert "model authors" in line


def test_the_scheduler_lost_mid_run_ends_it_in_one_line_and_it_resumes(tmp_path: Path
                                                                      ) -> None:
    run = tmp_path / "g"
    with Cluster(tmp_path / "c", workers=1) as doomed:
        proc = subprocess.Popen([sys.executable, "-m", "racebound", "grid", str(run),
                                 *SLOW_GRID, "--cluster", doomed.address, "--no-progress"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while not list((run / "races").glob("*.parquet")) and time.monotonic() < deadline:
            time.sleep(0.05)  # polling the run directory, bounded
        doomed.stop_scheduler()
        t0 = time.monotonic()
        out, err = proc.communicate(timeout=120)
        lost_after = time.monotonic() - t0
    assert proc.returncode == 2, err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err
    assert "scheduler" in lines[0] and "run again to resume" in lines[0]
    assert lost_after < 60
    kept = len(races(run))
    assert 0 < kept < 16
    again = racebound("grid", str(run), *SLOW_GRID, "--workers", "2")
    assert again.returncode == 0, again.stderr
    assert f"{kept} already there" in again.stdout
    assert races(run)["key"].is_unique and len(races(run)) == 16
