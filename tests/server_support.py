"""Helpers for the server tests: a real server on a loopback port, run in a background
thread with its own event loop (so tests stay plain functions using ``asyncio.run``),
and a ``racebound serve`` subprocess whose URL is read from its JSON log."""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import os
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any, Callable, Coroutine, Iterator

import pytest

from websockets.asyncio.client import connect

from server import Limits, running_server
from server.app import RaceServer
from server.connections import Connections

#: The short per-race workload of the suite: scalar planner, stop once "pass" is decided.
FAST = {"scenario": "inside_edge", "planner": "scalar", "metrics": ["pass"]}


#: A race far over 0.05 s on any machine: the vector planner on the cvxpy reference solver
#: under the corrected rules solves 28 programs (~0.7 s); races on the compiled kernels
#: take 1-2 ms, too close to any limit a test could set, and over before a
#: second frame of the same client arrives.
SLOW_RACE: dict[str, Any] = {"planner": "vector", "solver": "cvxpy", "rules": "corrected",
                             "metrics": [], "features": True, "no_cache": True}


def run_msg(rid: str, weights: list[float] | None = None, **fields: Any) -> dict[str, Any]:
    return {"type": "run", "id": rid, **FAST, "weights": [1.0, 0.25, 0.25] if weights is None else weights, **fields}


def live_by_address(conns: Connections[Any]) -> dict[str, int]:
    """A server's open connections not being evicted, per address (what its limits
    bound)."""
    return dict(collections.Counter(c.address for c in conns.open if not c.evicted))


def worker_pids(srv: RaceServer) -> list[int]:
    """The pids of a server's race worker processes (none before its runner started, or
    for an in-process runner). The server tells its users no pids, so the tests that
    kill a worker read them from its runner."""
    runner = srv._runner
    return [] if runner is None else runner.pids


def alive(pid: int) -> bool:
    """The process ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def go(coro: Any, timeout: float = 60) -> Any:
    """Run ``coro`` on a fresh event loop, bounded by ``timeout`` (s)."""
    return asyncio.run(asyncio.wait_for(coro, timeout))


def health(url: str) -> tuple[int, dict[str, Any]]:
    """GET a health URL: (HTTP status, its JSON body), error statuses included."""
    try:
        with urllib.request.urlopen(url, timeout=5) as resp:
            return resp.status, json.loads(resp.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


async def ask(url: str, *messages: dict[str, Any]) -> list[dict[str, Any]]:
    """Send each message on one connection and read its reply before the next (60 s
    each), so the replies are in the order of the messages."""
    async with connect(url) as ws:
        out = []
        for m in messages:
            await ws.send(json.dumps(m))
            out.append(json.loads(await asyncio.wait_for(ws.recv(), 60)))
        return out


class ServerThread:
    """``with ServerThread(store_path, ...) as st: st.url`` — a running server."""

    def __init__(self, store: Any, **options: Any) -> None:
        self.store, self.options = store, options
        self.srv: RaceServer | None = None
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, daemon=True)

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve())

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        try:
            async with running_server(self.store, **self.options) as srv:
                self.srv = srv
                self._started.set()
                await self._stop.wait()
        except BaseException as exc:  # surfaced to the test thread
            self._error = exc
            self._started.set()

    def __enter__(self) -> "ServerThread":
        self._thread.start()
        if not self._started.wait(120):
            raise TimeoutError("server did not start within 120 s")
        if self._error is not None:
            raise self._error
        return self

    def call(self, fn: Callable[[], Coroutine[Any, Any, Any]], timeout: float = 30) -> Any:
        """Run a coroutine function on the server's loop (to inspect or drive it)."""
        return asyncio.run_coroutine_threadsafe(fn(), self._loop).result(timeout)

    def stop(self, timeout: float = 60) -> None:
        if self._thread.is_alive() and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(timeout)
            assert not self._thread.is_alive(), "server did not stop"

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def url(self) -> str:
        assert self.srv is not None
        return self.srv.url


