"""Adherers: find a neighbouring boundary point from a pivot halfspace.

An adherer is a sans-I/O state machine: while ``state`` is Searching, call
``sample_next()`` (raises OutOfDomain if the next point leaves [0, 1]^N) and
then ``observe(cls)`` (returns the new state; raises BoundaryLost). Any explorer
can use any adherer through an :class:`AdhererFactory`.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from .config import ExplorerConfig
from .errors import BoundaryLost, OutOfDomain
from .geometry import Span, in_unit_box, normalize
from .structs import (
    SEARCHING,
    FloatArray,
    FoundBoundary,
    Halfspace,
    Searching,
    StageState,
    as_point,
)


class Adherer(Protocol):
    state: StageState
    samples: int

    def sample_next(self) -> FloatArray: ...

    def observe(self, cls: bool) -> StageState: ...


class AdhererFactory(Protocol):
    def adhere_from(self, pivot: Halfspace, v: FloatArray) -> Adherer:
        """An adherer starting at `pivot` travelling along `v` (orthogonal to pivot.n,
        |v| = jump distance)."""
        ...


class _RotatingAdherer:
    """Shared parts: the pivot, the rotation plane, the pending point."""

    def __init__(self, pivot: Halfspace, v: FloatArray) -> None:
        self._b = np.asarray(pivot.b)
        self._v = np.asarray(v, dtype=np.float64)
        self._span = Span(pivot.n, self._v)
        self._pending: FloatArray | None = None
        self._next_v = self._v
        self.samples = 0
        self.state: StageState = SEARCHING

    def sample_next(self) -> FloatArray:
        """The next point to classify (b + the current displacement)."""
        if not isinstance(self.state, Searching):
            raise RuntimeError("adherer is finished")
        return self._propose(self._next_v)

    def _propose(self, v: FloatArray) -> FloatArray:
        p = self._b + v
        if not in_unit_box(p):
            raise OutOfDomain(p)
        self._pending = as_point(p)
        return self._pending

    def _halfspace_at(self, t: FloatArray) -> Halfspace:
        n = normalize(self._span.rotate(np.asarray(t) - self._b, math.pi / 2))
        return Halfspace(t, n)

    def _take_pending(self) -> FloatArray:
        if self._pending is None:
            raise RuntimeError("observe() without a pending sample")
        p, self._pending = self._pending, None
        self.samples += 1
        return p


class BinarySearchAdherer(_RotatingAdherer):
    """Sample b + v; then rotate v by +angle after a target sample (toward the
    non-target side) or -angle after a non-target one, sample, halve the angle, until
    `samples` samples were taken (the first included, as the Rust crate's `n_iter`
    counts them). The newest target sample becomes the boundary point, with surface
    vector normalize(R(pi/2)(t - b))."""

    def __init__(self, pivot: Halfspace, v: FloatArray, initial_angle: float = math.pi / 2,
                 samples: int = 3) -> None:
        super().__init__(pivot, v)
        self._angle = initial_angle
        self._steps_left = samples - 1
        self._last_target: FloatArray | None = None
        self._seen_non_target = False

    def observe(self, cls: bool) -> StageState:
        p = self._take_pending()
        if cls:
            self._last_target = p
        else:
            self._seen_non_target = True
        if self._steps_left == 0:
            if self._last_target is None or not self._seen_non_target:
                raise BoundaryLost("binary-search adherer saw only one class")
            self.state = FoundBoundary(self._halfspace_at(self._last_target))
            return self.state
        self._v = self._span.rotate(self._next_v, self._angle if cls else -self._angle)
        self._next_v = self._v
        self._angle /= 2.0
        self._steps_left -= 1
        return self.state


class ConstantAdherer(_RotatingAdherer):
    """Sample b + v; rotate in fixed steps of `delta_angle` (toward the non-target side
    when the first sample was target, away otherwise) until the class flips; the
    target sample of the flip pair is the boundary point. Rotating past
    `max_rotation` loses the boundary."""

    def __init__(self, pivot: Halfspace, v: FloatArray, delta_angle: float = math.pi / 36,
                 max_rotation: float = math.pi) -> None:
        super().__init__(pivot, v)
        self._delta = delta_angle
        self._max_rotation = max_rotation
        self._rotated = 0.0
        self._step: float | None = None
        self._prev: tuple[FloatArray, bool] | None = None

    def observe(self, cls: bool) -> StageState:
        p = self._take_pending()
        if self._prev is None:
            self._step = self._delta if cls else -self._delta
        elif self._prev[1] != cls:
            t = p if cls else self._prev[0]
            self.state = FoundBoundary(self._halfspace_at(t))
            return self.state
        self._prev = (p, cls)
        if self._rotated + self._delta > self._max_rotation + 1e-12:
            raise BoundaryLost("constant adherer rotated past its maximum without a flip")
        assert self._step is not None
        self._next_v = self._span.rotate(self._next_v, self._step)
        self._rotated += self._delta
        return self.state


class BinarySearchAdhererFactory:
    def __init__(self, initial_angle: float = math.pi / 2, samples: int = 3) -> None:
        self.initial_angle = initial_angle
        self.samples = samples

    def adhere_from(self, pivot: Halfspace, v: FloatArray) -> BinarySearchAdherer:
        return BinarySearchAdherer(pivot, v, self.initial_angle, self.samples)


class ConstantAdhererFactory:
    def __init__(self, delta_angle: float = math.pi / 36, max_rotation: float = math.pi) -> None:
        self.delta_angle = delta_angle
        self.max_rotation = max_rotation

    def adhere_from(self, pivot: Halfspace, v: FloatArray) -> ConstantAdherer:
        return ConstantAdherer(pivot, v, self.delta_angle, self.max_rotation)


def adherer_factory_for(config: ExplorerConfig) -> AdhererFactory:
    if config.adherer == "binary":
        return BinarySearchAdhererFactory(config.binary_initial_angle, config.binary_samples)
    return ConstantAdhererFactory(config.constant_delta_angle, config.constant_max_rotation)
