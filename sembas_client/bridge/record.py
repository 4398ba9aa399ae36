"""What a bridge session saw: every sample with its phase, grouped in explorations."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..domain import Domain
from ..formats import UNKNOWN_PHASE
from ..structs import FloatArray
from .protocol import BridgeMode, EndReason

BRIDGE_FORMAT = "racebound.sembas_client.bridge_session"
BRIDGE_VERSION = 1


@dataclass(frozen=True, eq=False)
class BridgeSample:
    point: FloatArray
    """Normalised, as SEMBAS sent it."""
    cls: bool
    phase: str


@dataclass(eq=False)
class BridgeExploration:
    index: int
    samples: list[BridgeSample] = field(default_factory=list)

    def samples_per_phase(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for s in self.samples:
            counts[s.phase] = counts.get(s.phase, 0) + 1
        return counts


class BridgeRecorder:
    """Groups samples into explorations: in phased mode a phase change from BE back
    to GS starts the next one; plain mode has a single exploration."""

    def __init__(self) -> None:
        self.explorations: list[BridgeExploration] = []
        self._last_phase: str | None = None

    def add(self, point: FloatArray, cls: bool, phase: str | None) -> BridgeExploration:
        label = phase if phase is not None else UNKNOWN_PHASE
        if not self.explorations or (self._last_phase == "BE" and label == "GS"):
            self.explorations.append(BridgeExploration(len(self.explorations)))
        self._last_phase = label
        current = self.explorations[-1]
        current.samples.append(BridgeSample(np.array(point), bool(cls), label))
        return current

    @property
    def sample_count(self) -> int:
        return sum(len(e.samples) for e in self.explorations)


@dataclass(frozen=True, eq=False)
class BridgeRecord:
    host: str
    port: int
    dims: int
    mode: BridgeMode
    domain: Domain
    end_reason: EndReason
    message: str
    explorations: tuple[BridgeExploration, ...]
    description: str = ""

    @property
    def sample_count(self) -> int:
        return sum(len(e.samples) for e in self.explorations)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": BRIDGE_FORMAT, "version": BRIDGE_VERSION,
            "host": self.host, "port": self.port, "dims": self.dims, "mode": self.mode.value,
            "domain": self.domain.to_json(), "end_reason": self.end_reason.value,
            "message": self.message, "description": self.description,
            "explorations": [{
                "index": e.index, "samples_per_phase": e.samples_per_phase(),
                "samples": [{"point": [float(c) for c in s.point],
                             "weights": [float(c) for c in self.domain.to_weights(s.point)],
                             "cls": s.cls, "phase": s.phase} for s in e.samples],
            } for e in self.explorations],
        }
