"""Cluster benchmark (issue 26): the cost of racing on a Dask cluster against the local
process pool on the same cores, and what that projects to on many workers.

Printed, medians of ``--repeats`` runs (each cluster run's own start-up and close
subtracted; the strict ratios subtract the pool's too):

1. start-up of ``local:N`` (scheduler, N workers with their warm race processes, client);
2. bulk races (the grid's shape, features off): races/s on the local pool and on the
   cluster with 1 race per Dask task, ``BATCH`` races per task (the runner's fallback
   path, ``direct=False``) and streamed to the workers (the runner's own path); the
   ratio is the cost per race of the cluster path; CPU per task (per race, streamed)
   of the driver (the client) and of the scheduler's process (``local:N`` runs it in a
   process of its own), the task rows' the scheduler cost the projection uses;
3. throughput with 1 and 2 workers (``local:1``, ``local:2``);
4. grid: ``run_grid`` of a 1000-race grid, local pool vs ``local:N``;
5. campaign: ``run_campaign`` (``--scenarios``: one scenario by default, all four for
   the paper campaign), the embedded server on the pool vs each exploration one task on
   ``local:N`` (``campaign --cluster``); goal <= 1.15x;
6. serve: the main job (one inside_edge vector pass exploration, paper parameters)
   through the embedded server on the pool vs on ``local:N``; goal <= 1.5x; the
   gateway's CPU per sample (and its scheduler process's);
7. a projection to 64 and 512 workers: races/s the workers could do, what the scheduler
   (1 / its CPU per task x races per task) and one gateway on the cluster (1 / its CPU
   per sample) can feed, and which binds;
8. cvxpy: a race of the cvxpy solver (``r`` of tens of ms) and the main job's
   exploration on it (``--cvxpy-points`` boundary points), pool vs ``local:N``, with
   the gateway's CPU per sample ``g`` and the workers one gateway feeds, ``r / g``.

    python bench/cluster.py [--repeats 3] [--workers 2] [--scenarios close_tail]
        [--parts bulk,grid,campaign,serve,cvxpy] [--cvxpy-points 60]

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


#: start-up seconds of every timed cluster runner started, in order
STARTS: list[float] = []
#: seconds each timed cluster runner's close took (its processes stopped), in order
CLOSES: list[float] = []
#: the same of every timed pool (the embedded server's race processes)
POOL_STARTS: list[float] = []
POOL_CLOSES: list[float] = []
#: CPU seconds of each timed cluster runner's scheduler process over its life
SCHEDULER_CPU: list[float] = []


def timed(runner: Any, starts: list[float], closes: list[float]) -> Any:
    """``runner``, its start-up recorded in ``starts`` and its close in ``closes`` (the
    runs that include them subtract them), and a local cluster's scheduler CPU in
    :data:`SCHEDULER_CPU` at its close."""
    start, close = runner.start, runner.close

    async def timed_start() -> None:
        t0 = time.perf_counter()
        await start()
        starts.append(time.perf_counter() - t0)

    async def timed_close(grace_s: float | None = None) -> None:
        if getattr(runner, "_cluster", None) is not None:
            SCHEDULER_CPU.append(scheduler_cpu(runner))
        t0 = time.perf_counter()
        await close(grace_s)
        closes.append(time.perf_counter() - t0)

    runner.start, runner.close = timed_start, timed_close
    return runner


def timed_runner(address: str, **kwargs: Any) -> Any:
    """A DaskRunner on ``address``, timed into :data:`STARTS` and :data:`CLOSES`."""
    from racebound.server.runners.cluster import DaskRunner

    return timed(DaskRunner(address, **kwargs), STARTS, CLOSES)


def timed_pool(workers: int, **kwargs: Any) -> Any:
    """A ProcessRunner of ``workers``, timed into :data:`POOL_STARTS` and
    :data:`POOL_CLOSES`."""
    from racebound.server.runners.pool import ProcessRunner

    return timed(ProcessRunner(workers, **kwargs), POOL_STARTS, POOL_CLOSES)


def scheduler_cpu(runner: Any) -> float:
    """CPU seconds the local cluster's scheduler process has used so far."""
    import psutil

    times = psutil.Process(runner._cluster.scheduler.process.pid).cpu_times()
    return float(times.user + times.system)


