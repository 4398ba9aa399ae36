"""The exception tree of the server package.

``ServerError`` is the root. :class:`ProtocolError` is what a client sees: it carries a
stable ``code`` (see :data:`server.protocol.ERROR_CODES`), a human message and the request
id when known, and becomes one ``{"type": "error", ...}`` frame. Internal details
(tracebacks, paths, worker state) are logged, never put into a ProtocolError.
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


class ProtocolError(ServerError):
    """A request the server refuses; sent to the client as an ``error`` message.

    Attributes:
        code: stable machine-readable code (one of ``server.protocol.ERROR_CODES``).
        message: one human-readable line, safe to send (no internals).
        request_id: the client's ``id`` when it could be read, else None.
    """

    def __init__(self, code: str, message: str, request_id: str | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code, self.message, self.request_id = code, message, request_id


__all__ = ["LimitsError", "ProtocolError", "ServerError", "StoreError", "StoreUnavailable"]
