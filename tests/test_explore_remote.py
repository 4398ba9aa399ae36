"""Explorations of the real simulator through real servers over real websockets."""

from __future__ import annotations

import asyncio
import json
import signal
import threading
from pathlib import Path

import numpy as np
import pytest

from analysis.campaigns.explore import ExplorationSpec, explore_many, in_process_classifier
from sembas_client.config import ExplorerConfig
from sembas_client.driver import run
from sembas_client.io import load_record
from sembas_client.errors import DriverError
from server import open_store
from server_support import start_subprocess
from cli_support import racebound
from test_bridge import POINTS, Emulator

pytestmark = pytest.mark.timeout(240)

SMALL = ExplorerConfig(boundary_points=12, max_global_samples=100)
SPEC = ExplorationSpec.of("inside_edge", "scalar", "pass", config=SMALL, features=False)


def boundary_of(record):
    return np.array([h.b for h in record.boundary]), np.array([h.n for h in record.boundary])


@pytest.fixture(scope="module")
def reference():
    """The same exploration, classified in-process by the synchronous driver."""
    return run(in_process_classifier(SPEC), SMALL, domain=SPEC.domain)


def test_exploration_through_embedded_server_logs_every_sample(tmp_path, reference):
    result, files = asyncio.run(explore_many([SPEC], tmp_path, workers=2))
    record = result.records[SPEC.name]
    assert record.done_reason == "boundary_complete" and len(record.boundary) == 12
    b, n = boundary_of(record)
    rb, rn = boundary_of(reference)
    np.testing.assert_array_equal(b, rb)  # same answers as the in-process driver
    np.testing.assert_array_equal(n, rn)
    with open_store(tmp_path / "samples.sqlite") as store:
        logged = list(store.samples(exploration=SPEC.name))
    assert len(logged) == record.sample_count
    phases = {s.phase for s in logged}
    assert phases <= {"GS", "SS", "BE"} and {"GS", "BE"} <= phases
    assert load_record(files[SPEC.name].record).volume == record.volume


def test_resume_after_interruption_gives_the_uninterrupted_boundary(tmp_path, reference):
    first, files = asyncio.run(explore_many([SPEC], tmp_path, workers=1, samples_budget=25))
    assert first.records[SPEC.name].state is not None and files[SPEC.name].state.exists()
    second, files = asyncio.run(explore_many([SPEC], tmp_path, workers=1))
    record = second.records[SPEC.name]
    assert files[SPEC.name].state is None
    np.testing.assert_array_equal(boundary_of(record)[0], boundary_of(reference)[0])
    assert record.sample_count == reference.sample_count


def test_killing_one_of_two_servers_mid_run_still_completes(tmp_path, reference):
    bounds = ExplorationSpec.of("inside_edge", "scalar", "bounds", config=SMALL, features=False)
    bounds_reference = run(in_process_classifier(bounds), SMALL, domain=bounds.domain)
    procs = [start_subprocess(tmp_path / f"s{i}.sqlite", "--workers", "1") for i in range(2)]
    urls = [info["url"] for _, info, _ in procs]
    victim = procs[1][0]
    killed = []

    def on_progress(p):
        if not killed and p.total_samples >= 30:
            victim.send_signal(signal.SIGKILL)
            killed.append(p.total_samples)

    try:
        result, _ = asyncio.run(explore_many([SPEC, bounds], tmp_path / "out", urls=urls,
                                             on_progress=on_progress))
    finally:
        for proc, _, _ in procs:
            proc.kill()
            proc.wait(30)
    assert killed
    for spec, ref in ((SPEC, reference), (bounds, bounds_reference)):
        record = result.records[spec.name]
        assert record.done_reason == ref.done_reason
        np.testing.assert_array_equal(boundary_of(record)[0], boundary_of(ref)[0])
        assert record.volume == ref.volume
    answered = {s.url: s.answered for s in result.servers}
    assert answered[urls[0]] > 0 and answered[urls[1]] > 0  # both worked before the kill
    total = sum(r.sample_count for r in result.records.values())
    assert sum(answered.values()) >= total


def test_no_reachable_server_is_a_clear_error(tmp_path):
    with pytest.raises(DriverError, match="unreachable"):
        asyncio.run(explore_many([SPEC], tmp_path, urls=["ws://127.0.0.1:9/v1"]))
    assert (tmp_path / f"{SPEC.name}.exploration.json").exists()  # nothing lost


