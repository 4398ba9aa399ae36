"""Exploration data in one shape for views and edge cases, whatever it came from: our
exploration records, a SEMBAS result JSON, or a block of the authors' sample log.

Points are in the normalised space [0, 1]^N; ``domain`` maps them to weights.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from scipy.spatial import cKDTree

import sim
from sembas_client.domain import Domain
from sembas_client.formats import SampleLogBlock, SembasResult
from sembas_client.record import ExplorationRecord
from sembas_client.volume import Envelope, estimate_volume, volume_points


_DESCRIPTION = re.compile(r"Is Vector Cost:\s*(?P<vec>[01]).*?Metric:\s*(?P<metric>.*?)"
                          r",\s*Scenario:\s*(?P<scenario>\w+)", re.IGNORECASE | re.DOTALL)


@dataclass(frozen=True, eq=False)
class ExplorationView:
    """Samples and boundary of one exploration.

    Attributes:
        name: label for reports.
        source: where it came from ("record", "sembas-result", "sample-log").
        scenario, planner, metric: the race it explored, when known (needed to replay).
        rules: the rule set its races followed, when known (replays use it; ``None``:
            data from elsewhere, replayed under :data:`sim.case.LEGACY_RULES`, the model
            before rule sets existed).
        domain: normalised space -> weights.
        points: (S, N) classified samples (empty for a bare SEMBAS result).
        classes: (S,) True = target (success) mode.
        phases: (S,) phase labels (GS, SS, BE, ...).
        boundary_points, surface: (B, N) halfspaces (surface vectors point from success
            toward failure); empty when the source has none.
        volume_reported: the volume the source states, if any.
    """

    name: str
    source: str
    domain: Domain
    points: np.ndarray
    classes: np.ndarray
    phases: tuple[str, ...]
    boundary_points: np.ndarray
    surface: np.ndarray
    volume_reported: float | None = None
    scenario: str | None = None
    planner: str | None = None
    metric: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    rules: str | None = None

    @property
    def dims(self) -> int:
        for arr in (self.points, self.boundary_points):
            if arr.ndim == 2 and arr.shape[0]:
                return int(arr.shape[1])
        return self.domain.dims

    @property
    def replayable(self) -> bool:
        return bool(self.scenario and self.planner and self.metric and
                    self.scenario in sim.SCENARIOS)

    def volume_from_boundary(self, samples: int = 1000, seed: int = 42) -> float | None:
        """The SEMBAS estimate re-computed from the halfspaces (None without any)."""
        if not len(self.boundary_points) or len(self.surface) != len(self.boundary_points):
            return None
        from sembas_client.structs import Halfspace

        hs = [Halfspace(b, n) for b, n in zip(self.boundary_points, self.surface)]
        return float(estimate_volume(Envelope.from_halfspaces(hs, self.dims), samples, seed))

    def volume_from_samples(self, samples: int = 1000, seed: int = 42) -> float | None:
        """Share of uniform points whose nearest classified sample is a success (None
        without samples of both classes)."""
        return knn_volume(self.points, self.classes, samples, seed)

    def global_search_share(self) -> tuple[float, int] | None:
        """(success share, count) of the global-search samples: uniform draws, so an
        unbiased if small-sample estimate of the success volume."""
        gs = np.array([p == "GS" for p in self.phases], dtype=bool)
        if not gs.any():
            return None
        return float(self.classes[gs].mean()), int(gs.sum())


def knn_predict(points: np.ndarray, classes: np.ndarray, probes: np.ndarray) -> np.ndarray:
    """The class of each probe's nearest point (all False when there are no points)."""
    if not len(points):
        return np.zeros(len(probes), dtype=bool)
    if classes.all() or not classes.any():
        return np.full(len(probes), bool(classes.all()))
    _, idx = cKDTree(points).query(probes, k=1)
    return np.asarray(classes[idx], dtype=bool)


def knn_volume(points: np.ndarray, classes: np.ndarray, samples: int = 1000, seed: int = 42
               ) -> float | None:
    """Volume of the success region predicted by 1-nearest-neighbour over ``points``."""
    points = np.asarray(points, dtype=float)
    if len(points) == 0:
        return None
    probes = volume_points(points.shape[1], samples, seed)
    return float(knn_predict(points, np.asarray(classes, dtype=bool), probes).mean())


