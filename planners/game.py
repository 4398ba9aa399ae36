"""Bimatrix-game primitives: security policies and weighted composites."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from .errors import InvalidGameError
from .kernels import load

FloatArray = NDArray[np.float64]

KERNELS = load("planners")


def security_policy(matrix: FloatArray) -> int:
    """Row minimising the worst case over columns: ``argmin_k max_l D(k, l)``.

    Ties go to the lowest row index (exact comparison, as ``np.argmin`` does).
    """
    d = np.asarray(matrix, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise InvalidGameError(f"a game matrix must be 2-D and non-empty, got shape {d.shape}")
    return int(np.argmin(d.max(axis=1)))


def column_security_policy(matrix: FloatArray) -> int:
    """Security policy of the column player of a matrix written in the row player's
    orientation: ``argmin_l max_k D(k, l)`` (lowest index on ties)."""
    return security_policy(np.asarray(matrix, dtype=np.float64).T)


def validate_weights(weights: Sequence[float]) -> tuple[float, ...]:
    """Weights must be a non-empty sequence of finite, non-negative numbers."""
    try:
        values = tuple(float(w) for w in weights)
    except (TypeError, ValueError):
        raise InvalidGameError(f"weights must be numbers, got {weights!r}") from None
    if not values:
        raise InvalidGameError("weights must not be empty")
    if not all(np.isfinite(values)):
        raise InvalidGameError(f"weights must be finite, got {values}")
    if any(w < 0 for w in values):
        raise InvalidGameError(f"weights must be non-negative, got {values}")
    return values


def _checked_shape(costs: FloatArray, g: int | None) -> FloatArray:
    c = np.asarray(costs, dtype=np.float64)
    if c.ndim != 3 or 0 in c.shape:
        raise InvalidGameError(f"costs must have shape (g, n, m), got {c.shape}")
    if g is not None and c.shape[0] != g:
        raise InvalidGameError(f"{g} weights given for {c.shape[0]} objectives")
    return c


def _costs_tensor(costs: FloatArray, g: int | None = None) -> FloatArray:
    """``costs`` as a C-contiguous float64 (g, n, m) tensor for a kernel, shape checked
    (not values)."""
    return np.ascontiguousarray(_checked_shape(costs, g))


def check_costs(costs: FloatArray, g: int | None = None) -> FloatArray:
    """Validate an objective tensor of shape (g, n, m) with finite entries. Returns it as
    a float64 array in its own memory layout: numpy sums the vector planner's matrices in
    an order that follows the layout, so a copy in another would move last bits."""
    c = _checked_shape(costs, g)
    if not np.isfinite(c).all():
        raise InvalidGameError("costs contain non-finite values")
    return c


def weighted_sum(costs: FloatArray, weights: Sequence[float], left_to_right: bool = True
                 ) -> FloatArray:
    """Scalar composite ``D = sum_h theta^h C^h`` of a (g, n, m) tensor, added in
    priority order, ``((theta^1 C^1 + theta^2 C^2) + theta^3 C^3) + ...``, as the authors'
    code writes the sum: elementwise products and sums, so every entry is the same double
    on any CPU. (A BLAS product, as before, let the CPU's kernel order the sum; the last
    bit it changed could break exact ties differently from one machine to another.)
    Computed by the ``weighted_sum`` kernel (``planners/_game.h``).

    ``left_to_right`` is the only order there is: it remains for callers that name it,
    and ``False`` is refused.
    """
    if not left_to_right:
        raise InvalidGameError("weighted sums are added in priority order only "
                               "(left_to_right=False is not an order racebound offers)")
    w = np.ascontiguousarray(np.asarray(weights, dtype=np.float64).reshape(-1))
    c = _costs_tensor(costs, w.size)
    out = np.empty(c.shape[1:])
    if not KERNELS.impl.weighted_sum(c, w, out):
        raise InvalidGameError("costs contain non-finite values")
    return out
