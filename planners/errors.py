"""The exception tree of the planners package."""

from __future__ import annotations


class PlannerError(Exception):
    """Base class of every error raised by :mod:`planners`."""


class CostParamsError(PlannerError, ValueError):
    """The cost constants (:class:`planners.CostParams`: track radii, cost scales) are
    invalid (the message says which)."""


class InvalidGameError(PlannerError, ValueError):
    """Arrays handed to a planner or cost function have the wrong shape or values."""


class UnknownNameError(PlannerError, KeyError):
    """A planner, solver or cost structure name that is not registered.

    Carries the offending ``name``, the ``kind`` of thing looked up and the ``known`` names.
    """

    def __init__(self, kind: str, name: str, known: tuple[str, ...], of: str | None = None
                 ) -> None:
        self.kind, self.name, self.known = kind, name, known
        if not known:  # (sim.errors.unknown_name's words: planners imports nothing of ours)
            text = f"{of or 'this'} has no {kind} to choose (got {name!r}); leave it out"
        else:
            text = f"unknown {kind} {name!r}{f' for {of}' if of else ''}; known: " \
                   f"{', '.join(known)}"
        super().__init__(text)

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class SolverError(PlannerError, RuntimeError):
    """A numerical solver did not return a usable solution (carries its ``status``)."""

    def __init__(self, message: str, status: str = "") -> None:
        self.status = status
        super().__init__(message)
