"""The sembas_client exception tree.

Every error raised on purpose by this package derives from :class:`SembasError`.
Recoverable exploration errors (:class:`BoundaryLost`, :class:`OutOfDomain`)
abandon one adherence path; the explorer catches them and continues. Calling an object
out of turn (``observe()`` with no pending sample, a second answer to one request) is a
bug in the caller and raises ``RuntimeError`` as Python's own objects do.
"""

from __future__ import annotations

from typing import Any


class SembasError(Exception):
    """Base class of every error this package raises on purpose."""


class ExplorerConfigError(SembasError, ValueError):
    """An explorer configuration or domain is invalid (field, value, reason)."""

    def __init__(self, field: str, value: Any, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"invalid {field}={value!r}: {reason}")


class InvalidInputError(SembasError, ValueError):
    """An argument outside its domain: a point of the wrong dimension, a zero vector, an
    unknown sampler or shape name, a limit out of range (the message says which)."""


class ExplorationError(SembasError):
    """Base class of the recoverable errors that abandon one adherence path."""


class BoundaryLost(ExplorationError):
    """An adherer finished without seeing both a target and a non-target sample."""


class OutOfDomain(ExplorationError):
    """An adherer wanted to sample a point outside [0, 1]^N (it is never sent)."""

    def __init__(self, point: Any) -> None:
        self.point = point
        super().__init__(f"sample point outside [0, 1]^N: {list(point)!r}")


class RequestError(SembasError, KeyError):
    """A tell() did not match an outstanding request."""

    def __init__(self, request_id: object, reason: str) -> None:
        self.request_id = request_id
        self.reason = reason
        super().__init__(request_id)

    def __str__(self) -> str:
        return f"request {self.request_id!r}: {self.reason}"


class UnknownRequestError(RequestError):
    """tell() of an id that was never handed out by ask()."""


class DuplicateTellError(RequestError):
    """tell() of an id whose class is already known."""


class InvalidClassError(SembasError, TypeError):
    """A classification was not a bool (or 0/1)."""

    def __init__(self, value: object) -> None:
        self.value = value
        super().__init__(f"classification must be a bool (or 0/1), got {value!r}")


class DriverError(SembasError):
    """Work could not be completed through the given servers (none reachable, a bad
    URL, or a server that refused a request as wrong); one line saying which."""


class StateError(SembasError):
    """A saved exploration state cannot be resumed (format, config or replay mismatch)."""


class FormatError(SembasError, ValueError):
    """A result file is malformed; `where` locates the problem inside the file."""

    def __init__(self, where: str, reason: str, source: str | None = None) -> None:
        self.where = where
        self.reason = reason
        self.source = source
        prefix = f"{source}: " if source else ""
        super().__init__(f"{prefix}{where}: {reason}")
