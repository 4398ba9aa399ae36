"""Campaign throughput over a farm: samples per second with 1, 2 and 4 servers, as local
processes and as containers.

    python bench/farm.py [--servers 1,2,4] [--mode both|local|containers] [--repeat 3]
                         [--workers-per-server 1] [--store postgres|sqlite]
                         [--explorations 8] [--boundary-points 30] [--window 4]

For each server count N a fresh farm is started and the same campaign of short
explorations runs ``--repeat`` times through :func:`sembas_client.remote.explore_remote`
(the campaign client) with caching off, so every sample is a real race logged in the
store; the median samples/s is printed, with the ratio to one server of the same mode.
Start-up is not timed.

- ``local``: ``analysis.farm.topology.Farm``, N ``racebound serve`` subprocesses on loopback on
  one store (``--store postgres``: a throwaway local PostgreSQL; ``sqlite``: one file).
- ``containers``: the farm's images under podman (build them first: ``.ci/farm
  images``): one ``postgres:15`` container and N ``racebound:latest`` server containers
  on a private network, each server published on a loopback port; the client runs here.

With one race worker per server, race workers = servers, so on a machine with C cores
expect the ratio to flatten beyond C servers.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.campaigns.explore import ExplorationSpec
from analysis.farm.topology import Farm, wait_healthy
from sembas_client.config import ExplorerConfig
from sembas_client.explorer import Explorer
from sembas_client.remote import RemoteExploration, explore_remote
from server.pg_local import free_port
from sim.wire import METRICS

SCENARIOS = ("inside_edge", "outside_edge", "close_tail", "far_tail")
APP_IMAGE = "localhost/racebound:latest"
PG_IMAGE = "docker.io/library/postgres:15"
PREFIX = "racebound-bench"
TOKEN = "racebound-bench"


def campaign_specs(count: int, boundary_points: int) -> list[ExplorationSpec]:
    config = ExplorerConfig(boundary_points=boundary_points, max_global_samples=100,
                            max_samples=10 * boundary_points, seed=11)
    combos = [(sc, m) for m in METRICS for sc in SCENARIOS]
    return [ExplorationSpec.of(scenario=sc, planner="scalar", metric=m, features=False,
                            config=config) for sc, m in combos[:count]]


def run_campaign(urls: Sequence[str], specs: Sequence[ExplorationSpec], window: int,
                 token: str | None) -> tuple[int, float, list[int]]:
    """(samples, seconds, answered per server) for one campaign."""
    explorations = [RemoteExploration(s.name, Explorer(s.config, s.domain),
                                      {**s.request_fields(), "no_cache": True}, s.metric)
                    for s in specs]
    t0 = time.perf_counter()
    result = asyncio.run(explore_remote(explorations, urls, window=window, token=token))
    elapsed = time.perf_counter() - t0
    if result.failures:
        raise SystemExit(f"campaign had failed races: {result.failures}")
    answered = [s.answered for s in result.servers]
    return sum(answered), elapsed, answered


@contextlib.contextmanager
def local_farm(servers: int, workers: int, store: str) -> Iterator[tuple[list[str], None]]:
    with tempfile.TemporaryDirectory(prefix="bench-farm-") as tmp:
        with Farm(servers, postgres=store == "postgres", workers_per_server=workers,
                  run_dir=Path(tmp)) as farm:
            yield farm.urls, None


def podman(*args: str, check: bool = True) -> str:
    done = subprocess.run(["podman", *args], capture_output=True, text=True, timeout=300,
                          check=False)
    if check and done.returncode != 0:
        raise SystemExit(f"podman {' '.join(args[:3])}: {done.stderr.strip()}")
    return done.stdout.strip()


def remove_containers() -> None:
    names = podman("ps", "-a", "--filter", f"name=^{PREFIX}-", "--format", "{{.Names}}",
                   check=False).split()
    if names:
        podman("rm", "-f", "-v", "-t", "5", *names, check=False)
    podman("network", "rm", "-f", f"{PREFIX}-net", check=False)


@contextlib.contextmanager
def container_farm(servers: int, workers: int, _store: str
                   ) -> Iterator[tuple[list[str], str]]:
    """A PostgreSQL container and N server containers, published on loopback ports."""
    remove_containers()
    podman("network", "create", f"{PREFIX}-net")
    try:
        store = f"{PREFIX}-store"
        podman("run", "-d", "--name", store, "--network", f"{PREFIX}-net",
               "-e", "POSTGRES_USER=racebound", "-e", "POSTGRES_PASSWORD=racebound",
               "-e", "POSTGRES_DB=racebound", PG_IMAGE)
        deadline = time.monotonic() + 120
        while subprocess.run(["podman", "exec", store, "pg_isready", "-U", "racebound",
                              "-d", "racebound"], capture_output=True,
                             check=False).returncode != 0:
            if time.monotonic() > deadline:
                raise SystemExit("the store container did not become ready")
            time.sleep(0.5)  # orchestration polling, bounded by the deadline
        dsn = f"postgresql://racebound:racebound@{store}:5432/racebound"
        ports = [free_port() for _ in range(servers)]
        for i, port in enumerate(ports, 1):
            podman("run", "-d", "--name", f"{PREFIX}-server-{i}", "--network",
                   f"{PREFIX}-net", "-p", f"127.0.0.1:{port}:8765",
                   "-e", f"RACEBOUND_STORE={dsn}", "-e", f"RACEBOUND_WORKERS={workers}",
                   "-e", f"RACEBOUND_TOKEN={TOKEN}", "--restart", "on-failure",
                   APP_IMAGE, "racebound", "serve", "--host", "0.0.0.0", "--port", "8765")
        sick = wait_healthy([f"http://127.0.0.1:{p}/healthz" for p in ports], 300)
        if sick:
            raise SystemExit(f"server containers not healthy: {sick}")
        yield [f"ws://127.0.0.1:{p}/v1" for p in ports], TOKEN
    finally:
        remove_containers()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--servers", default="1,2,4")
    p.add_argument("--mode", choices=("both", "local", "containers"), default="both")
    p.add_argument("--workers-per-server", type=int, default=1)
    p.add_argument("--store", choices=("sqlite", "postgres"), default="postgres",
                   help="store of the local farm (containers: always a PostgreSQL container)")
    p.add_argument("--explorations", type=int, default=8)
    p.add_argument("--boundary-points", type=int, default=30)
    p.add_argument("--window", type=int, default=4, help="requests in flight per server")
    p.add_argument("--repeat", type=int, default=3, help="campaigns per point (median kept)")
    args = p.parse_args()
    counts = [int(c) for c in args.servers.split(",")]
    modes = ["local", "containers"] if args.mode == "both" else [args.mode]
    if "containers" in modes:
        if shutil.which("podman") is None:
            raise SystemExit("containers mode needs podman (.ci/farm installs it)")
        if subprocess.run(["podman", "image", "exists", APP_IMAGE], check=False).returncode:
            raise SystemExit(f"no {APP_IMAGE} image: build it with `.ci/farm images`")
    specs = campaign_specs(args.explorations, args.boundary_points)
    print(f"cores {os.cpu_count()}, load {os.getloadavg()[0]:.1f}, {len(specs)} explorations "
          f"(scalar planner, no cache, no features), {args.workers_per_server} race "
          f"worker(s) per server, window {args.window}, median of {args.repeat} campaigns")
    print(f"{'mode':<22} {'servers':>7} {'samples':>8} {'seconds':>8} {'samples/s':>10} "
          f"{'ratio':>6}  per-server (median run)")
    for mode in modes:
        label = f"local ({args.store})" if mode == "local" else "containers (postgres)"
        farm = local_farm if mode == "local" else container_farm
        base = None
        for n in counts:
            with farm(n, args.workers_per_server, args.store) as (urls, token):
                runs = [run_campaign(urls, specs, args.window, token)
                        for _ in range(args.repeat)]
            rates = [s / e for s, e, _ in runs]
            rate = statistics.median(rates)
            samples, elapsed, answered = runs[rates.index(
                min(rates, key=lambda r: abs(r - rate)))]
            base = base or rate
            print(f"{label:<22} {n:>7} {samples:>8} {elapsed:>8.2f} {rate:>10.1f} "
                  f"{rate / base:>6.2f}  {answered}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
