"""Exploration benchmark: the main job against the bare races of its own samples.

For the scalar and the vector ``inside_edge`` pass explorations (paper parameters,
look-ahead K, an embedded server with ``--workers`` race processes, features
explainable as by default; ``--feature-blobs`` also measures the mode that stores them)
it prints the median wall time of the exploration (first request to last answer) and,
as the ratio to beat, the bare races of exactly the same samples run in the same number
of plain processes (``sim.run_race`` with the same stop rule, no server, no explorer).
Then the time from ``racebound explore``'s start to its first sample (a subprocess,
second run on: the operating system's file cache warm) and to the embedded server being
ready. ``--campaign``
adds one rule set's 24 explorations against the bare races of all their samples.
Goals (issue 15): exploration <= 1.5x, campaign <= 1.3x, server ready <= 1 s. Each
ratio is printed for wall time and for CPU seconds (all processes): on a quiet machine
the two agree; on a shared, oversubscribed one only the CPU ratio is meaningful.

    python bench/explore.py [--repeats 3] [--workers 2] [--campaign] [--feature-blobs]

The explorer's own overhead per sample on a sphere (no races) is printed first, then the
CPU of each other piece of per-sample work in the main process, measured alone.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

# bench/server.py would shadow the server package for scripts run from bench/.
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np

from sembas_client import ExplorerConfig, run
from sembas_client.shapes import Sphere


class TimedClassifier:
    """Wraps a classifier and accumulates the time spent inside it."""

    def __init__(self, fn: Callable[[np.ndarray], bool]) -> None:
        self.fn = fn
        self.seconds = 0.0
        self.calls = 0

    def __call__(self, point: np.ndarray) -> bool:
        t0 = time.perf_counter()
        result = self.fn(point)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return result


def explorer_overhead_us(k: int, repeats: int = 3) -> tuple[float, int]:
    """Median explorer overhead per sample (us, classification excluded), 3-D sphere."""
    sphere = Sphere(3, 0.25)
    config = ExplorerConfig.with_lookahead(k)
    overheads, samples = [], 0
    for _ in range(repeats):
        clf = TimedClassifier(sphere.classify)
        t0 = time.perf_counter()
        record = run(clf, config)
        overheads.append((time.perf_counter() - t0 - clf.seconds) / clf.calls * 1e6)
        samples = record.sample_count
    return statistics.median(overheads), samples


#: One scalar inside_edge pass race on issue 15's reference machine: 1,032 races in 1.37 s
#: in two processes.
REFERENCE_RACE_MS = 2.65


def machine_speed() -> tuple[float, float]:
    """This machine's speed now, to read the other figures against (a shared host's
    speed drifts): CPU seconds of a pure-Python loop of 10 M additions, and the median
    CPU milliseconds of a scalar inside_edge race stopped when its pass class is
    decided (the bare race of the main job), over 5 batches of 20."""
    import sim

    t0 = time.process_time()
    total = 0
    for i in range(10_000_000):
        total += i
    loop_s = time.process_time() - t0
    _warm()
    batches = []
    for _ in range(5):
        t0 = time.process_time()
        for i in range(20):
            sim.run_race("inside_edge", "scalar", (1.0, 0.25, 0.05 * i),
                         stop_when_decided=["pass"])
        batches.append((time.process_time() - t0) / 20 * 1e3)
    return loop_s, statistics.median(batches)


def per_sample_costs_us() -> dict[str, float]:
    """CPU microseconds (this thread) of each piece of work the main process does once per
    sample, each measured alone on real objects (a SQLite store file, a JSON log file, a
    loopback websocket): what the main process's per-sample CPU is made of, beside the
    explorer (printed above) and the event loop's own scheduling (the remainder)."""
    import json
    import logging

    from server import logs
    from server import protocol as P
    from server.connections import Connection
    from server.core import Run, new_sample, result_message
    from server.limits import DEFAULT_LIMITS
    from server.runners.worker import race
    from server.store import Sample
    from sim import wire

    def cost(fn: Callable[[], Any], n: int = 2000) -> float:
        fn()
        t0 = time.thread_time()
        for _ in range(n):
            fn()
        return (time.thread_time() - t0) / n * 1e6

    fields = {"scenario": "inside_edge", "planner": "scalar", "metrics": ["pass"],
              "features": False, "rules": "authors", "cost_structure": "radial",
              "weights": [1.0, 0.312345678901, 0.212345678901],
              "exploration": "inside_edge-scalar-pass-authors", "phase": "BE"}
    frame = json.dumps({**fields, "type": "run", "id": "0-1234"})
    req = P.parse_message(frame, DEFAULT_LIMITS)
    assert isinstance(req, wire.RunRequest)
    catalog = P.Catalog.from_registries()
    case = P.check_run(req, catalog, DEFAULT_LIMITS)
    out = race(case)
    key = case.key("fingerprint")
    conn: Connection[str] = Connection("c", "127.0.0.1:1", "127.0.0.1", 0.0)
    run = Run(conn, req, case, "fingerprint", key, 0.0)
    sample = new_sample(run, out, Sample.new_id(), time.time())
    result = wire.encode(result_message(req.id, sample))
    costs = {
        "client: request JSON": cost(lambda: json.dumps({**fields, "type": "run", "id": "1"})),
        "server: parse + validate": cost(lambda: P.parse_message(frame, DEFAULT_LIMITS)),
        "server: check + cache key": cost(lambda: P.check_run(req, catalog, DEFAULT_LIMITS)
                                           .key("fingerprint")),
        "server: sample + result frame": cost(lambda: wire.encode(result_message(
            req.id, new_sample(run, out, Sample.new_id(), time.time())))),
        "client: parse + validate result": cost(lambda: wire.parse_reply(result)),
    }
    with tempfile.TemporaryDirectory() as tmp, open(Path(tmp) / "log", "a") as log_file:
        handler = logs.configure(stream=log_file)
        try:
            costs["(a per-sample log line, at DEBUG only, for scale)"] = cost(lambda: logs.log_event(
                "sample", id=sample.id, client=sample.client, request_id=req.id,
                exploration=req.exploration, phase=req.phase, scenario=case.scenario,
                planner=case.planner, solver=case.solver, cost_structure=case.cost_structure,
                rules=case.rules, weights=list(case.weights), metrics=list(case.metrics),
                classifications=sample.classifications, cached_from=None, race_ms=1.0,
                total_ms=1.0))
        finally:
            logs.logger.removeHandler(handler)
            logs.logger.setLevel(logging.NOTSET)
        costs.update(asyncio.run(_async_costs(Path(tmp), sample, key)))
    return costs


