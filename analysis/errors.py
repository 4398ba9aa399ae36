"""The exception tree of the analysis package, rooted in :class:`AnalysisError`; each one
is something a user can fix."""

from __future__ import annotations


class AnalysisError(Exception):
    """Base of every error raised by ``analysis``."""


class OutOfDomainError(AnalysisError, ValueError):
    """An argument outside its domain: an importance vector that is all zero, a sample
    count below its successes, an exploration that cannot be replayed."""


class RunDirError(AnalysisError):
    """A run directory is missing, malformed, locked, or made by another model version."""


class ImportFormatError(AnalysisError):
    """A file given to the report is in no format we can read."""


class FarmError(AnalysisError):
    """A farm's servers did not start or cannot be found, or its run directory is
    unreadable."""


class ViewError(AnalysisError):
    """Base of the viewer's errors (``racebound view``): something the user can fix (a
    wrong path or name); each carries a stable ``code`` the page shows beside its message
    and the HTTP ``status`` it is answered with."""

    code = "view_error"
    status = 400

    def to_json(self) -> dict[str, str]:
        return {"error": self.code, "message": str(self)}


class BadStore(ViewError):
    """The sample store does not exist, cannot be opened, or is not a racebound store."""

    code = "bad_store"
    status = 503


class UnknownExploration(ViewError):
    code = "unknown_exploration"
    status = 404


class UnknownSample(ViewError):
    code = "unknown_sample"
    status = 404


class BadRequest(ViewError):
    code = "bad_request"
    status = 400


class Unauthorized(ViewError):
    code = "unauthorized"
    status = 401
