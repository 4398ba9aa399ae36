"""Boundary-explorer benchmark: sphere in 3-D and 10-D with the paper's defaults.

Prints samples per boundary point, explorer overhead per sample (microseconds,
excluding classification time) and volume error; then the wall time of one full
default exploration of the real simulator (the main job: inside_edge, vector
planner, pass, through an embedded server), median of ``--sim-repeats`` runs, and
the same exploration classified in-process by the synchronous driver.

    python bench/explore.py
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

# bench/server.py would shadow the server package for scripts run from bench/.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from sembas_client import ExplorerConfig, run
from sembas_client.shapes import Sphere
from sembas_client.volume import Envelope, estimate_volume


class TimedClassifier:
    """Wraps a classifier and accumulates the time spent inside it."""

    def __init__(self, fn: Callable[[np.ndarray], bool]) -> None:
        self.fn = fn
        self.seconds = 0.0
        self.calls = 0

    def __call__(self, point: np.ndarray) -> bool:
        t0 = time.perf_counter()
        result = self.fn(point)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return result


def bench_sphere(dims: int, repeats: int = 5) -> dict[str, float]:
    sphere = Sphere(dims, 0.25)
    # In 10-D the r=0.25 ball fills 2.5e-6 of the cube: random global search would
    # not find it in 500 samples, so the centre is given as the first GS point.
    initial = ((0.5,) * dims,) if dims > 3 else ()
    config = ExplorerConfig(dims=dims, global_initial_points=initial)
    overheads, record = [], None
    for _ in range(repeats):
        clf = TimedClassifier(sphere.classify)
        t0 = time.perf_counter()
        record = run(clf, config)
        total = time.perf_counter() - t0
        overheads.append((total - clf.seconds) / clf.calls * 1e6)
    assert record is not None
    points = len(record.boundary)
    big = estimate_volume(Envelope.from_halfspaces(list(record.boundary), dims), 200_000, 7)
    return {
        "dims": dims, "boundary_points": points, "samples": record.sample_count,
        "samples_per_point": record.sample_count / points,
        "overhead_us": float(np.median(overheads)), "volume": record.volume,
        "exact": sphere.volume, "abs_error": abs(record.volume - sphere.volume),
        "rel_error": abs(record.volume - sphere.volume) / sphere.volume,
        "model_volume_200k": big, "done": record.done_reason or "",
    }


def real_simulator_wall_time(repeats: int = 3) -> tuple[float, float, int]:
    """Median wall time (s) of the full default exploration through an embedded server,
    the in-process synchronous-driver time, and the samples it took."""
    import asyncio
    import statistics
    import tempfile

    from analysis.explore import ExplorationSpec, explore_many, in_process_classifier

    spec = ExplorationSpec()
    walls = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            result, _ = asyncio.run(explore_many([spec], Path(tmp)))
            walls.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    record = run(in_process_classifier(spec), spec.config, domain=spec.domain)
    local = time.perf_counter() - t0
    assert record.sample_count == result.records[spec.name].sample_count
    return statistics.median(walls), local, record.sample_count


def main() -> None:
    print("sphere r=0.25 centred, paper defaults (d=0.07, binary adherer pi/2 x 3, "
          "250 points, 1000 volume samples, seed 42)")
    for dims in (3, 10):
        r = bench_sphere(dims)
        print(f"{dims:>2}-D: {r['boundary_points']} boundary points ({r['done']}), "
              f"{r['samples']} samples, {r['samples_per_point']:.2f} samples/point, "
              f"explorer overhead {r['overhead_us']:.1f} us/sample, "
              f"volume {r['volume']:.4g} vs {r['exact']:.4g} "
              f"(abs error {r['abs_error']:.3g}, rel error {100 * r['rel_error']:.1f}%; "
              f"same boundary with 200k volume samples: {r['model_volume_200k']:.4g})")
    wall, local, samples = real_simulator_wall_time()
    print(f"real simulator, default exploration (inside_edge, vector, pass; {samples} samples): "
          f"{wall:.1f} s through an embedded server (median of 3, incl. start-up), "
          f"{local:.1f} s in-process; {1e3 * wall / samples:.1f} ms per sample")


if __name__ == "__main__":
    main()
