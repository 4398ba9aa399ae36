"""Analysis benchmarks: the full paper grid (2,000 races: both rule sets), the SHAP step on its full
feature table with peak memory, and the full 24-exploration campaign.

Usage: python bench/analysis.py [--workers 2] [--keep DIR | --grid DIR] [--no-campaign]
       [--repeat 3] [--selection fast|exact]

Targets (issues 6, 12 and 27, on the 2-core machine): grid <= 1 min per rule set, the
report's explanation steps (both rule sets) <= 5 min and <= 4 GB, campaign <= 10 min.
The authors' code needs roughly 20 minutes of compute for the grid.

The grid is timed end to end (pool start, worker warm-up, races, Parquet writes). Each
explanation step of the report runs in a fresh child process so its peak resident
memory (ru_maxrss) and its CPU time (its own and its worker processes') are its own:
every reading of the authors' pipeline (they share one selection per table and one fit
per distinct training data; per stage), racebound's pipeline, and the race-level
surrogates; with ``--tracemalloc`` the peak of traced Python and numpy allocations is
printed too. Wall time on a shared machine depends on the other jobs: read it beside the
CPU time and the speed reading (one XGBoost fit, wall and CPU, before and after).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Run as ``python bench/analysis.py``, this file's folder comes first on sys.path and
# its name would shadow the ``analysis`` package; drop that entry.
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)

CHILD = r"""
import json, resource, sys, time, tracemalloc
if sys.argv[3] == "1":
    tracemalloc.start()
which = sys.argv[2]
start = time.perf_counter()
out = {}
if which == "race-level":
    from analysis.explain.explanations import explain_run
    from analysis.present.report.explaining import RACE_TARGETS
    exps = explain_run(sys.argv[1], targets=RACE_TARGETS)
    out["fits"] = len(exps)
else:
    from analysis.explain.surrogates import FAST, PIPELINES, get_protocol
    from analysis.explain.surrogates.run import explain_tables, round_data
    protocol = get_protocol(sys.argv[4])
    tables = round_data(sys.argv[1])
    names = which.split("+")
    res = explain_tables(tables, [PIPELINES[n] for n in names], protocol=protocol,
                         progress=False)
    out["fits"] = len(res)
    stages = {}
    for r in res:  # a shared selection, fit or SHAP pass is counted once (0 elsewhere)
        for k, v in r.seconds.items():
            stages[f"{r.pipeline}:{k}"] = stages.get(f"{r.pipeline}:{k}", 0.0) + v
    out["stages"] = stages
    out["entropy"] = {f"{r.pipeline} {r.rules}/{r.planner}/exp{r.experiment}": r.entropy
                      for r in res}
