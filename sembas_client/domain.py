"""Mapping between the normalised search space [0, 1]^N and weight units."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ExplorerConfigError, InvalidInputError
from .structs import FloatArray


@dataclass(frozen=True)
class Domain:
    """Axis-aligned box in weight units; coordinate i of a normalised point p maps to
    ``lower[i] + p[i] * (upper[i] - lower[i])``."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        lower = tuple(float(v) for v in self.lower)
        upper = tuple(float(v) for v in self.upper)
        if len(lower) != len(upper) or not lower:
            raise ExplorerConfigError("domain", (lower, upper), "lower and upper need the same, "
                                      "non-zero length")
        for i, (lo, hi) in enumerate(zip(lower, upper)):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ExplorerConfigError(f"domain[{i}]", (lo, hi), "needs finite lower < upper")
        names = tuple(str(n) for n in self.names) or tuple(f"x{i + 1}" for i in range(len(lower)))
        if len(names) != len(lower):
            raise ExplorerConfigError("domain.names", names, f"needs {len(lower)} names")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "names", names)

    @classmethod
    def paper(cls) -> Domain:
        """The paper's weight bounds: theta1 in [0.001, 1], theta2, theta3 in [0, 1]."""
        return cls((0.001, 0.0, 0.0), (1.0, 1.0, 1.0), ("theta1", "theta2", "theta3"))

    @classmethod
    def unit(cls, dims: int) -> Domain:
        return cls((0.0,) * dims, (1.0,) * dims)

    @classmethod
    def default_for(cls, dims: int) -> Domain:
        """The paper's domain in 3-D, the unit box otherwise."""
        return cls.paper() if dims == 3 else cls.unit(dims)

    @property
    def dims(self) -> int:
        return len(self.lower)

    @property
    def volume(self) -> float:
        """Volume of the box in weight units."""
        return float(np.prod(np.subtract(self.upper, self.lower)))

    def to_weights(self, p: Any) -> FloatArray:
        """Normalised point(s) (..., N) -> weight units."""
        arr = np.asarray(p, dtype=np.float64)
        self._check(arr)
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return lo + arr * (hi - lo)

    def from_weights(self, w: Any) -> FloatArray:
        """Weight-unit point(s) (..., N) -> normalised units."""
        arr = np.asarray(w, dtype=np.float64)
        self._check(arr)
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return (arr - lo) / (hi - lo)

    def _check(self, arr: FloatArray) -> None:
        if arr.ndim == 0 or arr.shape[-1] != self.dims:
            raise InvalidInputError(f"expected points with {self.dims} coordinates, got shape "
                             f"{arr.shape}")

    def to_json(self) -> dict[str, Any]:
        return {"lower": list(self.lower), "upper": list(self.upper), "names": list(self.names)}

    @classmethod
    def from_json(cls, data: Any) -> Domain:
        if not isinstance(data, dict) or "lower" not in data or "upper" not in data:
            raise ExplorerConfigError("domain", data, "must be an object with 'lower' and 'upper'")
        return cls(tuple(data["lower"]), tuple(data["upper"]), tuple(data.get("names", ())))
