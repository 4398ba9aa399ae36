"""Constants of the cost structures, in one frozen object (SI units)."""

from __future__ import annotations

from dataclasses import dataclass

from .errors import CostParamsError


@dataclass(frozen=True)
class CostParams:
    """Every constant the cost structures use.

    Attributes:
        r_inner: inner track radius (m).
        r_outer: outer track radius (m).
        r_center: centerline radius R_c (m).
        s_b: radial-basis bounds scale (m).
        s_c: radial-basis proximity range and scale (m); pairs farther apart cost 0.
        tau: linear proximity threshold (m).
        q: linear proximity offset (m); cost is ``q - d`` below ``tau``.
        squared: evaluate the radial-basis forms with the distance squared inside the
            exponent as the paper typesets them (``exp(-(d/s)^2)`` style) instead of the
            authors' code forms (default ``False``, which produced the published numbers).
    """

    r_inner: float = 25.0
    r_outer: float = 40.0
    r_center: float = 32.5
    s_b: float = 20.5
    s_c: float = 4.5
    tau: float = 4.5
    q: float = 4.5
    squared: bool = False

    def __post_init__(self) -> None:
        if not (0.0 < self.r_inner < self.r_center < self.r_outer):
            raise CostParamsError("need 0 < r_inner < r_center < r_outer")
        for name in ("s_b", "s_c", "tau", "q"):
            if not getattr(self, name) > 0.0:
                raise CostParamsError(f"{name} must be positive")

    @property
    def proximity_range(self) -> float:
        """Distance (m) beyond which no structure charges proximity cost."""
        return max(self.s_c, self.tau)
