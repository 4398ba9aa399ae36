"""Analysis benchmarks: the full paper grid (1,000 races), the SHAP step on its full
feature table with peak memory, and the full 24-exploration campaign.

Usage: python bench/analysis.py [--workers 2] [--keep DIR] [--no-campaign]

Targets (issue 6, on the 2-core machine): grid <= 1 min, SHAP <= 3 min and <= 4 GB,
campaign <= 10 min.
The authors' code needs roughly 20 minutes of compute for the grid.

The grid is timed end to end (pool start, worker warm-up, races, Parquet writes). The
SHAP step (every surrogate fit and TreeExplainer pass of ``analysis.explain``) runs in a
fresh child process so its peak resident memory (ru_maxrss) is its own; with
``--tracemalloc`` the peak of traced Python and numpy allocations is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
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
if sys.argv[2] == "1":
    tracemalloc.start()
from analysis.explain import explain_run
start = time.perf_counter()
exps = explain_run(sys.argv[1])
elapsed = time.perf_counter() - start
_, peak = tracemalloc.get_traced_memory()
print(json.dumps({"seconds": elapsed, "tracemalloc_peak_mb": peak / 2**20,
                  "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "fits": len(exps),
                  "entropy": {f"{e.planner}/exp{e.experiment}": e.entropy
                              for e in exps if e.target == "action"}}))
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--tracemalloc", action="store_true",
                        help="also trace Python/numpy allocations in the SHAP step (slows "
                             "it 2-4x; the time printed is then not the real one)")
    parser.add_argument("--keep", type=Path, default=None,
                        help="write the grid here and keep it (default: a temporary dir)")
    parser.add_argument("--no-campaign", action="store_true", help="skip the campaign")
    args = parser.parse_args()
    from analysis.grid import GridSpec, run_grid

    folder = args.keep or Path(tempfile.mkdtemp(prefix="racebound-bench-"))
    if folder.exists() and any(folder.iterdir()) and args.keep is None:
        raise SystemExit(f"{folder} is not empty")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}")
    try:
        start = time.perf_counter()
        done = run_grid(folder, GridSpec.paper(), workers=args.workers, progress=False)
        grid_s = time.perf_counter() - start
        print(f"grid: {done.ran} races ({done.skipped} already there) in {grid_s:.1f} s "
              f"with {done.workers} workers = {done.ran / grid_s:.1f} races/s "
              f"(target <= 60 s) {'OK' if grid_s <= 60 else 'OVER'}")
        out = subprocess.run([sys.executable, "-c", CHILD, str(folder),
                              "1" if args.tracemalloc else "0"], capture_output=True,
                             text=True, check=True)
        shap = json.loads(out.stdout.strip().splitlines()[-1])
        peak_gb = shap["max_rss_mb"] / 1024
        traced = (f", tracemalloc peak {shap['tracemalloc_peak_mb']:.0f} MB"
                  if args.tracemalloc else "")
        print(f"SHAP step: {shap['fits']} surrogates in {shap['seconds']:.1f} s "
              f"(target <= 180 s) {'OK' if shap['seconds'] <= 180 else 'OVER'}; peak RSS "
              f"{shap['max_rss_mb']:.0f} MB{traced} (target <= 4 GB) "
              f"{'OK' if peak_gb <= 4 else 'OVER'}")
        print("action-target entropy (nats): " + ", ".join(
            f"{k} {v:.3f}" for k, v in shap["entropy"].items()))
        if not args.no_campaign:
            from analysis.campaign import campaign_specs, run_campaign
            from analysis.explore import ExplorationSpec

            specs = campaign_specs(["close_tail", "far_tail", "outside_edge", "inside_edge"],
                                   ["scalar", "vector"], ["pass", "bounds", "collision"],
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
        if args.keep is None:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
