"""Where races run (server.runners): both implementations of the RaceRunner interface
keep its promises with real races (answers equal to a direct race, either feature form,
refusals, timeouts, capacity, cancel, close), run_cases drives one from synchronous code
(each case once; an early stop closes the runner), and the server takes any runner
without a change to its core."""

from __future__ import annotations

import asyncio
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from racebound import sim
from racebound.server import running_server
from racebound.server.errors import RaceRejected, RaceTimeout, WorkerCrashed
from racebound.server.runners.base import RaceAnswer, RaceRunner
from racebound.server.runners.batch import run_cases
from racebound.server.runners.inline import InlineRunner
from racebound.server.runners.pool import DEPTH, ProcessRunner
from server_support import alive, go, run_msg, worker_pids
from racebound.sim.case import RaceCase

pytestmark = pytest.mark.timeout(180)

CASES = [RaceCase("close_tail", "scalar", (1.0, 0.1 * i, 0.3), metrics=("pass",))
         for i in range(5)] + [RaceCase("inside_edge", "vector", (0.5, 1.0, 0.25), features=True)]
#: A slow race (~0.7 s in a fresh process, where cvxpy compiles its problem, ~0.07 s
#: after): the vector planner's reference solver over all 30 rounds.
SLOW = RaceCase("close_tail", "vector", (1.0, 0.25, 0.25), solver="cvxpy")


def make(kind: str) -> RaceRunner:
    return ProcessRunner(1) if kind == "process" else InlineRunner()


def same_race(answer: RaceAnswer, case: RaceCase) -> None:
    direct = sim.run_case(case)
    assert answer.outcome == direct.outcome and answer.decided == direct.decided
    assert answer.fingerprint == direct.fingerprint and answer.rounds == len(direct.rounds)
    assert answer.solver == direct.case.solver and answer.duration_ms > 0
    assert answer.stopped_early == direct.stopped_early


@pytest.mark.parametrize("kind", ["process", "inline"])
def test_a_runner_answers_each_case_as_a_direct_race_in_either_feature_form(kind: str) -> None:
    async def main() -> tuple[list[Any], list[Any], int]:
        runner = make(kind)
        try:
            await runner.start()
            blobs = await asyncio.gather(*runner.submit(CASES, features="blob"))
            records = await asyncio.gather(*runner.submit(CASES[-1:], features="record"))
            return blobs, records, runner.capacity
        finally:
            await runner.close()

    blobs, records, capacity = go(main(), 120)
    assert capacity == (DEPTH if kind == "process" else 2)
    for case, answer in zip(CASES, blobs):
        same_race(answer, case)
    assert blobs[0].features is None  # not asked for
    assert isinstance(blobs[-1].features, bytes) and isinstance(records[0].features,
                                                                 sim.FeatureRecord)
    direct = sim.run_case(CASES[-1]).features
    assert direct is not None
    for got in (blobs[-1].feature_record(), records[0].feature_record()):
        assert got is not None
        np.testing.assert_array_equal(got.flat(), direct.flat())
    assert records[0].feature_blob() is not None


@pytest.mark.parametrize("kind", ["process", "inline"])
def test_refusals_timeouts_and_a_closed_runner_fail_only_their_futures(kind: str) -> None:
    async def main() -> dict[str, Any]:
        runner = make(kind)
        await runner.start()
        try:
            bad, good = runner.submit([CASES[0].with_(scenario="moon"), CASES[1]])
            out: dict[str, Any] = {}
            with pytest.raises(RaceRejected, match="unknown scenario 'moon'") as info:
                await bad
            out["rejected"] = info.value
            same_race(await good, CASES[1])  # the worker serves on
            [slow] = runner.submit([SLOW], timeout_s=0.001)  # any full race takes longer
            with pytest.raises(RaceTimeout) as timed:
                await slow
            out["timeout"] = timed.value
            [after] = runner.submit([CASES[2]])
            same_race(await after, CASES[2])
            # more than the capacity is queued, in order; cancelled ones are dropped
            futures = runner.submit([CASES[3]] * (runner.capacity + 3))
            futures[-1].cancel()
            done = await asyncio.gather(*futures[:-1])
            out["queued"] = len(done)
            waiting = runner.submit([CASES[4]] * 4)
        finally:
            await runner.close()
            await runner.close()  # idempotent
        for fut in waiting:  # answered before the close, or failed by it
            assert fut.done()
            if fut.exception() is not None:
                assert isinstance(fut.exception(), WorkerCrashed)
        [late] = runner.submit([CASES[0]])
        with pytest.raises(WorkerCrashed):
            await late
        return out

    out = go(main(), 150)
    assert out["rejected"].code == "race_failed" and out["timeout"].code == "timeout"
    assert "0.001 s" in out["timeout"].public_message()
    assert out["queued"] == (DEPTH if kind == "process" else 2) + 2


def test_run_cases_races_every_case_once_and_closes_its_runner_when_stopped() -> None:
    cases = [RaceCase("close_tail", "scalar", (1.0, 0.02 * i, 0.3), metrics=("pass",))
             for i in range(12)]
    seen = sorted(i for i, answer in run_cases(lambda: ProcessRunner(2), cases))
    assert seen == list(range(12))
    runners: list[ProcessRunner] = []

    def make_runner() -> ProcessRunner:
        runners.append(ProcessRunner(2))
        return runners[0]

    answers = run_cases(make_runner, cases * 3)
    index, first = next(answers)
    pids = runners[0].pids
    assert isinstance(first, RaceAnswer) and len(pids) == 2
    answers.close()  # the caller stops early: the runner is closed, its workers end
    for pid in pids:
        for _ in range(100):  # bounded wait for the exit to be reaped
            if not alive(pid):
                break
            time.sleep(0.05)
        assert not alive(pid)
    assert list(run_cases(lambda: ProcessRunner(1), [])) == []  # nothing: no runner at all


