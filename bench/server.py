"""Server throughput and latency against a local ``racebound serve`` subprocess.

For 1, 4 and 16 concurrent clients (each keeps one request outstanding) prints
samples/s and latency percentiles, beside the bare in-process race time, so the
server's own overhead (protocol, validation, IPC to the pool, logging, SQLite commit)
is visible; repeats for each ``--workers`` value to show scaling. Before that, the
server's own CPU per answered run through the in-process transport (a race, a cache
hit), and its own work per request without sockets, piece by piece.

    python bench/server.py [--requests 400] [--workers 1 2] [--workload full|short]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from websockets.asyncio.client import connect

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WORKLOADS = {"full": [], "short": ["pass"]}


def in_process_race_ms(metrics: list[str], n: int) -> np.ndarray:
    from racebound.server.runners.worker import race
    from racebound.sim.case import RaceCase

    race(RaceCase(metrics=tuple(metrics)))
    times = []
    for i in range(n):
        case = RaceCase(weights=(1.0, 0.25 + 1e-3 * (i % 50), 0.25), metrics=tuple(metrics))
        t0 = time.perf_counter()
        race(case)
        times.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(times)


def store_commit_ms(n: int = 200) -> float:
    from racebound.server import open_store
    from racebound.server.store import Sample
    from racebound.sim.case import DEFAULT_CASE
    from racebound.sim.wire import Outcome

    with tempfile.TemporaryDirectory() as d, open_store(Path(d) / "w.sqlite") as store:
        t0 = time.perf_counter()
        for i in range(n):
            store.record([Sample(
                id=Sample.new_id(), created_at=time.time(), cache_key="k", fingerprint="f",
                client="c", request_id=str(i), exploration=None, phase=None,
                case=DEFAULT_CASE, decided=("pass",), stopped_early=False,
                outcome=Outcome(True, False, False, 1.0, 0.5, (1.0, 1.0, 1.0), 0),
                duration_ms=1.0)])
        return (time.perf_counter() - t0) / n * 1e3


def own_work_us(n: int = 300) -> dict[str, float]:
    """The server's own per-request work, no sockets or processes: parse and validate the
    frame, build the cache key, sample and result frame, format the log line, commit the
    row (SQLite, one transaction each). Median microseconds per part."""
    import io
    import logging

    from racebound.server import open_store
    from racebound.server import protocol as P
    from racebound.server.connections import Connection
    from racebound.server.core import Run, new_sample, result_message
    from racebound.server.limits import DEFAULT_LIMITS
    from racebound.server.logs import JsonFormatter
    from racebound.server.runners.worker import race
    from racebound.server.store import Sample
    from racebound.sim import wire
    from racebound.sim.case import DEFAULT_CASE

    catalog = P.Catalog.from_registries()
    out = race(DEFAULT_CASE)
    conn: Connection[str] = Connection("c", "c", "127.0.0.1", 0.0)
    handler = logging.StreamHandler(io.StringIO())
    handler.setFormatter(JsonFormatter())
    parts: dict[str, list[float]] = {"parse+validate": [], "sample+frame": [], "log": [],
                                     "commit": []}
    with tempfile.TemporaryDirectory() as d, open_store(Path(d) / "own.sqlite") as store:
        for i in range(n):
            frame = json.dumps({"type": "run", "id": f"r{i}", "scenario": "inside_edge",
                                "planner": "scalar", "weights": [1.0, 0.25 + 1e-4 * i, 0.25],
                                "exploration": "bench", "phase": "BE"})
            t0 = time.perf_counter()
            req = P.parse_message(frame, DEFAULT_LIMITS)
            case = P.check_run(req, catalog, DEFAULT_LIMITS)  # type: ignore[arg-type]
            t1 = time.perf_counter()
            run = Run(conn, req, case, "f", case.key("f"), 0.0)  # type: ignore[arg-type]
            sample = new_sample(run, out, Sample.new_id(), time.time())
            wire.encode(result_message(req.id, sample))  # type: ignore[union-attr]
            t2 = time.perf_counter()
            handler.emit(logging.LogRecord("racebound.server", logging.INFO, __file__, 0,
                                           "sample", None, None))
            t3 = time.perf_counter()
            store.record([sample])
            t4 = time.perf_counter()
            for name, a, b in (("parse+validate", t0, t1), ("sample+frame", t1, t2),
                               ("log", t2, t3), ("commit", t3, t4)):
                parts[name].append((b - a) * 1e6)
    return {k: float(np.median(v)) for k, v in parts.items()}


async def _answered(end: Any, n: int, tag: str, no_cache: bool, window: int = 16) -> float:
    """CPU microseconds of this process per answered run, ``window`` runs in flight."""
    room = asyncio.Semaphore(window)
    t0 = time.process_time()

    async def send() -> None:
        for i in range(n):
            await room.acquire()
            await end.send(json.dumps({
                "type": "run", "id": f"{tag}{i}", "scenario": "inside_edge",
                "planner": "scalar", "metrics": ["pass"], "no_cache": no_cache,
                "weights": [1.0, 0.25 + 1e-4 * (i % 400), 0.25]}))
    sender = asyncio.create_task(send())
    for _ in range(n):
        reply = json.loads(await end.recv())
        assert reply["type"] == "result", reply
        room.release()
    await sender
    return (time.process_time() - t0) / n * 1e6


def server_cpu_per_run(repeats: int = 3) -> dict[str, float]:
    """The embedded server's main-process CPU per answered run (the service core, the
    store and the transport, with the client's few microseconds; the races run in 2
    worker processes and are not counted) through the in-process transport: a race
    (``no_cache``) and a cache hit. Medians of ``repeats`` batches, microseconds."""
    from racebound.server import running_server

    async def main() -> dict[str, float]:
        out: dict[str, list[float]] = {"race": [], "cache hit": []}
        with tempfile.TemporaryDirectory() as d:
            async with running_server(Path(d) / "cpu.sqlite", workers=2) as srv:
                end = srv.connect_local()
                await _answered(end, 400, "warm", True)  # warm, and fills the cache
                for r in range(repeats):
                    out["race"].append(await _answered(end, 800, f"r{r}-", True))
                    out["cache hit"].append(await _answered(end, 400, f"h{r}-", False))
                await end.close()
        return {k: float(np.median(v)) for k, v in out.items()}

    return asyncio.run(main())


def start_server(workers: int, store: Path) -> tuple[subprocess.Popen[bytes], str]:
    log = store.with_suffix(".log")
    with open(log, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "racebound", "serve", "--port", "0",
                                 "--workers", str(workers), "--store", str(store),
                                 "--log-level", "WARNING"],
                                stderr=fh, stdout=subprocess.DEVNULL, cwd=ROOT)
    # WARNING level hides the listening line (INFO is noisy): find the port in /proc, then
    # poll /healthz until it says ready (the server listens before its pool is warm).
    import urllib.error
    import urllib.request

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        port = _listening_port(proc.pid)
        if port:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=5):
                    return proc, f"ws://127.0.0.1:{port}/v1"
            except (urllib.error.URLError, OSError):
                pass  # 503 starting (HTTPError is a URLError), or not accepting yet
        if proc.poll() is not None:
            raise RuntimeError(log.read_text())
        time.sleep(0.05)
    raise TimeoutError("server did not start")


def _listening_port(pid: int) -> int | None:
    """The TCP port ``pid`` listens on (Linux /proc)."""
    try:
        inodes = {os.readlink(f"/proc/{pid}/fd/{fd}")[8:-1]
                  for fd in os.listdir(f"/proc/{pid}/fd")
                  if os.readlink(f"/proc/{pid}/fd/{fd}").startswith("socket:")}
        for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
            parts = line.split()
            if parts[3] == "0A" and parts[9] in inodes:  # 0A = LISTEN
                return int(parts[1].split(":")[1], 16)
    except OSError:
        return None
    return None


async def client(url: str, n: int, c: int, metrics: list[str]) -> tuple[list[float], list[float]]:
    lat, race = [], []
    async with connect(url, compression=None) as ws:
        for i in range(n):
            msg = {"type": "run", "id": f"{c}-{i}", "scenario": "inside_edge",
                   "planner": "scalar", "weights": [1.0, 0.25 + 1e-3 * (i % 50), 0.25 + 1e-4 * c],
                   "metrics": metrics, "no_cache": True}
            t0 = time.perf_counter()
            await ws.send(json.dumps(msg))
            reply = json.loads(await ws.recv())
            lat.append((time.perf_counter() - t0) * 1e3)
            assert reply["type"] == "result", reply
            race.append(reply["elapsed_ms"])
    return lat, race


async def measure(url: str, clients: int, total: int, metrics: list[str]) -> dict[str, float]:
    await asyncio.gather(*(client(url, 5, 900 + c, metrics) for c in range(clients)))  # warm
    per = max(1, total // clients)
    t0 = time.perf_counter()
    out = await asyncio.gather(*(client(url, per, c, metrics) for c in range(clients)))
    wall = time.perf_counter() - t0
    lat = np.concatenate([o[0] for o in out])
    race = np.concatenate([o[1] for o in out])
    return {"clients": clients, "n": len(lat), "rate": len(lat) / wall,
            "p50": float(np.percentile(lat, 50)), "p90": float(np.percentile(lat, 90)),
            "p99": float(np.percentile(lat, 99)), "race_p50": float(np.median(race))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=400, help="per client-count setting")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--clients", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--workload", choices=WORKLOADS, default="full")
    args = ap.parse_args()
    metrics = WORKLOADS[args.workload]
    bare = in_process_race_ms(metrics, 300)
    bare_p50 = float(np.median(bare))
    print(f"workload: scalar planner, inside_edge, "
          f"{'full 30-round race' if not metrics else 'stop when pass decided'}, no_cache")
    print(f"cores: {os.cpu_count()}  in-process race: median {bare_p50:.2f} ms, "
          f"mean {bare.mean():.2f} ms (1 core: {1e3 / bare.mean():.0f} races/s)")
    print(f"SQLite commit (WAL, synchronous=NORMAL), one row per transaction: "
          f"{store_commit_ms():.3f} ms")
    own = own_work_us()
    total = sum(own.values())
    print("server's own work per request, no sockets (median us): " + ", ".join(
        f"{k} {v:.0f}" for k, v in own.items()) + f"; total {total:.0f} us = "
        f"{100 * total / (1e3 * bare_p50):.1f}% of the race (the rest of the round-trip "
        "overhead below is websocket transport, the event loop and worker IPC)")
    cpu = server_cpu_per_run()
    print("embedded server's CPU per answered run, in-process transport, 16 in flight, 2 "
          "workers (median us): " + ", ".join(f"{k} {v:.0f}" for k, v in cpu.items()))
    rates: dict[int, dict[int, float]] = {}
    for workers in args.workers:
        with tempfile.TemporaryDirectory() as d:
            proc, url = start_server(workers, Path(d) / "bench.sqlite")
            try:
                print(f"\n--workers {workers}")
                print(f"{'clients':>7} {'samples/s':>10} {'p50 ms':>8} {'p90 ms':>8} "
                      f"{'p99 ms':>8} {'worker race p50':>16} {'overhead p50':>13}")
                for clients in args.clients:
                    r = asyncio.run(measure(url, clients, args.requests, metrics))
                    rates.setdefault(workers, {})[clients] = r["rate"]
                    over = r["p50"] - r["race_p50"]
                    print(f"{clients:>7} {r['rate']:>10.1f} {r['p50']:>8.2f} {r['p90']:>8.2f} "
                          f"{r['p99']:>8.2f} {r['race_p50']:>13.2f} ms {over:>6.2f} ms "
                          f"({100 * over / bare_p50:.0f}%)")
            finally:
                proc.terminate()
                proc.wait(30)
    if len(rates) > 1:
        lo, hi = min(rates), max(rates)
        print("\nscaling samples/s --workers " + f"{hi} / {lo}: " + ", ".join(
            f"{c} clients x{rates[hi][c] / rates[lo][c]:.2f}" for c in args.clients))
    print("overhead = client round-trip p50 - race time measured inside the worker p50 (includes queueing when clients > workers), "
          "as % of the in-process race median")


if __name__ == "__main__":
    main()
