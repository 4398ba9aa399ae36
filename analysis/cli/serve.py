"""``racebound serve``: the websocket validation server."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path
from typing import Any

from analysis.cli import UsageError
from analysis.cli.args import (add_cluster, add_store, cluster_runner, add_token, count, port,
                               seconds, token, workers)


def configure(p: argparse.ArgumentParser) -> None:
    p.description = ("Serve races over websockets (protocol v1 at /v1, health at /healthz). "
                     "Stops gracefully on SIGTERM/SIGINT.")
    # Every option a container sets has an environment fallback (docs/farm.md).
    env = os.environ.get
    p.add_argument("--host", default=env("RACEBOUND_HOST", "127.0.0.1"),
                   help="listen address (default $RACEBOUND_HOST, else loopback)")
    p.add_argument("--port", type=port, default=env("RACEBOUND_PORT", "8765"),
                   help="listen port; 0 = any free port (default $RACEBOUND_PORT, else 8765)")
    p.add_argument("--workers", type=workers(), default=env("RACEBOUND_WORKERS") or None,
                   help="race processes (default $RACEBOUND_WORKERS, else CPU count)")
    add_store(p, "sample log (default $RACEBOUND_STORE, else "
                 "$RACEBOUND_DATA_DIR/samples.sqlite)", default=env("RACEBOUND_STORE") or None,
              write=True)
    add_token(p, "shared token required at the handshake")
    p.add_argument("--insecure", action="store_true",
                   default=env("RACEBOUND_INSECURE", "") not in ("", "0"),
                   help="allow listening beyond loopback without a token (anyone who can "
                        "reach the port can run races), and a tcp:// --cluster scheduler "
                        "beyond loopback; default $RACEBOUND_INSECURE")
    add_cluster(p, insecure=False)
    from server.limits import DEFAULT_LIMITS as d

    p.add_argument("--max-in-flight", type=count(1, 100_000), default=None,
                   help=f"run requests in flight server-wide (default "
                        f"{d.max_in_flight_total})")
    p.add_argument("--max-in-flight-per-connection", type=count(1, 10_000), default=None,
                   help=f"run requests in flight on one connection (default "
                        f"{d.max_in_flight_per_connection})")
    p.add_argument("--max-connections", type=count(1, 100_000), default=None,
                   help=f"open connections at most (default {d.max_connections})")
    p.add_argument("--race-timeout", type=seconds(), default=None, metavar="S",
                   help=f"longest race (default {d.race_timeout_s:g} s)")
    p.add_argument("--shutdown-timeout", type=seconds(), default=None, metavar="S",
                   help=f"longest wait for races in flight at shutdown (default "
                        f"{d.shutdown_timeout_s:g} s)")
    p.add_argument("--idle-timeout", type=seconds(), default=None, metavar="S",
                   help=f"close a connection silent and without work for this long "
                        f"(default {d.idle_timeout_s:g} s)")
    p.add_argument("--store-wait", type=seconds(), default=env("RACEBOUND_STORE_WAIT") or None,
                   metavar="S", help="at start-up, keep trying to reach the store for this "
                                     "long (default $RACEBOUND_STORE_WAIT, else 120)")
    p.add_argument("--extension", action="append", metavar="MODULE",
                   default=[m for m in env("RACEBOUND_EXTENSIONS", "").split(",") if m],
                   help="importable module registering scenarios or planners, imported by "
                        "the server and each worker; repeatable (default: "
                        "$RACEBOUND_EXTENSIONS, comma-separated)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                   help="INFO: lifecycle, connections, errors and a progress line every "
                        "10 s; DEBUG adds one line per answered run (the sample store has "
                        "every sample either way)")
    p.add_argument("--schema", action="store_true",
                   help="print the JSON Schema of every message and exit")
    p.set_defaults(func=run)


#: The option of each limit ``racebound serve`` sets (messages name what was typed).
LIMIT_OPTIONS = {"max_in_flight_total": "--max-in-flight",
                 "max_in_flight_per_connection": "--max-in-flight-per-connection",
                 "max_connections": "--max-connections", "race_timeout_s": "--race-timeout",
                 "shutdown_timeout_s": "--shutdown-timeout", "idle_timeout_s": "--idle-timeout",
                 "store_wait_s": "--store-wait"}


def limits_of(args: argparse.Namespace) -> Any:
    """The server's :class:`server.limits.Limits`: the defaults and the options given;
    options that do not fit together are a UsageError naming them."""
    import re

    from server.errors import LimitsError
    from server.limits import DEFAULT_LIMITS, Limits

    changes = {name: value for name, value in (
        ("max_in_flight_total", args.max_in_flight),
        ("max_in_flight_per_connection", args.max_in_flight_per_connection),
        ("max_connections", args.max_connections),
        ("race_timeout_s", args.race_timeout),
        ("shutdown_timeout_s", args.shutdown_timeout),
        ("idle_timeout_s", args.idle_timeout),
        ("store_wait_s", args.store_wait)) if value is not None}
    merged = {**DEFAULT_LIMITS.to_dict(), **changes}
    if "max_connections" in changes:  # keep the reserve a fraction of a small limit
        merged["reserved_connections"] = min(merged["reserved_connections"],
                                             max(0, changes["max_connections"] // 8))
    if ("max_in_flight_per_connection" in changes and "max_in_flight_total" not in changes):
        merged["max_in_flight_total"] = max(merged["max_in_flight_total"],
                                            merged["max_in_flight_per_connection"])
    try:
        return Limits(**merged)
    except LimitsError as exc:  # e.g. --max-in-flight below --max-in-flight-per-connection
        def option(match: re.Match[str]) -> str:
            return LIMIT_OPTIONS.get(match.group(1), match.group(0))

        raise UsageError(re.sub(r"(?:Limits\.)?\b([a-z]+(?:_[a-z]+)+)\b", option,
                                str(exc))) from None


def run(args: argparse.Namespace) -> int:
    import asyncio

    from server import logs, protocol
    from server import open_store
    from server.access import exposure_refusal
    from server.app import RaceServer

    if args.schema:
        print(json.dumps(protocol.json_schemas(), indent=2, sort_keys=True))
        return 0
    limits = limits_of(args)
    logs.configure(getattr(logging, args.log_level))
    secret = token(args)
    refused = exposure_refusal(args.host, args.port, secret, args.insecure,
                               "run races and write the sample log")
    if refused:
        raise UsageError(refused)
    target = args.store
    if target is not None and "://" not in target and not Path(target).parent.is_dir():
        raise UsageError(f"no directory {Path(target).parent} for the sample log {target}; "
                         "create it first")

    if args.cluster is not None and args.workers is not None \
            and str(args.workers) == os.environ.get("RACEBOUND_WORKERS"):
        args.workers = None  # the environment's default (a container's), not an option
    cluster = cluster_runner(args, extensions=args.extension, label="serve")

    def opener() -> Any:
        return open_store(target)

    async def serve() -> BaseException | None:
        server = RaceServer(opener, limits=limits, workers=args.workers, host=args.host,
                            port=args.port, token=secret, extensions=args.extension,
                            runner=cluster)
        try:
            await server.serve_until_signal(start=True)
        except OSError as exc:
            raise UsageError(f"cannot listen on {args.host}:{args.port}: {exc.strerror}"
                             ) from None
        return server.lost

    lost = asyncio.run(serve())
    if lost is not None:  # the cluster's scheduler went away: logged, and said here
        raise UsageError(f"--cluster: {lost}; the server stopped (every sample answered "
                         "is in the sample log)")
    return 0
