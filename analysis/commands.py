"""``racebound grid`` and ``racebound report``: the analysis subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Sequence

from .cli import positive_int
from .errors import AnalysisError


def _floats(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}"
                                         ) from None
    from sim.config import WEIGHT_BOUNDS, weight_bounds_error

    if not values:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    for v in values:  # the weight-bounds rule of the race command and the server
        if weight_bounds_error((v,)) is not None:
            lo, hi = WEIGHT_BOUNDS
            raise argparse.ArgumentTypeError(
                f"{v!r} is not a weight in [{lo:g}, {hi:g}] (got {text!r})")
    return values


def _names(text: str) -> tuple[str, ...]:
    names = tuple(v.strip() for v in text.split(",") if v.strip())
    if not names:
        raise argparse.ArgumentTypeError("expected at least one name")
    return names


def register(sub: Any) -> None:
    g = sub.add_parser(
        "grid", help="run the paper's grid search into a resumable run directory",
        description="Run every weight combination x scenario x planner (the paper's grid: "
                    "125 x 4 x 2) in parallel into RUN_DIR, skipping races already there, "
                    "and print Table I beside the paper's figures.")
    g.add_argument("run_dir", metavar="RUN_DIR", type=Path)
    g.add_argument("--size", type=positive_int, default=5,
                   help="values per weight axis (default 5: theta1 linspace(0.001, 1), "
                        "theta2, theta3 linspace(0, 1))")
    for i in (1, 2, 3):
        g.add_argument(f"--theta{i}", type=_floats, default=None, metavar="LIST",
                       help=f"explicit theta{i} values, comma-separated (overrides --size)")
    g.add_argument("--scenarios", type=_names, default=None, metavar="LIST",
                   help="spawn scenarios (default: all four)")
    g.add_argument("--planners", type=_names, default=None, metavar="LIST",
                   help="attacker planners (default: scalar,vector)")
    g.add_argument("--cost-structure", default="radial")
    g.add_argument("--solver", default=None, help="vector planner solver (fast, cvxpy)")
    g.add_argument("--rules", type=_names, default=None, metavar="LIST",
                   help="rule sets, comma-separated (default: authors,corrected, so Table I "
                        "shows both beside the paper; --rules authors for the authors' "
                        "code only)")
    g.add_argument("--workers", type=positive_int, default=None,
                   help="local worker processes (default: CPU count)")
    g.add_argument("--server", action="append", default=[], metavar="URL",
                   help="run the races through this running validation server instead of "
                        "the local pool (repeatable: work is spread over all of them, and a "
                        "dropped server's races are retried on the others; token: "
                        "$RACEBOUND_TOKEN)")
    g.add_argument("--store", default=None, metavar="PATH_OR_DSN",
                   help="with --server: the sample store those servers log to (SQLite path "
                        "or postgresql:// DSN); the features table is read from it")
    g.add_argument("--window", type=positive_int, default=8,
                   help="with --server: run requests in flight per server (default 8)")
    g.add_argument("--chunk", type=positive_int, default=100,
                   help="races per committed Parquet part (default 100)")
    g.add_argument("--limit", type=positive_int, default=None,
                   help="run at most this many new races now (resume later)")
    g.add_argument("--no-features", action="store_true",
                   help="skip the per-round features table (faster, no explanations)")
    g.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    g.set_defaults(func=grid_command)
    register_report(sub)


def grid_spec_from_args(args: argparse.Namespace) -> Any:
    from .grid import ALL_RULES, PAPER_PLANNERS, PAPER_SCENARIOS, GridSpec

    base = GridSpec.paper(args.size, scenarios=args.scenarios or PAPER_SCENARIOS,
                          planners=args.planners or PAPER_PLANNERS,
                          cost_structure=args.cost_structure, solver=args.solver,
                          rules=args.rules or ALL_RULES)
    thetas = list(base.thetas)
    for i in range(3):
        given = getattr(args, f"theta{i + 1}")
        if given is not None:
            if i >= len(thetas):
                raise AnalysisError(f"--theta{i + 1} given but the cost structure has "
                                    f"{len(thetas)} objectives")
            thetas[i] = given
    return GridSpec(tuple(thetas), base.scenarios, base.planners, base.cost_structure,
                    base.solver, base.rules)


def _check_planners(planners: Sequence[str], solver: str | None, g: int) -> None:
    from planners import PlannerError, make_planner

    for name in planners:
        try:
            make_planner(name, (1.0,) * g, **({"solver": solver} if solver and
                                               name != "scalar" else {}))
        except PlannerError as exc:
            raise AnalysisError(str(exc)) from None
        except ImportError as exc:
            raise AnalysisError(f"planner {name!r} is not available: {exc}") from None


def grid_command(args: argparse.Namespace) -> int:
    import sys

    from .cli import UsageError
    from .grid import load_races, run_grid
    from .tables import table_one

    runner = None
    features = not args.no_features
    try:
        spec = grid_spec_from_args(args)
        _check_planners(spec.planners, spec.solver, len(spec.thetas))
        if args.server:
            runner, features = _server_runner(args, spec, features)
        elif args.store is not None:
            raise AnalysisError("--store is for --server runs (the local pool writes the "
                                "features itself)")
        done = run_grid(args.run_dir, spec, features=features, workers=args.workers,
                        runner=runner, chunk_size=args.chunk, limit=args.limit,
                        progress=not args.no_progress)
        races = load_races(args.run_dir)
    except AnalysisError as exc:
        raise UsageError(str(exc)) from None
    rate = done.ran / done.elapsed_s if done.elapsed_s > 0 else 0.0
    how = (f"{len(args.server)} server{'s' if len(args.server) != 1 else ''}" if runner
           else f"{done.workers} worker{'s' if done.workers != 1 else ''}")
    print(f"grid {args.run_dir}: {done.ran} races run ({rate:.1f}/s, {done.elapsed_s:.1f} s, "
          f"{how}), {done.skipped} already "
          f"there, {done.total} in this grid, {len(races)} in the run directory"
          + (" -- interrupted; run again to resume" if done.interrupted else ""))
    if runner is not None:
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
    return 1 if runner is not None and runner.errors else 0


def _server_runner(args: argparse.Namespace, spec: Any, features: bool) -> tuple[Any, bool]:
    """The runner for ``--server``, checked against every server before anything is
    written; and whether the features table can be written (it needs ``--store``)."""
    import sys

    from .grid import model_fingerprints
    from .grid_server import ServerRunner

    if args.workers is not None:
        raise AnalysisError("--workers is for the local pool; the servers have their own")
    runner = ServerRunner(args.server, args.store, window=args.window,
                          log_features=features)
    runner.check_store()
    runner.probe(spec.tasks(), model_fingerprints())
    if features and args.store is None:
        print("racebound grid: writing the races table only: the features table is read from "
              "the servers' sample store, give --store PATH_OR_DSN (the store they log to)",
              file=sys.stderr)
        features = False
    return runner, features


def register_report(sub: Any) -> None:
    r = sub.add_parser(
        "report", help="write an HTML report and a markdown summary",
        description="Write report.html (self-contained, figures embedded) and report.md "
                    "from a run directory and/or imported files: the authors' sample-log "
                    "JSON, SEMBAS result JSON, or racebound exploration records.")
    r.add_argument("inputs", nargs="+", metavar="RUN_DIR_OR_JSON", type=Path)
    r.add_argument("--out", type=Path, default=None,
                   help="output directory (default: the first input directory, or the "
                        "current directory for files)")
    r.add_argument("--title", default="racebound report")
    r.add_argument("--no-explain", action="store_true",
                   help="do not fit surrogates when a run has no stored explanations")
    r.add_argument("--edge-cases", type=int, default=2,
                   help="edge-case pairs replayed per exploration (default 2; 0: none)")
    r.add_argument("--store", action="append", default=[], metavar="PATH_OR_DSN",
                   help="also explain the exploration samples in this sample log "
                        "(repeatable; a run directory's campaign log is found by itself)")
    r.add_argument("--selection", choices=("fast", "exact"), default="fast",
                   help="model selection of the authors' surrogate pipeline: fast (default: "
                        "decision tree vs XGBoost, 3-fold CV on a 600-row sample, SHAP on "
                        "1,500 rows; fits the report's 3-minute budget) or exact (the "
                        "authors' four models, 10-fold CV and SHAP on every row; hours on 2 "
                        "cores)")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=report_command)


def report_command(args: argparse.Namespace) -> int:
    import sys

    from .cli import UsageError
    from .report import build_report
    from .surrogates import get_protocol

    out = args.out or (args.inputs[0] if args.inputs[0].is_dir() else Path("."))
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    try:
        html_path, md_path, rep = build_report(args.inputs, out, title=args.title,
                                               explain=not args.no_explain,
                                               edge_cases=args.edge_cases,
                                               stores=args.store, log=log,
                                               protocol=get_protocol(args.selection))
    except AnalysisError as exc:
        raise UsageError(str(exc)) from None
    print(f"report: {html_path} ({len(rep.figures)} figures), {md_path}")
    return 0
