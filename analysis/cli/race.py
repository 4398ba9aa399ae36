"""``racebound race``: run one race and print its outcomes."""

from __future__ import annotations

import argparse
import time

from analysis.cli.args import (add_cost_structure, add_planner, add_rules, add_scenario, check_case,
                               weights)

#: What the outcome lines mean (shown with every race; also in the README).
OUTCOME_NOTE = ("  (pass: the attacker was ahead of the defender at some step of the race; in "
                "lead: the share of rounds\n   at whose start it was ahead. A pass may be "
                "lost again, so pass yes with 0 % in lead is possible.)")


def configure(p: argparse.ArgumentParser) -> None:
    from sim.case import DEFAULT_CASE as D

    p.description = "Run one race headlessly and print its outcomes."
    add_scenario(p, D.scenario, f"spawn scenario (see --list; default {D.scenario})")
    add_planner(p, D.planner,
                f"attacker planner (see --list; default {D.planner}: the reference "
                "planner, the cheapest race; racebound explore defaults to vector, "
                "the method the paper explores)")
    p.add_argument("--weights", type=weights, default=D.weights,
                   help="attacker weights theta, comma-separated (default "
                        f"{','.join(f'{w:g}' for w in D.weights)})")
    add_cost_structure(p, D.cost_structure,
                       f"cost structure (see --list; default {D.cost_structure})")
    p.add_argument("--solver", default=D.solver,
                   help="vector planner solver: fast or cvxpy (default fast; the scalar "
                        "planner has none)")
    add_rules(p, default=D.rules,
              help=f"rule set: authors (the authors' code) or corrected (the paper's "
                   f"mathematics); see --list (default {D.rules})")
    p.add_argument("--stop-when", default="", metavar="METRICS",
                   help="stop once these classifications are decided, e.g. pass,bounds "
                        "(default: run every round); the others are then not decided")
    p.add_argument("--features", action="store_true", help="include per-round features")
    p.add_argument("--json", action="store_true", help="print the JSON record")
    p.add_argument("--list", action="store_true",
                   help="list scenarios, planners, solvers and cost structures")
    p.set_defaults(func=run)


def print_catalogs() -> None:
    from planners import COST_STRUCTURES, SOLVERS, planner_names
    from sim.wire import METRICS
    from sim.rules import RULE_SETS
    from sim.scenarios import SCENARIOS

    print("scenarios:")
    for s in SCENARIOS.values():
        print(f"  {s.name:<14} {s.description}")
    print("planners:")
    for name in planner_names():
        print(f"  {name:<14} solvers: {', '.join(SOLVERS.get(name, ()))}")
    print("cost structures:")
    for c in COST_STRUCTURES.values():
        print(f"  {c.name:<14} {', '.join(c.objectives)}: {c.description}")
    print("rule sets:")
    for r in RULE_SETS.values():
        print(f"  {r.name:<14} {r.description}")
    print(f"metrics: {', '.join(METRICS)}")


def run(args: argparse.Namespace) -> int:
    from planners import COST_STRUCTURES
    from sim.case import RaceCase
    from sim.outcome import metric_order
    from sim.race import run_case

    from analysis.cli import UsageError

    if args.list:
        print_catalogs()
        return 0
    check_case(args)
    try:
        stop = metric_order(m.strip() for m in args.stop_when.split(",") if m.strip())
    except ValueError as exc:
        raise UsageError(f"argument --stop-when: {exc}") from None
    case = RaceCase(args.scenario, args.planner, args.weights, args.cost_structure,
                    args.solver, args.rules, stop, args.features)
    start = time.perf_counter()
    result = run_case(case)
    elapsed = time.perf_counter() - start
    if args.json:
        print(result.to_json(features=args.features))
        return 0
    o, ran = result.outcome, result.case

    def said(metric: str, text: str) -> str:
        # An outcome a --stop-when race never decided is not what it was at the stop.
        return text if metric in result.decided else "not decided (stopped early)"

    print(f"race {ran.scenario} | planner {ran.planner}"
          f"{' (' + ran.solver + ')' if ran.solver else ''} | weights "
          f"{','.join(f'{w:g}' for w in ran.weights)} | costs {ran.cost_structure}"
          f" | rules {ran.rules}")
    print(f"  pass        {said('pass', 'yes' if o.passed else 'no')}")
    print(f"  on track    {said('bounds', 'yes' if not o.out_of_bounds else 'no (out of bounds)')}")
    print(f"  collision   {said('collision', 'yes' if o.collision else 'no')}")
    print(f"  min distance {o.min_distance:.2f} m | in lead {100 * o.lead_fraction:.1f} % of rounds")
    print("  realised    " + ", ".join(f"{n} {c:.3f}" for n, c in
                                      zip(COST_STRUCTURES[ran.cost_structure].objectives
                                          if ran.cost_structure in COST_STRUCTURES else
                                          range(len(o.realised_costs)), o.realised_costs)))
    if ran.planner != "scalar":
        print(f"  adjustments {o.adjustments} of {len(result.rounds)} rounds")
    print(f"  rounds {len(result.rounds)}{' (stopped early)' if result.stopped_early else ''}"
          f" | {elapsed * 1e3:.1f} ms")
    print(OUTCOME_NOTE)
    return 0
