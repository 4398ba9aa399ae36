"""``racebound serve`` and ``racebound samples export`` (also ``python -m server``)."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any

from .errors import ServerError
from .limits import DEFAULT_LIMITS, Limits

EXPORT_FORMATS = ("parquet", "csv", "jsonl")


def register(sub: Any) -> None:
    p = sub.add_parser("serve", help="run the websocket validation server",
                       description="Serve races over websockets (protocol v1 at /v1, health "
                                   "at /healthz). Stops gracefully on SIGTERM/SIGINT.")
    # Every option a container sets has an environment fallback (docs/farm.md).
    env = os.environ.get
    p.add_argument("--host", default=env("RACEBOUND_HOST", "127.0.0.1"),
                   help="listen address (default $RACEBOUND_HOST, else loopback)")
    p.add_argument("--port", type=int, default=env("RACEBOUND_PORT", "8765"),
                   help="listen port; 0 = any free port (default $RACEBOUND_PORT, else 8765)")
    p.add_argument("--workers", type=int, default=env("RACEBOUND_WORKERS") or None,
                   help="race processes (default $RACEBOUND_WORKERS, else CPU count)")
    p.add_argument("--store", default=env("RACEBOUND_STORE") or None, metavar="PATH",
                   help="sample log: SQLite file path or postgresql:// URL (default "
                        "$RACEBOUND_STORE, else $RACEBOUND_DATA_DIR/samples.sqlite)")
    p.add_argument("--token", default=None,
                   help=f"shared token required at the handshake (default: ${'RACEBOUND_TOKEN'})")
    p.add_argument("--insecure", action="store_true",
                   default=env("RACEBOUND_INSECURE", "") not in ("", "0"),
                   help="allow listening beyond loopback without a token (anyone who can "
                        "reach the port can run races); default $RACEBOUND_INSECURE")
    p.add_argument("--max-in-flight", type=int, default=None,
                   help="run requests in flight server-wide")
    p.add_argument("--max-in-flight-per-connection", type=int, default=None)
    p.add_argument("--max-connections", type=int, default=None)
    p.add_argument("--race-timeout", type=float, default=None, metavar="S")
    p.add_argument("--shutdown-timeout", type=float, default=None, metavar="S")
    p.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="close a connection silent and without work for this long")
    p.add_argument("--store-wait", type=float, default=env("RACEBOUND_STORE_WAIT") or None,
                   metavar="S", help="at start-up, keep trying to reach the store for this "
                                     "long (default $RACEBOUND_STORE_WAIT, else 120)")
    p.add_argument("--extension", action="append", metavar="MODULE",
                   default=[m for m in env("RACEBOUND_EXTENSIONS", "").split(",") if m],
                   help="importable module registering scenarios or planners, imported by "
                        "the server and each worker; repeatable (default: "
                        "$RACEBOUND_EXTENSIONS, comma-separated)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    p.add_argument("--schema", action="store_true",
                   help="print the JSON Schema of every message and exit")
    p.set_defaults(func=serve_command)

    samples = sub.add_parser("samples", help="work with the sample log",
                             description="Work with the server's sample log.")
    ssub = samples.add_subparsers(dest="samples_command", metavar="ACTION")
    ssub.required = True
    e = ssub.add_parser("export", help="export the log as a table",
                        description="Export the sample log as a pandas-ready table; features "
                                    "(when recorded) become columns with the paper's names.")
    e.add_argument("--store", required=True, metavar="PATH", help="SQLite file or URL")
    e.add_argument("--format", choices=EXPORT_FORMATS, default="parquet")
    e.add_argument("--out", default=None, metavar="FILE",
                   help="output file (default: stdout for csv/jsonl; required for parquet)")
    e.add_argument("--features", action="store_true", help="include the feature columns")
    e.add_argument("--exploration", default=None, help="only this exploration's samples")
    e.set_defaults(func=export_command)


def _limits(args: argparse.Namespace) -> Limits:
    from analysis.cli import UsageError

    changes = {name: value for name, value in (
        ("max_in_flight_total", args.max_in_flight),
        ("max_in_flight_per_connection", args.max_in_flight_per_connection),
        ("max_connections", args.max_connections),
        ("race_timeout_s", args.race_timeout),
        ("shutdown_timeout_s", args.shutdown_timeout),
        ("idle_timeout_s", args.idle_timeout),
        ("store_wait_s", _seconds(args.store_wait))) if value is not None}
    merged = {**DEFAULT_LIMITS.to_dict(), **changes}
    if "max_connections" in changes:  # keep the reserve a fraction of a small limit
        merged["reserved_connections"] = min(merged["reserved_connections"],
                                             max(0, changes["max_connections"] // 8))
    if ("max_in_flight_per_connection" in changes and "max_in_flight_total" not in changes):
        merged["max_in_flight_total"] = max(merged["max_in_flight_total"],
                                            merged["max_in_flight_per_connection"])
    try:
        return Limits(**merged)
    except ServerError as exc:
        raise UsageError(str(exc)) from None


def _seconds(value: Any) -> float | None:
    from analysis.cli import UsageError

    if value is None:
        return None
    try:
        return float(value)
    except ValueError:
        raise UsageError(f"expected a number of seconds, got {value!r}") from None


def serve_command(args: argparse.Namespace) -> int:
    from analysis.cli import UsageError

    from . import protocol

    if args.schema:
        print(json.dumps(protocol.json_schemas(), indent=2, sort_keys=True))
        return 0
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers must be >= 1")
    if not 0 <= args.port <= 65535:
        raise UsageError("--port must be in 0..65535")
    limits = _limits(args)
    from . import logs
    from .access import env_token, exposure_refusal
    from .app import RaceServer
    from .store_url import open_store

    logs.configure(getattr(logging, args.log_level))
    token = args.token or env_token()
    refused = exposure_refusal(args.host, args.port, token, args.insecure,
                               "run races and write the sample log")
    if refused:
        raise UsageError(refused)
    target = args.store

    def opener() -> Any:
        return open_store(target)

    async def main() -> None:
        try:
            server = RaceServer(opener, limits=limits, workers=args.workers, host=args.host,
                                port=args.port, token=token, extensions=args.extension)
            await server.serve_until_signal(start=True)
        except OSError as exc:
            raise UsageError(f"cannot listen on {args.host}:{args.port}: {exc.strerror}"
                             ) from None
        except ServerError as exc:  # e.g. the store refused or is unreachable, a bad extension
            raise UsageError(str(exc)) from None

    asyncio.run(main())
    return 0


def export_command(args: argparse.Namespace) -> int:
    from analysis.cli import UsageError

    from .export import export_table, samples_frame
    from .store_url import open_store

    if args.format == "parquet" and args.out is None:
        raise UsageError("--out FILE is required for parquet")
    if "://" not in args.store and not Path(args.store).exists():
        raise UsageError(f"no sample log at {args.store}")
    try:
        with open_store(args.store) as store:
            frame = samples_frame(store, features=args.features, exploration=args.exploration)
    except ServerError as exc:
        raise UsageError(str(exc)) from None
    if frame.empty and args.exploration is not None:
        raise UsageError(f"no samples of exploration {args.exploration!r} in {args.store}; "
                         "nothing written")
    export_table(frame, args.format, args.out or sys.stdout)
    if args.out:
        print(f"{len(frame)} samples, {frame.shape[1]} columns -> {args.out}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    from analysis.cli import main as racebound_main

    return racebound_main(["serve", *(sys.argv[1:] if argv is None else argv)])


__all__ = ["register", "main"]
