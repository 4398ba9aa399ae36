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
        from server import open_store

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
        raise UsageError(f"{run_dir}: no campaign explorations (no {folder}/*.meta.json)")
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
            raise UsageError(f"{meta_path}: unreadable exploration: {exc}") from None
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
        stored.setdefault(_weights_key(row.weights), set()).add(
            bool(getattr(row, f"cls_{metric}")))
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


def check_command(args: argparse.Namespace) -> int:
    """Check a farm campaign's run directory (what ``.ci/farm`` asserts)."""
    run = load_run(Path(args.run_dir))
    problems: list[str] = []
    say = lambda text: print(f"farm check: {text}", flush=True)  # noqa: E731
    total = sum(r.sample_count for r in run.records.values())
    unfinished = sorted(n for n, r in run.records.items() if r.state is not None)
    say(f"{run.run_dir}: {len(run.records)} explorations, {total} samples, "
        f"{len(run.records) - len(unfinished)} finished")
    if unfinished:
        problems.append(f"unfinished explorations: {', '.join(unfinished)}")
    problems += [f"{name}: {err}" for name, err in sorted(run.errors.items())]
    for name in ("report.html", "report.md"):
        if not (run.run_dir / name).is_file():
            problems.append(f"no {name} in {run.run_dir}")
    answered = {u: sum(ps.get(u, 0) for ps in run.per_server.values()) for u in run.servers}
    for url, n in answered.items():
        say(f"server {url}: {n} answers recorded")
    idle = [u for u, n in answered.items() if n == 0]
    if idle:
        problems.append(f"servers that answered nothing: {', '.join(idle)}")
    if len(run.servers) < args.expect_servers:
        problems.append(f"{len(run.servers)} server(s) used, expected {args.expect_servers}")
    if args.store:
        from server.errors import ServerError
        from server import open_store

        try:
            with open_store(args.store) as store:
                rows = {name: list(store.samples(name)) for name in run.records}
        except ServerError as exc:
            raise UsageError(f"store: {exc}") from None
        lost = 0
        for name, record in sorted(run.records.items()):
            missing = missing_from_store(record, rows[name], run.metrics[name])
            lost += len(missing)
            if missing:
                problems.append(f"{name}: {len(missing)} of {record.sample_count} recorded "
                                f"samples not in the store, e.g. weights {missing[0]}")
        say(f"store {_redact(args.store)}: {total - lost} of {total} recorded samples found "
            f"({sum(map(len, rows.values()))} rows for these explorations)")
    for other in args.same_as:
        diffs = differences(load_run(Path(other)), run)
        problems += [f"vs {other}: {d}" for d in diffs]
        if not diffs:
            say(f"same as {other}: every exploration's classifications, volume and "
                "boundary are equal")
    for problem in problems:
        print(f"farm check: FAILED: {problem}", file=sys.stderr, flush=True)
    if not problems:
        say("ok")
    return 1 if problems else 0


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
    c.add_argument("--wait", type=float, default=env("RACEBOUND_SERVER_WAIT", "120"),
                   metavar="S", help="longest wait for servers (default "
                                     "$RACEBOUND_SERVER_WAIT, else 120 s)")
    c.add_argument("--campaign-args", default=env("RACEBOUND_CAMPAIGN_ARGS", ""),
                   metavar="ARGS", help="options for racebound campaign, one shell-quoted "
                                        "string (default $RACEBOUND_CAMPAIGN_ARGS)")
    c.set_defaults(func=campaign_command)

    k = fsub.add_parser("check", help="check a farm campaign's run directory",
                        description="Check what a farm campaign left in RUN_DIR: every "
                                    "exploration finished without error, the report is "
                                    "there, every server answered, every recorded sample "
                                    "is in the store (--store), and the results equal "
                                    "another run's (--same-as). Exit code 1 on any failure.")
    k.add_argument("run_dir", metavar="RUN_DIR")
    k.add_argument("--store", default=env("RACEBOUND_STORE") or None, metavar="DSN",
                   help="the farm's store: every recorded sample must be in it (default "
                        "$RACEBOUND_STORE; none: not checked)")
    k.add_argument("--expect-servers", type=positive_int, default=1, metavar="N",
                   help="at least N servers must have been used (default 1)")
    k.add_argument("--same-as", action="append", default=[], metavar="RUN_DIR",
                   help="another run of the same campaign: classifications, volumes and "
                        "boundaries must be equal (repeatable)")
    k.set_defaults(func=check_command)


__all__ = ["Farm", "RunView", "campaign_commands", "differences", "discover", "load_run",
           "missing_from_store", "register", "resolve_servers"]
