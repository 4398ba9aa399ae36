"""Every bound the server enforces, in one frozen, validated object."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from racebound.sim.case import WEIGHT_BOUNDS

from .errors import LimitsError


@dataclass(frozen=True)
class Limits:
    """Resource and input bounds of a server (units in the names). ``describe`` lists
    them all; docs/protocol.md gives the defaults.

    Attributes:
        max_message_bytes: largest text frame that is parsed; larger (up to
            ``max_frame_bytes``) is answered with a ``too_big`` error, connection kept.
        max_frame_bytes: transport hard cap; a larger frame closes the connection with
            close code 1009 (message too big) without being buffered further.
        max_json_depth: deepest nesting of arrays/objects in a message (a ``run`` needs
            2); deeper is ``invalid_json`` for that frame, connection kept.
        max_queue_frames: received frames buffered per connection before the server
            stops reading from it (TCP back-pressure on a client that floods).
        max_connections: concurrent websocket connections; more get HTTP 503.
        max_connections_per_address: concurrent connections from one client IP address;
            more get HTTP 503 (``busy``).
        reserved_connections: of ``max_connections``, the last this many are kept for
            addresses that hold no connection yet, so a few addresses filling the
            server cannot lock new clients out.
        evict_idle_after_s: when a handshake would be refused for lack of room, a
            connection with no pending work and no message for this long is closed
            (1000, "idle") to make room; connections with work in flight never are.
        max_in_flight_per_connection: run requests pending on one connection; more are
            answered ``busy``.
        max_in_flight_total: run requests pending on the whole server (bounds the pool
            queue); more are answered ``busy``.
        handshake_timeout_s: a TCP connection that has not completed its HTTP/websocket
            handshake in this time is dropped (silent sockets).
        ping_interval_s: websocket keep-alive ping period (None disables).
        ping_timeout_s: a connection whose pong is this late is closed (1011).
        idle_timeout_s: a connection with no message and no pending work for this long
            is closed with 1000 ("idle"); keep-alive pings do not count as messages.
        close_timeout_s: how long the closing handshake may take before the TCP
            connection is dropped.
        race_timeout_s: per-race wall-clock limit inside the worker; exceeded ->
            ``timeout`` error.
        worker_backstop_s: extra time past ``race_timeout_s`` after which a silent
            worker is killed and replaced.
        pool_start_timeout_s: a worker must warm up within this (start-up and
            replacements).
        worker_exit_grace_s: at shutdown, a worker still in a race after this is killed.
        store_wait_s: at start-up, how long to keep trying to reach the sample store
            (with backoff, ``/healthz`` answering 503 meanwhile) before giving up.
        shutdown_timeout_s: graceful shutdown lets in-flight races finish for at most
            this long, then cancels them.
        log_lines_per_s: rate limit of the log lines a client can cause at will
            (connections failing before their handshake, refused or evicted
            connections), per kind; extra lines are counted, not written.
        group_commit_s: while the worker pool holds at least one queued race per
            worker (so more results come soon and the workers stay busy), a result
            waits up to this long before its commit, so the results that finish
            meanwhile share one transaction; a result that finds fewer queued commits
            at once, with every result waiting (the commit comes before the answer,
            always); 0 commits each at once.
        progress_log_s: at most one ``progress`` line (results, cache hits and errors so
            far, and the rate since the last line) this often while results are being
            answered; each sample's own ``sample`` line is at DEBUG level (the sample
            store holds every sample: a million-sample campaign would otherwise write
            ~300 MB of log lines, and they were ~7 % of a campaign's CPU).
        weight_min: smallest accepted weight (declared in ``describe``; default from
            ``sim.WEIGHT_BOUNDS``, the rule the ``race`` command applies too).
        weight_max: largest accepted weight (declared in ``describe``; idem).
    """

    max_message_bytes: int = 16 * 1024
    max_frame_bytes: int = 64 * 1024
    max_json_depth: int = 8
    max_queue_frames: int = 64
    max_connections: int = 256
    max_connections_per_address: int = 32
    reserved_connections: int = 32
    evict_idle_after_s: float = 1.0
    max_in_flight_per_connection: int = 32
    max_in_flight_total: int = 512
    handshake_timeout_s: float = 5.0
    ping_interval_s: float | None = 20.0
    ping_timeout_s: float | None = 20.0
    idle_timeout_s: float = 60.0
    close_timeout_s: float = 5.0
    race_timeout_s: float = 30.0
    worker_backstop_s: float = 5.0
    pool_start_timeout_s: float = 300.0
    worker_exit_grace_s: float = 2.0
    store_wait_s: float = 120.0
    shutdown_timeout_s: float = 10.0
    log_lines_per_s: float = 10.0
    progress_log_s: float = 10.0
    group_commit_s: float = 0.02
    weight_min: float = WEIGHT_BOUNDS[0]
    weight_max: float = WEIGHT_BOUNDS[1]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.name in ("ping_interval_s", "ping_timeout_s"):
                continue
            if f.name == "group_commit_s" and value == 0:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise LimitsError(f"Limits.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise LimitsError(f"Limits.{f.name} must be finite, got {value!r}")
            if f.name == "reserved_connections":
                if not isinstance(value, int) or value < 0:
                    raise LimitsError(f"Limits.{f.name} must be an integer >= 0, got {value!r}")
                continue
            if (f.name.startswith("max_") or f.name.endswith("_s")) and value <= 0:
                raise LimitsError(f"Limits.{f.name} must be > 0, got {value!r}")
            if f.name.startswith("max_") and not isinstance(value, int):
                raise LimitsError(f"Limits.{f.name} must be an integer, got {value!r}")
        if self.max_frame_bytes < self.max_message_bytes:
            raise LimitsError("Limits.max_frame_bytes must be >= max_message_bytes")
        if self.max_in_flight_total < self.max_in_flight_per_connection:
            raise LimitsError("Limits.max_in_flight_total must be >= "
                              "max_in_flight_per_connection")
        if self.reserved_connections >= self.max_connections:
            raise LimitsError("Limits.reserved_connections must be < max_connections")
        if self.max_json_depth < 2:
            raise LimitsError("Limits.max_json_depth must be >= 2 (a run message needs 2)")
        if not (0 <= self.weight_min < self.weight_max):
            raise LimitsError("Limits need 0 <= weight_min < weight_max, got "
                              f"[{self.weight_min}, {self.weight_max}]")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


DEFAULT_LIMITS = Limits()

__all__ = ["DEFAULT_LIMITS", "Limits"]
