"""Synthetic sample-store rows (not raced) for the viewer's benchmark and tests: the shape
of an exploration (uniform global search, then samples near a planar boundary), written
through the store API like a server would."""

from __future__ import annotations

import time
from typing import Iterator

import numpy as np

from sembas_client.domain import Domain
from server.store import Sample
from sim.case import DEFAULT_CASE, RaceCase
from sim.wire import Outcome

#: Success iff θ1 + 0.5 θ2 - θ3 > SPLIT: a plane through the paper's weight box.
SPLIT = 0.2


def synthetic_samples(count: int, exploration: str = "synthetic-scalar-pass", *,
                      scenario: str = DEFAULT_CASE.scenario,
                      planner: str = DEFAULT_CASE.planner,
                      metric: str = "pass", seed: int = 0, start: float | None = None,
                      rules: str = DEFAULT_CASE.rules) -> Iterator[Sample]:
    """``count`` rows: 5 % GS (uniform), 5 % SS, the rest BE within 0.05 of the plane."""
    rng = np.random.default_rng(seed)
    paper = Domain.paper()
    t0 = time.time() if start is None else start
    for k in range(count):
        share = k / max(count, 1)
        phase = "GS" if share < 0.05 else "SS" if share < 0.10 else "BE"
        w = rng.random(3)
        if phase != "GS":  # pull toward the plane theta1 + 0.5 theta2 - theta3 = SPLIT
            normal = np.array([1.0, 0.5, -1.0]) / 1.5
            off = (w @ np.array([1.0, 0.5, -1.0]) - SPLIT) / 1.5
            w = np.clip(w - normal * (off - rng.uniform(-0.05, 0.05)), 0.0, 1.0)
        w = np.maximum(w, paper.lower)
        ok = bool(w[0] + 0.5 * w[1] - w[2] > SPLIT)
        case = RaceCase(scenario, planner, tuple(float(x) for x in w), metrics=(metric,),
                        rules=rules)
        yield Sample(
            id=Sample.new_id(), created_at=t0 + k * 1e-3, cache_key=case.key("synthetic"),
            fingerprint="synthetic", client="bench", request_id=str(k),
            exploration=exploration, phase=phase, case=case, decided=(metric,),
            stopped_early=True,
            outcome=Outcome(passed=ok or metric != "pass",
                            out_of_bounds=not ok and metric == "bounds",
                            collision=not ok and metric == "collision", min_distance=1.0,
                            lead_fraction=0.5, realised_costs=(0.0, 0.0, 0.0), adjustments=0),
            duration_ms=1.0)
