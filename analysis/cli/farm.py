"""``racebound farm up | campaign | check``: the test farm's topology as local processes,
the compose campaign's entry point, and the check of what a campaign left
(:mod:`analysis.farm.topology` holds the library behind them)."""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from analysis.cli import UsageError
from analysis.cli.args import (add_server, add_store, count, in_dir, out_dir, port, seconds, token,
                               workers)


def configure(p: argparse.ArgumentParser) -> None:
    p.description = ("Run the test farm's topology as local processes, or the compose "
                     "campaign over every server replica.")
    actions = p.add_subparsers(dest="farm_command", metavar="ACTION")
    actions.required = True
    env = os.environ.get
    up = actions.add_parser("up", help="start N local servers on one store; Ctrl-C stops all",
                            description="Start N `racebound serve` processes on loopback "
                                        "sharing one sample store, wait for each /healthz, "
                                        "print their URLs, and stop everything cleanly on "
                                        "Ctrl-C/SIGTERM.")
    up.add_argument("--servers", type=count(1, 64), default=env("RACEBOUND_SERVERS", "2"),
                    help="server processes (default $RACEBOUND_SERVERS, else 2)")
    add_store(up, "shared store (default $RACEBOUND_STORE, else DIR/samples.sqlite)",
              default=env("RACEBOUND_STORE") or None, write=True)
    up.add_argument("--postgres", action="store_true",
                    help="start a throwaway local PostgreSQL as the store (needs its "
                         "binaries; removed on stop)")
    up.add_argument("--base-port", type=port, default=env("RACEBOUND_BASE_PORT", "0"),
                    help="server i listens on BASE+i; 0 = free ports (default)")
    up.add_argument("--workers-per-server", type=workers(), default=None,
                    help="race processes per server (default: CPU count each)")
    up.add_argument("--host", default="127.0.0.1", help="listen address (default loopback)")
    up.add_argument("--dir", default=None, type=out_dir, help="logs, urls.txt and the default SQLite store "
                                                "(default runs/farm-TIME)")
    up.set_defaults(func=up_command)

    c = actions.add_parser("campaign", help="racebound campaign over every server, then report",
                           description="Find the servers (--server URLs and/or every address "
                                       "of --server-dns HOST:PORT), wait for their health, "
                                       "run `racebound campaign RUN_DIR --server ...` over "
                                       "all of them, then `racebound report RUN_DIR`.")
    c.add_argument("run_dir", metavar="RUN_DIR", type=out_dir)
    add_server(c, "a server to use (repeatable; default: those of --server-dns)")
    c.add_argument("--server-dns", default=env("RACEBOUND_SERVER_DNS") or None,
                   metavar="HOST:PORT", help="resolve HOST to all its addresses "
                                             "(default $RACEBOUND_SERVER_DNS)")
    c.add_argument("--expect", type=count(1, 1000),
                   default=env("RACEBOUND_EXPECT_SERVERS", "1"),
                   help="wait for at least this many healthy servers (default "
                        "$RACEBOUND_EXPECT_SERVERS, else 1)")
    c.add_argument("--wait", type=seconds(), default=env("RACEBOUND_SERVER_WAIT", "120"),
                   metavar="S", help="longest wait for servers (default "
                                     "$RACEBOUND_SERVER_WAIT, else 120 s)")
    c.add_argument("--campaign-args", default=env("RACEBOUND_CAMPAIGN_ARGS", ""),
                   metavar="ARGS", help="options for racebound campaign, one shell-quoted "
                                        "string (default $RACEBOUND_CAMPAIGN_ARGS)")
    c.set_defaults(func=campaign_command)

    k = actions.add_parser("check", help="check a farm campaign's run directory",
                           description="Check what a farm campaign left in RUN_DIR: every "
                                       "exploration finished without error, the report is "
                                       "there, every server answered, every recorded sample "
                                       "is in the store (--store), and the results equal "
                                       "another run's (--same-as). Exit code 1 on any "
                                       "failure.")
    k.add_argument("run_dir", metavar="RUN_DIR", type=in_dir)
    add_store(k, "the farm's store: every recorded sample must be in it (default "
                 "$RACEBOUND_STORE; none: not checked)", default=env("RACEBOUND_STORE") or None)
    k.add_argument("--expect-servers", type=count(1, 1000), default=1, metavar="N",
                   help="at least N servers must have been used (default 1)")
    k.add_argument("--same-as", action="append", default=[], metavar="RUN_DIR", type=in_dir,
                   help="another run of the same campaign: classifications, volumes and "
                        "boundaries must be equal (repeatable; default: none)")
    k.set_defaults(func=check_command)


def up_command(args: argparse.Namespace) -> int:
    from server.store_pg import redact

    from analysis.farm.topology import Farm

    farm = Farm(args.servers, store=args.store, postgres=args.postgres,
                base_port=args.base_port, workers_per_server=args.workers_per_server,
                host=args.host, run_dir=Path(args.dir) if args.dir else None,
                token=token(args))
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
        print(f"farm: store {redact(str(farm.store))}", flush=True)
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


def campaign_command(args: argparse.Namespace) -> int:
    from analysis.farm.topology import RACEBOUND, campaign_commands, discover

    extra = shlex.split(args.campaign_args)
    if any(a == "--server" or a.startswith("--server=") for a in extra):
        raise UsageError("give servers to farm campaign (--server/--server-dns), not in "
                         "--campaign-args")
    urls = discover(args.server, args.server_dns, args.expect, args.wait)
    print(f"farm campaign: {len(urls)} server(s): {' '.join(urls)}", flush=True)
    for argv in campaign_commands(str(args.run_dir), urls, extra):
        print(f"farm campaign: running racebound {' '.join(argv[len(RACEBOUND):])}",
              flush=True)
        code = subprocess.call(argv)
        if code != 0:
            print(f"farm campaign: {argv[len(RACEBOUND)]} failed with code {code}",
                  file=sys.stderr, flush=True)
            return code
    return 0


def check_command(args: argparse.Namespace) -> int:
    """Check a farm campaign's run directory (what ``.ci/farm`` asserts)."""
    from analysis.farm.topology import differences, load_run, missing_from_store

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
        from server.store_pg import redact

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
        say(f"store {redact(args.store)}: {total - lost} of {total} recorded samples found "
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
