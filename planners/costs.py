"""Cost structures: from candidate trajectory arrays to the objective tensor C (g, n, m).

Every structure shares one signature, so other simulators can reuse them with plain
arrays. Objectives are ordered by priority: progress, bounds, proximity.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from .config import CostParams
from .errors import InvalidGameError, UnknownNameError
from .geometry import min_pair_distances
from .kernels import load

FloatArray = NDArray[np.float64]

KERNELS = load("planners")

#: Signature of a cost structure:
#: ``(own (n,T,2), opp (m,T,2), own_progress (n,), opp_progress (m,), params,
#: distances (n,m) or None) -> C (g, n, m)``.
CostFunction = Callable[
    [FloatArray, FloatArray, FloatArray, FloatArray, CostParams, "FloatArray | None"], FloatArray
]


@dataclass(frozen=True)
class CostStructure:
    """A named cost structure: its objective names (feature prefixes) and its function.

    ``kernel`` names the compiled form of ``function`` in the planners' kernels
    (``"radial"``, ``"linear"``: ``planners/_costs.h``), which a simulator's own compiled
    loop may evaluate in place of calling ``function`` (sim's round kernel does), with the
    constants of :meth:`kernel_constants`; ``None`` for a structure written in Python.
    """

    name: str
    objectives: tuple[str, ...]
    function: CostFunction
    description: str = ""
    kernel: str | None = None

    @property
    def g(self) -> int:
        return len(self.objectives)

    def kernel_constants(self, params: CostParams) -> tuple[float, float, float, float, bool]:
        """The constants the compiled form takes, in its order: ``"radial"``: (r_center,
        s_b, s_c, 0, squared); ``"linear"``: (r_inner, r_outer, tau, q, False)."""
        if self.kernel == "radial":
            return params.r_center, params.s_b, params.s_c, 0.0, params.squared
        if self.kernel == "linear":
            return params.r_inner, params.r_outer, params.tau, params.q, False
        raise InvalidGameError(f"cost structure {self.name!r} has no compiled form")

    def evaluate_both(self, a: FloatArray, b: FloatArray, a_progress: FloatArray,
                      b_progress: FloatArray, params: CostParams | None = None,
                      distances: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Tensors of both players, sharing one distance computation: (C_a, C_b).

        ``distances`` (n_a, n_b) may pass candidate distances measured elsewhere (e.g. on
        rounded points); they must be exact below ``params.proximity_range``.
        """
        params = params or CostParams()
        a, b = _check_points(a, "a"), _check_points(b, "b")
        a_progress = _check_vector(a_progress, a.shape[0], "a_progress")
        b_progress = _check_vector(b_progress, b.shape[0], "b_progress")
        if distances is None:
            dist = min_pair_distances(a, b, params.proximity_range)
        elif distances.shape != (a.shape[0], b.shape[0]):
            raise InvalidGameError(f"distances must have shape {(a.shape[0], b.shape[0])}")
        else:
            dist = np.ascontiguousarray(distances, dtype=np.float64)
        ca = self.function(a, b, a_progress, b_progress, params, dist)
        cb = self.function(b, a, b_progress, a_progress, params, np.ascontiguousarray(dist.T))
        return ca, cb


def _check_points(points: FloatArray, name: str) -> FloatArray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[2] != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InvalidGameError(f"{name} must have shape (candidates, T, 2), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidGameError(f"{name} contains non-finite values")
    return arr


def _check_vector(values: FloatArray, size: int, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (size,) or not np.isfinite(arr).all():
        raise InvalidGameError(f"{name} must be {size} finite values, got shape {arr.shape}")
    return arr


def _distances(own: FloatArray, opp: FloatArray, params: CostParams,
               distances: FloatArray | None) -> FloatArray:
    if distances is None:
        return min_pair_distances(own, opp, params.proximity_range)
    return distances


def _matrices(kernel: Callable[..., None], own: FloatArray, opp: FloatArray,
              own_progress: FloatArray, opp_progress: FloatArray, params: CostParams,
              distances: FloatArray | None, *constants: float | bool) -> FloatArray:
    """Run a cost kernel (``planners/_kernels.c`` or its reference) into a new (3, n, m)
    tensor."""
    own = np.ascontiguousarray(own, dtype=np.float64)
    dist = np.ascontiguousarray(_distances(own, opp, params, distances), dtype=np.float64)
    out = np.empty((3, own.shape[0], len(opp_progress)))
    kernel(own, np.ascontiguousarray(own_progress, dtype=np.float64),
           np.ascontiguousarray(opp_progress, dtype=np.float64), dist, *constants, out)
    return out


def _radial(own: FloatArray, opp: FloatArray, own_progress: FloatArray, opp_progress: FloatArray,
            params: CostParams, distances: FloatArray | None) -> FloatArray:
    return _matrices(KERNELS.impl.radial, own, opp, own_progress, opp_progress, params, distances,
                     params.r_center, params.s_b, params.s_c, params.squared)


def _linear(own: FloatArray, opp: FloatArray, own_progress: FloatArray, opp_progress: FloatArray,
            params: CostParams, distances: FloatArray | None) -> FloatArray:
    return _matrices(KERNELS.impl.linear, own, opp, own_progress, opp_progress, params, distances,
                     params.r_inner, params.r_outer, params.tau, params.q)


COST_STRUCTURES: dict[str, CostStructure] = {
    "radial": CostStructure(
        "radial", ("Prog", "Bound", "Prox"), _radial,
        "radial-basis bounds and proximity (the paper's default, as the authors' code evaluates)",
        kernel="radial"),
    "linear": CostStructure(
        "linear", ("Prog", "Bound", "Prox"), _linear,
        "distance outside the track and linear proximity penalty (the paper's first set)",
        kernel="linear"),
}


def round_objectives(costs: FloatArray, rounding: tuple[tuple[int, int], ...]) -> FloatArray:
    """Round objectives of a (g, n, m) tensor in place: ``(objective index, decimals)``
    pairs, applied in order, each as ``np.round(costs[h], decimals)`` rounds (half to
    even, by numpy's scaling: ``rint(x * 10^d) / 10^d``); the authors round progress and
    proximity to 5 decimals, which turns near-ties into exact ties. Returns the tensor.

    A C-contiguous float64 tensor is rounded by the ``round_objectives`` kernel
    (``planners/_costs.h``, numpy's algorithm bit for bit); any other array by numpy."""
    if not rounding:
        return costs
    if (isinstance(costs, np.ndarray) and costs.dtype == np.float64 and costs.ndim == 3
            and costs.flags.c_contiguous and costs.flags.writeable
            and all(0 <= h < costs.shape[0] for h, _ in rounding)):
        KERNELS.impl.round_objectives(costs, np.asarray(rounding, dtype=np.int64).reshape(-1, 2))
        return costs
    for h, decimals in rounding:
        np.round(costs[h], decimals, out=costs[h])
    return costs


def get_cost_structure(name: str | CostStructure) -> CostStructure:
    """Look up a registered structure by name (or pass one through)."""
    if isinstance(name, CostStructure):
        return name
    try:
        return COST_STRUCTURES[name]
    except KeyError:
        raise UnknownNameError("cost structure", name, tuple(COST_STRUCTURES)) from None


def register_cost_structure(structure: CostStructure) -> None:
    """Add a user-defined structure (any number of objectives) to the registry."""
    if structure.g < 1:
        raise InvalidGameError("a cost structure needs at least one objective")
    COST_STRUCTURES[structure.name] = structure
