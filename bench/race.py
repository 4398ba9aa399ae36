"""Race throughput: median and spread of milliseconds per race, per-stage split.

Usage: python bench/race.py [--repeats 20] [--planners scalar,vector] [--rules authors,corrected]

Prints, for each rule set x scenario x planner x weight vector, the median, IQR, min and max wall
time of a full 30-round race (no early stop), races per second, and where the time went
(roll-outs, costs, decisions, outcomes), plus the ratio against the authors' simulator
(~550 ms per scalar race, ~1.6-2.2 s per vector race on this class of machine).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

import sim

AUTHORS_MS = {"scalar": 550.0, "vector": 1900.0}
WEIGHTS = [(1.0, 0.25, 0.25), (0.5, 1.0, 0.75)]


def measure(scenario: str, planner: str, weights: tuple[float, ...], repeats: int,
            rules: str, solver: str | None = None
            ) -> tuple[list[float], dict[str, float], float]:
    """Wall times of full races, the mean stage split, and the share of adjusted rounds."""
    first = sim.run_race(scenario, planner, weights, solver=solver, rules=rules)  # warm-up
    times, profile = [], {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.run_race(scenario, planner, weights, solver=solver, rules=rules, profile=profile)
        times.append(time.perf_counter() - t0)
    adjusted = first.outcome.adjustments / len(first.rounds)
    return times, {k: v / repeats for k, v in profile.items()}, adjusted


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--planners", default="scalar,vector")
    ap.add_argument("--rules", default=",".join(sim.RULE_SETS))
    args = ap.parse_args()
    planners = [p for p in args.planners.split(",") if p]
    rule_sets = [r for r in args.rules.split(",") if r]
    print(f"python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} cores; "
          f"{args.repeats} races per case")
    print(f"{'rules':<9} {'scenario':<13} {'planner':<7} {'weights':<15} {'median ms':>9} "
          f"{'IQR':>6} {'min':>6} {'max':>6} {'races/s':>8} {'x authors':>9} {'adj%':>5}  "
          f"stages ms (rollouts/costs/decisions/outcomes)")
    medians: dict[tuple[str, str], list[float]] = {}
    shares: dict[tuple[str, str], list[float]] = {}
    for rules in rule_sets:
        for planner in planners:
            for scenario in sim.SCENARIOS:
                for w in WEIGHTS:
                    times, stages, adjusted = measure(scenario, planner, w, args.repeats,
                                                      rules)
                    ms = np.array(times) * 1e3
                    q1, med, q3 = np.percentile(ms, [25, 50, 75])
                    medians.setdefault((rules, planner), []).append(float(med))
                    shares.setdefault((rules, planner), []).append(adjusted)
                    split = "/".join(f"{stages[k] * 1e3:.2f}" for k in
                                     ("rollouts", "costs", "decisions", "outcomes"))
                    print(f"{rules:<9} {scenario:<13} {planner:<7} "
                          f"{','.join(f'{x:g}' for x in w):<15} {med:9.2f} {q3 - q1:6.2f} "
                          f"{ms.min():6.2f} {ms.max():6.2f} {1e3 / med:8.0f} "
                          f"{AUTHORS_MS[planner] / med:8.0f}x {100 * adjusted:5.0f}  {split}")
    for (rules, planner), values in medians.items():
        med = statistics.median(values)
        adj = 100 * statistics.mean(shares[(rules, planner)])
        print(f"overall median {rules} {planner}: {med:.2f} ms per race, {1e3 / med:.0f} "
              f"races/s, {AUTHORS_MS[planner] / med:.0f}x the authors' "
              f"~{AUTHORS_MS[planner]:.0f} ms; adjusted rounds {adj:.0f}%")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
