"""Argument types and options shared by the commands, each defined once.

Importing this module is cheap (``sim`` loads its names on first use): what a type
checks against is loaded when a value is parsed.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import Any

import sim

from . import UsageError


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1 (argparse turns the error into exit code 2)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {value}")
    return value


def check_port(args: argparse.Namespace) -> None:
    """``--port``: 0 (any free port) to 65535."""
    if not 0 <= args.port <= 65535:
        raise UsageError("--port must be in 0..65535")


def _numbers(text: str, what: str) -> tuple[float, ...]:
    try:
        return tuple(float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{what} must be comma-separated numbers, got {text!r}") from None


def weights(text: str) -> tuple[float, ...]:
    """``"1,0.25,0.25"`` -> (1.0, 0.25, 0.25): one weight vector, each weight within
    :data:`sim.WEIGHT_BOUNDS` (the server's rule too)."""
    values = _numbers(text, "weights")
    problem = sim.weight_bounds_error(values, sim.WEIGHT_BOUNDS)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return values


def weight_values(text: str) -> tuple[float, ...]:
    """``"0,0.5,1"`` -> the values of one weight axis, each within
    :data:`sim.WEIGHT_BOUNDS`."""
    values = _numbers(text, "the values")
    for v in values:
        if sim.weight_bounds_error((v,)) is not None:
            lo, hi = sim.WEIGHT_BOUNDS
            raise argparse.ArgumentTypeError(
                f"{v!r} is not a weight in [{lo:g}, {hi:g}] (got {text!r})")
    return values


def _planners() -> Sequence[str]:
    import planners  # numpy: only once a planner name is parsed

    return planners.planner_names()


#: What a name list may hold: the catalog of each kind of name, read when parsing.
CATALOGS: dict[str, Callable[[], Sequence[str]]] = {
    "scenario": lambda: tuple(sim.SCENARIOS), "planner": _planners,
    "rule set": lambda: tuple(sim.RULE_SETS), "metric": lambda: sim.METRICS}


def names(kind: str, known: Sequence[str] | None = None
          ) -> Callable[[str], tuple[str, ...]]:
    """argparse type: comma-separated names of ``kind`` (a :data:`CATALOGS` key), each
    one of ``known`` (default: the catalog's)."""

    def parse(text: str) -> tuple[str, ...]:
        from sim.errors import unknown_name

        chosen = tuple(dict.fromkeys(x.strip() for x in text.split(",") if x.strip()))
        allowed = tuple(known if known is not None else CATALOGS[kind]())
        if not chosen:
            raise argparse.ArgumentTypeError(f"expected at least one {kind}")
        for name in chosen:
            if name not in allowed:
                raise argparse.ArgumentTypeError(unknown_name(kind, name, allowed))
        return chosen

    parse.__name__ = f"{kind} names"  # what argparse calls the type in its messages
    return parse


def add_store(p: argparse.ArgumentParser, what: str, **kwargs: Any) -> None:
    """``--store PATH_OR_DSN``: a sample store, a SQLite path or a postgresql:// URL."""
    kwargs.setdefault("default", None)
    p.add_argument("--store", metavar="PATH_OR_DSN",
                   help=f"{what} (SQLite path or postgresql:// URL)", **kwargs)


def add_token(p: argparse.ArgumentParser, what: str) -> None:
    """``--token``: see :func:`token`."""
    p.add_argument("--token", default=None, help=f"{what} (default $RACEBOUND_TOKEN)")


def token(args: argparse.Namespace) -> str | None:
    """The token of ``--token`` when the command has it, else the environment's."""
    from server.access import env_token

    return getattr(args, "token", None) or env_token()
