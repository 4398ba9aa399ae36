"""The exception tree of the server package.

``ServerError`` is the root of every error :mod:`server` raises: :class:`LimitsError`
(configuration), :class:`StoreError` (the sample log), :class:`RaceError` (the worker
pool: rejected, timed out, crashed, failed) and :class:`ProtocolError`, what a client
sees: it carries a stable ``code`` (see :data:`sim.wire.ERROR_CODES`), a human
message and the request id when known, and becomes one ``{"type": "error", ...}`` frame.
Internal details (tracebacks, paths, worker state) are logged, never put into a
ProtocolError.
"""

from __future__ import annotations


class ServerError(Exception):
    """Base class of every error raised by :mod:`server`."""


class LimitsError(ServerError, ValueError):
    """A :class:`server.limits.Limits` value is out of range (message says which)."""


class StoreError(ServerError):
    """The sample store cannot be opened, written or read."""


class StoreUnavailable(StoreError):
    """The store's server cannot be reached (yet): connection refused, timed out, not
    accepting connections. Worth retrying, unlike other store errors."""


class RaceError(ServerError):
    """A race the worker pool could not answer with an outcome; the server maps each
    kind to the error code the client sees (:class:`ProtocolError`)."""


class RaceRejected(RaceError):
    """The simulator refused the inputs (a ConfigError); the message is safe to send."""


class RaceTimeout(RaceError):
    """The race exceeded its wall-clock limit (stopped in its worker, or the worker was
    silent past the backstop and killed)."""


class WorkerCrashed(RaceError):
    """The worker process running the race died (or the pool is closed)."""


class WorkerError(RaceError):
    """The race raised an unexpected exception in its worker; the message is its
    traceback (for the log, never for clients)."""


class ProtocolError(ServerError):
    """A request the server refuses; sent to the client as an ``error`` message.

    Attributes:
        code: stable machine-readable code (one of ``sim.wire.ERROR_CODES``).
        message: one human-readable line, safe to send (no internals).
        request_id: the client's ``id`` when it could be read, else None.
    """

    def __init__(self, code: str, message: str, request_id: str | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code, self.message, self.request_id = code, message, request_id


__all__ = ["LimitsError", "ProtocolError", "RaceError", "RaceRejected", "RaceTimeout",
           "ServerError", "StoreError", "StoreUnavailable", "WorkerCrashed", "WorkerError"]
