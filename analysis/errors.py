"""Errors of the analysis package; each one is something a user can fix."""

from __future__ import annotations


class AnalysisError(Exception):
    """Base of every error raised by ``analysis``."""


class RunDirError(AnalysisError):
    """A run directory is missing, malformed, locked, or made by another model version."""


class ImportFormatError(AnalysisError):
    """A file given to the report is in no format we can read."""


class FarmError(AnalysisError):
    """A farm's servers did not start or cannot be found, or its run directory is
    unreadable."""
