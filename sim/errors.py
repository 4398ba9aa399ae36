"""The exception tree of the simulator package."""

from __future__ import annotations

from collections.abc import Iterable


def unknown_name(kind: str, name: object, known: "Iterable[str]", of: str | None = None
                 ) -> str:
    """The one message for a name that is not in its catalog (scenario, planner, rule
    set, metric, solver, cost structure), used by every layer; ``of``: whose catalog
    it is (``"planner 'scalar'"`` for its solvers). An empty catalog says so."""
    names = list(known)
    if not names:
        return f"{of or 'this'} has no {kind} to choose (got {name!r}); leave it out"
    return f"unknown {kind} {name!r}{f' for {of}' if of else ''}; known: {', '.join(names)}"


class SimError(Exception):
    """Base class of every error raised by :mod:`sim`."""


class ConfigError(SimError, ValueError):
    """A race configuration, scenario or argument is invalid (message says which)."""


class UnknownScenarioError(ConfigError, KeyError):
    """A scenario name that is not registered; carries ``name`` and ``known``."""

    def __init__(self, name: str, known: tuple[str, ...]) -> None:
        self.name, self.known = name, known
        super().__init__(unknown_name("scenario", name, known))

    def __str__(self) -> str:
        return str(self.args[0])


class UnknownRulesError(ConfigError, KeyError):
    """A rule-set name that is not defined; carries ``name`` and ``known``."""

    def __init__(self, name: str, known: tuple[str, ...]) -> None:
        self.name, self.known = name, known
        super().__init__(unknown_name("rule set", name, known))

    def __str__(self) -> str:
        return str(self.args[0])