def server_fixture(**options: Any) -> Any:
    """A module-scoped ``server`` fixture: one :class:`ServerThread` with ``options`` on a
    fresh SQLite store (``server.store``), shared by the module's tests."""

    @pytest.fixture(scope="module")
    def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
        with ServerThread(tmp_path_factory.mktemp("server") / "samples.sqlite", **options) as st:
            yield st
    return server


def start_subprocess(store: Path | str, *extra: str, env: dict[str, str] | None = None,
                     timeout: float = 120, log: Path | None = None, until: str = "server_listening",
                     new_session: bool = False
                     ) -> tuple[subprocess.Popen[bytes], dict[str, Any], Path]:
    """Start ``racebound serve`` (``python -m analysis serve``) on a free port; returns (process, the ``until`` log
    line, log path). Waits (bounded) for that line (default: ``server_listening``, i.e.
    ready; ``server_starting`` = listening, not ready yet). ``store`` may be a SQLite
    path or a URL (then give ``log``). ``new_session`` puts the server in its own
    process group (its pid is the group id)."""
    if log is None:
        assert isinstance(store, Path)
        log = store.with_suffix(".log")
    fh = open(log, "wb")
    proc = subprocess.Popen([sys.executable, "-m", "analysis", "serve", "--port", "0", "--store",
                             str(store), *extra], stdout=subprocess.DEVNULL, stderr=fh,
                            env={**os.environ, **(env or {})}, cwd=str(log.parent),
                            start_new_session=new_session)
    fh.close()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if f'"{until}"' in line:
                return proc, json.loads(line), log
        if proc.poll() is not None:
            raise RuntimeError(f"server exited {proc.returncode}: {log.read_text()[-2000:]}")
        time.sleep(0.05)  # polling a log file for readiness, bounded by the deadline
    proc.kill()
    raise TimeoutError("server subprocess did not report listening")


class LogCapture(logging.Handler):
    """``with LogCapture() as logs:`` every record of the server's logger (websockets'
    included) as the JSON line the server would write, in ``logs.lines``."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        from server.logs import JsonFormatter

        self.setFormatter(JsonFormatter())
        self.lines: list[str] = []
        self._lock2 = threading.Lock()

    def emit(self, record: logging.LogRecord) -> None:
        line = self.format(record)
        with self._lock2:
            self.lines.append(line)

    def events(self) -> list[dict[str, Any]]:
        with self._lock2:
            return [json.loads(line) for line in self.lines]

    def __enter__(self) -> "LogCapture":
        from server.logs import logger

        self._level = logger.level
        logger.setLevel(logging.INFO)
        logger.addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        from server.logs import logger

        logger.removeHandler(self)
        logger.setLevel(self._level)


def log_events(log: Path) -> list[dict[str, Any]]:
    out = []
    for line in log.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


SMALL = Limits(max_in_flight_per_connection=8, max_in_flight_total=64)


def stream_then_kill(url: str, proc: "subprocess.Popen[bytes]", kill_after: int,
                     window: int = 8) -> list[dict[str, Any]]:
    """Keep ``window`` runs in flight (short and full races, some logging features) and
    SIGKILL ``proc`` once ``kill_after`` results arrived, requests still in flight.
    Returns every result received before the connection died."""
    import signal

    import websockets
    from websockets.asyncio.client import connect

    received: list[dict[str, Any]] = []

    async def stream() -> None:
        async with connect(url) as ws:
            sent = 0
            try:
                while True:
                    while sent - len(received) < window:
                        await ws.send(json.dumps(run_msg(
                            f"k{sent}", [1.0, 0.01 * (sent % 97), 0.3],
                            metrics=["pass"] if sent % 3 else [], features=sent % 5 == 0,
                            no_cache=True)))
                        sent += 1
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
                    assert msg["type"] == "result", msg
                    received.append(msg)
                    if len(received) == kill_after:
                        os.kill(proc.pid, signal.SIGKILL)
            except (websockets.exceptions.ConnectionClosed, OSError):
                pass

    try:
        asyncio.run(asyncio.wait_for(stream(), 90))
    finally:
        proc.kill()
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert len(received) >= kill_after
    return received
