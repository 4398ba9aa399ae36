"""Cluster benchmark (issue 26): the cost of racing on a Dask cluster against the local
process pool on the same cores, and what that projects to on many workers.

Printed, medians of ``--repeats`` runs (cluster start-up measured apart, not counted):

1. start-up of ``local:N`` (scheduler, N workers with their warm race processes, client);
2. bulk races (the grid's shape, features off): races/s on the local pool and on the
   cluster with 1 race per task and ``BATCH`` races per task; the ratio is the cost per
   race of the cluster path, and the driver's CPU per task (client + the local cluster's
   scheduler, which runs in this process) is the scheduler cost the projection uses;
3. throughput with 1 and 2 workers (``local:1``, ``local:2``);
4. grid: ``run_grid`` of a small grid, local pool vs ``local:N``;
5. campaign: ``run_campaign`` (``--scenarios``: one scenario by default, all four for
   the paper campaign) embedded server on the pool vs on ``local:N``; goal <= 1.15x;
6. serve: the main job (one inside_edge vector pass exploration, paper parameters)
   through the embedded server on the pool vs on ``local:N``; goal <= 1.5x; the
   gateway's CPU per sample;
7. a projection to 64 and 512 workers: races/s the workers could do, what the scheduler
   (1 / its CPU per task x races per task) and one gateway (1 / its CPU per sample) can
   feed, and which binds.

    python bench/cluster.py [--repeats 3] [--workers 2] [--scenarios close_tail]

On a shared machine the figures are noisy: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def median(xs: list[float]) -> float:
    return statistics.median(xs)


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def bulk_cases(n: int) -> list[Any]:
    from sim.case import DEFAULT_CASE

    return [DEFAULT_CASE.with_(weights=(1.0, (i % 97) / 97, (i % 89) / 89), metrics=())
            for i in range(n)]


async def race_all(runner: Any, cases: list[Any]) -> tuple[float, float]:
    """Wall and this process's CPU seconds to race ``cases`` fed up to capacity."""
    from server.runners.batch import BACKLOG  # noqa: F401 -- same feeding rule as run_cases

    t0, c0 = time.perf_counter(), time.process_time()
    todo = list(cases)
    pending: set[asyncio.Future[Any]] = set()
    while todo or pending:
        room = runner.capacity - len(pending)
        if todo and room > 0:
            batch, todo = todo[:room], todo[room:]
            pending.update(runner.submit(batch, features="blob"))
        done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
        for f in done:
            f.result()
    return time.perf_counter() - t0, time.process_time() - c0


