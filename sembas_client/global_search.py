"""Global search: seeded (quasi-)random sampling until both classes are known."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from .errors import InvalidInputError
from .structs import BoundaryPair, FloatArray, OutOfMode, WithinMode, as_point


def global_sample_points(dims: int, count: int, sampler: str, seed: int,
                         initial: Sequence[Sequence[float]] = ()) -> FloatArray:
    """The `count` points global search will try, in order: `initial` first, then
    uniform draws from ``np.random.default_rng(seed)`` or a scrambled Sobol/Halton
    sequence seeded with `seed`."""
    head = np.asarray(initial, dtype=np.float64).reshape(-1, dims)[:count]
    rest = count - head.shape[0]
    if rest <= 0:
        return head
    if sampler == "uniform":
        tail = np.random.default_rng(seed).random((rest, dims))
    elif sampler == "sobol":
        from scipy.stats import qmc  # imported here: it takes ~0.5 s to import

        engine = qmc.Sobol(d=dims, scramble=True, seed=seed)
        m = (max(rest, 2) - 1).bit_length()  # ceil(log2(rest)), in integers
        tail = engine.random_base2(m)[:rest]
    elif sampler == "halton":
        from scipy.stats import qmc

        engine = qmc.Halton(d=dims, scramble=True, seed=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tail = engine.random(rest)
    else:
        raise InvalidInputError(f"unknown global sampler {sampler!r}")
    return np.vstack([head, tail])


class GlobalSearch:
    """Hands out up to `max_samples` points and watches the classes come back.

    Observations must be given in the order the points were handed out; the
    pair found is the first target and first non-target in that order."""

    def __init__(self, dims: int, max_samples: int, sampler: str = "uniform", seed: int = 42,
                 initial: Sequence[Sequence[float]] = ()) -> None:
        self._points = global_sample_points(dims, max_samples, sampler, seed, initial)
        self._issued = 0
        self.observed = 0
        self.first_target: FloatArray | None = None
        self.first_non_target: FloatArray | None = None

    @property
    def has_more(self) -> bool:
        return self._issued < self._points.shape[0]

    @property
    def exhausted(self) -> bool:
        """Every point was handed out and observed."""
        return not self.has_more and self.observed == self._issued

    def next_point(self) -> FloatArray:
        if not self.has_more:
            raise IndexError("global search has no more points")
        p = as_point(self._points[self._issued])
        self._issued += 1
        return p

    def observe(self, point: FloatArray, cls: bool) -> BoundaryPair | None:
        """Record one class; returns the pair once both classes are known."""
        self.observed += 1
        if cls and self.first_target is None:
            self.first_target = point
        elif not cls and self.first_non_target is None:
            self.first_non_target = point
        return self.pair

    @property
    def pair(self) -> BoundaryPair | None:
        if self.first_target is None or self.first_non_target is None:
            return None
        return BoundaryPair(WithinMode(self.first_target), OutOfMode(self.first_non_target))