def parse_description(text: str) -> tuple[str | None, str | None, str | None]:
    """(planner, metric, scenario) from the authors' block description, e.g.
    ``"Is Vector Cost: 1, Metric: <function pass_test ...>, Scenario: inside_edge"``."""
    match = _DESCRIPTION.search(text or "")
    if not match:
        return None, None, None
    planner = "vector" if match["vec"] == "1" else "scalar"
    raw = match["metric"].lower()
    metric = ("pass" if "pass" in raw else "bounds" if "bound" in raw else
              "collision" if "colli" in raw else None)
    return planner, metric, match["scenario"]


def view_from_record(record: ExplorationRecord, name: str, *, scenario: str | None = None,
                     planner: str | None = None, metric: str | None = None,
                     rules: str | None = None) -> ExplorationView:
    pts = np.array([s.point for s in record.samples]) if record.samples else \
        np.empty((0, record.domain.dims))
    return ExplorationView(
        name, "record", record.domain, pts,
        np.array([s.cls for s in record.samples], dtype=bool),
        tuple(s.stage.phase.label for s in record.samples),
        _stack([h.b for h in record.boundary], record.domain.dims),
        _stack([h.n for h in record.boundary], record.domain.dims),
        float(record.volume), scenario, planner, metric,
        {"done_reason": record.done_reason, "samples_per_stage": dict(record.samples_per_stage),
         "volume_estimated": record.volume_estimated,
         "boundary_target": record.config.boundary_points},
        rules)


def view_from_sembas_result(result: SembasResult, name: str) -> ExplorationView:
    dims = result.dims or 3
    return ExplorationView(name, "sembas-result", Domain.default_for(dims), np.empty((0, dims)),
                           np.empty(0, dtype=bool), (),
                           _stack([h.b for h in result.boundary], dims),
                           _stack([h.n for h in result.boundary], dims), result.volume)


def view_from_sample_log(block: SampleLogBlock, name: str) -> ExplorationView:
    """A sample-log block: requests are in weight units; BE-phase successes stand in for
    boundary points (the log has no surface vectors)."""
    dims = block.requests.shape[1] if block.requests.ndim == 2 and len(block.requests) else 3
    dom = Domain.default_for(dims)
    pts = block.normalised(dom) if len(block.requests) else np.empty((0, dims))
    pts = np.clip(pts, 0.0, 1.0)
    classes = np.array(block.results, dtype=bool)
    planner, metric, scenario = parse_description(block.description)
    be = np.array([p == "BE" for p in block.phase], dtype=bool) & classes
    return ExplorationView(name, "sample-log", dom, pts, classes, tuple(block.phase),
                           pts[be], np.empty((0, dims)), None, scenario, planner, metric,
                           {"description": block.description})


def _stack(rows: Sequence[np.ndarray], dims: int) -> np.ndarray:
    return np.array(rows, dtype=float) if len(rows) else np.empty((0, dims))


# -------------------------------------------------------------------- edge cases

@dataclass(frozen=True)
class EdgePair:
    """A success sample and its nearest failure sample (normalised distance)."""

    success: np.ndarray
    failure: np.ndarray
    distance: float


def edge_pairs(points: np.ndarray, classes: np.ndarray, count: int = 3) -> list[EdgePair]:
    """The ``count`` closest success/failure pairs, each sample used at most once
    (greedy by distance). Empty when a class is missing."""
    points = np.asarray(points, dtype=float)
    classes = np.asarray(classes, dtype=bool)
    succ, fail = points[classes], points[~classes]
    if not len(succ) or not len(fail):
        return []
    k = min(len(fail), max(count, 4))
    dist, idx = cKDTree(fail).query(succ, k=k)
    dist, idx = np.asarray(dist).reshape(len(succ), k), np.asarray(idx).reshape(len(succ), k)
    candidates = sorted((float(dist[i, j]), i, int(idx[i, j]))
                        for i in range(len(succ)) for j in range(k))
    used_s: set[int] = set()
    used_f: set[int] = set()
    out: list[EdgePair] = []
    for d, i, j in candidates:
        if i in used_s or j in used_f:
            continue
        used_s.add(i)
        used_f.add(j)
        out.append(EdgePair(succ[i], fail[j], d))
        if len(out) == count:
            break
    return out
