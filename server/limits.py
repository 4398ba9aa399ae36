"""Every bound the server enforces, in one frozen, validated object."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from sim.config import WEIGHT_BOUNDS

from .errors import LimitsError


@dataclass(frozen=True)
class Limits:
    """Resource and input bounds of a server (units in the names).

    Attributes:
        max_message_bytes: largest text frame that is parsed; larger (up to
            ``max_frame_bytes``) is answered with a ``too_big`` error, connection kept.
        max_frame_bytes: transport hard cap; a larger frame closes the connection with
            close code 1009 (message too big) without being buffered further.
        max_connections: concurrent websocket connections; more get HTTP 503.
        max_in_flight_per_connection: run requests pending on one connection; more are
            answered ``busy``.
        max_in_flight_total: run requests pending on the whole server (bounds the pool
            queue); more are answered ``busy``.
        ping_interval_s: websocket keep-alive ping period (None disables).
        ping_timeout_s: a connection whose pong is this late is closed (1011).
        idle_timeout_s: a connection with no message and no pending work for this long
            is closed with 1000 ("idle").
        race_timeout_s: per-race wall-clock limit inside the worker; exceeded ->
            ``timeout`` error.
        shutdown_timeout_s: graceful shutdown lets in-flight races finish for at most
            this long, then cancels them.
        weight_min: smallest accepted weight (declared in ``describe``; default from
            ``sim.WEIGHT_BOUNDS``, the rule the ``race`` command applies too).
        weight_max: largest accepted weight (declared in ``describe``; idem).
    """

    max_message_bytes: int = 16 * 1024
    max_frame_bytes: int = 64 * 1024
    max_connections: int = 256
    max_in_flight_per_connection: int = 32
    max_in_flight_total: int = 512
    ping_interval_s: float | None = 20.0
    ping_timeout_s: float | None = 20.0
    idle_timeout_s: float = 600.0
    race_timeout_s: float = 30.0
    shutdown_timeout_s: float = 10.0
    weight_min: float = WEIGHT_BOUNDS[0]
    weight_max: float = WEIGHT_BOUNDS[1]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.name in ("ping_interval_s", "ping_timeout_s"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise LimitsError(f"Limits.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise LimitsError(f"Limits.{f.name} must be finite, got {value!r}")
            if f.name.startswith(("max_", "ping_", "idle_", "race_", "shutdown_")) and value <= 0:
                raise LimitsError(f"Limits.{f.name} must be > 0, got {value!r}")
            if f.name.startswith("max_") and not isinstance(value, int):
                raise LimitsError(f"Limits.{f.name} must be an integer, got {value!r}")
        if self.max_frame_bytes < self.max_message_bytes:
            raise LimitsError("Limits.max_frame_bytes must be >= max_message_bytes")
        if self.max_in_flight_total < self.max_in_flight_per_connection:
            raise LimitsError("Limits.max_in_flight_total must be >= "
                              "max_in_flight_per_connection")
        if not (0 <= self.weight_min < self.weight_max):
            raise LimitsError("Limits need 0 <= weight_min < weight_max, got "
                              f"[{self.weight_min}, {self.weight_max}]")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


DEFAULT_LIMITS = Limits()

__all__ = ["DEFAULT_LIMITS", "Limits"]
