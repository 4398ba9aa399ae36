"""Volume estimation from a boundary of halfspaces, and envelope set operations.

A point is predicted target when it lies behind (dot(p - b, n) < 0) each of its
k nearest boundary halfspaces. An :class:`Envelope` with no halfspaces predicts
its `empty_is_target` class everywhere (whole space in mode, or none of it).

The nearest halfspaces are found by brute force: squared distances summed in coordinate
order, ties to the lowest index, and the sides summed in coordinate order too, so a
volume is the same on any CPU (a KD-tree's or BLAS's order of operations is theirs). At
250 boundary points and 1000 volume points that is a few milliseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError
from .structs import FloatArray, Halfspace

VOLUME_STREAM = 1
"""Volume points come from ``default_rng((seed, VOLUME_STREAM))``, a stream apart from
the global-search draws of ``default_rng(seed)``, so the estimate does not reuse them."""


#: Volume points handled at once by :meth:`Envelope.predict` (bounds its memory: one
#: chunk holds chunk x boundary points x dims doubles).
PREDICT_CHUNK = 2048


def volume_points(dims: int, count: int, seed: int) -> FloatArray:
    """`count` seeded uniform points in [0, 1]^dims."""
    return np.random.default_rng((seed, VOLUME_STREAM)).random((count, dims))


@dataclass(frozen=True, eq=False)
class Envelope:
    """The target region a boundary describes."""

    points: FloatArray
    normals: FloatArray
    empty_is_target: bool = False
    neighbours: int = 1

    @classmethod
    def from_halfspaces(cls, halfspaces: Sequence[Halfspace], dims: int,
                        empty_is_target: bool = False, neighbours: int = 1) -> Envelope:
        if halfspaces:
            b = np.array([h.b for h in halfspaces])
            n = np.array([h.n for h in halfspaces])
        else:
            b = n = np.empty((0, dims))
        return cls(b, n, empty_is_target, neighbours)

    @property
    def dims(self) -> int:
        return int(self.points.shape[1])

    def predict(self, p: FloatArray) -> np.ndarray:
        """Boolean target prediction for points of shape (M, N)."""
        p = np.atleast_2d(np.asarray(p, dtype=np.float64))
        m = self.points.shape[0]
        if m == 0:
            return np.full(p.shape[0], self.empty_is_target)
        if p.shape[1] != self.dims:
            raise InvalidInputError(f"points have {p.shape[1]} coordinates, the envelope "
                                    f"{self.dims}")
        k = min(self.neighbours, m)
        out = np.empty(p.shape[0], dtype=bool)
        for start in range(0, p.shape[0], PREDICT_CHUNK):
            chunk = p[start:start + PREDICT_CHUNK]
            offsets = chunk[:, None, :] - self.points[None, :, :]  # (c, m, N)
            d2 = _sum_last(offsets * offsets)
            if k == 1:
                idx = np.argmin(d2, axis=1)[:, None]  # the first of equal minima
            else:
                idx = np.argsort(d2, axis=1, kind="stable")[:, :k]
            near = np.take_along_axis(offsets, idx[:, :, None], axis=1)
            side = _sum_last(near * self.normals[idx])
            out[start:start + PREDICT_CHUNK] = np.all(side < 0.0, axis=1)
        return out


def _sum_last(values: FloatArray) -> FloatArray:
    """Sum over the last axis, added in index order (elementwise, the same on any CPU)."""
    total = values[..., 0]
    for j in range(1, values.shape[-1]):
        total = total + values[..., j]
    return total


def estimate_volume(envelope: Envelope, samples: int = 1000, seed: int = 42) -> float:
    """Share of seeded uniform points of [0, 1]^N predicted target."""
    pts = volume_points(envelope.dims, samples, seed)
    return float(np.mean(envelope.predict(pts)))


@dataclass(frozen=True)
class EnvelopeComparison:
    """Volumes of the target regions of two envelopes A and B."""

    both: float
    only_a: float
    only_b: float
    neither: float


def compare_envelopes(a: Envelope, b: Envelope, samples: int = 1000, seed: int = 42
                      ) -> EnvelopeComparison:
    pts = _shared_points([a, b], samples, seed)
    in_a, in_b = a.predict(pts), b.predict(pts)
    share = lambda mask: float(np.mean(mask))
    return EnvelopeComparison(share(in_a & in_b), share(in_a & ~in_b), share(~in_a & in_b),
                              share(~in_a & ~in_b))


def _shared_points(envelopes: Sequence[Envelope], samples: int, seed: int) -> FloatArray:
    if not envelopes:
        raise InvalidInputError("need at least one envelope")
    dims = {e.dims for e in envelopes}
    if len(dims) != 1:
        raise InvalidInputError(f"envelopes have different dimensions: {sorted(dims)}")
    return volume_points(dims.pop(), samples, seed)
