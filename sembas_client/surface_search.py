"""Surface search: bisection between a target and a non-target sample."""

from __future__ import annotations

import numpy as np

from .geometry import norm, normalize
from .structs import (
    SEARCHING,
    BoundaryPair,
    FloatArray,
    FoundBoundary,
    Halfspace,
    StageState,
    as_point,
)


class BisectionSurfaceSearch:
    """Repeats ``s = (x - t)/2; classify(t + s); move t or x`` while |x - t| > tolerance
    and at most `max_samples` samples; the result is the halfspace (t, normalize(x - t)).

    Protocol: while ``state`` is Searching call ``sample_next()`` and then
    ``observe(cls)`` with the class of that point."""

    def __init__(self, pair: BoundaryPair, tolerance: float, max_samples: int = 100) -> None:
        self._t = np.array(pair.t.p, dtype=np.float64)
        self._x = np.array(pair.x.p, dtype=np.float64)
        self._tolerance = tolerance
        self._max_samples = max_samples
        self.samples = 0
        self._pending: FloatArray | None = None
        self.state: StageState = SEARCHING
        self._maybe_finish()

    def _maybe_finish(self) -> None:
        if (norm(self._x - self._t) <= self._tolerance
                or self.samples >= self._max_samples):
            n = normalize(self._x - self._t)
            self.state = FoundBoundary(Halfspace(self._t.copy(), n))

    def sample_next(self) -> FloatArray:
        if not isinstance(self.state, type(SEARCHING)):
            raise RuntimeError("surface search is finished")
        self._pending = as_point(self._t + (self._x - self._t) / 2.0)
        return self._pending

    def observe(self, cls: bool) -> StageState:
        if self._pending is None:
            raise RuntimeError("observe() without a pending sample")
        mid, self._pending = self._pending, None
        self.samples += 1
        if cls:
            self._t = np.array(mid)
        else:
            self._x = np.array(mid)
        self._maybe_finish()
        return self.state
