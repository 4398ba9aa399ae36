"""Bridge to the Rust SEMBAS remote classifier (sans-I/O protocol + asyncio glue)."""

from .client import BridgeLimits, BridgeResult, run_bridge
from .protocol import (
                       Accepted,
                       BridgeMode,
                       Ended,
                       EndReason,
                       Event,
                       PhaseChanged,
                       RequestReceived,
                       SembasProtocol,
)
from .record import BridgeExploration, BridgeRecord, BridgeRecorder, BridgeSample

__all__ = [
                       "Accepted",
                       "BridgeExploration",
                       "BridgeLimits",
                       "BridgeMode",
                       "BridgeRecord",
                       "BridgeRecorder",
                       "BridgeResult",
                       "BridgeSample",
                       "EndReason",
                       "Ended",
                       "Event",
                       "PhaseChanged",
                       "RequestReceived",
                       "SembasProtocol",
                       "run_bridge",
]
