"""Soak: 32 clients of mixed valid and hostile traffic against a ``racebound serve``
subprocess for a bounded time, then the books are checked.

Valid clients keep runs pipelined (short and full races, scalar and vector, both rule
sets, repeats that hit the cache); hostile clients send deep nesting, invalid Unicode,
NUL, bad JSON, binary and oversized frames, unknown types and rule sets, floods past the
in-flight limit, bad tokens and query strings at the handshake, idle websocket
connections from other loopback addresses, and raw TCP connections that never finish a
handshake. A newcomer connects every few seconds with one request; its wait is the fair
share figure. Printed: requests answered, errors by code, p50/p99 latency of valid runs,
the newcomer's wait, server RSS (main process and with its workers) at start and end,
samples in the store against results acknowledged (must be equal), and the log's
tracebacks outside internal errors (must be 0).

    python bench/soak.py                 # 60 s
    python bench/soak.py --duration 20
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import itertools
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import websockets
from websockets.asyncio.client import ClientConnection, connect

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "soak-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CLIENTS = 32
VALID = 20  # the rest are hostile


class Books:
    def __init__(self) -> None:
        self.answered = 0
        self.codes: collections.Counter[str] = collections.Counter()
        self.http: collections.Counter[int] = collections.Counter()
        self.latency_ms: list[float] = []
        self.newcomer_ms: list[float] = []
        self.acknowledged: set[str] = set()
        self.unanswered = 0
        self.closes: collections.Counter[str] = collections.Counter()

    def reply(self, msg: dict[str, Any]) -> None:
        self.answered += 1
        if msg.get("type") == "result":
            self.codes["result"] += 1
            self.acknowledged.add(msg["sample_id"])
        elif msg.get("type") == "error":
            self.codes[str(msg.get("code"))] += 1
        else:
            self.codes[str(msg.get("type"))] += 1


def rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def tree_rss_kb(pid: int) -> int:
    """RSS of ``pid`` and its descendants (the workers, via the forkserver)."""
    children: dict[int, list[int]] = collections.defaultdict(list)
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
                children[ppid].append(int(entry))
            except (OSError, ValueError, IndexError):
                pass
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        total += rss_kb(p)
        todo.extend(children.get(p, []))
    return total


def run_frame(rid: str, rnd: random.Random) -> dict[str, Any]:
    planner = rnd.choice(["scalar"] * 4 + ["vector"])
    full = rnd.random() < 0.3
    return {"type": "run", "id": rid, "scenario": rnd.choice(["inside_edge", "outside_edge"]),
            "planner": planner,
            "weights": [1.0, round(rnd.choice([0.25, rnd.uniform(0, 1)]), 3),
                        round(rnd.uniform(0, 1), 2)],
            "metrics": [] if full else ["pass"], "rules": rnd.choice(["authors", "corrected"]),
            "exploration": "soak", "phase": "valid"}


async def valid_client(url: str, c: int, stop: float, books: Books) -> None:
    rnd = random.Random(c)
    ids = itertools.count()
    while time.monotonic() < stop:
        try:
            async with connect(url, additional_headers=AUTH, max_size=2**22) as ws:
                sent: dict[str, float] = {}
                while time.monotonic() < stop or sent:
                    while len(sent) < 4 and time.monotonic() < stop:
                        rid = f"v{c}-{next(ids)}"
                        await ws.send(json.dumps(run_frame(rid, rnd)))
                        sent[rid] = time.perf_counter()
                    if not sent:
                        break
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                    t0 = sent.pop(msg.get("id"), None)
                    books.reply(msg)
                    if msg["type"] == "result" and t0 is not None:
                        books.latency_ms.append((time.perf_counter() - t0) * 1e3)
                return
        except (websockets.exceptions.ConnectionClosed, OSError, asyncio.TimeoutError) as exc:
            books.closes[type(exc).__name__] += 1
            books.unanswered += len(sent)


HOSTILE_FRAMES: list[str | bytes] = [
    "[" * 8000 + "]" * 8000,
    '{"a": ' * 3000 + "1" + "}" * 3000,
    '{"type": "run", "id": "deep", "scenario": "inside_edge", "planner": "scalar", '
    '"weights": ' + "[" * 60 + "]" * 60 + "}",
    json.dumps({"type": "ping", "id": "\ud800"}),
    json.dumps({"type": "run", "id": "\udfff", "scenario": "inside_edge", "planner": "scalar",
                "weights": [1, 0.25, 0.25]}),
    json.dumps({"type": "run", "id": "n\u0000ul", "scenario": "inside_edge",
                "planner": "scalar", "weights": [1, 0.25, 0.25]}),
    '{"type": "run", ',
    b"\x00\x01binary",
    "x" * 20000,
    '{"type": "launch", "id": "u"}',
    json.dumps({"type": "run", "id": "r", "scenario": "inside_edge", "planner": "scalar",
                "weights": [1, 0.25, 0.25], "rules": "paper"}),
    json.dumps({"type": "run", "id": "w", "scenario": "inside_edge", "planner": "scalar",
                "weights": [1e9, 0.25, 0.25]}),
    '{"type": "run", "id": "nan", "weights": [NaN]}',
    json.dumps({"type": "describe", "id": "d", "extra": 1}),
]


async def hostile_frames(url: str, stop: float, books: Books) -> None:
    while time.monotonic() < stop:
        try:
            async with connect(url, additional_headers=AUTH, max_size=2**22) as ws:
                for frame in HOSTILE_FRAMES:
                    await ws.send(frame)
                    books.reply(json.loads(await asyncio.wait_for(ws.recv(), 30)))
        except (websockets.exceptions.ConnectionClosed, OSError, asyncio.TimeoutError) as exc:
            books.closes[type(exc).__name__] += 1


async def flooder(url: str, c: int, stop: float, books: Books) -> None:
    """64 runs at once on one connection (the limit is 32): the rest are ``busy``."""
    n = itertools.count()
    rnd = random.Random(1000 + c)
    while time.monotonic() < stop:
        try:
            async with connect(url, additional_headers=AUTH, max_size=2**22) as ws:
                ids = [f"f{c}-{next(n)}" for _ in range(64)]
                for rid in ids:
                    await ws.send(json.dumps(run_frame(rid, rnd) | {"metrics": ["pass"]}))
                for _ in ids:
                    books.reply(json.loads(await asyncio.wait_for(ws.recv(), 120)))
        except (websockets.exceptions.ConnectionClosed, OSError, asyncio.TimeoutError) as exc:
            books.closes[type(exc).__name__] += 1


async def raw_http(port: int, request: bytes, books: Books) -> None:
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
    except OSError:
        books.http[0] += 1
        return
    try:
        writer.write(request)
        await writer.drain()
        head = await asyncio.wait_for(reader.read(4096), 15)
        status = int(head.split(b" ", 2)[1]) if head.startswith(b"HTTP/") else 0
        books.http[status] += 1
    except (OSError, asyncio.TimeoutError, ValueError, IndexError):
        books.http[0] += 1
    finally:
        writer.close()


def upgrade(path: str, *headers: bytes) -> bytes:
    return (f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
            "Sec-WebSocket-Version: 13\r\n").encode() + b"".join(h + b"\r\n" for h in headers) \
        + b"\r\n"


async def handshake_abuse(port: int, stop: float, books: Books) -> None:
    requests = [upgrade("/v1", "Authorization: Bearer t\u00f6k\u00e9n".encode()),
                upgrade("/v1", f"Authorization: Bearer {TOKEN}".encode(),
                        f"Authorization: Bearer {TOKEN}".encode()),
                upgrade("/v1?x=1", f"Authorization: Bearer {TOKEN}".encode()),
                upgrade("/nowhere"), b"GET /v1 HTTP/9.9\r\n\r\n", b"\x16\x03\x01garbage\r\n\r\n"]
    while time.monotonic() < stop:
        await asyncio.gather(*(raw_http(port, r, books) for r in requests))
        # connections that never send anything, closed at once or left to time out
        socks = []
        for _ in range(10):
            try:
                socks.append(await asyncio.open_connection("127.0.0.1", port))
            except OSError:
                books.http[0] += 1
        for i, (_, w) in enumerate(socks):
            if i % 2:
                w.close()
        await asyncio.sleep(0.5)  # pacing of this abuser, not synchronisation
        for _, w in socks:
            w.close()


async def idler(url: str, address: str, stop: float, books: Books) -> None:
    """Hold up to 60 idle connections from one address (the limit per address is 32),
    opening more as the server closes them."""
    held: list[ClientConnection] = []
    try:
        while time.monotonic() < stop:
            held = [ws for ws in held if ws.state.name == "OPEN"]
            try:
                held.append(await connect(url, additional_headers=AUTH,
                                          local_addr=(address, 0), ping_interval=None))
            except websockets.exceptions.InvalidStatus as exc:
                books.http[exc.response.status_code] += 1
                await asyncio.sleep(0.2)  # pacing
            except OSError:
                books.http[0] += 1
            if len(held) >= 60:
                await asyncio.sleep(0.2)  # pacing
    finally:
        await asyncio.gather(*(ws.close() for ws in held), return_exceptions=True)


async def newcomer(url: str, stop: float, books: Books) -> None:
    """Every 3 s a new connection with one request: its wait is the fair-share figure."""
    n = itertools.count()
    rnd = random.Random(99)
    while time.monotonic() < stop:
        await asyncio.sleep(3.0)  # the probe's period
        t0 = time.perf_counter()
        try:
            async with connect(url, additional_headers=AUTH, open_timeout=30) as ws:
                await ws.send(json.dumps(run_frame(f"new-{next(n)}", rnd) | {"no_cache": True}))
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
            books.reply(msg)
            if msg["type"] == "result":
                books.newcomer_ms.append((time.perf_counter() - t0) * 1e3)
        except (websockets.exceptions.WebSocketException, OSError, asyncio.TimeoutError) as exc:
            books.closes[f"newcomer {type(exc).__name__}"] += 1


async def soak(url: str, port: int, duration: float, books: Books) -> None:
    stop = time.monotonic() + duration
    tasks = [valid_client(url, c, stop, books) for c in range(VALID)]
    hostile = CLIENTS - VALID
    tasks += [hostile_frames(url, stop, books) for _ in range(4)]
    tasks += [flooder(url, c, stop, books) for c in range(2)]
    tasks += [handshake_abuse(port, stop, books) for _ in range(2)]
    tasks += [idler(url, f"127.0.0.{2 + i}", stop, books) for i in range(hostile - 8)]
    tasks.append(newcomer(url, stop, books))
    await asyncio.gather(*tasks)


def wait_ready(log: Path, proc: subprocess.Popen[bytes]) -> dict[str, Any]:
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if '"server_listening"' in line:
                return dict(json.loads(line))
        if proc.poll() is not None:
            raise RuntimeError(log.read_text()[-3000:])
        time.sleep(0.1)
    raise TimeoutError("server not ready")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of traffic (<= 600)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    if not 0 < args.duration <= 600:
        ap.error("--duration must be in (0, 600]")
    with tempfile.TemporaryDirectory(prefix="racebound-soak-") as tmp:
        store, log = Path(tmp) / "soak.sqlite", Path(tmp) / "soak.log"
        with open(log, "wb") as fh:
            proc = subprocess.Popen(
                [sys.executable, "-m", "racebound", "serve", "--port", "0", "--workers",
                 str(args.workers), "--store", str(store), "--token", TOKEN],
                stdout=subprocess.DEVNULL, stderr=fh, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        try:
            ready = wait_ready(log, proc)
            url, port = ready["url"], int(ready["url"].rsplit(":", 1)[1].split("/")[0])
            time.sleep(1.0)  # let the workers settle before the first RSS reading
            rss0, tree0 = rss_kb(proc.pid), tree_rss_kb(proc.pid)
            books = Books()
            t0 = time.monotonic()
            asyncio.run(asyncio.wait_for(soak(url, port, args.duration, books),
                                         args.duration + 240))
            elapsed = time.monotonic() - t0
            rss1, tree1 = rss_kb(proc.pid), tree_rss_kb(proc.pid)

            async def final() -> tuple[dict[str, Any], dict[str, Any]]:
                async with connect(url, additional_headers=AUTH) as ws:
                    await ws.send(json.dumps(run_frame("final", random.Random(7))))
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                    books.reply(msg)
                    await ws.send('{"type": "stats", "id": "s"}')
                    return msg, json.loads(await asyncio.wait_for(ws.recv(), 30))
            last, stats = asyncio.run(final())
            with urllib.request.urlopen(ready["health"], timeout=10) as resp:
                health = resp.status
        finally:
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(120)
        sys.path.insert(0, str(ROOT))
        from racebound.server import open_store

        with open_store(store) as s:
            stored = {x.id for x in s.samples()}
        events = [json.loads(x) for x in log.read_text().splitlines() if x.startswith("{")]
        stray = [e for e in events if "exc" in e and e["event"] != "internal_error"]
        internal = sum(e["event"] == "internal_error" for e in events)
        evicted = sum(e["event"] == "connection_evicted" for e in events)
        rejected = collections.Counter(e.get("reason") for e in events
                                       if e["event"] == "connection_rejected")
        never = log.read_text().count("never retrieved")

    lat = np.array(books.latency_ms) if books.latency_ms else np.array([np.nan])
    new = np.array(books.newcomer_ms) if books.newcomer_ms else np.array([np.nan])
    print(f"soak: {CLIENTS} clients ({VALID} valid, {CLIENTS - VALID} hostile) for "
          f"{elapsed:.1f} s, {args.workers} workers")
    print(f"requests answered (frames): {books.answered}  ({books.answered / elapsed:.0f}/s)")
    print("replies by code: " + ", ".join(f"{k} {v}" for k, v in books.codes.most_common()))
    print("handshake answers by HTTP status (0 = dropped): " +
          ", ".join(f"{k} {v}" for k, v in sorted(books.http.items())))
    print(f"valid run latency: p50 {np.percentile(lat, 50):.1f} ms, p99 "
          f"{np.percentile(lat, 99):.1f} ms ({len(books.latency_ms)} results)")
    print(f"newcomer's single request (connect + answer): median {np.median(new):.1f} ms, "
          f"max {np.max(new):.1f} ms ({len(books.newcomer_ms)} probes)")
    print(f"server RSS: main {rss0 / 1024:.1f} -> {rss1 / 1024:.1f} MB; with workers "
          f"{tree0 / 1024:.1f} -> {tree1 / 1024:.1f} MB")
    equal = stored == books.acknowledged
    print(f"samples in store {len(stored)} vs results acknowledged {len(books.acknowledged)}: "
          f"{'equal' if equal else 'DIFFERENT'}"
          + ("" if equal else f" (store only {len(stored - books.acknowledged)}, "
                              f"acked only {len(books.acknowledged - stored)})"))
    print(f"idle connections evicted for room: {evicted}; handshakes refused: "
          f"{dict(rejected)}")
    print(f"requests lost with a dropped connection: {books.unanswered}; "
          f"connection ends: {dict(books.closes)}")
    print(f"after the soak: health {health}, a new run -> {last['type']}, stats "
          f"samples_stored {stats.get('samples_stored')}; exit code after SIGTERM {code}")
    print(f"log: internal_error {internal}, tracebacks elsewhere {len(stray)}, "
          f"'never retrieved' {never}")
    if not equal or stray or never or code != 0 or last["type"] != "result":
        sys.exit(1)


if __name__ == "__main__":
    main()
