"""Vector-cost planner speed: one candidate solve and one full decision, fast vs cvxpy.

Usage: python bench/vector.py [--games 200] [--repeats 5] [--seed 0]

On seeded random 9x9 games with g = 3 objectives, prints the median time of one
cost-adjustment solve for a Theorem-2-feasible target with the exact solver (shared
per-decision setup amortised, and one-off including it) and with the cvxpy reference
(parameterised problem compiled beforehand), with the ratio; and the median time of one
full ``VectorCostPlanner.decide`` for both solvers, on plain random games and on games
where every moderate candidate passes Theorem 2 (so every candidate is solved). Each
figure is the median over games of the per-game median over ``--repeats`` repeats (solve
figures average 100-200 back-to-back calls per repeat; decisions time single calls for
both solvers, so their ratio compares like with like).
Targets (issue 3): <= 50 us per candidate solve, <= 0.5 ms per full decision.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from typing import Callable

import numpy as np

from planners import (FastAdjuster, VectorCostPlanner, moderate_rows, opponent_security_policy,
                      solve_adjustment_cvxpy)

N = M = 9
G = 3
WEIGHTS = (1.0, 1.0, 1.0)


def games(rng: np.random.Generator, count: int, all_feasible: bool
          ) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for _ in range(count):
        costs = rng.normal(size=(G, N, M))
        d2 = rng.normal(size=(N, M))
        if all_feasible:
            s = opponent_security_policy(d2)
            for r in moderate_rows(costs[:, :, s]):
                d2[r, s] = np.delete(d2[r], s).min() - rng.uniform(0.01, 1.0)
            s2 = opponent_security_policy(d2)
            if s2 != s:  # lowering entries can move sigma_s; keep games where it stays
                continue
        out.append((costs, d2))
    return out


def timed(fn: Callable[[], object], repeats: int, inner: int) -> float:
    """Median over ``repeats`` of the mean seconds per call over ``inner`` calls."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - start) / inner)
    return statistics.median(samples)


def candidate_targets(rng: np.random.Generator, count: int
                      ) -> list[tuple[np.ndarray, np.ndarray, int, int]]:
    """Games with one Theorem-2-feasible target (r, sigma_s) each."""
    out = []
    for _ in range(count):
        c1 = rng.normal(size=(N, M))
        d2 = rng.normal(size=(N, M))
        s = opponent_security_policy(d2)
        r = int(rng.integers(N))
        d2[r, s] = np.delete(d2[r], s).min() - rng.uniform(0.01, 1.0)
        out.append((c1, d2, r, int(s)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--games", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    print(f"python {platform.python_version()} on {platform.machine()}, "
          f"{N}x{M} games, g={G}, {args.games} games x {args.repeats} repeats, seed {args.seed}")

    targets = candidate_targets(rng, args.games)
    for c1, d2, r, s in targets[:3]:  # compile the cvxpy program, warm caches
        solve_adjustment_cvxpy(c1, d2, r, s)
    amortised, one_off, ref = [], [], []
    for c1, d2, r, s in targets:
        adjuster = FastAdjuster(c1, d2)
        amortised.append(timed(lambda: adjuster.solve(r, s), args.repeats, 200))
        one_off.append(timed(lambda: FastAdjuster(c1, d2).solve(r, s), args.repeats, 100))
        ref.append(timed(lambda: solve_adjustment_cvxpy(c1, d2, r, s), args.repeats, 1))
    fast_us = 1e6 * statistics.median(amortised)
    once_us = 1e6 * statistics.median(one_off)
    ref_us = 1e6 * statistics.median(ref)
    print("\none candidate solve (median)")
    print(f"  fast, setup shared per decision : {fast_us:9.1f} us   (target <= 50 us)")
    print(f"  fast, one-off incl. setup       : {once_us:9.1f} us")
    print(f"  cvxpy + OSQP reference          : {ref_us:9.1f} us")
    print(f"  ratio cvxpy / fast              : {ref_us / fast_us:9.0f} x "
          f"(vs one-off: {ref_us / once_us:.0f} x)")

    fast_planner = VectorCostPlanner(WEIGHTS, solver="fast")
    ref_planner = VectorCostPlanner(WEIGHTS, solver="cvxpy")
    print("\none full decision (median; all candidates of the moderate set)")
    for label, all_feasible in (("random games", False), ("every candidate feasible", True)):
        batch = games(rng, args.games, all_feasible)
        fast_t, ref_t, solved, adjusted = [], [], [], 0
        for costs, d2 in batch:
            fast_t.append(timed(lambda: fast_planner.decide(costs, d2), args.repeats, 1))
            ref_t.append(timed(lambda: ref_planner.decide(costs, d2), args.repeats, 1))
            decision = fast_planner.decide(costs, d2)
            solved.append(len(decision.info["tried"]))
            adjusted += decision.adjusted
        f_us, r_us = 1e6 * statistics.median(fast_t), 1e6 * statistics.median(ref_t)
        print(f"  {label} ({len(batch)} games, median {statistics.median(solved):.0f} solves, "
              f"max {max(solved)}, {adjusted} adjusted):")
        print(f"    fast  : {f_us:9.1f} us   (target <= 500 us)")
        print(f"    cvxpy : {r_us:9.1f} us   ratio {r_us / f_us:.0f} x")


if __name__ == "__main__":
    main()
