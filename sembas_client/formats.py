"""Foreign result formats (docs/sembas.md §4): pure JSON <-> value conversion.

- SEMBAS result JSON: ``{"volume": v, "boundary": {"boundary_points": [[...]],
  "boundary_surface": [[...]]}}``, points in normalised units.
- The authors' sample log: a JSON list of blocks ``{"description", "requests"
  (weight units), "results", "phase"}``, one block per exploration.

Importers accept reasonable variations (integer coordinates, 0/1 or "true"/"false"
results, lower-case phases, a single block not wrapped in a list, halfspaces as
``{"b", "n"}`` objects, non-unit surface vectors) and raise FormatError naming the
offending place for anything else.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .domain import Domain
from .errors import FormatError
from .record import ExplorationRecord
from .structs import FloatArray, Halfspace

UNKNOWN_PHASE = "UNKNOWN"


# ------------------------------------------------------------------ SEMBAS result
@dataclass(frozen=True, eq=False)
class SembasResult:
    """A boundary (normalised units) and its volume estimate (None if absent)."""

    volume: float | None
    boundary: tuple[Halfspace, ...]

    @property
    def dims(self) -> int | None:
        return int(self.boundary[0].b.shape[0]) if self.boundary else None


def to_sembas_result(record: ExplorationRecord | SembasResult) -> dict[str, Any]:
    return {
        "volume": record.volume,
        "boundary": {"boundary_points": [[float(c) for c in h.b] for h in record.boundary],
                     "boundary_surface": [[float(c) for c in h.n] for h in record.boundary]},
    }


def parse_sembas_result(data: Any, source: str | None = None) -> SembasResult:
    def fail(where: str, reason: str) -> FormatError:
        return FormatError(where, reason, source)

    if not isinstance(data, dict):
        raise fail("top level", f"expected a JSON object, got {_kind(data)}")
    volume = data.get("volume")
    if volume is not None:
        if not _is_number(volume) or not 0.0 <= float(volume) <= 1.0 + 1e-9:
            raise fail("volume", f"expected a number in [0, 1] or null, got {volume!r}")
        volume = float(volume)
    boundary = data.get("boundary", [])
    halfspaces: list[Halfspace] = []
    if isinstance(boundary, dict):
        if not boundary:
            pass
        elif "boundary_points" not in boundary or "boundary_surface" not in boundary:
            raise fail("boundary", "needs both 'boundary_points' and 'boundary_surface'")
        else:
            pts = _matrix(boundary["boundary_points"], "boundary.boundary_points", fail)
            nrm = _matrix(boundary["boundary_surface"], "boundary.boundary_surface", fail)
            if len(pts) != len(nrm):
                raise fail("boundary", f"{len(pts)} boundary_points but {len(nrm)} "
                           "boundary_surface vectors")
            for i, (b, n) in enumerate(zip(pts, nrm)):
                halfspaces.append(_halfspace(b, n, f"boundary[{i}]", fail))
    elif isinstance(boundary, list):
        for i, item in enumerate(boundary):
            if not isinstance(item, dict) or "b" not in item or "n" not in item:
                raise fail(f"boundary[{i}]", "expected an object with 'b' and 'n'")
            b = _vector(item["b"], f"boundary[{i}].b", fail)
            n = _vector(item["n"], f"boundary[{i}].n", fail)
            halfspaces.append(_halfspace(b, n, f"boundary[{i}]", fail))
    else:
        raise fail("boundary", f"expected an object or a list, got {_kind(boundary)}")
    dims = {h.b.shape[0] for h in halfspaces}
    if len(dims) > 1:
        raise fail("boundary", f"points of different dimensions {sorted(dims)}")
    return SembasResult(volume, tuple(halfspaces))


# ------------------------------------------------------------------ sample log
@dataclass(frozen=True, eq=False)
class SampleLogBlock:
    """One exploration of a sample log: requests in weight units, one class and one
    phase label per request."""

    description: str
    requests: FloatArray
    results: tuple[bool, ...]
    phase: tuple[str, ...]

    def normalised(self, domain: Domain) -> FloatArray:
        return domain.from_weights(self.requests) if len(self.requests) else self.requests


def to_sample_log(records: Sequence[ExplorationRecord],
                  descriptions: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """One block per record; requests mapped to weight units through each record's
    domain; phase labels GS/SS/BE (refinement samples are SS)."""
    blocks = []
    for i, rec in enumerate(records):
        desc = descriptions[i] if descriptions is not None else f"exploration {i}"
        pts = [s.point for s in rec.samples]
        weights: Any = rec.domain.to_weights(np.array(pts)) if pts else []
        blocks.append({"description": desc, "requests": [[float(c) for c in w] for w in weights],
                       "results": [bool(s.cls) for s in rec.samples],
                       "phase": [s.stage.phase.label for s in rec.samples]})
    return blocks


_TRUE = {"true", "1", "yes"}
_FALSE = {"false", "0", "no"}


def parse_sample_log(data: Any, source: str | None = None) -> list[SampleLogBlock]:
    def fail(where: str, reason: str) -> FormatError:
        return FormatError(where, reason, source)

    if isinstance(data, dict):
        data = [data]
    if not isinstance(data, list):
        raise fail("top level", f"expected a list of blocks, got {_kind(data)}")
    blocks = []
    for i, block in enumerate(data):
        where = f"block {i}"
        if not isinstance(block, dict):
            raise fail(where, f"expected an object, got {_kind(block)}")
        if "requests" not in block or "results" not in block:
            raise fail(where, "needs 'requests' and 'results'")
        requests = _matrix(block["requests"], f"{where}.requests", fail)
        raw_results = block["results"]
        if not isinstance(raw_results, list):
            raise fail(f"{where}.results", f"expected a list, got {_kind(raw_results)}")
        results = tuple(_class(r, f"{where}.results[{j}]", fail)
                        for j, r in enumerate(raw_results))
        if len(results) != len(requests):
            raise fail(where, f"'results' has {len(results)} entries but 'requests' has "
                       f"{len(requests)}")
        raw_phase = block.get("phase", block.get("phases"))
        if raw_phase is None:
            phase = (UNKNOWN_PHASE,) * len(results)
        else:
            if not isinstance(raw_phase, list) or not all(isinstance(p, str) for p in raw_phase):
                raise fail(f"{where}.phase", "expected a list of strings")
            if len(raw_phase) != len(results):
                raise fail(where, f"'phase' has {len(raw_phase)} entries but 'results' has "
                           f"{len(results)}")
            phase = tuple(p.strip().upper() for p in raw_phase)
        desc = block.get("description", "")
        blocks.append(SampleLogBlock(str(desc) if desc is not None else "",
                                     np.array(requests, dtype=np.float64).reshape(
                                         len(requests), -1 if requests else 0),
                                     results, phase))
    return blocks


# ------------------------------------------------------------------ helpers
def _kind(value: Any) -> str:
    return type(value).__name__


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _vector(value: Any, where: str, fail: Any) -> list[float]:
    if not isinstance(value, list) or not value or not all(_is_number(c) for c in value):
        raise fail(where, f"expected a non-empty list of finite numbers, got {value!r:.80}")
    return [float(c) for c in value]


def _matrix(value: Any, where: str, fail: Any) -> list[list[float]]:
    if not isinstance(value, list):
        raise fail(where, f"expected a list of points, got {_kind(value)}")
    rows = [_vector(row, f"{where}[{i}]", fail) for i, row in enumerate(value)]
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        raise fail(where, f"points have different lengths {sorted(widths)}")
    return rows


def _halfspace(b: list[float], n: list[float], where: str, fail: Any) -> Halfspace:
    if len(b) != len(n):
        raise fail(where, f"point has {len(b)} coordinates but surface vector {len(n)}")
    norm = math.sqrt(sum(c * c for c in n))
    if norm < 1e-12:
        raise fail(where, "zero surface vector")
    return Halfspace(np.array(b), np.array(n) / norm)


def _class(value: Any, where: str, fail: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
        return value.strip().lower() in _TRUE
    raise fail(where, f"expected true/false, got {value!r}")
