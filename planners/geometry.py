"""Distances between candidate trajectories, exact where they matter and pruned elsewhere.

The proximity objectives need, for every own candidate ``k`` and opponent candidate ``l``,
the smallest distance between any point of ``k`` and any point of ``l``. Computing all
``n*m*T*T`` point distances dominates a round, yet only pairs closer than the proximity
range carry any cost. The search below is exact for those pairs: axis-aligned bounding
boxes of whole candidates, then of chunks of consecutive points, give lower bounds that
discard pairs and chunk pairs which cannot beat either the range or a distance already
found; only the surviving chunk pairs are measured point by point.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Points per chunk in the second pruning level (tuned with bench/race.py).
CHUNK = 10


def _box_gap(lo_a: FloatArray, hi_a: FloatArray, lo_b: FloatArray, hi_b: FloatArray) -> FloatArray:
    """Euclidean distance between axis-aligned boxes (0 when they overlap), broadcasting."""
    gap = np.maximum(np.maximum(lo_b - hi_a, lo_a - hi_b), 0.0)
    return np.sqrt(np.einsum("...i,...i->...", gap, gap))


def _chunked(points: FloatArray, chunk: int) -> FloatArray:
    """Reshape (n, T, 2) to (n, C, chunk, 2), padding with the last point (min unchanged)."""
    n, t, _ = points.shape
    pad = (-t) % chunk
    if pad:
        points = np.concatenate([points, np.repeat(points[:, -1:, :], pad, axis=1)], axis=1)
    return points.reshape(n, -1, chunk, 2)


def min_pair_distances(own: FloatArray, opp: FloatArray, cutoff: float = np.inf,
                       chunk: int = CHUNK) -> FloatArray:
    """Smallest point-to-point distance between every own and opponent candidate (m).

    Args:
        own: own candidate points, shape (n, T, 2).
        opp: opponent candidate points, shape (m, T2, 2).
        cutoff: distances at or beyond this value are not needed exactly.

    Returns:
        (n, m) array ``d`` with ``d[k, l]`` exact whenever the true value is below
        ``cutoff``; otherwise ``d[k, l]`` is some value ``>= cutoff`` (a lower bound or
        ``inf``). With the default ``cutoff=inf`` every entry is exact.
    """
    n, m = own.shape[0], opp.shape[0]
    result = np.full((n, m), np.inf)
    lo_o, hi_o = own.min(axis=1), own.max(axis=1)
    lo_p, hi_p = opp.min(axis=1), opp.max(axis=1)
    pair_lb = _box_gap(lo_o[:, None], hi_o[:, None], lo_p[None], hi_p[None])
    near = pair_lb < cutoff
    if not near.any():
        return np.maximum(pair_lb, cutoff) if np.isfinite(cutoff) else result

    oc, pc = _chunked(own, chunk), _chunked(opp, chunk)
    lo_oc, hi_oc = oc.min(axis=2), oc.max(axis=2)  # (n, C, 2)
    lo_pc, hi_pc = pc.min(axis=2), pc.max(axis=2)  # (m, C2, 2)
    chunk_lb = _box_gap(lo_oc[:, :, None, None], hi_oc[:, :, None, None],
                        lo_pc[None, None], hi_pc[None, None])  # (n, C, m, C2)
    # One real point per chunk gives an upper bound for each candidate pair.
    rep_o, rep_p = oc[:, :, 0, :], pc[:, :, 0, :]
    diff = rep_o[:, :, None, None, :] - rep_p[None, None, :, :, :]
    rep_d = np.sqrt(np.einsum("...i,...i->...", diff, diff))  # (n, C, m, C2)
    upper = rep_d.min(axis=(1, 3))  # (n, m), each an actual point distance
    bound = np.minimum(upper, cutoff)
    needed = (chunk_lb < bound[:, None, :, None]) & near[:, None, :, None]
    k, ca, l, cb = np.nonzero(needed)
    best = upper.copy()
    if k.size:
        a, b = oc[k, ca], pc[l, cb]  # (Q, chunk, 2)
        dd = a[:, :, None, :] - b[:, None, :, :]
        exact = np.sqrt(np.einsum("...i,...i->...", dd, dd).min(axis=(1, 2)))
        flat = np.full(n * m, np.inf)
        np.minimum.at(flat, k * m + l, exact)
        best = np.minimum(best, flat.reshape(n, m))
    result = np.where(near, best, np.maximum(pair_lb, cutoff))
    return result


def brute_force_min_pair_distances(own: FloatArray, opp: FloatArray) -> FloatArray:
    """Reference: every point pair measured (O(n m T^2)); for tests and benchmarks."""
    d = own[:, None, :, None, :] - opp[None, :, None, :, :]
    return np.sqrt(np.einsum("...i,...i->...", d, d).min(axis=(2, 3)))
