"""``racebound farm``: the docker-compose topology as local processes, and the compose
campaign's entry point.

``racebound farm up --servers N`` starts N ``racebound serve`` processes on loopback
sharing one sample store (a SQLite file by default, a PostgreSQL DSN with ``--store``,
or a throwaway local PostgreSQL with ``--postgres``), waits until each answers
``/healthz``, prints their URLs and stops them all cleanly on Ctrl-C or SIGTERM.

``racebound farm campaign`` finds the servers (``--server URL`` repeatable, or every
address a DNS name resolves to, as compose's service-name DNS gives every replica), waits
for their health, then runs ``racebound campaign`` over all of them and ``racebound
report`` on the run directory. The compose ``campaign`` service runs exactly this.

``racebound farm check RUN_DIR`` checks what such a campaign left: finished
explorations, the report, answers from every server, every recorded sample in the store
(``--store``), and equal results to another run of the same campaign (``--same-as``).
``.ci/farm`` runs it against the containers.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Self

from sim.wire import PATH, TOKEN_ENV

from analysis.errors import FarmError

#: The command that runs a racebound subcommand with this interpreter (the same code
#: as the ``racebound`` script, without depending on the script being on PATH).
RACEBOUND = (sys.executable, "-m", "analysis")


@dataclass
class FarmServer:
    """One ``racebound serve`` child: its process, URL (once listening) and log file."""

    index: int
    process: subprocess.Popen[bytes]
    log_path: Path
    url: str | None = None
    listening: threading.Event = field(default_factory=threading.Event)


def _follow(server: FarmServer, stream: IO[bytes]) -> None:
    """Copy the child's structured log to its file; note its URL when it listens."""
    with open(server.log_path, "ab") as out:
        for line in stream:
            out.write(line)
            out.flush()
            if not server.listening.is_set() and b'"server_listening"' in line:
                try:
                    server.url = str(json.loads(line)["url"])
                except (ValueError, KeyError):
                    pass
                server.listening.set()
    server.listening.set()  # EOF: the child died; whoever waits finds url None


def health_url(ws_url: str) -> str:
    """The ``/healthz`` URL of the server behind a websocket URL."""
    return ws_url.replace("ws://", "http://", 1).rsplit("/", 1)[0] + "/healthz"


def healthy(url: str, timeout_s: float = 2.0) -> bool:
    """Whether ``GET /healthz`` answers 200."""
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as reply:
            return int(reply.status) == 200
    except (OSError, urllib.error.URLError, ValueError):
        return False


def wait_healthy(health_urls: Sequence[str], timeout_s: float) -> list[str]:
    """Poll each health URL until it answers 200 or the deadline passes; returns the
    ones still unhealthy (empty on success)."""
    deadline = time.monotonic() + timeout_s
    pending = list(health_urls)
    while pending and time.monotonic() < deadline:
        pending = [u for u in pending if not healthy(u)]
        if pending:
            time.sleep(0.1)  # orchestration polling, bounded by the deadline
    return pending