def bulk(make: Callable[[], Any], cases: list[Any], repeats: int) -> tuple[float, float, float]:
    """(start-up s, median wall s, median driver CPU s) of racing ``cases``."""
    async def main() -> tuple[float, list[tuple[float, float]]]:
        t0 = time.perf_counter()
        runner = make()
        await runner.start()
        started = time.perf_counter() - t0
        try:
            await race_all(runner, cases[:20])  # first tasks: connections, imports
            runs = [await race_all(runner, cases) for _ in range(repeats)]
        finally:
            await runner.close()
        return started, runs

    started, runs = asyncio.run(main())
    return started, median([w for w, _ in runs]), median([c for _, c in runs])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--races", type=int, default=600)
    parser.add_argument("--scenarios", default="close_tail",
                        help="campaign scenarios (all four: the paper campaign)")
    parser.add_argument("--skip-campaign", action="store_true")
    args = parser.parse_args()
    from server.runners.cluster import BATCH, DaskRunner
    from server.runners.pool import ProcessRunner

    n, w = args.races, args.workers
    cases = bulk_cases(n)
    print(f"cluster bench: {w} workers, {n} races per bulk run, {args.repeats} repeats; "
          f"{load()}")

    # 1-2: bulk races
    _, pool_s, _ = bulk(lambda: ProcessRunner(w, batch=8), cases, args.repeats)
    start1, one_s, one_cpu = bulk(lambda: DaskRunner(f"local:{w}", batch=1), cases,
                                  args.repeats)
    startb, many_s, many_cpu = bulk(lambda: DaskRunner(f"local:{w}"), cases, args.repeats)
    tasks_one, tasks_many = n, -(-n // BATCH)
    print(f"start-up of local:{w} (scheduler, workers, warm race processes): "
          f"{median([start1, startb]):.2f} s")
    print("bulk races                      races/s   x pool   driver CPU/task")
    print(f"  local pool (batch 8)          {n / pool_s:8.0f}    1.00")
    print(f"  cluster, 1 race per task      {n / one_s:8.0f}    {one_s / pool_s:4.2f}   "
          f"{one_cpu / tasks_one * 1e3:6.2f} ms")
    print(f"  cluster, {BATCH} races per task    {n / many_s:8.0f}    {many_s / pool_s:4.2f}   "
          f"{many_cpu / tasks_many * 1e3:6.2f} ms")
    sched_cpu_task = one_cpu / tasks_one

    # 3: 1 and 2 workers
    rates = {}
    for k in (1, 2):
        _, s, _ = bulk(lambda: DaskRunner(f"local:{k}"), cases, args.repeats)
        rates[k] = n / s
    print(f"throughput: local:1 {rates[1]:.0f} races/s, local:2 {rates[2]:.0f} races/s "
          f"({rates[2] / rates[1]:.2f}x)")

    # 4: grid
    from analysis.grid import GridSpec, local_runner, paper_axes, run_grid, runner_rows

    grid = GridSpec(thetas=paper_axes(3), rules=("authors",))
    grid_times: dict[str, list[float]] = {"pool": [], "cluster": []}
    for _ in range(args.repeats):
        for mode in ("pool", "cluster"):
            with tempfile.TemporaryDirectory() as tmp:
                runner = (local_runner(w)[0] if mode == "pool"
                          else runner_rows(lambda: DaskRunner(f"local:{w}")))
                done = run_grid(tmp, grid, features=False, runner=runner, progress=False)
                # the cluster's start-up is inside run_grid: subtracted as measured above
                grid_times[mode].append(done.elapsed_s - (startb if mode == "cluster" else 0))
    races_n = done.ran
    g_pool, g_cl = median(grid_times["pool"]), median(grid_times["cluster"])
    print(f"grid ({races_n} races, no features): pool {g_pool:.2f} s, cluster {g_cl:.2f} s "
          f"(start-up subtracted) = {g_cl / g_pool:.2f}x; per race "
          f"{g_pool / races_n * 1e3:.2f} / {g_cl / races_n * 1e3:.2f} ms")

    # 5-6: campaign and serve (the embedded server, on the pool or the cluster)
    from analysis.campaign import campaign_specs, run_campaign
    from analysis.explore import ExplorationSpec, run_explore

    def timed_campaign(runner: Any) -> tuple[float, int]:
        specs = campaign_specs(args.scenarios.split(","), ("scalar", "vector"),
                               ("pass", "bounds", "collision"), ExplorationSpec(),
                               ("authors",))
        with tempfile.TemporaryDirectory() as tmp:
            summary = run_campaign(Path(tmp), specs, workers=None if runner else w,
                                   quiet=True, runner=runner)
            import sqlite3

            db = Path(tmp) / "campaign" / "explorations" / "samples.sqlite"
            count = sqlite3.connect(db).execute("select count(*) from samples").fetchone()[0]
        return summary["elapsed_s"], count

    if not args.skip_campaign:
        times: dict[str, list[float]] = {"pool": [], "cluster": []}
        for _ in range(args.repeats):
            times["pool"].append(timed_campaign(None)[0])
            t, samples = timed_campaign(lambda: DaskRunner(f"local:{w}"))
            times["cluster"].append(t - startb)
        c_pool, c_cl = median(times["pool"]), median(times["cluster"])
        print(f"campaign ({args.scenarios}: {samples} samples): pool {c_pool:.1f} s, cluster "
              f"{c_cl:.1f} s (start-up subtracted) = {c_cl / c_pool:.2f}x (goal <= 1.15x)")

    spec1 = ExplorationSpec()
    serve: dict[str, list[float]] = {"pool": [], "cluster": []}
    cpu: dict[str, list[float]] = {"pool": [], "cluster": []}
    samples1 = 1
    for _ in range(args.repeats):
        for mode in ("pool", "cluster"):
            with tempfile.TemporaryDirectory() as tmp:
                c0 = time.process_time()
                record, _, _, elapsed = run_explore(
                    spec1, Path(tmp), (), None if mode == "cluster" else w, quiet=True,
                    runner=(lambda: DaskRunner(f"local:{w}")) if mode == "cluster" else None)
                samples1 = record.sample_count + record.unused
                serve[mode].append(elapsed - (startb if mode == "cluster" else 0))
                cpu[mode].append(time.process_time() - c0)
    s_pool, s_cl = median(serve["pool"]), median(serve["cluster"])
    gw_cpu = median(cpu["pool"]) / samples1
    print(f"serve, the main job ({samples1} samples): embedded server {s_pool:.1f} s, on "
          f"local:{w} {s_cl:.1f} s (start-up subtracted) = {s_cl / s_pool:.2f}x (goal <= 1.5x);"
          f" gateway CPU per sample {gw_cpu * 1e3:.2f} ms (pool), "
          f"{(median(cpu['cluster']) / samples1) * 1e3:.2f} ms (cluster: with the scheduler)")

    # 7: projection
    race_s = pool_s / n * w  # one race on one core, as measured in the pool
    print(f"projection (a race {race_s * 1e3:.2f} ms; scheduler {sched_cpu_task * 1e3:.2f} ms "
          f"CPU per task; gateway {gw_cpu * 1e3:.2f} ms CPU per sample):")
    for workers in (64, 512):
        want = workers / race_s
        sched = BATCH / sched_cpu_task
        gate = 1 / gw_cpu
        bind = min(("workers", want), ("scheduler", sched), ("one gateway", gate),
                   key=lambda kv: kv[1])
        print(f"  {workers:4d} workers could race {want:9.0f}/s; the scheduler feeds "
              f"{sched:9.0f}/s at {BATCH} races per task; one gateway {gate:7.0f}/s -> "
              f"{bind[0]} binds ({bind[1]:.0f}/s)")
    print(f"done; {load()}")


if __name__ == "__main__":
    main()
