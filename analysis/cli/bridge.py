"""``racebound bridge``: the Rust SEMBAS explores the simulator over its TCP protocol."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from analysis.cli import UsageError
from analysis.cli.args import out_dir, remote_port, seconds, token
from analysis.cli.explore import add_case_arguments, add_server_arguments, spec_of


def configure(p: argparse.ArgumentParser) -> None:
    p.description = ("Connect to a running Rust SEMBAS (its remote classifier listener) as "
                     "the function under test: map each normalised request to weights, "
                     "evaluate it (in-process, or through --server URL), answer the class "
                     "byte, and record every sample with its phase.")
    # The Rust SEMBAS runs the method (its budgets, parameters and seed): only what is
    # evaluated and where is ours to choose.
    add_case_arguments(p)
    add_server_arguments(p, many=False)
    p.add_argument("--host", default="127.0.0.1", help="SEMBAS address (default %(default)s)")
    p.add_argument("--port", type=remote_port, default=2000,
                   help="SEMBAS port (default %(default)s)")
    p.add_argument("--mode", default="plain", choices=("plain", "phased"),
                   help="plain RemoteClassifier or phased SembasSession protocol")
    p.add_argument("--read-timeout", type=seconds(), default=120.0,
                   help="longest silence from SEMBAS, seconds (default %(default)s)")
    p.add_argument("--out", default=None, type=out_dir,
                   help="output directory (default runs/bridge-NAME-TIME)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from sembas_client.bridge import BridgeLimits, PhaseChanged, run_bridge
    from sembas_client.remote import RemoteClassifier

    from analysis.campaigns.explore import in_process_classifier

    spec = spec_of(args)
    if len(args.server) > 1:
        raise UsageError("bridge evaluates through one --server (the Rust SEMBAS sends one "
                         "request at a time)")
    if args.server:
        from analysis.campaigns.explore import probe_servers

        probe_servers(args.server, token(args))  # before anything is written
    out_dir = Path(args.out) if args.out else Path("runs") / (
        f"bridge-{spec.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    out_dir.mkdir(parents=True, exist_ok=True)
    record_path = out_dir / f"{spec.name}.bridge.json"
    remote = None
    if args.server:
        remote = RemoteClassifier(args.server, spec.request_fields(), spec.metric,
                                  spec.domain, token=token(args))
        remote.exploration = f"bridge-{spec.name}"
        classifier: Any = remote
    else:
        classifier = in_process_classifier(spec)
    count = 0

    def on_event(event: Any) -> None:
        nonlocal count
        if isinstance(event, PhaseChanged) and remote is not None:
            remote.phase = event.phase
        if type(event).__name__ == "RequestReceived":
            count += 1
            if not args.quiet and count % 50 == 0:
                print(f"bridge: {count} samples", flush=True)

    async def session() -> Any:
        try:
            return await run_bridge(args.host, args.port, spec.domain.dims, classifier,
                                    args.mode, domain=spec.domain, record_path=record_path,
                                    description=spec.description(),
                                    limits=BridgeLimits(read_timeout_s=args.read_timeout),
                                    on_event=on_event)
        finally:
            if remote is not None:
                await remote.close()

    result = asyncio.run(session())
    explorations = getattr(result.record, "explorations", ())
    print(f"bridge ended: {result.reason.value}: {result.message}")
    print(f"  samples {count}, explorations {len(explorations)}")
    print(f"  wrote {result.record_path}")
    return 0 if result.clean_end else 1
