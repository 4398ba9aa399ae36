"""``racebound explore``: one boundary exploration (the main job); and the option groups
every exploration command takes."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import Any

from analysis.cli import UsageError
from analysis.cli.args import (add_cluster, add_cost_structure, add_planner, add_rules,
                               add_scenario, add_server, cluster_runner, count, number, out_dir,
                               token, workers)

#: Upper bounds of the method's counts: a hundred times the paper's (250 boundary
#: points, 500 global samples), a few hours of races on a small machine.
MAX_BUDGET = 100_000
#: Upper bound of --max-samples (a cap above it would never be reached in practice).
MAX_SAMPLES = 10_000_000
#: Upper bound of the look-ahead K: requests in flight per exploration; beyond the
#: races a server runs at once (its workers) they only wait in its queue, and one
#: connection may have 32 in flight by default.
MAX_LOOKAHEAD = 256

# Each option is defined once, in one of these groups; a command takes the groups it
# needs (explore and campaign all of them, bridge only the case and one --server).


def add_case_arguments(p: argparse.ArgumentParser, choose_case: bool = True) -> None:
    """What is explored: the race case (scenario, planner, outcome) and its model
    options. Without ``choose_case`` the scenario, planner and metric are left to the
    caller (a campaign runs every one)."""
    from sim.case import DEFAULT_EXPLORATION_CASE as D

    if choose_case:
        from sim.wire import METRICS

        add_scenario(p, D.scenario, f"spawn scenario (default {D.scenario})")
        add_planner(p, D.planner,
                    f"attacker planner: scalar or vector (default {D.planner}: the "
                    "method the paper explores; racebound race defaults to scalar, "
                    "the reference planner)")
        p.add_argument("--metric", default=D.metrics[0], choices=METRICS,
                       help=f"the outcome whose success mode is explored (default "
                            f"{D.metrics[0]})")
    p.add_argument("--solver", default=D.solver,
                   help="vector planner solver: fast or cvxpy (default fast; the scalar "
                        "planner has none)")
    if choose_case:
        add_rules(p, default=D.rules,
                  help="rule set: authors (the authors' code, the paper's figures) or "
                       f"corrected (the paper's mathematics) (default {D.rules})")
    add_cost_structure(p, D.cost_structure, f"radial or linear (default {D.cost_structure})")
    p.add_argument("--feature-blobs", action="store_true",
                   help="also keep every sample's per-round features in the sample log "
                        "(~15-20 kB per sample); without it the log keeps ~0.6 kB per "
                        "sample and the features are recomputed from the logged sample "
                        "when a report or an export needs them")


def add_method_arguments(p: argparse.ArgumentParser) -> None:
    """The SEMBAS method's budgets and parameters (the paper's defaults) and the
    look-ahead K; the record is a function of these and the seed."""
    from sembas_client.config import DEFAULT_LOOKAHEAD, ExplorerConfig

    d = ExplorerConfig()
    p.add_argument("--max-gs", type=count(1, MAX_BUDGET), default=d.max_global_samples,
                   help="global-search samples at most (default %(default)s)")
    p.add_argument("--boundary-points", type=count(1, MAX_BUDGET), default=d.boundary_points,
                   help="boundary points to find (default %(default)s)")
    p.add_argument("--jump-distance", type=number(0, 1, open_high=True),
                   default=d.jump_distance,
                   help="adherence step d in normalised units (default %(default)s)")
    p.add_argument("--max-samples", type=count(1, MAX_SAMPLES), default=None,
                   help="end each exploration once its record holds this many samples "
                        "(default: no cap). Its boundary is then incomplete: no volume is "
                        "estimated, and tables say so; the record depends on the seed, K "
                        "and this cap")
    p.add_argument("--seed", type=count(0, 2**32 - 1), default=d.seed,
                   help="random seed (default %(default)s)")
    p.add_argument("--sampler", default=d.global_sampler, choices=("uniform", "sobol", "halton"),
                   help="global-search sampler")
    p.add_argument("--lookahead", type=count(1, MAX_LOOKAHEAD), default=DEFAULT_LOOKAHEAD,
                   metavar="K",
                   help="requests an exploration keeps in flight: up to K global-search "
                        "samples and K boundary points' adherers at once (default "
                        "%(default)s). The record depends on the seed and K only, never on "
                        "the number of workers; K=1 is the paper's sequential exploration")


def add_server_arguments(p: argparse.ArgumentParser, many: bool = True) -> None:
    """Where the races run: an embedded server, or running ones; and the output."""
    if many:
        add_server(p, "use running servers (repeatable: the work is spread over all of "
                      "them) instead of an embedded one (default: an embedded server); "
                      "token: $RACEBOUND_TOKEN")
        p.add_argument("--workers", type=workers(), default=None,
                       help="race processes of the embedded server (default: the cores)")
        add_cluster(p)
    else:
        add_server(p, "evaluate through this running server instead of in-process "
                      "(default: in-process; token: $RACEBOUND_TOKEN)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def add_spec_arguments(p: argparse.ArgumentParser, choose_case: bool = True) -> None:
    """Everything an exploration command takes: case, method and servers."""
    add_case_arguments(p, choose_case)
    add_method_arguments(p)
    add_server_arguments(p)


def spec_of(args: argparse.Namespace) -> Any:
    """The :class:`analysis.campaigns.explore.ExplorationSpec` the options describe, its names
    checked (one clear line before any server starts)."""
    from sembas_client.config import ExplorerConfig
    from sembas_client.errors import ExplorerConfigError
    from sim.case import DEFAULT_EXPLORATION_CASE as D

    from analysis.campaigns.explore import CONFIG_OPTIONS, ExplorationSpec, check_spec
    from analysis.cli.args import check_case

    check_case(args)
    d = ExplorerConfig()
    try:
        config = ExplorerConfig.with_lookahead(
            getattr(args, "lookahead", 1),
            max_global_samples=getattr(args, "max_gs", d.max_global_samples),
            boundary_points=getattr(args, "boundary_points", d.boundary_points),
            jump_distance=getattr(args, "jump_distance", d.jump_distance),
            seed=getattr(args, "seed", d.seed),
            global_sampler=getattr(args, "sampler", d.global_sampler),
            max_samples=getattr(args, "max_samples", None))
    except ExplorerConfigError as exc:  # the types checked each value; say it by its option
        raise UsageError(f"argument {CONFIG_OPTIONS.get(exc.field, exc.field)}: {exc.reason} "
                         f"(got {exc.value!r})") from None
    spec = ExplorationSpec.of(getattr(args, "scenario", D.scenario),
                              getattr(args, "planner", D.planner),
                              getattr(args, "metric", D.metrics[0]), solver=args.solver,
                              cost_structure=args.cost_structure, config=config,
                              features=bool(getattr(args, "feature_blobs", False)),
                              rules=getattr(args, "rules", D.rules))
    check_spec(spec)
    return spec


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Explore the boundary of one outcome's success mode over the attacker's weight "
        "space with the SEMBAS method, through an embedded validation server (or --server "
        "URLs). Defaults: the paper's case (inside_edge, vector planner, pass) and "
        "parameters. Progress shows the phase: GS global search, SS surface search, BE "
        "boundary exploration. Re-running with the same --out resumes an unfinished "
        "exploration (Ctrl-C keeps what was done) and reports a finished one.")
    add_spec_arguments(p)
    p.add_argument("--out", type=out_dir, default=None,
                   help="output directory (default runs/explore-NAME-TIME)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from analysis.campaigns.explore import (default_out_dir, existing_exploration, files_of,
                                            probe_servers, run_explore, saved_progress, summary)

    spec = spec_of(args)
    out_dir = Path(args.out) if args.out else default_out_dir(spec)
    done = existing_exploration(spec, out_dir)
    if done is not None:
        print(f"exploration {spec.name} in {out_dir} is already complete "
              f"({done.sample_count} samples); nothing to run. Use another --out to "
              "explore again.")
        print(summary(spec, done, files_of(out_dir, spec.name), None, None))
        return 0
    cluster = cluster_runner(args)
    if args.server:
        probe_servers(args.server, token(args))  # before anything is written
    if not args.quiet:
        where = (f"{len(args.server)} server(s): {', '.join(args.server)}" if args.server
                 else f"an embedded validation server on cluster {args.cluster.text}"
                 if cluster is not None else "an embedded validation server")
        saved = saved_progress(out_dir, spec.name)
        doing = (f"resuming: {saved[0]} samples, {saved[1]} boundary points done"
                 if saved is not None else "look-ahead")
        print(f"explore {spec.name}: {doing}{'; look-ahead' if saved else ''} "
              f"{spec.config.lookahead}, through {where}; writing to {out_dir}",
              file=sys.stderr, flush=True)
    try:
        record, files, result, elapsed = run_explore(spec, out_dir, args.server, args.workers,
                                                     quiet=args.quiet, token=token(args),
                                                     runner=cluster)
    except KeyboardInterrupt:
        kept = ""
        # Deliberately broad: the record may be half-written as the interrupt lands, and
        # the resume hint below matters more than its sample count.
        with contextlib.suppress(Exception):
            saved = saved_progress(out_dir, spec.name)
            if saved is not None:
                kept = f" ({saved[0]} samples, {saved[1]} boundary points saved)"
        print(f"interrupted{kept}: run the same command with --out {out_dir} to resume "
              "where it stopped", file=sys.stderr)
        return 130
    print(summary(spec, record, files, elapsed, result))
    return 1 if result.failures else 0
