"""The worker pool: a killed worker fails only its own race and is replaced; the per-race
limit answers ``timeout``; a stopped server leaves no worker behind."""

from __future__ import annotations

import asyncio
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import connect

from racebound.server import Limits
from server_support import SLOW_RACE, ServerThread, alive, run_msg, worker_pids

pytestmark = pytest.mark.timeout(120)


def test_the_race_processes_load_only_what_a_race_needs() -> None:
    """The fork server's preload (every worker's start-up, on the critical path of a
    server becoming ready) runs a race without the websocket server, the protocol
    models or pydantic, and on compiled kernels: no JIT compiler (numba and the scipy it
    loads took 0.7-0.9 s of a 1.2-1.5 s start-up) and no cvxpy."""
    code = ("import json, sys, racebound.server.runners.warm; print(json.dumps(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('pydantic', 'websockets', 'numba', 'llvmlite', 'scipy', "
            "'cvxpy') or m in ('racebound.server.app', 'racebound.server.protocol', 'racebound.sim.wire'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    assert json.loads(out) == []


def _cpu_ticks(pid: int) -> int:
    """User + system CPU time of a process, in clock ticks (/proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def test_killed_worker_fails_its_race_and_is_replaced(tmp_path: Path) -> None:
    with ServerThread(tmp_path / "w.sqlite", workers=1) as st:
        assert st.srv is not None
        [victim] = worker_pids(st.srv)

        async def main() -> list[dict[str, Any]]:
            async with connect(st.url) as ws:
                # full vector races on the cvxpy reference solver under the corrected
                # rules (28 solves each, ~0.7 s): long enough to kill the worker mid-race
                # (a race on the compiled kernels takes 1-2 ms, over before the kill)
                for i in range(3):
                    await ws.send(json.dumps(run_msg(f"k{i}", [1.0, 0.03 * i, 0.3],
                                                     planner="vector", solver="cvxpy",
                                                     rules="corrected", metrics=[],
                                                     features=True, no_cache=True)))
                # kill it once it is racing: when it has taken CPU time since the sends
                # (an idle worker takes none; a race with features takes hundreds of ticks)
                idle = _cpu_ticks(victim)
                deadline = time.monotonic() + 30
                while _cpu_ticks(victim) == idle and time.monotonic() < deadline:
                    await asyncio.sleep(0.001)
                os.kill(victim, signal.SIGKILL)
                replies = [json.loads(await asyncio.wait_for(ws.recv(), 60)) for _ in range(3)]
                await ws.send(json.dumps(run_msg("after", [1.0, 0.5, 0.5], no_cache=True)))
                replies.append(json.loads(await asyncio.wait_for(ws.recv(), 60)))
                return replies
        replies = asyncio.run(asyncio.wait_for(main(), 90))
        by_id = {r["id"]: r for r in replies}
        assert set(by_id) == {"k0", "k1", "k2", "after"}
        failed = [r for r in replies if r["type"] == "error"]
        # the race on the killed worker failed; the queued ones ran on the replacement,
        # the one the killed worker held in its socket (pool.DEPTH = 2) included
        assert len(failed) == 1 and all(r["code"] == "race_failed" for r in failed)
        assert by_id["after"]["type"] == "result"
        pids = worker_pids(st.srv)
        assert len(pids) == 1 and pids != [victim]
    assert not alive(victim)
    deadline = time.monotonic() + 10
    while alive(pids[0]) and time.monotonic() < deadline:
        time.sleep(0.05)  # bounded wait for the stopped pool's worker to be reaped
    assert not alive(pids[0])


def test_race_over_its_limit_is_answered_timeout(tmp_path: Path) -> None:
    with ServerThread(tmp_path / "t.sqlite", workers=1,
                      limits=Limits(race_timeout_s=0.05)) as st:
        async def main() -> dict[str, Any]:
            async with connect(st.url) as ws:
                await ws.send(json.dumps(run_msg("slow", **SLOW_RACE)))
                return json.loads(await asyncio.wait_for(ws.recv(), 30))
        reply = asyncio.run(main())
        assert (reply["type"], reply["code"]) == ("error", "timeout")

        async def after() -> dict[str, Any]:  # the worker is still serving
            async with connect(st.url) as ws:
                await ws.send(json.dumps(run_msg("again", **SLOW_RACE)))
                return json.loads(await asyncio.wait_for(ws.recv(), 30))
        assert asyncio.run(after())["code"] == "timeout"


@pytest.mark.parametrize("context", ["forkserver", "subprocess"])
def test_a_worker_that_died_idle_is_replaced_before_a_race_is_sent_it(context: str) -> None:
    """A worker killed while idle, its death not yet seen by the loop (no EOF read yet):
    the next race is not written to its dead socket (where it would fail as a crash it
    never ran) but waits for its replacement and is answered."""
    from racebound.server.runners.pool import ProcessRunner
    from racebound.sim.case import DEFAULT_CASE

    async def main() -> tuple[Any, int, list[int]]:
        runner = ProcessRunner(1, mp_context=context)
        await runner.start()
        try:
            (victim,) = runner.pids
            watch = os.pidfd_open(victim)
            os.kill(victim, signal.SIGKILL)
            # dead (every thread gone: a pidfd is readable then), waiting here: the
            # loop does not run meanwhile, so it has read no EOF
            assert select.select([watch], [], [], 10)[0], "the killed worker did not exit"
            os.close(watch)
            if context == "forkserver":  # not our child: dead once its fork server has
                deadline = time.monotonic() + 10  # reaped it (and said so at once)
                while _state(victim) != "" and time.monotonic() < deadline:
                    time.sleep(0.01)  # bounded
            (fut,) = runner.submit([DEFAULT_CASE])
            return await asyncio.wait_for(fut, 60), victim, runner.pids
        finally:
            await runner.close()

    answer, victim, pids = asyncio.run(main())
    assert answer.outcome.passed is not None and victim not in pids and len(pids) == 1


def _state(pid: int) -> str:
    """A process's state letter (/proc/PID/stat), "" once it is reaped."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):  # reaped before, or while reading
        return ""
