"""Race throughput: median and spread of milliseconds per race, per-stage split, on both
kernel sets.

Usage: python bench/race.py [--repeats 20] [--reference-repeats 5] [--planners scalar,vector]
                            [--rules authors,corrected] [--kernels c,reference]

Prints, for each rule set x scenario x planner x weight vector, the median, IQR, min and max wall
time of a full 30-round race (no early stop) on the compiled C kernels, races per second, and
where the time went (roll-outs, costs, decisions, outcomes), plus the ratio against the authors'
simulator (~550 ms per scalar race, ~1.6-2.2 s per vector race on this class of machine); beside
it the median on the reference kernels (pure Python, planners.kernels) and its ratio to the C.
Both give the same race bit for bit (checked here on every case).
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
import sim.kernels
from planners import kernels

AUTHORS_MS = {"scalar": 550.0, "vector": 1900.0}
WEIGHTS = [(1.0, 0.25, 0.25), (0.5, 1.0, 0.75)]


def measure(scenario: str, planner: str, weights: tuple[float, ...], repeats: int,
            rules: str, solver: str | None = None
            ) -> tuple[list[float], dict[str, float], float, str]:
    """Wall times of full races, the mean stage split, the share of adjusted rounds, and
    the race's record (JSON), on the kernels in use."""
    first = sim.run_race(scenario, planner, weights, solver=solver, rules=rules)  # warm-up
    times: list[float] = []
    profile: dict[str, float] = {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.run_race(scenario, planner, weights, solver=solver, rules=rules, profile=profile)
        times.append(time.perf_counter() - t0)
    adjusted = first.outcome.adjustments / len(first.rounds)
    return times, {k: v / repeats for k, v in profile.items()}, adjusted, first.to_json()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20, help="races per case on the C kernels")
    ap.add_argument("--reference-repeats", type=int, default=5,
                    help="races per case on the reference kernels (much slower)")
    ap.add_argument("--planners", default="scalar,vector")
    ap.add_argument("--rules", default=",".join(sim.RULE_SETS))
    ap.add_argument("--kernels", default="c,reference",
                    help="kernel sets to measure: c, reference or both")
    args = ap.parse_args()
    planners = [p for p in args.planners.split(",") if p]
    rule_sets = [r for r in args.rules.split(",") if r]
    sets = [k for k in args.kernels.split(",") if k]
    if kernels.C in sets and set(sim.kernels.in_use().values()) != {kernels.C}:
        sys.exit(f"bench/race.py: the C kernels are not in use here ({sim.kernels.summary()}): "
                 "build them (pip install -e . with a C compiler), or pass --kernels reference")
    print(f"python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} cores; "
          f"{args.repeats} races per case on the C kernels, {args.reference_repeats} on the "
          f"reference kernels")
    print(f"{'rules':<9} {'scenario':<13} {'planner':<7} {'weights':<15} {'median ms':>9} "
          f"{'IQR':>6} {'min':>6} {'max':>6} {'races/s':>8} {'x authors':>9} {'adj%':>5} "
          f"{'ref ms':>8} {'ref/C':>6}  stages ms (rollouts/costs/decisions/outcomes)")
    medians: dict[tuple[str, str, str], list[float]] = {}
    shares: dict[tuple[str, str], list[float]] = {}
    for rules in rule_sets:
        for planner in planners:
            for scenario in sim.SCENARIOS:
                for w in WEIGHTS:
                    row: dict[str, tuple[list[float], dict[str, float], float, str]] = {}
                    for name in sets:
                        repeats = args.repeats if name == kernels.C else args.reference_repeats
                        with kernels.using(name):
                            row[name] = measure(scenario, planner, w, repeats, rules)
                    if len(row) == 2 and row[kernels.C][3] != row[kernels.REFERENCE][3]:
                        sys.exit(f"bench/race.py: {rules} {scenario} {planner} {w}: the "
                                 "reference kernels raced differently from the C")
                    cells = []
                    for name in sets:
                        med = statistics.median(row[name][0]) * 1e3
                        medians.setdefault((rules, planner, name), []).append(med)
                    first = sets[0]
                    times, stages, adjusted, _ = row[first]
                    ms = np.array(times) * 1e3
                    q1, med, q3 = np.percentile(ms, [25, 50, 75])
                    shares.setdefault((rules, planner), []).append(adjusted)
                    split = "/".join(f"{stages[k] * 1e3:.2f}" for k in
                                     ("rollouts", "costs", "decisions", "outcomes"))
                    if len(row) == 2:
                        ref = statistics.median(row[kernels.REFERENCE][0]) * 1e3
                        cells = [f"{ref:8.1f}", f"{ref / med:5.0f}x"]
                    else:
                        cells = [f"{'':>8}", f"{'':>6}"]
                    print(f"{rules:<9} {scenario:<13} {planner:<7} "
                          f"{','.join(f'{x:g}' for x in w):<15} {med:9.2f} {q3 - q1:6.2f} "
                          f"{ms.min():6.2f} {ms.max():6.2f} {1e3 / med:8.0f} "
                          f"{AUTHORS_MS[planner] / med:8.0f}x {100 * adjusted:5.0f} "
                          f"{' '.join(cells)}  {split}")
    for rules in rule_sets:
        for planner in planners:
            adj = 100 * statistics.mean(shares[(rules, planner)])
            parts = []
            for name in sets:
                med = statistics.median(medians[(rules, planner, name)])
                parts.append(f"{name} {med:.2f} ms per race ({1e3 / med:.0f} races/s, "
                             f"{AUTHORS_MS[planner] / med:.0f}x the authors' "
                             f"~{AUTHORS_MS[planner]:.0f} ms)")
            ratio = ""
            if len(sets) == 2:
                c, ref = (statistics.median(medians[(rules, planner, n)]) for n in sets)
                ratio = f"; reference / C {ref / c:.0f}x" if sets[0] == kernels.C else ""
            print(f"overall median {rules} {planner}: {'; '.join(parts)}{ratio}; adjusted "
                  f"rounds {adj:.0f}%")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
