"""Volume estimation from a boundary of halfspaces, and envelope set operations.

A point is predicted target when it lies behind (dot(p - b, n) < 0) each of its
k nearest boundary halfspaces. An :class:`Envelope` with no halfspaces predicts
its `empty_is_target` class everywhere (whole space in mode, or none of it).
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


def load_index() -> None:
    """Import the nearest-neighbour index the estimate uses (scipy's KD-tree: ~0.3 s to
    import), e.g. in a thread while servers start, instead of on first use at the end
    of an exploration."""
    import scipy.spatial  # noqa: F401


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
        k = min(self.neighbours, m)
        from scipy.spatial import cKDTree  # imported on first use (see load_index)

        _, idx = cKDTree(self.points).query(p, k=k)
        idx = np.asarray(idx).reshape(p.shape[0], k)
        offsets = p[:, None, :] - self.points[idx]
        side = np.einsum("mkn,mkn->mk", offsets, self.normals[idx])
        return np.all(side < 0.0, axis=1)


def estimate_volume(envelope: Envelope, samples: int = 1000, seed: int = 42) -> float:
    """Share of seeded uniform points of [0, 1]^N predicted target."""
    pts = volume_points(envelope.dims, samples, seed)
    return float(np.mean(envelope.predict(pts)))


def union_volume(envelopes: Sequence[Envelope], samples: int = 1000, seed: int = 42) -> float:
    """Volume predicted target by at least one envelope."""
    pts = _shared_points(envelopes, samples, seed)
    hit = np.any([e.predict(pts) for e in envelopes], axis=0)
    return float(np.mean(hit))


def intersection_volume(envelopes: Sequence[Envelope], samples: int = 1000, seed: int = 42
                        ) -> float:
    """Volume predicted target by every envelope."""
    pts = _shared_points(envelopes, samples, seed)
    hit = np.all([e.predict(pts) for e in envelopes], axis=0)
    return float(np.mean(hit))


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