out["seconds"] = time.perf_counter() - start
usage = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
out["cpu_seconds"] = sum(u.ru_utime + u.ru_stime for u in usage)
_, peak = tracemalloc.get_traced_memory()
out["tracemalloc_peak_mb"] = peak / 2**20
out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(out))
"""

#: The report's explanation steps, each timed in its own child process: every reading of
#: the authors' pipeline (the authors' own twin choices need their table, which the
#: report on a grid alone does not have), racebound's pipeline, the race-level surrogates.
SHAP_STEPS = ("+".join(("as-published", "without-leak", "shap-on-training-rows",
                        "last-column-kept", "twins-once", "all-corrections")),
              "racebound", "race-level")
#: The budget of the report's explanation steps on the paper grid (s, 2 cores).
BUDGET_S = 300


def xgboost_reading() -> tuple[float, float]:
    """(wall s, CPU s) of one XGBoost fit with library defaults (one thread) on a fixed
    400 x 500 table: the unit of the authors' pipeline's cost."""
    import numpy as np
    from xgboost import XGBRegressor

    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, 500))
    y = np.round(4 + 2 * np.tanh(X[:, 0] + X[:, 1] * X[:, 2]))
    wall, cpu = time.perf_counter(), time.process_time()
    XGBRegressor(random_state=791, n_jobs=1).fit(X, y)
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--tracemalloc", action="store_true",
                        help="also trace Python/numpy allocations in the SHAP step (slows "
                             "it 2-4x; the time printed is then not the real one)")
    parser.add_argument("--keep", type=Path, default=None,
                        help="write the grid here and keep it (default: a temporary dir)")
    parser.add_argument("--no-campaign", action="store_true", help="skip the campaign")
    parser.add_argument("--grid", type=Path, default=None,
                        help="use this existing grid run (with features) instead of running "
                             "and timing a new one")
    parser.add_argument("--repeat", type=int, default=3,
                        help="runs of each explanation step (median printed; default 3)")
    parser.add_argument("--selection", choices=("fast", "exact"), default="fast",
                        help="the authors' pipeline's selection protocol (default fast)")
    args = parser.parse_args()
    from analysis.campaigns.grid import GridSpec, run_grid

    folder = args.grid or args.keep or Path(tempfile.mkdtemp(prefix="racebound-bench-"))
    if folder.exists() and any(folder.iterdir()) and args.keep is None and args.grid is None:
        raise SystemExit(f"{folder} is not empty")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}, load average {os.getloadavg()[0]:.1f}")
    wall, cpu = xgboost_reading()
    print(f"speed reading: one XGBoost fit {wall:.2f} s wall, {cpu:.2f} s CPU "
          "(wall > CPU: other jobs share the cores)")
    try:
        if args.grid is None:
            start = time.perf_counter()
            done = run_grid(folder, GridSpec.paper(), workers=args.workers, progress=False)
            grid_s = time.perf_counter() - start
            print(f"grid: {done.ran} races ({done.skipped} already there) in {grid_s:.1f} s "
                  f"with {done.workers} workers = {done.ran / grid_s:.1f} races/s "
                  f"(target <= 60 s per rule set) {'OK' if grid_s <= 120 else 'OVER'}")
        total = total_cpu = 0.0
        for step in SHAP_STEPS:
            runs = []
            for _ in range(args.repeat):
                out = subprocess.run([sys.executable, "-c", CHILD, str(folder), step,
                                      "1" if args.tracemalloc else "0", args.selection],
                                     capture_output=True, text=True, check=True)
                runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
            secs = statistics.median(r["seconds"] for r in runs)
            cpu = statistics.median(r["cpu_seconds"] for r in runs)
            rss = max(r["max_rss_mb"] for r in runs)
            total += secs
            total_cpu += cpu
            traced = (f", tracemalloc peak {runs[0]['tracemalloc_peak_mb']:.0f} MB"
                      if args.tracemalloc else "")
            print(f"SHAP step {step}: {runs[0]['fits']} surrogates in {secs:.1f} s wall, "
                  f"{cpu:.1f} s CPU (medians of {len(runs)}); peak RSS {rss:.0f} MB{traced} "
                  f"{'OK' if rss <= 4096 else 'OVER 4 GB'}")
            for stage, value in sorted(runs[0].get("stages", {}).items()):
                print(f"    {stage}: {value:.1f} s")
            for key, value in runs[0].get("entropy", {}).items():
                print(f"    entropy {key}: {value:.3f} nats" if value is not None
                      else f"    entropy {key}: skipped")
        print(f"explanation steps of the report in all: {total:.1f} s wall, {total_cpu:.1f} s "
              f"CPU = {total_cpu / (os.cpu_count() or 1):.1f} s on {os.cpu_count()} idle "
              f"cores (target <= {BUDGET_S} s) {'OK' if total <= BUDGET_S else 'OVER'}; "
              f"load average now {os.getloadavg()[0]:.1f}")
        wall, cpu = xgboost_reading()
        print(f"speed reading after: one XGBoost fit {wall:.2f} s wall, {cpu:.2f} s CPU")
        if not args.no_campaign:
            from analysis.campaigns.campaign import campaign_specs, run_campaign
            from analysis.campaigns.explore import ExplorationSpec
            from sim.wire import METRICS

            specs = campaign_specs(["close_tail", "far_tail", "outside_edge", "inside_edge"],
                                   ["scalar", "vector"], list(METRICS),
                                   ExplorationSpec())
            start = time.perf_counter()
            summary = run_campaign(folder, specs, workers=args.workers, quiet=True)
            camp_s = time.perf_counter() - start
            answered = sum(a for _, a, _ in summary["servers"])
            print(f"campaign: {len(summary['ran'])} explorations, {answered} samples in "
                  f"{camp_s:.1f} s through one embedded server with {args.workers} workers "
                  f"= {answered / camp_s:.0f} samples/s (target <= 600 s) "
                  f"{'OK' if camp_s <= 600 else 'OVER'}")
    finally:
        if args.keep is None and args.grid is None:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
