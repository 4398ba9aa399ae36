"""The exception tree of the server package.

``ServerError`` is the root of every error :mod:`server` raises: :class:`LimitsError`
(configuration), :class:`StoreError` (the sample log), :class:`RaceError` (a race a
runner could not answer: rejected, timed out, crashed, failed; each kind knows the
error code a client gets) and :class:`ProtocolError`, what a client
sees: it carries a stable ``code`` (see :data:`racebound.sim.wire.ERROR_CODES`), a human
message and the request id when known, and becomes one ``{"type": "error", ...}`` frame.
Internal details (tracebacks, paths, worker state) are logged, never put into a
ProtocolError.
"""

from __future__ import annotations


class ServerError(Exception):
    """Base class of every error raised by :mod:`server`."""


class LimitsError(ServerError, ValueError):
    """A :class:`racebound.server.limits.Limits` value is out of range (message says which)."""


class StoreError(ServerError):
    """The sample store cannot be opened, written or read."""


class StoreUnavailable(StoreError):
    """The store's server cannot be reached (yet): connection refused, timed out, not
    accepting connections. Worth retrying, unlike other store errors."""


class RaceError(ServerError):
    """A race a runner could not answer with an outcome. Each kind names the protocol
    error ``code`` a client gets for it (``racebound.sim.wire.ERROR_CODES``) and the line it
    reads, :meth:`public_message` (never internals: those go to the log)."""

    code = "race_failed"

    def public_message(self) -> str:
        """The one line a client is sent for this failure."""
        return str(self)


class RaceRejected(RaceError):
    """The simulator refused the inputs (a ConfigError); the message is safe to send."""


class RaceTimeout(RaceError):
    """The race exceeded its wall-clock limit ``limit_s`` (stopped in its worker, or the
    worker was silent past the backstop and killed)."""

    code = "timeout"

    def __init__(self, limit_s: float | None = None) -> None:
        super().__init__(limit_s)  # the one argument, so the error pickles as it is
        self.limit_s = limit_s

    def __str__(self) -> str:
        return "the race exceeded " + (f"{self.limit_s:g} s" if self.limit_s is not None
                                       else "its time limit")

    def public_message(self) -> str:
        return str(self)


class WorkerCrashed(RaceError):
    """The worker process running the race died (or the runner is closed); the race
    itself may be fine, and may be sent again."""

    def public_message(self) -> str:
        return "a race worker crashed; retry"


class WorkerError(RaceError):
    """The race raised an unexpected exception in its worker; the message is its
    traceback (for the log, never for clients)."""

    code = "internal_error"

    def public_message(self) -> str:
        return "the race raised unexpectedly in its worker (logged); retry once"


class ProtocolError(ServerError):
    """A request the server refuses; sent to the client as an ``error`` message.

    Attributes:
        code: stable machine-readable code (one of ``racebound.sim.wire.ERROR_CODES``).
        message: one human-readable line, safe to send (no internals).
        request_id: the client's ``id`` when it could be read, else None.
    """

    def __init__(self, code: str, message: str, request_id: str | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code, self.message, self.request_id = code, message, request_id


__all__ = ["LimitsError", "ProtocolError", "RaceError", "RaceRejected", "RaceTimeout",
           "ServerError", "StoreError", "StoreUnavailable", "WorkerCrashed", "WorkerError"]
