"""An incrementally grown nearest-neighbour index over boundary points.

Brute force over a contiguous, doubling array: for the few hundred boundary
points of an exploration one vectorised distance pass (~2 us at 250 points) is
faster than rebuilding a KD-tree after every insertion. Squared distances are summed in
coordinate order (:func:`racebound.sembas_client.geometry.squared_distances`): the same on any CPU.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import squared_distances
from .structs import FloatArray


class PointIndex:
    """Points in R^N with append and "is anything within r of p" queries."""

    def __init__(self, dims: int, capacity: int = 64) -> None:
        self._points = np.empty((max(capacity, 1), dims))
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(self, p: FloatArray) -> None:
        if self._size == self._points.shape[0]:
            grown = np.empty((2 * self._points.shape[0], self._points.shape[1]))
            grown[: self._size] = self._points[: self._size]
            self._points = grown
        self._points[self._size] = p
        self._size += 1

    def nearest_distance(self, p: FloatArray) -> float:
        """Euclidean distance to the nearest stored point (inf when empty)."""
        if self._size == 0:
            return float("inf")
        return math.sqrt(float(np.min(squared_distances(self._points[: self._size], p))))

    def any_within(self, p: FloatArray, radius: float) -> bool:
        return self.nearest_distance(p) <= radius
