"""Scenarios and planners registered at run time (``sim.register_scenario``,
``planners.register_planner``) by an extension module given to ``racebound serve
--extension``: the server offers them and its forkserver workers race them."""

from __future__ import annotations

import asyncio
import json
import os
import signal
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import connect

from cli_support import racebound
from server_support import run_msg, start_subprocess

pytestmark = pytest.mark.timeout(180)

EXTENSION = '''
import os
from pathlib import Path

from racebound import planners
from racebound import sim
from racebound.planners.scalar import ScalarPlanner

sim.register_scenario(sim.Scenario.from_offsets(
    "ext_close_behind", 6.0, -0.5, description="registered by an extension"))
planners.register_planner(
    "ext_scalar", lambda weights, **options: ScalarPlanner(weights))
with open(Path(__file__).with_name("imported_by.txt"), "a") as fh:
    fh.write(f"{os.getpid()}\\n")
'''


def test_an_extensions_scenario_and_planner_are_offered_and_raced_by_the_workers(
        tmp_path: Path) -> None:
    (tmp_path / "racebound_ext_demo.py").write_text(EXTENSION)
    path = os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH")) if p)
    proc, listening, log = start_subprocess(tmp_path / "x.sqlite", "--workers", "2",
                                            "--extension", "racebound_ext_demo",
                                            env={"PYTHONPATH": path})
    try:
        async def main() -> tuple[dict[str, Any], list[dict[str, Any]]]:
            async with connect(listening["url"]) as ws:
                await ws.send(json.dumps({"type": "describe", "id": "d"}))
                described = json.loads(await ws.recv())
                for i in range(4):  # enough for both workers (fair dispatch, no cache)
                    await ws.send(json.dumps(run_msg(
                        f"r{i}", [1.0, 0.1 * i, 0.25], scenario="ext_close_behind",
                        planner="ext_scalar", no_cache=True)))
                return described, [json.loads(await ws.recv()) for _ in range(4)]
        described, replies = asyncio.run(asyncio.wait_for(main(), 120))
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
    assert described["scenarios"]["ext_close_behind"] == "registered by an extension"
    assert described["planners"]["ext_scalar"] == {"solvers": [],
                                                          "default_solver": None}
    assert [r["type"] for r in replies] == ["result"] * 4, replies
    importers = {int(line) for line in (tmp_path / "imported_by.txt").read_text().split()}
    pids = next(e["pids"] for e in map(json.loads, log.read_text().splitlines())
                if e["event"] == "workers_ready")
    # the server process and each of its workers imported the extension
    assert proc.pid in importers and set(pids) <= importers and len(pids) == 2


def test_an_extension_that_cannot_be_imported_is_a_usage_error(tmp_path: Path) -> None:
    out = racebound("serve", "--port", "0", "--store", str(tmp_path / "x.sqlite"),
                    "--extension", "racebound_no_such_ext")
    assert out.returncode == 2, out
    assert "cannot import extension module 'racebound_no_such_ext'" in out.stderr
    assert "Traceback" not in out.stderr