async def _async_costs(tmp: Path, sample: Any, key: str) -> dict[str, float]:
    from dataclasses import replace

    from websockets.asyncio.client import connect
    from websockets.asyncio.server import serve

    from server.async_store import AsyncStore
    from server.store import Sample, SQLiteStore

    async def timed(step: Callable[[], Any], n: int) -> float:
        await step()
        t0 = time.process_time()  # every thread: a hand-off's cost is on both sides
        for _ in range(n):
            await step()
        return (time.process_time() - t0) / n * 1e6

    loop = asyncio.get_running_loop()
    t0 = time.thread_time()
    for _ in range(200):  # what the loop pays each time it waits for a race to end
        wake: asyncio.Future[None] = loop.create_future()
        loop.call_later(0.004, wake.set_result, None)
        await wake
    sleep_wake = (time.thread_time() - t0) / 200 * 1e6
    store = AsyncStore(SQLiteStore(tmp / "s.sqlite"))
    costs = {"server: cache look-up (miss)": await timed(lambda: store.lookup(key), 2000),
             "server: commit (one sample)": await timed(
                 lambda: store.record(replace(sample, id=Sample.new_id())), 1000),
             "(a store-thread hand-off, for scale)": await timed(
                 lambda: store.call(int), 1000),
             "(the loop sleeping 4 ms and waking, for scale)": sleep_wake}
    await store.close()

    async def echo(ws: Any) -> None:
        async for message in ws:
            await ws.send(message)

    async with serve(echo, "127.0.0.1", 0, compression=None) as server:
        port = server.sockets[0].getsockname()[1]
        async with connect(f"ws://127.0.0.1:{port}", compression=None) as ws:
            text = "x" * 400

            async def round_trip() -> None:
                await ws.send(text)
                await ws.recv()
            costs["(a loopback websocket round trip instead, for scale)"] = await timed(
                round_trip, 2000)
    from server.local import pair

    client, end = pair()

    async def local_round_trip() -> None:
        await client.send(text)
        await end.send(await end.recv())
        await client.recv()
    costs["in-process transport: request + result frames"] = await timed(local_round_trip, 2000)
    return costs


