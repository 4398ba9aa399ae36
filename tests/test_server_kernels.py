"""The server says which kernels its races run on: in ``describe`` and in its
``server_listening`` log line; a server on the reference kernels answers the races the
C answers, bit for bit."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from racebound import sim
import racebound.sim.kernels  # noqa: F401 -- both packages' kernels loaded
from racebound.sim.kernels import in_use
from racebound.sim.wire import DescribeReply
from server_support import ask, go, run_msg, start_subprocess

pytestmark = pytest.mark.timeout(180)


def _serve(tmp_path: Path, kernels: str | None) -> tuple[dict, dict, list[dict]]:
    env = {"RACEBOUND_KERNELS": kernels} if kernels else {}
    proc, listening, log = start_subprocess(tmp_path / f"{kernels}.sqlite", "--workers", "1",
                                            env=env)
    try:
        describe, *results = go(ask(listening["url"], {"type": "describe", "id": "d"},
                                    run_msg("r", [1.0, 0.25, 0.25], planner="vector", metrics=[],
                                            no_cache=True)), timeout=120)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
    return listening, describe, results


def test_a_server_on_the_reference_kernels_says_so_and_races_as_the_c(tmp_path: Path) -> None:
    listening, describe, [result] = _serve(tmp_path, "reference")
    assert listening["kernels"] == {"planners": "reference", "sim": "reference"}
    assert DescribeReply.model_validate_json(json.dumps(describe)).kernels == listening["kernels"]
    assert result["type"] == "result", result
    race = sim.run_race("inside_edge", "vector", (1.0, 0.25, 0.25))  # here: this install's
    assert result["outcome"] == race.outcome.to_wire()


def test_a_server_reports_the_kernels_of_this_install(tmp_path: Path) -> None:
    listening, describe, _ = _serve(tmp_path, None)
    assert listening["kernels"] == describe["kernels"] == in_use()
