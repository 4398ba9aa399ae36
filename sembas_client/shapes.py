"""Synthetic target shapes for demos, tests and benchmarks (normalised units).

Distances are :func:`racebound.sembas_client.geometry.norm` (a sum in coordinate order), so a
shape classifies a point alike on every CPU."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .geometry import norm
from .structs import FloatArray


@dataclass(frozen=True)
class Sphere:
    """Target when |p - centre| <= radius; centred in the unit box by default."""

    dims: int = 3
    radius: float = 0.25
    centre: tuple[float, ...] | None = None

    @property
    def centre_array(self) -> FloatArray:
        return np.full(self.dims, 0.5) if self.centre is None else np.asarray(self.centre)

    def classify(self, point: FloatArray) -> bool:
        return norm(np.asarray(point, dtype=np.float64) - self.centre_array) <= self.radius

    def distance_to_surface(self, point: FloatArray) -> float:
        return abs(norm(np.asarray(point, dtype=np.float64) - self.centre_array) - self.radius)

    def normal(self, point: FloatArray) -> FloatArray:
        v = np.asarray(point, dtype=np.float64) - self.centre_array
        return v / norm(v)

    @property
    def volume(self) -> float:
        """The exact volume, to compare estimates with."""
        from math import gamma, pi
        unit_ball = pi ** (self.dims / 2) / gamma(self.dims / 2 + 1)  # not on a decision path
        return float(unit_ball * self.radius ** self.dims)  # not on a decision path


@dataclass(frozen=True)
class Box:
    """Target inside the axis-aligned box [lower, upper]."""

    lower: tuple[float, ...] = (0.3, 0.3, 0.3)
    upper: tuple[float, ...] = (0.7, 0.7, 0.7)

    def classify(self, point: FloatArray) -> bool:
        p = np.asarray(point)
        return bool(np.all(p >= self.lower) and np.all(p <= self.upper))

    def distance_to_surface(self, point: FloatArray) -> float:
        p, lo, hi = np.asarray(point), np.asarray(self.lower), np.asarray(self.upper)
        if self.classify(p):
            return float(np.min(np.minimum(p - lo, hi - p)))
        return norm(np.maximum(0.0, np.maximum(lo - p, p - hi)))

    @property
    def volume(self) -> float:
        return float(np.prod(np.subtract(self.upper, self.lower)))


@dataclass(frozen=True)
class Union:
    """Target inside any of `shapes`."""

    shapes: Sequence[Sphere | Box]

    def classify(self, point: FloatArray) -> bool:
        return any(s.classify(point) for s in self.shapes)

    def distance_to_surface(self, point: FloatArray) -> float:
        return min(s.distance_to_surface(point) for s in self.shapes)