# ------------------------------------------------------------ CPU accounting


class TreeCPU:
    """CPU seconds used by this process and its descendants (the embedded server's race
    workers are grandchildren, forked by the fork server): /proc is read every 0.1 s
    and each process's last value kept, so processes that exit still count. On a
    shared, oversubscribed machine wall times measure the scheduler's share; CPU
    seconds measure the work done."""

    _TICK = os.sysconf("SC_CLK_TCK")

    def __init__(self) -> None:
        import threading

        self.root = os.getpid()
        self.ticks: dict[int, int] = {}
        self.own = 0.0  # CPU seconds of the sampling itself (subtracted)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "TreeCPU":
        self.sample()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self.sample()

    def sample(self) -> None:
        t0 = time.thread_time()
        try:
            self._sample()
        finally:
            self.own += time.thread_time() - t0

    def _sample(self) -> None:
        stats: dict[int, tuple[int, int]] = {}
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            stats[int(entry)] = (int(fields[1]), int(fields[11]) + int(fields[12]))
        mine = {self.root}
        grew = True
        while grew:
            grew = False
            for pid, (ppid, _) in stats.items():
                if ppid in mine and pid not in mine:
                    mine.add(pid)
                    grew = True
        for pid in mine:
            if pid in stats:
                self.ticks[pid] = max(self.ticks.get(pid, 0), stats[pid][1])

    def seconds(self) -> float:
        return sum(self.ticks.values()) / self._TICK - self.own


# ----------------------------------------------------------------- bare races


def _warm() -> None:
    import sim

    sim.run_race("inside_edge", "scalar", (1.0, 0.25, 0.25), stop_when_decided=["pass"])


def _race(job: tuple[str, str, tuple[float, ...], str]) -> bool:
    import sim

    scenario, planner, weights, metric = job
    return sim.run_race(scenario, planner, weights,
                        stop_when_decided=[metric]).classifications[metric]


