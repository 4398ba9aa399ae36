"""Race throughput: median and spread of milliseconds per race (wall and CPU), per-stage split,
on both kernel sets, optionally paired with another build.

Usage: python bench/race.py [--repeats 20] [--reference-repeats 5] [--planners scalar,vector]
                            [--rules authors,corrected] [--kernels c,reference]
                            [--baseline PYTHON] [--batch 5]

Prints, for each rule set x scenario x planner x weight vector, the median, IQR, min and max wall
time of a full 30-round race (no early stop) on the compiled C kernels, the median CPU time of a
race (``time.process_time``: on a shared machine load inflates it far less than wall time), races
per second, and where the time went (roll-outs, costs, decisions, outcomes; with the round kernel
the roll-outs and costs are one call, under "rollouts"), plus the ratio against the authors'
simulator (~550 ms per scalar race, ~1.6-2.2 s per vector race on this class of machine); beside
it the median on the reference kernels (pure Python, planners.kernels) and its ratio to the C.
Both give the same race bit for bit (checked here on every case). The load average is printed at
the start and the end.

``--baseline PYTHON`` pairs every C case with another build: PYTHON is an interpreter whose
``racebound.sim`` (or, for a build older than that name, ``sim``) is that build (e.g. main's checkout installed in its own virtualenv). Its races run
in one worker process, alternating with this process in batches of ``--batch`` races, one process
racing at a time, so both see the same load; it prints the baseline's wall and CPU medians and
the ratios baseline / this build, and checks that both builds give the same race record.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np

from racebound import sim
import racebound.sim.kernels  # noqa: F401 -- sim.kernels below
from racebound.planners import kernels

AUTHORS_MS = {"scalar": 550.0, "vector": 1900.0}
#: Issue 29's goals for a full race of the default rule set on the C kernels (ms, median).
GOALS_MS = {("authors", "scalar"): 1.5, ("authors", "vector"): 3.0}
WEIGHTS = [(1.0, 0.25, 0.25), (0.5, 1.0, 0.75)]

#: The baseline's worker: reads one JSON case per line, answers with its races' (wall, CPU)
#: seconds and the digest of its first race's record. Only sim.run_race's public signature.
WORKER = r"""
import hashlib, json, sys, time
try:  # a build from before the racebound.* names (issue 28) is a baseline too
    from racebound import sim
    import racebound.sim.kernels
except ImportError:
    import sim, sim.kernels
print(json.dumps({"sim": sim.__file__, "kernels": sim.kernels.summary()}), flush=True)
for line in sys.stdin:
    case = json.loads(line)
    args = (case["scenario"], case["planner"], tuple(case["weights"]))
    first = sim.run_race(*args, rules=case["rules"])
    times = []
    for _ in range(case["n"]):
        w0, c0 = time.perf_counter(), time.process_time()
        sim.run_race(*args, rules=case["rules"])
        times.append((time.perf_counter() - w0, time.process_time() - c0))
    digest = hashlib.sha256(first.to_json().encode()).hexdigest()
    print(json.dumps({"times": times, "digest": digest}), flush=True)
"""


class Baseline:
    """Another build's races, in a worker process driven over pipes."""

    def __init__(self, python: str) -> None:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        env["RACEBOUND_KERNELS"] = "c"
        # a directory of its own, so racebound is the interpreter's build, not this tree
        self.cwd = tempfile.mkdtemp(prefix="race-baseline-")
        self.proc = subprocess.Popen([python, "-c", WORKER], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, cwd=self.cwd, env=env, text=True)
        hello = self._read()
        self.describe = f"{hello['sim']} ({hello['kernels']})"

    def _read(self) -> Any:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            sys.exit(f"bench/race.py: the baseline worker stopped (exit {self.proc.wait()})")
        return json.loads(line)

    def races(self, scenario: str, planner: str, weights: tuple[float, ...], rules: str,
              n: int) -> tuple[list[tuple[float, float]], str]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"scenario": scenario, "planner": planner,
                                          "weights": list(weights), "rules": rules,
                                          "n": n}) + "\n")
        self.proc.stdin.flush()
        answer = self._read()
        return [tuple(t) for t in answer["times"]], answer["digest"]

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait()


