"""An incrementally grown nearest-neighbour index over boundary points.

Brute force over a contiguous, doubling array: for the few hundred boundary
points of an exploration one vectorised distance pass (~2 us at 250 points) is
faster than rebuilding a KD-tree after every insertion.
"""

from __future__ import annotations

import numpy as np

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
        diff = self._points[: self._size] - p
        return float(np.sqrt(np.min(np.einsum("ij,ij->i", diff, diff))))

    def any_within(self, p: FloatArray, radius: float) -> bool:
        return self.nearest_distance(p) <= radius
