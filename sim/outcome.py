"""The outcome of a race and the metrics that classify it: the part of the wire format
a race builds. Plain dataclasses and the standard library only (pydantic loads when an
outcome is first parsed from its wire form), so a race worker never imports pydantic;
:mod:`sim.wire` re-exports every name here."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from .errors import unknown_name

if TYPE_CHECKING:
    from pydantic import ConfigDict, TypeAdapter

#: Binary classifications of a race, in their canonical order; True is the target
#: (success) mode: passed, stayed on the track, no collision.
METRICS: tuple[str, ...] = ("pass", "bounds", "collision")
Metric = Literal["pass", "bounds", "collision"]


def metric_order(metrics: Iterable[str]) -> tuple[str, ...]:
    """``metrics`` without duplicates in canonical order; ValueError naming an unknown one."""
    chosen = set(metrics)
    for m in sorted(chosen - set(METRICS)):
        raise ValueError(unknown_name("metric", m, METRICS))
    return tuple(m for m in METRICS if m in chosen)


@dataclass(frozen=True)
class Outcome:
    """Outcomes of one race (docs/model.md §4.1); its fields are its wire form.

    Attributes:
        passed: the attacker was ahead at some step (rule set's accounting).
        out_of_bounds: some attacker position left the annulus.
        collision: the footprints intersected at some step.
        min_distance: smallest centre-to-centre distance over the race (m).
        lead_fraction: share of rounds at whose start the attacker was ahead. A vector
            race can pass with 0.0: it got ahead between two round starts.
        realised_costs: per objective, the sum over rounds of the attacker's C^h(k*, l*).
        adjustments: rounds in which the attacker's vector planner did not fall back.
    """

    __pydantic_config__: ClassVar[ConfigDict] = {"extra": "forbid", "allow_inf_nan": False}

    passed: bool
    out_of_bounds: bool
    collision: bool
    min_distance: float
    lead_fraction: float
    realised_costs: tuple[float, ...]
    adjustments: int

    def classifications(self) -> dict[str, bool]:
        """Metric -> True when the race is in that metric's target mode."""
        return {"pass": self.passed, "bounds": not self.out_of_bounds,
                "collision": not self.collision}

    def to_wire(self) -> dict[str, Any]:
        """The outcome as the JSON object a result carries."""
        return {"passed": self.passed, "out_of_bounds": self.out_of_bounds,
                "collision": self.collision, "min_distance": self.min_distance,
                "lead_fraction": self.lead_fraction,
                "realised_costs": list(self.realised_costs), "adjustments": self.adjustments}

    @classmethod
    def from_wire(cls, data: Mapping[str, Any]) -> "Outcome":
        """The outcome in a decoded result (or a stored row's columns of these names);
        ValueError names a missing, extra or mistyped field."""
        return _adapter().validate_python(dict(data), strict=False)


FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Outcome))


@functools.cache
def _adapter() -> TypeAdapter[Outcome]:
    """The validator of an outcome's wire form, built on first use."""
    from pydantic import TypeAdapter

    return TypeAdapter(Outcome)


__all__ = ["FIELDS", "METRICS", "Metric", "Outcome", "metric_order"]