def race_times(scenario: str, planner: str, weights: tuple[float, ...], n: int, rules: str,
               profile: dict[str, float]) -> list[tuple[float, float]]:
    """(wall, CPU) seconds of n full races here; stage times accumulate into profile."""
    times = []
    for _ in range(n):
        w0, c0 = time.perf_counter(), time.process_time()
        sim.run_race(scenario, planner, weights, rules=rules, profile=profile)
        times.append((time.perf_counter() - w0, time.process_time() - c0))
    return times


def measure(scenario: str, planner: str, weights: tuple[float, ...], repeats: int,
            rules: str, baseline: Baseline | None = None, batch: int = 5
            ) -> tuple[list[tuple[float, float]], dict[str, float], float, str,
                       list[tuple[float, float]]]:
    """(wall, CPU) times of full races here, the mean stage split, the share of adjusted
    rounds, the race's record (JSON), and the baseline's times (paired, in alternating
    batches) when one is given."""
    first = sim.run_race(scenario, planner, weights, rules=rules)  # warm-up
    record = first.to_json()
    times: list[tuple[float, float]] = []
    base: list[tuple[float, float]] = []
    profile: dict[str, float] = {}
    while len(times) < repeats:
        n = min(batch, repeats - len(times)) if baseline else repeats
        times += race_times(scenario, planner, weights, n, rules, profile)
        if baseline is not None:
            got, digest = baseline.races(scenario, planner, weights, rules, n)
            if digest != hashlib.sha256(record.encode()).hexdigest():
                sys.exit(f"bench/race.py: {rules} {scenario} {planner} {weights}: the "
                         "baseline build raced differently from this one")
            base += got
    adjusted = first.outcome.adjustments / len(first.rounds)
    return times, {k: v / repeats for k, v in profile.items()}, adjusted, record, base


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.1f} {five:.1f} {fifteen:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20, help="races per case on the C kernels")
    ap.add_argument("--reference-repeats", type=int, default=5,
                    help="races per case on the reference kernels (much slower)")
    ap.add_argument("--planners", default="scalar,vector")
    ap.add_argument("--rules", default=",".join(sim.RULE_SETS))
    ap.add_argument("--kernels", default="c,reference",
                    help="kernel sets to measure: c, reference or both")
    ap.add_argument("--baseline", metavar="PYTHON",
                    help="pair the C cases with the build this interpreter imports")
    ap.add_argument("--batch", type=int, default=5,
                    help="races per turn when alternating with --baseline")
    args = ap.parse_args()
    planners = [p for p in args.planners.split(",") if p]
    rule_sets = [r for r in args.rules.split(",") if r]
    sets = [k for k in args.kernels.split(",") if k]
    if kernels.C in sets and set(sim.kernels.in_use().values()) != {kernels.C}:
        sys.exit(f"bench/race.py: the C kernels are not in use here ({sim.kernels.summary()}): "
                 "build them (pip install -e . with a C compiler), or pass --kernels reference")
    if args.baseline and kernels.C not in sets:
        sys.exit("bench/race.py: --baseline pairs the C cases: include c in --kernels")
    baseline = Baseline(args.baseline) if args.baseline else None
    print(f"python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} cores; "
          f"{args.repeats} races per case on the C kernels, {args.reference_repeats} on the "
          f"reference kernels; {_load()}")
    if baseline:
        print(f"baseline: {baseline.describe}, alternating in batches of {args.batch} races")
    print(f"{'rules':<9} {'scenario':<13} {'planner':<7} {'weights':<15} {'median ms':>9} "
          f"{'IQR':>6} {'min':>6} {'max':>6} {'cpu ms':>6} {'races/s':>8} {'x authors':>9} "
          f"{'adj%':>5} {'ref ms':>8} {'ref/C':>6}"
          + (f" {'base ms':>7} {'cpu':>6} {'base/this':>9}" if baseline else "")
          + "  stages ms (rollouts/costs/decisions/outcomes)")
    medians: dict[tuple[str, str, str, str], list[float]] = {}
    shares: dict[tuple[str, str], list[float]] = {}
    for rules in rule_sets:
        for planner in planners:
            for scenario in sim.SCENARIOS:
                for w in WEIGHTS:
                    row: dict[str, Any] = {}
                    for name in sets:
                        repeats = args.repeats if name == kernels.C else args.reference_repeats
                        with kernels.using(name):
                            row[name] = measure(scenario, planner, w, repeats, rules,
                                                baseline if name == kernels.C else None,
                                                args.batch)
                    if len(row) == 2 and row[kernels.C][3] != row[kernels.REFERENCE][3]:
                        sys.exit(f"bench/race.py: {rules} {scenario} {planner} {w}: the "
                                 "reference kernels raced differently from the C")
                    for name in sets:
                        wall = statistics.median(t[0] for t in row[name][0]) * 1e3
                        cpu = statistics.median(t[1] for t in row[name][0]) * 1e3
                        medians.setdefault((rules, planner, name, "wall"), []).append(wall)
                        medians.setdefault((rules, planner, name, "cpu"), []).append(cpu)
                    first = sets[0]
                    times, stages, adjusted, _, base = row[first]
                    ms = np.array([t[0] for t in times]) * 1e3
                    cpu_ms = statistics.median(t[1] for t in times) * 1e3
                    q1, med, q3 = np.percentile(ms, [25, 50, 75])
                    shares.setdefault((rules, planner), []).append(adjusted)
                    split = "/".join(f"{stages[k] * 1e3:.2f}" for k in
                                     ("rollouts", "costs", "decisions", "outcomes"))
                    cells = [f"{'':>8}", f"{'':>6}"]
                    if len(row) == 2:
                        ref = statistics.median(t[0] for t in row[kernels.REFERENCE][0]) * 1e3
                        cells = [f"{ref:8.1f}", f"{ref / med:5.0f}x"]
                    if baseline and base:
                        b_wall = statistics.median(t[0] for t in base) * 1e3
                        b_cpu = statistics.median(t[1] for t in base) * 1e3
                        medians.setdefault((rules, planner, "base", "wall"), []).append(b_wall)
                        medians.setdefault((rules, planner, "base", "cpu"), []).append(b_cpu)
                        cells += [f"{b_wall:7.2f}", f"{b_cpu:6.2f}",
                                  f"{b_wall / med:4.1f}/{b_cpu / cpu_ms:3.1f}x"]
                    print(f"{rules:<9} {scenario:<13} {planner:<7} "
                          f"{','.join(f'{x:g}' for x in w):<15} {med:9.2f} {q3 - q1:6.2f} "
                          f"{ms.min():6.2f} {ms.max():6.2f} {cpu_ms:6.2f} {1e3 / med:8.0f} "
                          f"{AUTHORS_MS[planner] / med:8.0f}x {100 * adjusted:5.0f} "
                          f"{' '.join(cells)}  {split}")
    for rules in rule_sets:
        for planner in planners:
            adj = 100 * statistics.mean(shares[(rules, planner)])
            parts = []
            for name in sets:
                med = statistics.median(medians[(rules, planner, name, "wall")])
                cpu = statistics.median(medians[(rules, planner, name, "cpu")])
                parts.append(f"{name} {med:.2f} ms per race (cpu {cpu:.2f} ms; {1e3 / med:.0f} "
                             f"races/s, {AUTHORS_MS[planner] / med:.0f}x the authors' "
                             f"~{AUTHORS_MS[planner]:.0f} ms)")
            ratio = ""
            if len(sets) == 2 and sets[0] == kernels.C:
                c, ref = (statistics.median(medians[(rules, planner, n, "wall")]) for n in sets)
                ratio = f"; reference / C {ref / c:.0f}x"
            if baseline:
                c_wall = statistics.median(medians[(rules, planner, kernels.C, "wall")])
                c_cpu = statistics.median(medians[(rules, planner, kernels.C, "cpu")])
                b_wall = statistics.median(medians[(rules, planner, "base", "wall")])
                b_cpu = statistics.median(medians[(rules, planner, "base", "cpu")])
                ratio += (f"; baseline {b_wall:.2f} ms (cpu {b_cpu:.2f} ms), baseline / this "
                          f"{b_wall / c_wall:.1f}x wall, {b_cpu / c_cpu:.1f}x cpu")
            goal = GOALS_MS.get((rules, planner))
            if goal is not None and kernels.C in sets:
                ratio += f" (goal <= {goal:g} ms)"
            print(f"overall median {rules} {planner}: {'; '.join(parts)}{ratio}; adjusted "
                  f"rounds {adj:.0f}%")
    print(_load())
    if baseline:
        baseline.close()
    sys.stdout.flush()


if __name__ == "__main__":
    main()