def median(xs: list[float]) -> float:
    return statistics.median(xs)


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def bulk_cases(n: int) -> list[Any]:
    from racebound.sim.case import DEFAULT_CASE

    return [DEFAULT_CASE.with_(weights=(1.0, (i % 97) / 97, (i % 89) / 89), metrics=())
            for i in range(n)]


async def race_all(runner: Any, cases: list[Any]) -> tuple[float, float, float]:
    """Wall, this process's and the scheduler's CPU seconds (0 for the pool) to race
    ``cases`` fed up to capacity."""
    t0, c0 = time.perf_counter(), time.process_time()
    s0 = scheduler_cpu(runner) if hasattr(runner, "scheduler") else 0.0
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
    s1 = scheduler_cpu(runner) if hasattr(runner, "scheduler") else 0.0
    return time.perf_counter() - t0, time.process_time() - c0, s1 - s0


def bulk(make: Callable[[], Any], cases: list[Any], repeats: int
         ) -> tuple[float, float, float, float]:
    """(start-up s, median wall s, median driver CPU s, median scheduler CPU s) of
    racing ``cases``."""
    async def main() -> tuple[float, list[tuple[float, float, float]]]:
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
    return (started, median([r[0] for r in runs]), median([r[1] for r in runs]),
            median([r[2] for r in runs]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--races", type=int, default=600)
    parser.add_argument("--scenarios", default="close_tail",
                        help="campaign scenarios (all four: the paper campaign)")
    parser.add_argument("--skip-campaign", action="store_true")
    parser.add_argument("--parts", default="bulk,grid,campaign,serve,cvxpy",
                        help="what to measure, comma-separated (default: all; the "
                             "projection needs bulk and serve)")
    parser.add_argument("--cvxpy-points", type=int, default=60,
                        help="boundary points of the cvxpy part's exploration")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if args.skip_campaign:
        parts.discard("campaign")
    from racebound.server.runners.cluster import BATCH, DaskRunner
    from racebound.server.runners.pool import ProcessRunner

    n, w = args.races, args.workers
    cases = bulk_cases(n)
    print(f"cluster bench: {w} workers, {n} races per bulk run, {args.repeats} repeats; "
          f"{load()}")

    if "bulk" not in parts:
        async def startup() -> float:
            t0 = time.perf_counter()
            runner = DaskRunner(f"local:{w}")
            await runner.start()
            took = time.perf_counter() - t0
            await runner.close()
            return took

        startb = median([asyncio.run(startup()) for _ in range(args.repeats)])
        print(f"start-up of local:{w} (scheduler, workers, warm race processes): "
              f"{startb:.2f} s")
    else:
        # 1-2: bulk races
        _, pool_s, _, _ = bulk(lambda: ProcessRunner(w, batch=8), cases, args.repeats)
        start1, one_s, one_cpu, one_sched = bulk(
            lambda: DaskRunner(f"local:{w}", batch=1, direct=False), cases, args.repeats)
        startb, many_s, many_cpu, many_sched = bulk(
            lambda: DaskRunner(f"local:{w}", direct=False), cases, args.repeats)
        _, call_s, call_cpu, call_sched = bulk(lambda: DaskRunner(f"local:{w}"), cases,
                                               args.repeats)
        tasks_one, tasks_many = n, -(-n // BATCH)
        print(f"start-up of local:{w} (scheduler, workers, warm race processes): "
              f"{median([start1, startb]):.2f} s")
        print("bulk races                      races/s   x pool   CPU/task: driver  scheduler")
        print(f"  local pool (batch 8)          {n / pool_s:8.0f}    1.00")
        print(f"  cluster, 1 race per task      {n / one_s:8.0f}    {one_s / pool_s:4.2f}   "
              f"{one_cpu / tasks_one * 1e3:13.2f} ms {one_sched / tasks_one * 1e3:7.2f} ms")
        print(f"  cluster, {BATCH} races per task    {n / many_s:8.0f}    {many_s / pool_s:4.2f}   "
              f"{many_cpu / tasks_many * 1e3:13.2f} ms {many_sched / tasks_many * 1e3:7.2f} ms")
        print(f"  cluster, streamed              {n / call_s:8.0f}    {call_s / pool_s:4.2f}   "
              f"{call_cpu / n * 1e3:13.2f} ms {call_sched / n * 1e3:7.2f} ms  (per race)")
        sched_cpu_task = one_sched / tasks_one

        # 3: 1 and 2 workers
        rates = {}
        for k in (1, 2):
            _, s, _, _ = bulk(lambda: DaskRunner(f"local:{k}"), cases, args.repeats)
            rates[k] = n / s
        print(f"throughput: local:1 {rates[1]:.0f} races/s, local:2 {rates[2]:.0f} races/s "
              f"({rates[2] / rates[1]:.2f}x)")

    # 4: grid
    if "grid" in parts:
        grid_part(args, w, startb)
    campaign_part(args, w, startb, parts)
    if "bulk" in parts and "serve" in parts:
        projection(pool_s / n * w, sched_cpu_task, gw_cpu)
    if "cvxpy" in parts:
        cvxpy_part(args, w)
    print(f"done; {load()}")


def grid_part(args: Any, w: int, startb: float) -> None:
    from racebound.analysis.campaigns.grid import (GRID_BATCH, PAPER_PLANNERS, GridSpec,
                                                   paper_axes, run_grid, runner_rows,
                                                   warm_up_cases)
    from racebound.sim.case import DEFAULT_CASE

    warm = warm_up_cases(PAPER_PLANNERS, DEFAULT_CASE.cost_structure)  # as local_runner

    grid = GridSpec(thetas=paper_axes(5), rules=("authors",))
    grid_times: dict[str, list[float]] = {"pool": [], "cluster": []}
    strict_pool: list[float] = []
    for _ in range(args.repeats):
        for mode in ("pool", "cluster"):
            with tempfile.TemporaryDirectory() as tmp:
                runner = runner_rows(
                    (lambda: timed_pool(w, warm_up=warm, batch=GRID_BATCH))
                    if mode == "pool" else lambda: timed_runner(f"local:{w}"))
                done = run_grid(tmp, grid, features=False, runner=runner, progress=False)
                # start-up and close are inside run_grid: the cluster's subtracted (the
                # issue's figure), and the pool's too for the strict one
                grid_times[mode].append(done.elapsed_s - (STARTS[-1] + CLOSES[-1]
                                                          if mode == "cluster" else 0))
                if mode == "pool":
                    strict_pool.append(grid_times["pool"][-1] - POOL_STARTS[-1]
                                       - POOL_CLOSES[-1])
    races_n = done.ran
    g_pool, g_cl = median(grid_times["pool"]), median(grid_times["cluster"])
    print(f"grid ({races_n} races, no features): pool {g_pool:.2f} s, cluster {g_cl:.2f} s "
          f"(its start-up {median(STARTS[-args.repeats:]):.2f} s and close "
          f"{median(CLOSES[-args.repeats:]):.2f} s subtracted) = {g_cl / g_pool:.2f}x; "
          f"the pool's start-up and close subtracted too: "
          f"{g_cl / median(strict_pool):.2f}x")


def campaign_part(args: Any, w: int, startb: float, parts: set[str]) -> None:
    """5-6: campaign and serve (the pool's embedded server against the cluster)."""
    from racebound.analysis.campaigns.campaign import campaign_specs, run_campaign
    from racebound.analysis.campaigns.explore import ExplorationSpec

    def timed_campaign(cluster: Any) -> tuple[float, int]:
        specs = campaign_specs(args.scenarios.split(","), ("scalar", "vector"),
                               ("pass", "bounds", "collision"), ExplorationSpec(),
                               ("authors",))
        with tempfile.TemporaryDirectory() as tmp:
            summary = run_campaign(Path(tmp), specs, workers=None if cluster else w,
                                   quiet=True, cluster=cluster)
            import sqlite3

            db = Path(tmp) / "campaign" / "explorations" / "samples.sqlite"
            count = sqlite3.connect(db).execute("select count(*) from samples").fetchone()[0]
        return summary["elapsed_s"], count

    if "campaign" in parts:
        times: dict[str, list[float]] = {"pool": [], "cluster": []}
        for _ in range(args.repeats):
            times["pool"].append(timed_campaign(None)[0])
            t, samples = timed_campaign(lambda: timed_runner(f"local:{w}"))
            times["cluster"].append(t - STARTS[-1] - CLOSES[-1])
        c_pool, c_cl = median(times["pool"]), median(times["cluster"])
        print(f"campaign ({args.scenarios}: {samples} samples; each exploration one task): "
              f"pool {c_pool:.1f} s, cluster {c_cl:.1f} s (start-up and close subtracted) = "
              f"{c_cl / c_pool:.2f}x (goal <= 1.15x); {load()}")

    if "serve" not in parts:
        return
    res = serve_runs(ExplorationSpec(), w, args.repeats)
    global gw_cpu
    # the projection's gateway is one on a cluster: its own CPU per sample there
    gw_cpu = res["gw_cluster"]
    print(f"serve, the main job ({res['samples']} samples): embedded server "
          f"{res['pool']:.1f} s, on local:{w} {res['cluster']:.1f} s (start-up and close subtracted) = "
          f"{res['cluster'] / res['pool']:.2f}x (goal <= 1.5x); gateway CPU per sample "
          f"{res['gw_pool'] * 1e3:.2f} ms (pool), {gw_cpu * 1e3:.2f} ms (cluster; its "
          f"scheduler process {res['sched'] * 1e3:.2f} ms, start-up included); {load()}")
    print(f"  serve, each run on local:{w} against the embedded run just before it: "
          + ", ".join(f"{x:.2f}x" for x in res["pairs"]) + f" (median {median(res['pairs']):.2f}x)")
    print(f"  serve, start-up and close: local:{w} {res['cluster_startup']:.2f} s and "
          f"{res['cluster_close']:.2f} s (subtracted), the pool's start-up "
          f"{res['pool_startup']:.2f} s; with the pool's subtracted too: "
          f"{res['strict']:.2f}x")


def serve_runs(spec: Any, w: int, repeats: int) -> dict[str, Any]:
    """The exploration ``spec`` through the embedded server on the pool and on
    ``local:w``, ``repeats`` times each, in turns: median wall times (the cluster's
    start-up and close subtracted), the pairs' ratios, the strict ratio, the gateway's
    CPU per sample on each and the scheduler process's."""
    from racebound.analysis.campaigns.explore import run_explore

    serve: dict[str, list[float]] = {"pool": [], "cluster": []}
    cpu: dict[str, list[float]] = {"pool": [], "cluster": []}
    sched: list[float] = []
    strict: list[float] = []
    samples = 1
    for _ in range(repeats):
        for mode in ("pool", "cluster"):
            with tempfile.TemporaryDirectory() as tmp:
                c0 = time.process_time()
                record, _, _, elapsed = run_explore(
                    spec, Path(tmp), (), None, quiet=True,
                    runner=(lambda: timed_runner(f"local:{w}")) if mode == "cluster"
                    else lambda: timed_pool(w))
                samples = record.sample_count + record.unused
                # the cluster's start-up and close subtracted (the figure), and
                # the pool's too for the strict one
                serve[mode].append(elapsed - (STARTS[-1] + CLOSES[-1] if mode == "cluster"
                                              else 0))
                if mode == "pool":
                    strict.append(serve["pool"][-1] - POOL_STARTS[-1] - POOL_CLOSES[-1])
                cpu[mode].append(time.process_time() - c0)
                if mode == "cluster":
                    sched.append(SCHEDULER_CPU[-1])
    return {"samples": samples, "pool": median(serve["pool"]),
            "cluster": median(serve["cluster"]),
            "pairs": sorted(c / p for p, c in zip(serve["pool"], serve["cluster"])),
            "strict": median(serve["cluster"]) / median(strict),
            "pool_startup": median(POOL_STARTS[-repeats:]),
            "cluster_startup": median(STARTS[-repeats:]),
            "cluster_close": median(CLOSES[-repeats:]),
            "gw_pool": median(cpu["pool"]) / samples,
            "gw_cluster": median(cpu["cluster"]) / samples,
            "sched": median(sched) / samples}


def cvxpy_part(args: Any, w: int) -> None:
    """8: the cvxpy solver (``r`` of tens of ms): one race's time, and the main job's
    exploration on it (fewer boundary points: ``--cvxpy-points``) through the embedded
    server on the pool and on ``local:w``, with the gateway's CPU per sample, and the
    workers one gateway can feed, ``W_max = r / g``."""
    from racebound.analysis.campaigns.explore import ExplorationSpec
    from racebound.sembas_client.config import DEFAULT_LOOKAHEAD, ExplorerConfig
    from racebound.server.runners.pool import ProcessRunner

    cases = [c.with_(planner="vector", solver="cvxpy") for c in bulk_cases(8 * w)]
    _, wall, _, _ = bulk(lambda: ProcessRunner(w), cases, args.repeats)
    race_s = wall / len(cases) * w
    spec = ExplorationSpec.of(solver="cvxpy", config=ExplorerConfig.with_lookahead(
        DEFAULT_LOOKAHEAD, boundary_points=args.cvxpy_points))
    res = serve_runs(spec, w, args.repeats)
    g = res["gw_cluster"]
    print(f"cvxpy: a race {race_s * 1e3:.1f} ms on one core; the main job on it "
          f"({args.cvxpy_points} boundary points, {res['samples']} samples): embedded server "
          f"{res['pool']:.1f} s, on local:{w} {res['cluster']:.1f} s = "
          f"{res['cluster'] / res['pool']:.2f}x (pairs "
          + ", ".join(f"{x:.2f}x" for x in res["pairs"])
          + f"); gateway CPU per sample {res['gw_pool'] * 1e3:.2f} ms (pool), "
          f"{g * 1e3:.2f} ms (cluster) -> one gateway feeds W_max = r / g = "
          f"{race_s / g:.0f} workers; {load()}")


#: a gateway's CPU per sample on the cluster (s), set by campaign_part's serve runs
gw_cpu = 0.0


def projection(race_s: float, sched_cpu_task: float, gw: float) -> None:
    """7: races/s that 64 and 512 workers could do against what the scheduler and one
    gateway can feed (``race_s``: one race on one core, as measured in the pool)."""
    from racebound.server.runners.cluster import BATCH

    print(f"projection (a race {race_s * 1e3:.2f} ms; scheduler {sched_cpu_task * 1e3:.2f} ms "
          f"CPU per task; gateway {gw * 1e3:.2f} ms CPU per sample):")
    for workers in (64, 512):
        want = workers / race_s
        sched = BATCH / sched_cpu_task
        gate = 1 / gw
        bind = min(("workers", want), ("scheduler", sched), ("one gateway", gate),
                   key=lambda kv: kv[1])
        print(f"  {workers:4d} workers could race {want:9.0f}/s; the scheduler feeds "
              f"{sched:9.0f}/s at {BATCH} races per task; one gateway {gate:7.0f}/s -> "
              f"{bind[0]} binds ({bind[1]:.0f}/s)")


if __name__ == "__main__":
    main()
