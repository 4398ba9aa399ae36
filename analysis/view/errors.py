"""Errors of the viewer; each carries a stable ``code`` the page shows beside its message."""

from __future__ import annotations

from ..errors import AnalysisError


class ViewError(AnalysisError):
    """Base of every viewer error: something the user can fix (a wrong path or name)."""

    code = "view_error"
    status = 400

    def to_json(self) -> dict[str, str]:
        return {"error": self.code, "message": str(self)}


class StoreUnavailable(ViewError):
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
