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
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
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

from .cli import UsageError, positive_int

#: The command that runs a racebound subcommand with this interpreter (the same code
#: as the ``racebound`` script, without depending on the script being on PATH).
RACEBOUND = (sys.executable, "-m", "analysis")
WS_PATH = "/v1"


@dataclass
class FarmServer:
    """One ``racebound serve`` child: its process, URL (once listening) and log file."""

    index: int
    process: subprocess.Popen[bytes]
    log_path: Path
    url: str | None = None
    listening: threading.Event = field(default_factory=threading.Event)

    @property
    def health_url(self) -> str:
        assert self.url is not None
        return self.url.replace("ws://", "http://", 1).rsplit("/", 1)[0] + "/healthz"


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


def healthy(health_url: str, timeout_s: float = 2.0) -> bool:
    """Whether ``GET /healthz`` answers 200."""
    try:
        with urllib.request.urlopen(health_url, timeout=timeout_s) as reply:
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
                 token: str | None = None, extra_args: Sequence[str] = (),
                 startup_timeout_s: float = 180.0, stop_timeout_s: float = 60.0) -> None:
        if servers < 1:
            raise UsageError("--servers must be >= 1")
        if postgres and store is not None:
            raise UsageError("give --store or --postgres, not both")
        if not 0 <= base_port <= 65535 - servers:
            raise UsageError("--base-port out of range")
        self.count, self.store, self.postgres = servers, store, postgres
        self.base_port, self.workers, self.host = base_port, workers_per_server, host
        self.run_dir = run_dir or Path("runs") / f"farm-{time.strftime('%Y%m%d-%H%M%S')}"
        self.token, self.extra_args = token, tuple(extra_args)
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
        return argv + list(self.extra_args)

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
        from server.store import open_store

        try:
            open_store(self.store).close()
        except ServerError as exc:
            self.stop()
            raise UsageError(str(exc)) from None
        env = {**os.environ, **({"RACEBOUND_TOKEN": self.token} if self.token else {})}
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
                    raise UsageError(f"server {server.index} did not start (exit code "
                                     f"{server.process.poll()}); see {server.log_path}")
            sick = wait_healthy([s.health_url for s in self.servers],
                                max(1.0, deadline - time.monotonic()))
            if sick:
                raise UsageError(f"not healthy: {', '.join(sick)}")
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


def up_command(args: argparse.Namespace) -> int:
    farm = Farm(args.servers, store=args.store, postgres=args.postgres,
                base_port=args.base_port, workers_per_server=args.workers_per_server,
                host=args.host, run_dir=Path(args.dir) if args.dir else None,
                token=os.environ.get("RACEBOUND_TOKEN") or None)
    stop = threading.Event()
    ready = False

    def on_signal(signum: int, _frame: Any) -> None:
        if not ready:  # interrupt a start-up wait; start() stops what it started
            raise KeyboardInterrupt
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"farm: starting {args.servers} server(s) in {farm.run_dir}", flush=True)
        urls = farm.start()
        ready = True
        for server in farm.servers:
            print(f"farm: server {server.index} {server.url} pid {server.process.pid} "
                  f"(log {server.log_path})",
                  flush=True)
        store = farm.store if "://" not in str(farm.store) else _redact(str(farm.store))
        print(f"farm: store {store}", flush=True)
        print(f"farm: ready {' '.join(urls)}", flush=True)
        print(f"farm: running until stopped: press Ctrl-C here, or run kill -TERM {os.getpid()}",
              flush=True)
        reported: set[int] = set()
        while not stop.wait(0.5):  # also notice children that die on their own
            for s in farm.servers:
                code = s.process.poll()
                if code is not None and s.index not in reported:
                    reported.add(s.index)
                    print(f"farm: server {s.index} exited with code {code}", flush=True)
    finally:
        print("farm: stopping", flush=True)
        codes = farm.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(f"farm: stopped (exit codes {codes})", flush=True)
    return 0


def _redact(dsn: str) -> str:
    from server.store_pg import redact

    return redact(dsn)


# ------------------------------------------------------------------ campaign entry


def resolve_servers(dns: str, path: str = WS_PATH) -> list[str]:
    """``HOST:PORT`` -> one websocket URL per distinct address HOST resolves to (with
    compose, the service name resolves to every replica), sorted for stable ids."""
    host, sep, port = dns.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise UsageError(f"--server-dns wants HOST:PORT, got {dns!r}")
    try:
        infos = socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise UsageError(f"cannot resolve {host!r}: {exc}") from None
    addresses = sorted({str(info[4][0]) for info in infos})
    return [f"ws://[{a}]:{port}{path}" if ":" in a else f"ws://{a}:{port}{path}"
            for a in addresses]