def test_explore_command_small_run(tmp_path):
    out = racebound("explore", "--planner", "scalar", "--boundary-points", "8", "--max-gs",
                    "60", "--workers", "1", "--out", "run", "--quiet", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "success volume" in out.stdout and "boundary points 8" in out.stdout
    for suffix in ("exploration", "sembas", "samples"):
        path = tmp_path / "run" / f"inside_edge-scalar-pass-authors.{suffix}.json"
        assert path.exists() and str(path.name) in out.stdout
    sembas = json.loads((tmp_path / "run" / "inside_edge-scalar-pass-authors.sembas.json").read_text())
    assert len(sembas["boundary"]["boundary_points"]) == 8


@pytest.mark.parametrize("args,message", [
    (["--scenario", "moon"], "unknown scenario 'moon'"),
    (["--planner", "psychic"], "unknown planner"),
    (["--planner", "vector", "--solver", "magic"], "unknown solver"),
    (["--jump-distance", "-1"], "argument --jump-distance"),
    (["--server", "ws://127.0.0.1:9/v1", "--planner", "scalar"], "--server: cannot reach"),
    (["--workers", "0"], "expected at least 1"),
    (["--max-samples", "many"], "expected a whole number"),
])
def test_explore_bad_arguments_exit_2(tmp_path, args, message):
    out = racebound("explore", *args, "--out", "run", "--quiet", cwd=tmp_path)
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr


@pytest.mark.parametrize("through_server", [False, True])
def test_bridge_command_against_emulator(tmp_path, through_server):
    """The Rust SEMBAS (emulated) gets the in-process classes, whether the bridge runs
    the races itself or through a server (on the one driver; the server logs them)."""
    server: list = []
    if through_server:
        server.append(start_subprocess(tmp_path / "s.sqlite", "--workers", "1"))
    emulator = Emulator([(p, "GS") for p in POINTS[:2]] + [(p, "BE") for p in POINTS[2:]],
                        mode="phased")
    loop = asyncio.new_event_loop()
    ready = threading.Event()
    port = []

    async def serve():
        server = await asyncio.start_server(emulator.handle, "127.0.0.1", 0)
        port.append(server.sockets[0].getsockname()[1])
        ready.set()
        async with server:
            await asyncio.sleep(120)

    thread = threading.Thread(target=lambda: loop.run_until_complete(serve()), daemon=True)
    thread.start()
    assert ready.wait(10)
    via = ["--server", server[0][1]["url"]] if server else []
    try:
        out = racebound("bridge", "--port", str(port[0]), "--mode", "phased", "--planner",
                        "scalar", *via, "--out", "b", "--quiet", cwd=tmp_path)
    finally:
        for proc, _, _ in server:
            proc.terminate()
            proc.wait(30)
    assert out.returncode == 0, out.stderr + out.stdout
    assert "bridge ended: end" in out.stdout.lower()
    expected = [int(in_process_classifier(SPEC)(p)) for p in POINTS]
    assert emulator.classes == expected
    assert all(line == b"CONT\n" for line in emulator.lines)
    record = json.loads(next((tmp_path / "b").glob("*.bridge.json")).read_text())
    assert record
    if server:
        with open_store(tmp_path / "s.sqlite") as store:
            logged = list(store.samples(exploration=f"bridge-{SPEC.name}"))
        assert len(logged) == len(POINTS) and {s.phase for s in logged} == {"GS", "BE"}


class _FlakyStore:
    """A real SQLite store whose write fails for the first ``failures`` samples."""

    @staticmethod
    def make(path: Path, failures: int):
        from server.store import SQLiteStore

        class Store(SQLiteStore):
            failed = 0

            def record(self, samples):
                if Store.failed < failures:
                    Store.failed += 1
                    raise RuntimeError("injected: the store write failed")
                super().record(samples)
        return Store(path)


@pytest.mark.parametrize("failures,completes", [(1, True), (10_000, False)])
def test_an_internal_error_is_retried_once_then_that_sample_fails(tmp_path, reference,
                                                                  failures, completes):
    """A server's own failure (internal_error) is retried once: a transient one costs
    nothing (same boundary as in-process); a persistent one fails each sample, which
    counts as outside the target mode, so the exploration ends (no success region
    found) with every failure visible instead of hanging or retrying forever."""
    from sembas_client.explorer import Explorer
    from sembas_client.remote import RemoteExploration, explore_remote
    from server_support import ServerThread

    store = _FlakyStore.make(tmp_path / "flaky.sqlite", failures)
    with ServerThread(store, workers=1) as st:
        ex = RemoteExploration(SPEC.name, Explorer(SMALL, SPEC.domain), SPEC.request_fields(),
                               SPEC.metric)
        url = st.url
        result = asyncio.run(asyncio.wait_for(explore_remote([ex], [url]), 200))
    record = result.records[SPEC.name]
    if completes:
        assert result.failures == {} and record.failed == 0
        b, _ = boundary_of(record)
        np.testing.assert_array_equal(b, boundary_of(reference)[0])
    else:
        assert record.done_reason == "no_target" and record.volume == 0.0
        assert record.failed == record.sample_count == SMALL.max_global_samples
        failures = result.failures[SPEC.name]
        assert len(failures) == record.sample_count
        assert all(f.startswith(f"{url}: internal_error: ") for f in failures)
        assert result.servers[0].retried == record.sample_count  # each retried once
        from analysis.campaigns.explore import files_of, summary

        text = summary(SPEC, record, files_of(tmp_path, SPEC.name), None, result)
        assert f"failed races    {record.sample_count} (" in text
        assert f"first failure   {failures[0]}" in text
