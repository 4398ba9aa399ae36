"""Spawn scenarios as data: where the two cars start."""

from __future__ import annotations

import math
from dataclasses import dataclass

from racebound.planners import fixedmath
import numpy as np
from numpy.typing import NDArray

from .config import RaceConfig
from .errors import ConfigError, UnknownScenarioError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    """Start positions of both cars; each heads along the direction of travel.

    Attributes:
        name: identifier used by the CLI, the server and the reports.
        attacker_xy: attacker start position (m).
        defender_xy: defender start position (m); the paper always uses (0, 32.5).
        description: one line for listings.
        attacker_heading: heading override (rad); ``None`` heads along the track.
        defender_heading: likewise for the defender.
    """

    name: str
    attacker_xy: tuple[float, float]
    defender_xy: tuple[float, float] = (0.0, 32.5)
    description: str = ""
    attacker_heading: float | None = None
    defender_heading: float | None = None

    @classmethod
    def from_offsets(cls, name: str, arc_behind: float, lateral: float = 0.0,
                     config: RaceConfig | None = None, description: str = "") -> "Scenario":
        """Attacker ``arc_behind`` metres of centerline behind the defender (at polar
        angle 90 degrees) and ``lateral`` metres outward (negative: toward the inside)."""
        cfg = config or RaceConfig()
        rc = cfg.costs.r_center
        angle = math.pi / 2 - arc_behind / rc
        r = rc + lateral
        return cls(name, (r * fixedmath.cos(angle), r * fixedmath.sin(angle)), (0.0, rc),
                   description)

    def initial_states(self, config: RaceConfig) -> tuple[FloatArray, FloatArray]:
        """(attacker, defender) states ``(x, y, v, phi, beta)`` at the start."""
        states = []
        for (x, y), override in ((self.attacker_xy, self.attacker_heading),
                                 (self.defender_xy, self.defender_heading)):
            if not all(math.isfinite(v) for v in (x, y, override or 0.0)):
                raise ConfigError(f"scenario {self.name!r} has a non-finite position or heading")
            heading = fixedmath.atan2(y, x) + math.pi / 2 if override is None else override
            states.append(np.array([x, y, config.initial_speed, heading, 0.0]))
        return states[0], states[1]

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "attacker_xy": list(self.attacker_xy),
                "defender_xy": list(self.defender_xy), "description": self.description,
                "attacker_heading": self.attacker_heading,
                "defender_heading": self.defender_heading}


SCENARIOS: dict[str, Scenario] = {
    s.name: s for s in (
        Scenario("close_tail", (11.7, 30.3), description="3 car lengths behind, on the centerline"),
        Scenario("far_tail", (21.9, 24.0), description="6 car lengths behind, on the centerline"),
        Scenario("outside_edge", (17.1, 31.9),
                 description="4 car lengths behind, toward the outer edge"),
        Scenario("inside_edge", (13.6, 25.4),
                 description="4 car lengths behind, toward the inner edge"),
    )
}

#: Scenarios whose attacker starts on the centerline (the paper's experiment 1).
CENTERLINE_SCENARIOS = ("close_tail", "far_tail")


def get_scenario(scenario: str | Scenario) -> Scenario:
    """Look a scenario up by name, or pass a Scenario object through."""
    if isinstance(scenario, Scenario):
        return scenario
    try:
        return SCENARIOS[scenario]
    except KeyError:
        raise UnknownScenarioError(str(scenario), tuple(SCENARIOS)) from None


def register_scenario(scenario: Scenario) -> None:
    """Make a user scenario available by name."""
    SCENARIOS[scenario.name] = scenario