def test_run_cases_raises_a_runner_that_cannot_start() -> None:
    with pytest.raises(Exception, match="cannot import extension module 'no_such_module'"):
        list(run_cases(lambda: InlineRunner(extensions=("no_such_module",)), CASES[:1]))


def test_the_server_runs_on_any_runner_with_its_core_unchanged(tmp_path: Path) -> None:
    """A second implementation plugs in through ``runner=``: the in-process runner
    behind a real server and socket, with the same answers, cache and log."""
    from websockets.asyncio.client import connect

    async def main() -> list[dict[str, Any]]:
        async with running_server(tmp_path / "s.sqlite", runner=InlineRunner) as srv:
            assert worker_pids(srv) == [] and srv.stats().workers == 1
            async with connect(srv.url) as ws:
                out = []
                for msg in (run_msg("a", metrics=[]), run_msg("b", metrics=[]),
                            run_msg("c", scenario="moon")):
                    await ws.send(json.dumps(msg))
                    out.append(json.loads(await ws.recv()))
                return out

    first, second, bad = go(main(), 90)
    direct = sim.run_race("inside_edge", "scalar", (1.0, 0.25, 0.25))
    assert first["type"] == "result" and not first["cached"] and second["cached"]
    assert first["outcome"]["min_distance"] == direct.outcome.min_distance
    assert bad["code"] == "unknown_scenario"


def test_batches_go_to_a_worker_in_one_message_and_a_lost_worker_fails_its_own() -> None:
    """``batch``: the answers are a direct race's still, the capacity counts batches,
    and a worker killed in the middle of a batch fails that batch only
    (``WorkerCrashed``) while its replacement answers the rest."""
    import signal

    async def main() -> tuple[list[Any], int, list[Any]]:
        runner = ProcessRunner(1, batch=3)
        await runner.start()
        try:
            answers = await asyncio.gather(*runner.submit(CASES))
            [pid] = runner.pids
            # One message; the first cvxpy race of a fresh worker takes ~0.7 s (the
            # problem is compiled), the next two ~0.07 s each on the round kernel.
            doomed = runner.submit([SLOW] * 3)
            later = runner.submit(CASES[2:5])
            await asyncio.sleep(0.2)
            os.kill(pid, signal.SIGKILL)
            lost = await asyncio.gather(*doomed, return_exceptions=True)
            rest = await asyncio.gather(*later)
            assert runner.pids and runner.pids != [pid]  # replaced
            return answers, runner.capacity, [lost, rest]
        finally:
            await runner.close()

    answers, capacity, (lost, rest) = go(main(), 150)
    assert capacity == DEPTH * 3
    for case, answer in zip(CASES, answers):
        same_race(answer, case)
    assert all(isinstance(x, WorkerCrashed) for x in lost)
    for case, answer in zip(CASES[2:5], rest):
        same_race(answer, case)


def test_a_race_that_swallows_its_alarm_is_still_a_timeout(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A planner whose code catches every exception (as a solver wrapper may) swallows the
    alarm's RaceTimeout and races on past its limit: the worker still answers timeout,
    never the answer of a race that was interrupted."""
    from racebound.planners import registry
    from racebound.planners.scalar import ScalarPlanner
    from racebound.server.runners.worker import race

    class Swallower(ScalarPlanner):
        def decide(self, costs: Any, opponent_composite: Any = None) -> Any:
            try:
                time.sleep(0.01)  # the alarm lands here, and is caught below
            except Exception:  # deliberate: the behaviour under test
                pass
            return super().decide(costs, opponent_composite)

    # registered for this test only: other tests list the planners
    monkeypatch.setitem(registry._FACTORIES, "test_swallower",
                        lambda weights, **_: Swallower(weights))
    monkeypatch.setitem(registry.SOLVERS, "test_swallower", ())
    case = RaceCase(planner="test_swallower")
    assert race(case).rounds == 30  # ~0.3 s
    with pytest.raises(RaceTimeout):
        race(case, timeout_s=0.05)


def test_an_alarm_never_lands_in_the_first_import_of_a_race_s_solver() -> None:
    """A race's limit starts after the modules it imports on first use: an alarm 1 ms
    into the first cvxpy race of a process used to land inside ``import cvxpy`` (0.6 s),
    and could leave numpy's lazy submodules half built, so that the process's later
    cvxpy races failed with RecursionError. In a fresh interpreter: the first race times
    out, cvxpy is fully imported all the same, and the next race runs."""
    import subprocess
    import sys

    code = """
import sys
from racebound.server.errors import RaceTimeout
from racebound.server.runners.worker import race
from racebound.sim.case import RaceCase
case = RaceCase("close_tail", "vector", (1.0, 0.25, 0.25), solver="cvxpy")
assert "cvxpy" not in sys.modules
try:
    race(case, timeout_s=0.001)
except RaceTimeout:
    pass
else:
    raise SystemExit("the race did not time out")
assert "cvxpy" in sys.modules, "the alarm landed before (or in) the import of cvxpy"
assert hasattr(sys.modules["cvxpy"], "Variable")
print("next race:", race(case, timeout_s=60).outcome.min_distance > 0)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "next race: True"
