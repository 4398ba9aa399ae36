"""Race throughput: median and spread of milliseconds per race, per-stage split.

Usage: python bench/race.py [--repeats 20] [--planners scalar,vector]

Prints, for each scenario x planner x weight vector, the median, IQR, min and max wall
time of a full 30-round race (no early stop), races per second, and where the time went
(roll-outs, costs, decisions, outcomes), plus the ratio against the authors' simulator
(~550 ms per scalar race, ~1.6-2.2 s per vector race on this class of machine).
"""

from __future__ import annotations

import argparse
import importlib.util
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
            solver: str | None = None) -> tuple[list[float], dict[str, float]]:
    sim.run_race(scenario, planner, weights, solver=solver)  # warm the compiled kernels
    times, profile = [], {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.run_race(scenario, planner, weights, solver=solver, profile=profile)
        times.append(time.perf_counter() - t0)
    return times, {k: v / repeats for k, v in profile.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--planners", default="scalar,vector")
    args = ap.parse_args()
    planners = [p for p in args.planners.split(",") if p]
    if "vector" in planners and importlib.util.find_spec("planners.vector") is None:
        print("(vector planner not available yet; skipping it)")
        planners.remove("vector")
    print(f"python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} cores; "
          f"{args.repeats} races per case")
    print(f"{'scenario':<13} {'planner':<7} {'weights':<15} {'median ms':>9} {'IQR':>6} "
          f"{'min':>6} {'max':>6} {'races/s':>8} {'x authors':>9}  stages ms "
          f"(rollouts/costs/decisions/outcomes)")
    medians: dict[str, list[float]] = {p: [] for p in planners}
    for planner in planners:
        for scenario in sim.SCENARIOS:
            for w in WEIGHTS:
                times, stages = measure(scenario, planner, w, args.repeats)
                ms = np.array(times) * 1e3
                q1, med, q3 = np.percentile(ms, [25, 50, 75])
                medians[planner].append(float(med))
                split = "/".join(f"{stages[k] * 1e3:.2f}" for k in
                                 ("rollouts", "costs", "decisions", "outcomes"))
                print(f"{scenario:<13} {planner:<7} {','.join(f'{x:g}' for x in w):<15} "
                      f"{med:9.2f} {q3 - q1:6.2f} {ms.min():6.2f} {ms.max():6.2f} "
                      f"{1e3 / med:8.0f} {AUTHORS_MS[planner] / med:8.0f}x  {split}")
    for planner, values in medians.items():
        med = statistics.median(values)
        print(f"overall median {planner}: {med:.2f} ms per race, {1e3 / med:.0f} races/s, "
              f"{AUTHORS_MS[planner] / med:.0f}x the authors' ~{AUTHORS_MS[planner]:.0f} ms")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
