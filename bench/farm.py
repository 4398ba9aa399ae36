"""Campaign throughput over a local farm: samples per second with 1, 2 and 4 servers.

    python bench/farm.py [--servers 1,2,4] [--workers-per-server 1] [--store sqlite|postgres]
                         [--explorations 8] [--boundary-points 30] [--repeat 1]

Each point starts a fresh ``racebound farm`` (``analysis.farm.Farm``: real ``racebound
serve`` subprocesses on loopback sharing one store), runs the same campaign of short
explorations through :func:`sembas_client.remote.explore_remote` with caching off (every
sample is a real race, logged in the store), and reports samples per second and the
ratio to one server. Server start-up is not timed. With one race worker per server,
total race workers = servers, so on a machine with C cores expect the ratio to flatten
beyond C servers.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.explore import ExplorationSpec
from analysis.farm import Farm
from sembas_client.config import ExplorerConfig
from sembas_client.explorer import Explorer
from sembas_client.remote import RemoteExploration, explore_remote

SCENARIOS = ("inside_edge", "outside_edge", "close_tail", "far_tail")


def campaign_specs(count: int, boundary_points: int) -> list[ExplorationSpec]:
    config = ExplorerConfig(boundary_points=boundary_points, max_global_samples=100,
                            max_samples=10 * boundary_points, seed=11)
    combos = [(sc, m) for m in ("pass", "bounds", "collision") for sc in SCENARIOS]
    return [ExplorationSpec(scenario=sc, planner="scalar", metric=m, features=False,
                            config=config) for sc, m in combos[:count]]


def run_point(servers: int, workers: int, store: str, specs: list[ExplorationSpec],
              window: int) -> tuple[int, float, list[int]]:
    """(samples, seconds, answered per server) for one campaign on a fresh farm."""
    with tempfile.TemporaryDirectory(prefix="bench-farm-") as tmp:
        farm = Farm(servers, postgres=store == "postgres", workers_per_server=workers,
                    run_dir=Path(tmp))
        with farm:
            explorations = [RemoteExploration(s.name, Explorer(s.config, s.domain),
                                              {**s.request_fields(), "no_cache": True},
                                              s.metric) for s in specs]
            t0 = time.perf_counter()
            result = asyncio.run(explore_remote(explorations, farm.urls, window=window))
            elapsed = time.perf_counter() - t0
    if result.errors:
        raise SystemExit(f"campaign failed: {result.errors}")
    answered = [s.answered for s in result.servers]
    return sum(answered), elapsed, answered


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--servers", default="1,2,4")
    p.add_argument("--workers-per-server", type=int, default=1)
    p.add_argument("--store", choices=("sqlite", "postgres"), default="sqlite")
    p.add_argument("--explorations", type=int, default=8)
    p.add_argument("--boundary-points", type=int, default=30)
    p.add_argument("--window", type=int, default=4, help="requests in flight per server")
    p.add_argument("--repeat", type=int, default=1, help="runs per point (best is kept)")
    args = p.parse_args()
    counts = [int(c) for c in args.servers.split(",")]
    specs = campaign_specs(args.explorations, args.boundary_points)
    print(f"cores {os.cpu_count()}, {len(specs)} explorations (scalar planner, no cache, "
          f"no features), {args.workers_per_server} race worker(s) per server, "
          f"store {args.store}, window {args.window}")
    print(f"{'servers':>7} {'samples':>8} {'seconds':>8} {'samples/s':>10} {'ratio':>6}  "
          f"per-server")
    base = None
    for n in counts:
        best = None
        for _ in range(args.repeat):
            samples, elapsed, answered = run_point(n, args.workers_per_server, args.store,
                                                   specs, args.window)
            if best is None or samples / elapsed > best[0] / best[1]:
                best = (samples, elapsed, answered)
        assert best is not None
        rate = best[0] / best[1]
        base = base or rate
        print(f"{n:>7} {best[0]:>8} {best[1]:>8.2f} {rate:>10.1f} {rate / base:>6.2f}  "
              f"{best[2]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