class Farm:
    """N local servers on one store. ``start()`` returns once every server is healthy;
    ``stop()`` sends SIGTERM (graceful drain), kills stragglers and stops the local
    PostgreSQL if this farm started one. Usable as a context manager."""

    def __init__(self, servers: int, *, store: str | None = None, postgres: bool = False,
                 base_port: int = 0, workers_per_server: int | None = None,
                 host: str = "127.0.0.1", run_dir: Path | None = None,
                 token: str | None = None, startup_timeout_s: float = 180.0, stop_timeout_s: float = 60.0) -> None:
        if servers < 1:
            raise FarmError(f"a farm needs at least one server, not {servers}")
        if postgres and store is not None:
            raise FarmError("a farm's store is a given store or a local PostgreSQL, not both")
        if not 0 <= base_port <= 65535 - servers:
            raise FarmError(f"base port {base_port} leaves no room for {servers} servers "
                            "below 65536")
        self.count, self.store, self.postgres = servers, store, postgres
        self.base_port, self.workers, self.host = base_port, workers_per_server, host
        self.run_dir = run_dir or Path("runs") / f"farm-{time.strftime('%Y%m%d-%H%M%S')}"
        self.token = token
        self.startup_timeout_s, self.stop_timeout_s = startup_timeout_s, stop_timeout_s
        self.servers: list[FarmServer] = []
        self._pg: Any = None

    @property
    def urls(self) -> list[str]:
        return [s.url for s in self.servers if s.url is not None]

    def serve_command(self, index: int) -> list[str]:
        """The ``racebound serve`` argv of server ``index`` (0-based)."""
        port = self.base_port + index if self.base_port else 0
        argv = [*RACEBOUND, "serve", "--host", self.host, "--port", str(port)]
        if self.store is not None:
            argv += ["--store", self.store]
        if self.workers is not None:
            argv += ["--workers", str(self.workers)]
        return argv

    def start(self) -> list[str]:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.postgres:
            from server.pg_local import start_local_postgres

            self._pg = start_local_postgres()
            self.store = self._pg.create_database("racebound")
        elif self.store is None:
            self.store = str(self.run_dir / "samples.sqlite")
        # Open the store once before the servers do: a bad DSN fails here in one line,
        # and the schema exists before N processes race to create it.
        from server.errors import ServerError
        from server import open_store

        try:
            open_store(self.store).close()
        except ServerError:
            self.stop()
            raise
        env = {**os.environ, **({TOKEN_ENV: self.token} if self.token else {})}
        try:
            for i in range(self.count):
                proc = subprocess.Popen(self.serve_command(i), stdin=subprocess.DEVNULL,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                        env=env, start_new_session=True)
                server = FarmServer(i + 1, proc, self.run_dir / f"server-{i + 1}.log")
                assert proc.stderr is not None
                threading.Thread(target=_follow, args=(server, proc.stderr),
                                 daemon=True).start()
                self.servers.append(server)
            deadline = time.monotonic() + self.startup_timeout_s
            for server in self.servers:
                server.listening.wait(max(0.0, deadline - time.monotonic()))
                if server.url is None:
                    raise FarmError(f"server {server.index} did not start (exit code "
                                     f"{server.process.poll()}); see {server.log_path}")
            # every server has its URL here (the loop above raised otherwise)
            sick = wait_healthy([health_url(u) for u in self.urls],
                                max(1.0, deadline - time.monotonic()))
            if sick:
                raise FarmError(f"not healthy: {', '.join(sick)}")
        except BaseException:
            self.stop()
            raise
        (self.run_dir / "urls.txt").write_text("\n".join(self.urls) + "\n")
        return self.urls

    def stop(self) -> list[int | None]:
        """Stop every server (SIGTERM, then SIGKILL after the timeout); returns their exit
        codes. Idempotent."""
        for s in self.servers:
            if s.process.poll() is None:
                s.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.stop_timeout_s
        codes: list[int | None] = []
        for s in self.servers:
            try:
                codes.append(s.process.wait(max(0.1, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                s.process.kill()
                codes.append(s.process.wait(10))
        if self._pg is not None:
            self._pg.stop()
            self._pg = None
        return codes

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


# ------------------------------------------------------------------ campaign entry


def resolve_servers(dns: str) -> list[str]:
    """``HOST:PORT`` -> one websocket URL per distinct address HOST resolves to (with
    compose, the service name resolves to every replica), sorted for stable ids."""
    host, sep, port = dns.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise FarmError(f"a server DNS name is HOST:PORT, got {dns!r}")
    try:
        infos = socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise FarmError(f"cannot resolve {host!r}: {exc}") from None
    addresses = sorted({str(info[4][0]) for info in infos})
    return [f"ws://[{a}]:{port}{PATH}" if ":" in a else f"ws://{a}:{port}{PATH}"
            for a in addresses]


def discover(urls: Sequence[str], dns: str | None, expect: int, timeout_s: float) -> list[str]:
    """The healthy servers among ``urls`` and those behind ``dns``. With ``dns``, keep
    re-resolving until at least ``expect`` are healthy (replicas register as they
    start) or the timeout passes; then go on with whichever are healthy."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = list(dict.fromkeys([*urls, *(resolve_servers(dns) if dns else [])]))
        live = [u for u in found if healthy(health_url(u))]
        if len(live) >= max(expect, 1) or time.monotonic() >= deadline:
            break
        time.sleep(0.5)  # waiting for replicas to come up, bounded by the deadline
    if not live:
        raise FarmError(f"no healthy server among {', '.join(found) or 'none'}")
    return live


def campaign_commands(run_dir: str, urls: Sequence[str], campaign_args: Sequence[str]
                      ) -> list[list[str]]:
    """The two commands the farm's campaign runs: the campaign over every server, then
    the report on its run directory."""
    servers = [arg for url in urls for arg in ("--server", url)]
    return [[*RACEBOUND, "campaign", run_dir, *servers, *campaign_args],
            [*RACEBOUND, "report", run_dir]]


# ------------------------------------------------------------------ farm check


@dataclass(frozen=True)
class RunView:
    """What a finished farm campaign left in its run directory, per exploration: the
    record, the answers per server URL, and the server URLs it ran over."""

    run_dir: Path
    records: dict[str, Any]
    per_server: dict[str, dict[str, int]]
    servers: list[str]
    errors: dict[str, str]
    metrics: dict[str, str]


def load_run(run_dir: Path) -> RunView:
    """Read ``RUN_DIR/campaign/explorations/*.meta.json`` and their records."""
    from sembas_client.errors import SembasError
    from sembas_client.io import load_record, read_json

    folder = run_dir / "campaign" / "explorations"
    metas = sorted(folder.glob("*.meta.json")) if folder.is_dir() else []
    if not metas:
        raise FarmError(f"{run_dir}: no campaign explorations (no {folder}/*.meta.json)")
    records: dict[str, Any] = {}
    per_server: dict[str, dict[str, int]] = {}
    errors: dict[str, str] = {}
    metrics: dict[str, str] = {}
    servers: list[str] = []
    for meta_path in metas:
        try:
            meta = read_json(meta_path)
            name = str(meta["spec"]["name"])
            metrics[name] = str(meta["spec"]["metric"])
            records[name] = load_record(folder / f"{name}.exploration.json")
        except (SembasError, OSError, KeyError, TypeError, ValueError) as exc:
            raise FarmError(f"{meta_path}: unreadable exploration: {exc}") from None
        per_server[name] = {str(u): int(n) for u, n in dict(meta.get("per_server") or {}).items()}
        if meta.get("error"):
            errors[name] = str(meta["error"])
        servers.extend(str(u) for u in meta.get("servers") or [] if str(u) not in servers)
    return RunView(run_dir, records, per_server, servers, errors, metrics)


def _weights_key(weights: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(w) for w in weights)


def missing_from_store(record: Any, rows: Sequence[Any], metric: str) -> list[tuple[float, ...]]:
    """The weights of the record's samples that no store row holds with the same
    ``metric`` classification (pure: the rows are given)."""
    stored: dict[tuple[float, ...], set[bool]] = {}
    for row in rows:
        stored.setdefault(row.case.weights, set()).add(
            row.outcome.classifications()[metric])
    missing = []
    for sample in record.samples:
        key = _weights_key(record.domain.to_weights(sample.point))
        if bool(sample.cls) not in stored.get(key, set()):
            missing.append(key)
    return missing


def differences(a: RunView, b: RunView) -> list[str]:
    """How two runs of the same campaign differ in what they found: explorations, their
    classifications (point -> class, every sample), volumes and boundaries. Empty when
    they agree exactly."""
    out = []
    if sorted(a.records) != sorted(b.records):
        out.append(f"explorations differ: {sorted(a.records)} vs {sorted(b.records)}")
    for name in sorted(set(a.records) & set(b.records)):
        ra, rb = a.records[name], b.records[name]
        ca = sorted((tuple(map(float, s.point)), bool(s.cls)) for s in ra.samples)
        cb = sorted((tuple(map(float, s.point)), bool(s.cls)) for s in rb.samples)
        if ca != cb:
            diff = len(set(ca) ^ set(cb))
            out.append(f"{name}: classifications differ ({len(ca)} vs {len(cb)} samples, "
                       f"{diff} not in both)")
        if ra.volume != rb.volume:
            out.append(f"{name}: volume {ra.volume!r} vs {rb.volume!r}")
        ba = [(tuple(map(float, h.b)), tuple(map(float, h.n))) for h in ra.boundary]
        bb = [(tuple(map(float, h.b)), tuple(map(float, h.n))) for h in rb.boundary]
        if ba != bb:
            out.append(f"{name}: boundaries differ ({len(ba)} vs {len(bb)} points)")
    return out


__all__ = ["Farm", "RunView", "campaign_commands", "differences", "discover", "load_run",
           "missing_from_store", "resolve_servers"]
