"""racebound view on a large store: time to first paint and to update after a new sample.

Writes a SQLite store of N synthetic samples (default 100,000, one exploration; rows
written through the store API, not raced), starts ``racebound view`` on it as a real
subprocess, and drives headless Chromium (Debian's chromium + chromium-driver, selenium):

- viewer start: from launching ``racebound view`` to its listening line (reads every row);
- first paint: from navigation to every plot of the exploration drawn (the page's own
  ``performance.now()``), after one new sample each run so the server's caches are cold
  for that exploration;
- update: from ``store.record`` of one new sample to the header count showing it, and to
  the 3D view redrawn with it (the page polls every 0.5 s);
- the data layer alone: /api/exploration and /api/overview server-side, after a new sample.

Prints medians of several runs. Usage: ``python bench/view.py [--samples N] [--runs R]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from analysis.present.view.synthetic import synthetic_samples  # noqa: E402
from server.store import SQLiteStore  # noqa: E402

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader", "--window-size=1400,1800")
EXPLORATION = "synthetic-scalar-pass"


def browser(profile: str):  # type: ignore[no-untyped-def]
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    return webdriver.Chrome(options=options, service=Service(
        shutil.which("chromedriver") or "/usr/bin/chromedriver"))


def wait(check, timeout: float = 120.0, every: float = 0.05):  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(every)
    raise TimeoutError("the page did not get there in time")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="racebound-bench-view-"))
    path = work / "samples.sqlite"
    t0 = time.perf_counter()
    clock = time.time()
    with SQLiteStore(path) as store:
        rows = list(synthetic_samples(args.samples, EXPLORATION, start=clock - args.samples))
        for i in range(0, len(rows), 10_000):
            store.record(rows[i:i + 10_000])
    print(f"store: {args.samples} synthetic samples written in "
          f"{time.perf_counter() - t0:.1f} s ({path})")
    extra = iter(synthetic_samples(10 * args.runs + 10, EXPLORATION, seed=7, start=clock))

    starts = []
    for _ in range(max(1, args.runs // 2)):
        t = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "analysis", "view", "--store",
                                 str(path), "--port", "0"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=REPO)
        assert proc.stdout is not None
        line = proc.stdout.readline()
        starts.append(time.perf_counter() - t)
        if not line.startswith("racebound view: "):
            print("viewer failed:", line, proc.stderr.read() if proc.stderr else "")
            return 1
        url = line.split(": ", 1)[1].strip()
        if len(starts) < max(1, args.runs // 2):
            proc.terminate()
            proc.wait(timeout=30)
    profile = tempfile.mkdtemp(prefix="racebound-bench-chromium-")
    driver = browser(profile)
    paints, counts, redraws, api_exp, api_ov = [], [], [], [], []
    drawn = None
    try:
        with SQLiteStore(path) as store:
            for _ in range(args.runs):
                store.record([next(extra)])
                driver.get(url + f"?exploration={EXPLORATION}")
                paints.append(wait(lambda: driver.execute_script(
                    "return window.racebound && window.racebound.firstPaintMs")) / 1000)
                drawn = driver.execute_script(
                    "const e = document.getElementById('downsampled'); "
                    "return e ? e.textContent : 'all samples drawn'")
            for _ in range(args.runs):
                before = int(driver.execute_script(
                    "return document.getElementById('total-samples').textContent"))
                time.sleep(1.5)  # let the page settle between polls
                sample = next(extra)
                t = time.perf_counter()
                store.record([sample])
                wait(lambda: int(driver.execute_script(
                    "return document.getElementById('total-samples').textContent")) > before)
                counts.append(time.perf_counter() - t)
                wait(lambda: driver.execute_script(
                    "return document.getElementById('space3d').dataset.painted")
                    == str(before + 1))
                redraws.append(time.perf_counter() - t)
            for _ in range(args.runs):
                store.record([next(extra)])
                time.sleep(0.25)
                t = time.perf_counter()
                with urllib.request.urlopen(url + "api/overview", timeout=60) as r:
                    json.load(r)
                api_ov.append(time.perf_counter() - t)
                t = time.perf_counter()
                with urllib.request.urlopen(url + f"api/exploration?id={EXPLORATION}",
                                            timeout=60) as r:
                    size = len(r.read())
                api_exp.append(time.perf_counter() - t)
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
        proc.terminate()
        proc.wait(timeout=30)
    med = statistics.median
    print(f"racebound view over {args.samples} samples (one exploration), medians of "
          f"{args.runs} runs:")
    print(f"  viewer start (reads every row)        {med(starts):6.2f} s")
    print(f"  first paint (navigation -> all plots) {med(paints):6.2f} s   ({drawn.strip()})")
    print(f"  new sample -> header count            {med(counts):6.2f} s   (page polls every 0.5 s)")
    print(f"  new sample -> 3D view redrawn         {med(redraws):6.2f} s")
    print(f"  server: /api/overview after 1 sample  {1000 * med(api_ov):6.0f} ms")
    print(f"  server: /api/exploration              {1000 * med(api_exp):6.0f} ms   "
          f"({size / 1e6:.1f} MB JSON)")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