def discover(urls: Sequence[str], dns: str | None, expect: int, timeout_s: float) -> list[str]:
    """The healthy servers among ``urls`` and those behind ``dns``. With ``dns``, keep
    re-resolving until at least ``expect`` are healthy (replicas register as they
    start) or the timeout passes; then go on with whichever are healthy."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = list(dict.fromkeys([*urls, *(resolve_servers(dns) if dns else [])]))
        live = [u for u in found if healthy(u.replace("ws://", "http://", 1)
                                            .rsplit("/", 1)[0] + "/healthz")]
        if len(live) >= max(expect, 1) or time.monotonic() >= deadline:
            break
        time.sleep(0.5)  # waiting for replicas to come up, bounded by the deadline
    if not live:
        raise UsageError(f"no healthy server among {', '.join(found) or 'none'}")
    return live


def campaign_commands(run_dir: str, urls: Sequence[str], campaign_args: Sequence[str]
                      ) -> list[list[str]]:
    """The two commands the farm's campaign runs: the campaign over every server, then
    the report on its run directory."""
    servers = [arg for url in urls for arg in ("--server", url)]
    return [[*RACEBOUND, "campaign", run_dir, *servers, *campaign_args],
            [*RACEBOUND, "report", run_dir]]


def campaign_command(args: argparse.Namespace) -> int:
    extra = shlex.split(args.campaign_args)
    if any(a == "--server" or a.startswith("--server=") for a in extra):
        raise UsageError("give servers to farm campaign (--server/--server-dns), not in "
                         "--campaign-args")
    urls = discover(args.server, args.server_dns, args.expect, args.wait)
    print(f"farm campaign: {len(urls)} server(s): {' '.join(urls)}", flush=True)
    for argv in campaign_commands(args.run_dir, urls, extra):
        print(f"farm campaign: running racebound {' '.join(argv[len(RACEBOUND):])}",
              flush=True)
        code = subprocess.call(argv)
        if code != 0:
            print(f"farm campaign: {argv[len(RACEBOUND)]} failed with code {code}",
                  file=sys.stderr, flush=True)
            return code
    return 0


def register(sub: Any) -> None:
    farm = sub.add_parser("farm", help="many servers on one shared store (local or compose)",
                          description="Run the test farm's topology as local processes, or "
                                      "the compose campaign over every server replica.")
    fsub = farm.add_subparsers(dest="farm_command", metavar="ACTION")
    fsub.required = True
    env = os.environ.get
    up = fsub.add_parser("up", help="start N local servers on one store; Ctrl-C stops all",
                         description="Start N `racebound serve` processes on loopback sharing "
                                     "one sample store, wait for each /healthz, print their "
                                     "URLs, and stop everything cleanly on Ctrl-C/SIGTERM.")
    up.add_argument("--servers", type=positive_int, default=int(env("RACEBOUND_SERVERS", "2")),
                    help="server processes (default $RACEBOUND_SERVERS, else 2)")
    up.add_argument("--store", default=env("RACEBOUND_STORE") or None, metavar="DSN",
                    help="shared store: postgresql:// URL or SQLite path (default "
                         "$RACEBOUND_STORE, else DIR/samples.sqlite)")
    up.add_argument("--postgres", action="store_true",
                    help="start a throwaway local PostgreSQL as the store (needs its "
                         "binaries; removed on stop)")
    up.add_argument("--base-port", type=int, default=int(env("RACEBOUND_BASE_PORT", "0")),
                    help="server i listens on BASE+i; 0 = free ports (default)")
    up.add_argument("--workers-per-server", type=positive_int, default=None,
                    help="race processes per server (default: CPU count each)")
    up.add_argument("--host", default="127.0.0.1", help="listen address (default loopback)")
    up.add_argument("--dir", default=None, help="logs, urls.txt and the default SQLite store "
                                                "(default runs/farm-TIME)")
    up.set_defaults(func=up_command)

    c = fsub.add_parser("campaign", help="racebound campaign over every server, then report",
                        description="Find the servers (--server URLs and/or every address of "
                                    "--server-dns HOST:PORT), wait for their health, run "
                                    "`racebound campaign RUN_DIR --server ...` over all of "
                                    "them, then `racebound report RUN_DIR`.")
    c.add_argument("run_dir", metavar="RUN_DIR")
    c.add_argument("--server", action="append", default=[], metavar="URL")
    c.add_argument("--server-dns", default=env("RACEBOUND_SERVER_DNS") or None,
                   metavar="HOST:PORT", help="resolve HOST to all its addresses "
                                             "(default $RACEBOUND_SERVER_DNS)")
    c.add_argument("--expect", type=positive_int, default=int(env("RACEBOUND_EXPECT_SERVERS", "1")),
                   help="wait for at least this many healthy servers (default "
                        "$RACEBOUND_EXPECT_SERVERS, else 1)")
    c.add_argument("--wait", type=float, default=120.0, metavar="S",
                   help="longest wait for servers (default %(default)s s)")
    c.add_argument("--campaign-args", default=env("RACEBOUND_CAMPAIGN_ARGS", ""),
                   metavar="ARGS", help="options for racebound campaign, one shell-quoted "
                                        "string (default $RACEBOUND_CAMPAIGN_ARGS)")
    c.set_defaults(func=campaign_command)


__all__ = ["Farm", "campaign_commands", "discover", "register", "resolve_servers"]
