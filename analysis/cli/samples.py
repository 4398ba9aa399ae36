"""``racebound samples export``: the sample log as a table."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from analysis.cli import UsageError
from analysis.cli.args import add_cluster, add_store, cluster_runner, out_file, workers

EXPORT_FORMATS = ("parquet", "csv", "jsonl")


def configure(p: argparse.ArgumentParser) -> None:
    p.description = "Work with the server's sample log."
    actions = p.add_subparsers(dest="samples_command", metavar="ACTION")
    actions.required = True
    e = actions.add_parser("export", help="export the log as a table",
                           description="Export the sample log as a pandas-ready table; "
                                       "features (when recorded) become columns with the "
                                       "paper's names.")
    add_store(e, "the sample log", required=True)
    e.add_argument("--format", choices=EXPORT_FORMATS, default="parquet",
                   help="parquet and jsonl hold weights and realised_costs as lists of "
                        "numbers, csv as JSON text; an outcome a race stopped before "
                        "deciding is empty (null) in every format (default %(default)s)")
    e.add_argument("--out", default=None, metavar="FILE", type=out_file,
                   help="output file (default: stdout for csv/jsonl; required for parquet)")
    e.add_argument("--features", action="store_true", help="include the feature columns")
    e.add_argument("--workers", type=workers(), default=1,
                   help="with --features: race processes that recompute the features the "
                        "log did not keep (default 1: in this process)")
    add_cluster(e)
    e.add_argument("--exploration", default=None,
                   help="only this exploration's samples (default: every sample)")
    e.set_defaults(func=export)


def export(args: argparse.Namespace) -> int:
    from server.export import export_table, samples_frame
    from server import open_store

    if args.format == "parquet" and args.out is None:
        raise UsageError("--out FILE is required for parquet")
    if "://" not in args.store and not Path(args.store).exists():
        raise UsageError(f"no sample log at {args.store}")
    if args.cluster is not None and args.workers == 1:
        args.workers = None  # the default: not asked for beside --cluster
    runner = cluster_runner(args, label="samples export")
    if runner is None and args.workers > 1:
        from functools import partial

        from server.runners.pool import ProcessRunner

        runner = partial(ProcessRunner, args.workers)
    with open_store(args.store) as store:
        frame = samples_frame(store, features=args.features, exploration=args.exploration,
                              runner=runner)
    if frame.empty and args.exploration is not None:
        raise UsageError(f"no samples of exploration {args.exploration!r} in {args.store}; "
                         "nothing written")
    export_table(frame, args.format, args.out or sys.stdout)
    if args.out:
        print(f"{len(frame)} samples, {frame.shape[1]} columns -> {args.out}", file=sys.stderr)
    return 0
