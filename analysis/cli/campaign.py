"""``racebound campaign``: the paper's explorations, several at a time, then Table II."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from analysis.cli import UsageError
from analysis.cli.args import add_rules, cluster_runner, count, names, out_dir, token
from analysis.cli.explore import add_spec_arguments, spec_of


def configure(p: argparse.ArgumentParser) -> None:
    from sim.wire import METRICS

    from analysis.campaigns.campaign import PLANNERS

    p.description = ("Run the paper's boundary explorations (4 scenarios x 2 planners x 3 "
                     "outcomes, under both rule sets by default: 48) concurrently through an "
                     "embedded server or --server URLs, resumably, then print Table II "
                     "(paper | authors | corrected) and the envelope comparison of the two "
                     "planners.")
    p.add_argument("run_dir", metavar="RUN_DIR", type=out_dir,
                   help="run directory (shared with racebound grid/report)")
    p.add_argument("--scenarios", type=names("scenario"), default=None, metavar="LIST",
                   help="spawn scenarios, comma-separated (default: all)")
    p.add_argument("--planners", type=names("planner", PLANNERS), default=PLANNERS,
                   metavar="LIST", help="default: %s" % ",".join(PLANNERS))
    p.add_argument("--metrics", type=names("metric", METRICS), default=METRICS,
                   metavar="LIST", help="default: %s" % ",".join(METRICS))
    add_rules(p, many=True, dest="rule_sets",
              help="rule sets, comma-separated (default: all; --rules authors for the "
                   "authors' code only)")
    p.add_argument("--check-volume", type=count(1, 100_000), default=None, metavar="N",
                   help="also race N seeded uniform weight vectors per exploration and show "
                        "their success share beside SEMBAS's volume estimate (e.g. 300; "
                        "default: none)")
    p.add_argument("--window", type=count(1, 256), default=16,
                   help="requests in flight per server connection (default %(default)s)")
    add_spec_arguments(p, choose_case=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sim
    from sembas_client.errors import DriverError

    from analysis.campaigns.campaign import campaign_specs, run_campaign, run_checks
    from analysis.campaigns.explore import check_spec
    from analysis.present.report.volumes import campaign_tables_text
    from analysis.rundir import CAMPAIGN_DIR, RunDir

    template = spec_of(args)
    specs = campaign_specs(args.scenarios or tuple(sim.SCENARIOS), args.planners,
                           args.metrics, template, args.rule_sets or tuple(sim.RULE_SETS))
    for s in specs:
        check_spec(s)
    run_dir = Path(args.run_dir)
    if args.server:
        from analysis.campaigns.explore import probe_servers

        probe_servers(args.server, token(args))  # before anything is written
    cluster = cluster_runner(args)
    RunDir.open(run_dir)
    try:
        summary = run_campaign(run_dir, specs, urls=args.server, workers=args.workers,
                               window=args.window, quiet=args.quiet, token=token(args),
                               cluster=cluster)
    except DriverError as exc:
        raise UsageError(f"{exc} (finished explorations are kept; re-run to resume)") from None
    except KeyboardInterrupt:
        print(f"interrupted: finished explorations and the others' progress are saved in "
              f"{run_dir}; run the same command again to resume", file=sys.stderr)
        return 130
    print(f"campaign: {len(summary['ran'])} exploration(s) run, {summary['skipped']} already "
          f"finished, {summary['elapsed_s']:.1f} s")
    if args.check_volume:
        t0 = time.perf_counter()
        checked = run_checks(run_dir, specs, args.check_volume, args.workers,
                             runner=cluster_runner(args, label="campaign --check-volume"))
        print(f"  uniform volume checks: {checked} run ({args.check_volume} races each, "
              f"{time.perf_counter() - t0:.1f} s)")
    for url, answered, retried in summary["servers"]:
        print(f"  server {url}: {answered} samples answered, {retried} retried")
    for name, failures in summary["failures"].items():
        print(f"  {name}: {len(failures)} failed race(s), counted as outside the success "
              f"mode; first: {failures[0]}")
    print()
    print(campaign_tables_text(run_dir))
    print(f"\nrecords in {run_dir / CAMPAIGN_DIR}; report with: racebound report {run_dir}")
    return 1 if summary["failures"] else 0