class BarePool:
    """``processes`` warmed-up plain processes that run the bare races of a job list."""

    def __init__(self, processes: int) -> None:
        self.processes = processes
        self._pool = multiprocessing.get_context("fork").Pool(processes, initializer=_warm)

    def __enter__(self) -> "BarePool":
        return self

    def __exit__(self, *exc: object) -> None:
        self._pool.terminate()
        self._pool.join()

    def run(self, jobs: Sequence[tuple[str, str, tuple[float, ...], str]]) -> tuple[float, float]:
        """Wall time and CPU seconds (all processes) of racing ``jobs`` once."""
        self._pool.map(_race, jobs[:self.processes * 4], chunksize=1)  # every process warm
        with TreeCPU() as cpu:
            before = cpu.seconds()
            t0 = time.perf_counter()
            self._pool.map(_race, jobs, chunksize=max(1, len(jobs) // (self.processes * 16)))
            wall = time.perf_counter() - t0
        return wall, cpu.seconds() - before


def jobs_of(record: Any, spec: Any) -> list[tuple[str, str, tuple[float, ...], str]]:
    return [(spec.scenario, spec.planner,
             tuple(float(w) for w in spec.domain.to_weights(s.point)), spec.metric)
            for s in record.samples]


# --------------------------------------------------------------- explorations


def timed_exploration(specs: Sequence[Any], workers: int
                      ) -> tuple[float, float, dict[str, Any], int, float]:
    """One run of ``specs`` through a fresh embedded server: seconds from the first
    request to the last answer (server start-up and shutdown excluded), the CPU seconds
    of every process over that span, the records, store bytes per sample, and the CPU
    seconds of this process alone (driver, explorers and embedded server's event loop)."""
    from analysis.campaigns.explore import explore_many

    first: list[float] = []
    last = [0.0, 0.0]
    cpu = TreeCPU()

    def on_progress(p: Any) -> None:
        if not first:
            cpu.sample()
            first.extend((time.perf_counter(), cpu.seconds(), time.process_time()))
        last[0] = time.perf_counter()

    with tempfile.TemporaryDirectory() as tmp, cpu:
        result, _ = asyncio.run(explore_many(specs, Path(tmp), workers=workers,
                                             window=16, on_progress=on_progress))
        samples = sum(r.sample_count for r in result.records.values())
        store = Path(tmp) / "samples.sqlite"
        size = store.stat().st_size + sum(p.stat().st_size for p in Path(tmp).glob("*-wal"))
    # The first answer arrives one race after the first request: count that race too.
    per_race = (last[0] - first[0]) / max(samples - 1, 1)
    # CPU: everything from the first answer to the end (shutdown costs a little; the
    # start-up before the first answer is excluded, as for the wall time).
    main = time.process_time() - first[2] - cpu.own  # this process: client + server
    return (last[0] - first[0] + per_race, cpu.seconds() - first[1], dict(result.records),
            size // max(samples, 1), main)


def bench_case(label: str, specs: Sequence[Any], workers: int, repeats: int) -> dict[str, Any]:
    """``repeats`` pairs, each an exploration run then the bare races of its samples, so
    a machine whose speed drifts (a shared host) shifts both sides of a ratio alike: the
    ratios are the medians of the pairs' ratios, with their range."""
    walls, cpus, mains, bare_walls, bare_cpus = [], [], [], [], []
    per_sample, jobs = 0, []
    with BarePool(workers) as bare:
        for _ in range(repeats):
            wall, cpu, records, per_sample, main = timed_exploration(specs, workers)
            jobs = [j for s in specs for j in jobs_of(records[s.name], s)]
            bare_wall, bare_cpu = bare.run(jobs)
            walls.append(wall)
            cpus.append(cpu)
            mains.append(main)
            bare_walls.append(bare_wall)
            bare_cpus.append(bare_cpu)
    ratios = [w / b for w, b in zip(walls, bare_walls)]
    cpu_ratios = [c / b for c, b in zip(cpus, bare_cpus)]
    return {"label": label, "samples": len(jobs), "wall": statistics.median(walls),
            "bare": statistics.median(bare_walls), "ratio": statistics.median(ratios),
            "ratio_range": (min(ratios), max(ratios)), "cpu": statistics.median(cpus),
            "bare_cpu": statistics.median(bare_cpus), "cpu_ratio": statistics.median(cpu_ratios),
            "cpu_ratio_range": (min(cpu_ratios), max(cpu_ratios)), "bytes": per_sample,
            "main_ms": statistics.median(mains) / len(jobs) * 1e3,
            "bare_ms": statistics.median(bare_cpus) / len(jobs) * 1e3}


def print_case(r: dict[str, Any], goal: float) -> None:
    lo, hi = r["ratio_range"]
    clo, chi = r["cpu_ratio_range"]
    print(f"  {r['label']:<28} {r['samples']:>6} samples | wall {r['wall']:6.2f} s vs bare "
          f"{r['bare']:6.2f} s: {r['ratio']:.2f}x ({lo:.2f}-{hi:.2f}) | CPU {r['cpu']:6.2f} s "
          f"vs bare {r['bare_cpu']:6.2f} s: {r['cpu_ratio']:.2f}x ({clo:.2f}-{chi:.2f}) | "
          f"goal <= {goal}x | log {r['bytes'] / 1024:.1f} kB/sample")
    print(f"  {'':<28} per sample: bare race {r['bare_ms']:.2f} ms CPU, the main process "
          f"(driver, explorers, embedded server's loop and store) {r['main_ms']:.2f} ms CPU")


# ------------------------------------------------------------------ start-up


def start_up(repeats: int, workers: int) -> tuple[float, float]:
    """Medians over ``repeats`` runs of ``racebound explore`` as a subprocess: seconds
    from the command's start to its first sample, and to the embedded server being
    ready (its JSON log's ``server_listening`` time)."""
    import json

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    firsts, readies = [], []
    for i in range(repeats + 1):  # the first run only warms the file cache
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.time()
            proc = subprocess.Popen(
                [sys.executable, "-m", "analysis", "explore", "--planner", "scalar",
                 "--boundary-points", "5", "--workers", str(workers), "--out", tmp],
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)
            proc.communicate(timeout=300)
            if proc.returncode != 0:
                raise SystemExit(f"racebound explore failed with exit code {proc.returncode}")
            if i == 0:
                continue
            import sqlite3

            with sqlite3.connect(Path(tmp) / "samples.sqlite") as conn:
                first = conn.execute("SELECT MIN(created_at) FROM samples").fetchone()[0]
            log = (Path(tmp) / "server.log").read_text().splitlines()
            ready = next(json.loads(line)["ts"] for line in log
                         if '"server_listening"' in line)
            firsts.append(first - t0)
            readies.append(_epoch(ready) - t0)
    return statistics.median(firsts), statistics.median(readies)


def _epoch(ts: Any) -> float:
    if isinstance(ts, (int, float)):
        return float(ts)
    from datetime import datetime

    return datetime.fromisoformat(re.sub("Z$", "+00:00", str(ts))).timestamp()


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--campaign", action="store_true",
                        help="also one rule set's 24 explorations (minutes)")
    parser.add_argument("--feature-blobs", action="store_true",
                        help="also the explorations that store every sample's features")
    parser.add_argument("--skip-startup", action="store_true")
    parser.add_argument("--campaign-only", action="store_true",
                        help="only the campaign (implies --campaign --skip-startup)")
    args = parser.parse_args(argv)


    from analysis.campaigns.campaign import PLANNERS, campaign_specs
    from sim.wire import METRICS
    from analysis.campaigns.explore import ExplorationSpec

    if args.campaign_only:
        args.campaign = args.skip_startup = True
    k = ExplorationSpec().config.lookahead
    loop_s, race_ms = machine_speed()
    print(f"machine: a pure-Python loop of 10 M additions {loop_s:.2f} s CPU; one scalar "
          f"inside_edge pass race {race_ms:.2f} ms CPU ({REFERENCE_RACE_MS} ms on the "
          "machine issue 15 was measured on); figures scale with these")
    us, samples = explorer_overhead_us(k)
    print(f"explorer alone (3-D sphere, paper parameters, look-ahead {k}): {samples} samples, "
          f"{us:.1f} us overhead per sample")
    costs = per_sample_costs_us()
    print("main-process work per sample, each piece alone (CPU us, caches warm):")
    for name, us in costs.items():
        print(f"  {us:7.1f}  {name}")
    print(f"  {sum(v for k, v in costs.items() if not k.startswith('(')):7.1f}  sum; the rest "
          "of the main process's per-sample CPU below: the explorer, the event loop's "
          "scheduling, the worker pool's IPC and running all that with caches cold after "
          "each race")
    print(f"explorations through an embedded server, {args.workers} race workers, look-ahead "
          f"{k}: {args.repeats} pairs of a run and the bare races of the same samples in "
          f"{args.workers} processes; medians of the pairs, (range) of their ratios")
    for planner in () if args.campaign_only else ("scalar", "vector"):
        spec = ExplorationSpec.of("inside_edge", planner, "pass")
        print_case(bench_case(f"inside_edge {planner} pass", [spec], args.workers,
                              args.repeats), 1.5)
        if args.feature_blobs:
            print_case(bench_case("  same, --feature-blobs", [spec.with_case(features=True)],
                                  args.workers, args.repeats), 1.5)
    if args.campaign:
        import sim

        specs = campaign_specs(tuple(sim.SCENARIOS), PLANNERS, METRICS, ExplorationSpec())
        print_case(bench_case(f"campaign, {len(specs)} explorations", specs, args.workers,
                              args.repeats), 1.3)
    if not args.skip_startup:
        first, ready = start_up(args.repeats, args.workers)
        print(f"racebound explore start-up (second run on, median of {args.repeats}): server "
              f"ready {ready:.2f} s, first sample {first:.2f} s after the command started "
              f"(goal: ready <= 1 s)")


if __name__ == "__main__":
    main()
