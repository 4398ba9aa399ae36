"""Distances between candidate trajectories, exact where they matter and pruned elsewhere.

The proximity objectives need, for every own candidate ``k`` and opponent candidate ``l``,
the smallest distance between any point of ``k`` and any point of ``l``. Measuring all
``n*m*T*T`` point pairs dominates a round, yet only pairs closer than the proximity range
carry any cost. The search below is exact for those pairs: axis-aligned bounding boxes of
whole candidates, then of chunks of consecutive points, give lower bounds that discard
pairs and chunk pairs which cannot beat either the range or a distance already found
(seeded by one real point per chunk); only surviving chunk pairs are measured point by
point. The search is compiled (``planners/_kernels.c``): as plain numpy it was a dozen
small-array calls per round, and call overhead, not arithmetic, dominated the race.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .kernels import load

FloatArray = NDArray[np.float64]

KERNELS = load("planners")

#: Points per chunk in the second pruning level (tuned with bench/race.py).
CHUNK = 10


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
    out = np.empty((own.shape[0], opp.shape[0]))
    KERNELS.impl.min_pair_distances(own, opp, float(cutoff), int(chunk), out)
    return out
