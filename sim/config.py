"""Every constant of the race model in one frozen object (SI units, radians unless noted)."""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from racebound.planners import CostParams

from .errors import ConfigError
from .rules import DEFAULT_RULES, RuleSet, rule_set


#: The race's arithmetic, part of every fingerprint: bumped whenever a change of
#: arithmetic (an order of operations, a math function) can move a race's last bits, so a
#: sample log never answers a request with a race of other arithmetic. "fixed-order-1":
#: weighted sums in priority order, no BLAS, no numpy transcendental, the C library's
#: math functions, sqrt(dx*dx + dy*dy) for distances (issue 23). The kernel set (C or
#: reference) is not part of it: both give the same races bit for bit.
ARITHMETIC = "fixed-order-1"


@dataclass(frozen=True)
class VehicleParams:
    """Geometry of one car.

    Attributes:
        length: footprint length along the heading (m).
        width: footprint width (m).
        l_r: distance from the centre of mass to the rear axle (m).
        l_f: distance from the centre of mass to the front axle (m).
    """

    length: float = 4.0
    width: float = 2.0
    l_r: float = 0.1
    l_f: float = 0.1

    def __post_init__(self) -> None:
        # the heading changes by (v / l_r) sin(beta) dt: l_r > 0, and everything finite
        values = (self.length, self.width, self.l_r, self.l_f)
        if not all(math.isfinite(x) for x in values) or min(values) < 0 or self.l_r <= 0:
            raise ConfigError(f"vehicle: length, width, l_f must be finite and >= 0, l_r > 0; "
                              f"got {values}")

    @property
    def half_diagonal(self) -> float:
        """Radius (m) of the circle around the footprint; farther centres cannot touch
        (``sqrt(l*l + w*w)``, as the kernels compute it)."""
        return 0.5 * math.sqrt(self.length * self.length + self.width * self.width)


@dataclass(frozen=True)
class RaceConfig:
    """The whole race model.

    Attributes:
        dt: integration step (s).
        steps_per_round: steps each picked action is held (a decision round).
        rounds: decision rounds per race.
        initial_speed: speed of both cars at the start (m/s).
        defender_v_max: defender speed limit (m/s).
        attacker_v_max: attacker speed limit (m/s).
        accelerations: the three acceleration levels (m/s^2), slow / hold / speed up.
        steering_deg: the three steering angles (degrees), right / straight / left.
        defender_weights: weights of the defender's scalar planner; ``None`` means 1 for
            every objective of the cost structure in use (the paper's (1, 1, 1)).
        lap_from: a lap completes when the polar angle wraps from above this (rad)...
        lap_to: ...to below this (rad).
        vehicle: footprint and axle geometry, shared by both cars.
        costs: track radii and cost-structure constants.
    """

    dt: float = 0.05
    steps_per_round: int = 50
    rounds: int = 30
    initial_speed: float = 0.5
    defender_v_max: float = 1.5
    attacker_v_max: float = 2.25
    accelerations: tuple[float, float, float] = (-0.3, 0.0, 0.3)
    steering_deg: tuple[float, float, float] = (-1.0, 0.0, 1.0)
    defender_weights: tuple[float, ...] | None = None
    lap_from: float = 1.8 * math.pi
    lap_to: float = 0.5 * math.pi
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    costs: CostParams = field(default_factory=CostParams)

    def __post_init__(self) -> None:
        if not (self.dt > 0 and self.steps_per_round >= 1 and self.rounds >= 1):
            raise ConfigError("dt must be positive, steps_per_round and rounds at least 1")
        if not (0 <= self.initial_speed <= min(self.defender_v_max, self.attacker_v_max)):
            raise ConfigError("initial_speed must lie between 0 and both speed limits")
        if len(self.accelerations) != 3 or len(self.steering_deg) != 3:
            raise ConfigError("accelerations and steering_deg hold three levels each")

    def with_(self, **changes: Any) -> "RaceConfig":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def fingerprint(self, rules: "str | RuleSet" = DEFAULT_RULES) -> str:
        """Stable hash of the model, the rule set and the code version: equal
        fingerprints and inputs give identical races, so results may be cached under it."""
        return _fingerprint(self, rule_set(rules))


@functools.lru_cache(maxsize=64)
def _fingerprint(config: RaceConfig, rules: RuleSet) -> str:
    # Every race records it: computed once per (config, rule set), both frozen.
    from . import __version__

    payload = json.dumps({"config": config.to_dict(), "version": __version__,
                          "arithmetic": ARITHMETIC, "rules": rules.to_dict()},
                         sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


DEFAULT_CONFIG = RaceConfig()
