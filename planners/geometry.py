"""Distances between candidate trajectories, exact where they matter and pruned elsewhere.

The proximity objectives need, for every own candidate ``k`` and opponent candidate ``l``,
the smallest distance between any point of ``k`` and any point of ``l``. Measuring all
``n*m*T*T`` point pairs dominates a round, yet only pairs closer than the proximity range
carry any cost. The search below is exact for those pairs: axis-aligned bounding boxes of
whole candidates, then of chunks of consecutive points, give lower bounds that discard
pairs and chunk pairs which cannot beat either the range or a distance already found
(seeded by one real point per chunk); only surviving chunk pairs are measured point by
point. The kernel is compiled with numba: as plain numpy it was a dozen small-array
calls per round, and call overhead, not arithmetic, dominated the race.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Points per chunk in the second pruning level (tuned with bench/race.py).
CHUNK = 10


@numba.njit(cache=True)
def _boxes(points: FloatArray, chunk: int) -> tuple[FloatArray, FloatArray]:
    """Per candidate: whole box (n, 4) and chunk boxes (n, C, 4) as (xlo, ylo, xhi, yhi)."""
    n, t = points.shape[0], points.shape[1]
    nc = (t + chunk - 1) // chunk
    whole = np.empty((n, 4))
    parts = np.empty((n, nc, 4))
    for k in range(n):
        for c in range(nc):
            xlo = ylo = np.inf
            xhi = yhi = -np.inf
            for i in range(c * chunk, min(t, (c + 1) * chunk)):
                x, y = points[k, i, 0], points[k, i, 1]
                xlo, xhi = min(xlo, x), max(xhi, x)
                ylo, yhi = min(ylo, y), max(yhi, y)
            parts[k, c, 0], parts[k, c, 1], parts[k, c, 2], parts[k, c, 3] = xlo, ylo, xhi, yhi
        whole[k, 0] = parts[k, :, 0].min()
        whole[k, 1] = parts[k, :, 1].min()
        whole[k, 2] = parts[k, :, 2].max()
        whole[k, 3] = parts[k, :, 3].max()
    return whole, parts


@numba.njit(cache=True)
def _gap2(a: FloatArray, b: FloatArray) -> float:
    """Squared distance between two boxes (0 when they overlap)."""
    dx = max(b[0] - a[2], a[0] - b[2], 0.0)
    dy = max(b[1] - a[3], a[1] - b[3], 0.0)
    return dx * dx + dy * dy


@numba.njit(cache=True)
def _min_pair_distances(own: FloatArray, opp: FloatArray, cutoff: float, chunk: int
                        ) -> FloatArray:
    n, t1 = own.shape[0], own.shape[1]
    m, t2 = opp.shape[0], opp.shape[1]
    box_o, parts_o = _boxes(own, chunk)
    box_p, parts_p = _boxes(opp, chunk)
    nc1, nc2 = parts_o.shape[1], parts_p.shape[1]
    cut2 = cutoff * cutoff
    out = np.empty((n, m))
    for k in range(n):
        for l in range(m):
            lb2 = _gap2(box_o[k], box_p[l])
            if lb2 >= cut2:
                out[k, l] = max(math.sqrt(lb2), cutoff)
                continue
            best = np.inf  # squared; seeded by the first point of every chunk
            for ca in range(nc1):
                xa, ya = own[k, ca * chunk, 0], own[k, ca * chunk, 1]
                for cb in range(nc2):
                    dx = xa - opp[l, cb * chunk, 0]
                    dy = ya - opp[l, cb * chunk, 1]
                    best = min(best, dx * dx + dy * dy)
            for ca in range(nc1):
                for cb in range(nc2):
                    if _gap2(parts_o[k, ca], parts_p[l, cb]) >= min(best, cut2):
                        continue
                    for i in range(ca * chunk, min(t1, (ca + 1) * chunk)):
                        xa, ya = own[k, i, 0], own[k, i, 1]
                        for j in range(cb * chunk, min(t2, (cb + 1) * chunk)):
                            dx = xa - opp[l, j, 0]
                            dy = ya - opp[l, j, 1]
                            best = min(best, dx * dx + dy * dy)
            out[k, l] = math.sqrt(best)
    return out


def min_pair_distances(own: FloatArray, opp: FloatArray, cutoff: float = np.inf,
                       chunk: int = CHUNK) -> FloatArray:
    """Smallest point-to-point distance between every own and opponent candidate (m).

    Args:
        own: own candidate points, shape (n, T, 2).
        opp: opponent candidate points, shape (m, T2, 2).
        cutoff: distances at or beyond this value are not needed exactly.

    Returns:
        (n, m) array ``d`` with ``d[k, l]`` exact whenever the true value is below
        ``cutoff``; otherwise ``d[k, l]`` is some value ``>= cutoff`` (a lower bound).
        With the default ``cutoff=inf`` every entry is exact.
    """
    own = np.ascontiguousarray(own, dtype=np.float64)
    opp = np.ascontiguousarray(opp, dtype=np.float64)
    return _min_pair_distances(own, opp, float(cutoff), int(chunk))


def brute_force_min_pair_distances(own: FloatArray, opp: FloatArray) -> FloatArray:
    """Reference: every point pair measured (O(n m T^2)); for tests and benchmarks."""
    d = own[:, None, :, None, :] - opp[None, :, None, :, :]
    return np.sqrt(np.einsum("...i,...i->...", d, d).min(axis=(2, 3)))
