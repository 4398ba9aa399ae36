"""``racebound grid``: the paper's grid search into a resumable run directory."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from analysis.cli import UsageError
from analysis.cli.args import (add_cluster, add_cost_structure, add_rules, add_server, add_store,
                               check_case, cluster_runner, count, names, out_dir, token,
                               weight_values, workers)


#: Upper bound of --size: 40 values per axis are 64,000 weights, 512,000 races for the
#: paper's 4 scenarios x 2 planners x 2 rule sets (hours on a small machine).
MAX_SIZE = 40


def configure(p: argparse.ArgumentParser) -> None:
    p.description = ("Run every weight combination x scenario x planner (the paper's grid: "
                     "125 x 4 x 2) in parallel into RUN_DIR, skipping races already there, "
                     "and print Table I beside the paper's figures.")
    p.add_argument("run_dir", metavar="RUN_DIR", type=out_dir)
    p.add_argument("--size", type=count(1, MAX_SIZE, f"{MAX_SIZE ** 3:,} weights"), default=5,
                   help="values per weight axis (default 5: theta1 linspace(0.001, 1), "
                        "theta2, theta3 linspace(0, 1))")
    for i in (1, 2, 3):
        p.add_argument(f"--theta{i}", type=weight_values, default=None, metavar="LIST",
                       help=f"explicit theta{i} values, comma-separated (overrides --size; "
                            "default: from --size)")
    p.add_argument("--scenarios", type=names("scenario"), default=None, metavar="LIST",
                   help="spawn scenarios (default: all four)")
    p.add_argument("--planners", type=names("planner"), default=None, metavar="LIST",
                   help="attacker planners (default: scalar,vector)")
    from sim.case import DEFAULT_CASE

    add_cost_structure(p, DEFAULT_CASE.cost_structure,
                       f"radial or linear (default {DEFAULT_CASE.cost_structure})")
    p.add_argument("--solver", default=None,
                   help="vector planner solver: fast or cvxpy (default fast)")
    add_rules(p, many=True,
              help="rule sets, comma-separated (default: authors,corrected, so Table I "
                   "shows both beside the paper; --rules authors for the authors' code "
                   "only)")
    p.add_argument("--workers", type=workers(), default=None,
                   help="local worker processes (default: the cores)")
    add_server(p, "run the races through this running validation server instead of the "
                  "local pool (repeatable: work is spread over all of them, and a dropped "
                  "server's races are retried on the others; default: the local pool; "
                  "token: $RACEBOUND_TOKEN)")
    add_cluster(p)
    add_store(p, "with --server: the sample store those servers log to; the features table "
                 "is read from it (default: none, no features table)")
    p.add_argument("--window", type=count(1, 256), default=8,
                   help="with --server: run requests in flight per server (default 8)")
    p.add_argument("--chunk", type=count(1, 100_000), default=100,
                   help="races per committed Parquet part (default 100)")
    p.add_argument("--limit", type=count(1, 10**9), default=None,
                   help="run at most this many new races now, resume later (default: all)")
    p.add_argument("--no-features", action="store_true",
                   help="skip the per-round features table (faster, no explanations)")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.set_defaults(func=run)


def spec_of(args: argparse.Namespace) -> Any:
    """The :class:`analysis.campaigns.grid.GridSpec` the options describe."""
    from analysis.campaigns.grid import ALL_RULES, PAPER_PLANNERS, PAPER_SCENARIOS, GridSpec

    base = GridSpec.paper(args.size, scenarios=args.scenarios or PAPER_SCENARIOS,
                          planners=args.planners or PAPER_PLANNERS,
                          cost_structure=args.cost_structure, solver=args.solver,
                          rules=args.rules or ALL_RULES)
    thetas = list(base.thetas)
    for i in range(3):
        given = getattr(args, f"theta{i + 1}")
        if given is not None:
            if i >= len(thetas):
                raise UsageError(f"--theta{i + 1} given but the cost structure has "
                                 f"{len(thetas)} objectives")
            thetas[i] = given
    return GridSpec(tuple(thetas), base.scenarios, base.planners, base.cost_structure,
                    base.solver, base.rules)


def describe(spec: Any) -> str:
    """``125 weights x 4 scenarios x 2 planners x 2 rule sets``."""
    weights = 1
    for axis in spec.thetas:
        weights *= len(axis)
    parts = [(weights, "weights"), (len(spec.scenarios), "scenarios"),
             (len(spec.planners), "planners"), (len(spec.rules), "rule sets")]
    return " x ".join(f"{n:,} {what[:-1] if n == 1 else what}" for n, what in parts)


def check_planners(spec: Any) -> None:
    """Make each planner once, so a bad solver or a missing dependency is one line
    before any race runs."""
    from planners import UnknownNameError, make_planner

    for name in spec.planners:
        try:
            make_planner(name, (1.0,) * len(spec.thetas),
                         **({"solver": spec.solver} if spec.solver and name != "scalar"
                            else {}))
        except ImportError as exc:
            raise UsageError(f"planner {name!r} is not available: {exc}") from None
        except UnknownNameError as exc:
            raise UsageError(f"argument --solver: {exc}") from None


def run(args: argparse.Namespace) -> int:
    from analysis.campaigns.grid import load_races, run_grid
    from analysis.tables import table_one

    runner: Any = None
    features = not args.no_features
    check_case(args)
    spec = spec_of(args)
    check_planners(spec)
    cluster = cluster_runner(args)
    if cluster is not None:
        from analysis.campaigns.grid import runner_rows

        runner = runner_rows(cluster)
    elif args.server:
        runner, features = server_runner(args, spec, features)
    elif args.store is not None:
        raise UsageError("--store is for --server runs (the local pool writes the features "
                         "itself)")
    def announce(plan: Any) -> None:
        todo = plan.total - plan.skipped - plan.left
        print(f"grid {args.run_dir}: {plan.total:,} races in this grid ({describe(spec)}); "
              f"{plan.skipped:,} already there, running {todo:,} now"
              + (f", {plan.left:,} left for later (--limit)" if plan.left else ""),
              file=sys.stderr, flush=True)

    done = run_grid(args.run_dir, spec, features=features, workers=args.workers,
                    runner=runner, chunk_size=args.chunk, limit=args.limit,
                    progress=not args.no_progress,
                    announce=None if args.no_progress else announce)
    races = load_races(args.run_dir)
    rate = done.ran / done.elapsed_s if done.elapsed_s > 0 else 0.0
    how = (f"cluster {args.cluster.text}" if cluster is not None
           else f"{len(args.server)} server{'s' if len(args.server) != 1 else ''}" if runner
           else f"{done.workers} worker{'s' if done.workers != 1 else ''}")
    left = done.total - done.skipped - done.ran
    print(f"grid {args.run_dir}: {done.ran} races run ({rate:.1f}/s, {done.elapsed_s:.1f} s, "
          f"{how}), {done.skipped} already there, {done.total} in this grid"
          + (f" ({left} not run yet: run again to go on)" if left else "")
          + f", {len(races)} in the run directory"
          + (" -- interrupted; run again to resume" if done.interrupted else ""))
    if runner is not None and cluster is None:
        for r in runner.reports.values():
            print(f"  server {r.url}: {r.answered} answered, {r.retried} retried"
                  + ("" if r.alive else f" (lost: {r.last_error})"))
        if runner.errors:
            print(f"racebound grid: {len(runner.errors)} race(s) failed on the servers and were"
                  f" not written (run again to retry); first: {runner.errors[0]}",
                  file=sys.stderr)
    print()
    print(table_one(races).to_text())
    if done.interrupted:
        return 130
    return 1 if runner is not None and cluster is None and runner.errors else 0


def server_runner(args: argparse.Namespace, spec: Any, features: bool) -> tuple[Any, bool]:
    """The runner for ``--server``, checked against every server before anything is
    written; and whether the features table can be written (it needs ``--store``)."""
    from analysis.campaigns.grid import model_fingerprints
    from analysis.campaigns.grid_server import ServerRunner

    if args.workers is not None:
        raise UsageError("--workers is for the local pool; the servers have their own")
    runner = ServerRunner(args.server, args.store, window=args.window,
                          log_features=features, token=token(args))
    runner.check_store()
    runner.probe(spec.tasks(), model_fingerprints())
    if features and args.store is None:
        print("racebound grid: writing the races table only: the features table is read from "
              "the servers' sample store, give --store PATH_OR_DSN (the store they log to)",
              file=sys.stderr)
        features = False
    return runner, features
