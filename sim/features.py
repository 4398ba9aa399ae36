"""Per-round feature records with the paper's feature names.

For player i (1 = attacker, 2 = defender) and round r (1-based), every entry of its
objective matrices is a feature ``{Objective}{i}_{n}_{m}_{r}`` (n: own action, m: opponent
action, 1-based, in the player's own orientation) and its state at the start of the round
is ``State{i}_{x|y|v|phi|beta}_{r}``. With 3 objectives, 9 actions and 30 rounds a race
has 30 * 2 * (3*81 + 5) = 14,880 features.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .dynamics import STATE_FIELDS

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@lru_cache(maxsize=32)
def feature_names(objectives: tuple[str, ...], rounds: int, n: int = 9, m: int = 9
                  ) -> tuple[str, ...]:
    """Names in the order of :meth:`FeatureRecord.flat` (round-major, then player)."""
    names: list[str] = []
    for r in range(1, rounds + 1):
        for i, (rows, cols) in ((1, (n, m)), (2, (m, n))):
            for obj in objectives:
                names.extend(f"{obj}{i}_{a}_{b}_{r}" for a in range(1, rows + 1)
                             for b in range(1, cols + 1))
            names.extend(f"State{i}_{f}_{r}" for f in STATE_FIELDS)
    return tuple(names)


@dataclass(frozen=True)
class FeatureRecord:
    """Everything the surrogate models learn from, for the rounds that were run.

    Attributes:
        objectives: objective names (feature prefixes), e.g. ("Prog", "Bound", "Prox").
        attacker_costs: (R, g, n, m) attacker objectives (rows: attacker actions).
        defender_costs: (R, g, m, n) defender objectives (rows: defender actions).
        states: (R, 2, 5) attacker and defender state at the start of each round.
        actions: (R, 2) chosen attacker and defender actions (0-based).
    """

    objectives: tuple[str, ...]
    attacker_costs: FloatArray
    defender_costs: FloatArray
    states: FloatArray
    actions: IntArray

    @property
    def rounds(self) -> int:
        return int(self.states.shape[0])

    def names(self) -> tuple[str, ...]:
        _, _, n, m = self.attacker_costs.shape
        return feature_names(self.objectives, self.rounds, n, m)

    def flat(self) -> FloatArray:
        """All features as one vector, ordered as :meth:`names`."""
        r = self.rounds
        parts = [self.attacker_costs.reshape(r, -1), self.states[:, 0],
                 self.defender_costs.reshape(r, -1), self.states[:, 1]]
        return np.concatenate(parts, axis=1).reshape(-1)

    def as_dict(self) -> dict[str, float]:
        return dict(zip(self.names(), self.flat().tolist()))

    def round_table(self) -> tuple[tuple[str, ...], FloatArray]:
        """Per-round rows for action surrogates: names without the round suffix and a
        (R, F) matrix (the same features, one row per round)."""
        r = self.rounds
        names = tuple(name.rsplit("_", 1)[0] for name in self.names()[: len(self.names()) // r])
        return names, self.flat().reshape(r, -1)

    def to_dict(self) -> dict[str, Any]:
        return {"objectives": list(self.objectives),
                "attacker_costs": self.attacker_costs.tolist(),
                "defender_costs": self.defender_costs.tolist(),
                "states": self.states.tolist(), "actions": self.actions.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "FeatureRecord":
        return cls(tuple(data["objectives"]), np.asarray(data["attacker_costs"], dtype=float),
                   np.asarray(data["defender_costs"], dtype=float),
                   np.asarray(data["states"], dtype=float),
                   np.asarray(data["actions"], dtype=np.int64))

    def to_arrays(self) -> dict[str, NDArray[Any]]:
        """Arrays for compact binary storage (``np.savez_compressed``)."""
        return {"objectives": np.asarray(self.objectives), "attacker_costs": self.attacker_costs,
                "defender_costs": self.defender_costs, "states": self.states,
                "actions": self.actions}

    @classmethod
    def from_arrays(cls, arrays: Any) -> "FeatureRecord":
        return cls(tuple(str(o) for o in arrays["objectives"]),
                   np.asarray(arrays["attacker_costs"], dtype=float),
                   np.asarray(arrays["defender_costs"], dtype=float),
                   np.asarray(arrays["states"], dtype=float),
                   np.asarray(arrays["actions"], dtype=np.int64))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FeatureRecord):
            return NotImplemented
        return self.objectives == other.objectives and all(
            np.array_equal(getattr(self, f), getattr(other, f))
            for f in ("attacker_costs", "defender_costs", "states", "actions"))

    __hash__ = None  # type: ignore[assignment]
