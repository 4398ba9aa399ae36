"""Argument types and options shared by the commands, each defined once.

Importing this module is cheap (``sim`` loads its names on first use): what a type
checks against is loaded when a value is parsed.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import sim

from analysis.cli import UsageError

# ----------------------------------------------------------------------- counts


class _Typed:
    """An argparse type with the range it accepts, said in every option's ``--help``
    (the help formatter of :mod:`analysis.cli` appends :attr:`bounds`)."""

    __name__ = "value"

    def __init__(self, parse: Callable[[str], Any], bounds: str, name: str) -> None:
        self._parse, self.bounds, self.__name__ = parse, bounds, name

    def __call__(self, text: str) -> Any:
        return self._parse(text)


def cores() -> int:
    """The CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


#: Worker processes per core at most: more only queue on the same cores (and each
#: takes ~60 MB and a start-up), so a larger count is a typo, not a wish.
WORKERS_PER_CORE = 4


def count(lo: int, hi: int | Callable[[], int], why: str | Callable[[], str] = ""
          ) -> _Typed:
    """argparse type: a whole number in ``lo..hi`` (``hi`` may be computed, e.g. from
    the cores; ``why`` says where it comes from)."""

    def limit() -> tuple[int, str]:
        top = hi() if callable(hi) else hi
        because = why() if callable(why) else why
        return top, f" ({because})" if because else ""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        top, because = limit()
        if value < lo:
            raise argparse.ArgumentTypeError(f"expected at least {lo}, got {value}")
        if value > top:
            raise argparse.ArgumentTypeError(f"expected at most {top}{because}, got {value}")
        return value

    top, because = limit()
    return _Typed(parse, f"{lo} to {top}{because}", "whole number")


def workers() -> _Typed:
    """``--workers``: race processes, at most :data:`WORKERS_PER_CORE` per core."""
    return count(1, lambda: WORKERS_PER_CORE * cores(),
                 lambda: f"{WORKERS_PER_CORE} x the {cores()} cores")


def number(lo: float, hi: float, *, open_low: bool = True, open_high: bool = False,
           unit: str = "") -> _Typed:
    """argparse type: a finite number between ``lo`` and ``hi``, each excluded when
    ``open_low`` / ``open_high``."""
    low = f"above {lo:g}" if open_low else f"at least {lo:g}"
    high = f"below {hi:g}" if open_high else f"at most {hi:g}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if (not math.isfinite(value) or value > hi or value < lo
                or (open_low and value == lo) or (open_high and value == hi)):
            raise argparse.ArgumentTypeError(f"expected a number {low} and {high}{unit}, "
                                             f"got {text}")
        return value

    return _Typed(parse, f"{low}, {high}{unit}", "number")


def seconds(hi: float = 86400.0) -> _Typed:
    """argparse type: a duration in seconds, > 0 and at most ``hi`` (a day)."""
    return number(0.0, hi, unit=" s")


# ------------------------------------------------------------- ports and URLs


def _port_type(lowest: int, what: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
        if not lowest <= value <= 65535:
            raise argparse.ArgumentTypeError(f"{what} is {lowest} to 65535, got {value}")
        return value

    parse.__name__ = "port"
    return parse


#: argparse type: a TCP port to listen on, 0 (any free port) to 65535.
port = _port_type(0, "a port")
#: argparse type: the port of a server to connect to, 1 to 65535.
remote_port = _port_type(1, "a port to connect to")


def server_url(text: str) -> str:
    """argparse type: a validation server's websocket URL, ws[s]://HOST:PORT/v1 (the
    rule of the driver of servers, :func:`sembas_client.pipeline.check_urls`)."""
    from sembas_client.errors import DriverError
    from sembas_client.pipeline import check_urls

    try:
        check_urls([text])
    except DriverError as exc:
        raise argparse.ArgumentTypeError(str(exc).replace("bad --server URL ", "")) from None
    return text


# ----------------------------------------------------------------------- paths


def _writable_ancestor(path: Path) -> str | None:
    """Why a directory ``path`` cannot be created or written, or None if it can: it, or
    its nearest existing ancestor, must be a directory we may write into."""
    found = next((p for p in (path.absolute(), *path.absolute().parents) if p.exists()),
                 None)
    if found is None:
        return None
    where = "" if found == path.absolute() else f"cannot create {path}: "
    if not found.is_dir():
        return f"{where}{path if not where else found} " + (
            "exists and is not a directory" if not where else "is not a directory")
    if not os.access(found, os.W_OK | os.X_OK):
        return f"{where}{path if not where else found} is not writable"
    return None


def out_dir(text: str) -> Path:
    """argparse type: a directory to write into, created (with its parents) if missing."""
    if not text:
        raise argparse.ArgumentTypeError("expected a directory, got an empty path")
    path = Path(text)
    problem = _writable_ancestor(path)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return path


def out_file(text: str) -> Path:
    """argparse type: a file to write, in a directory that exists."""
    if not text:
        raise argparse.ArgumentTypeError("expected a file name, got an empty path")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a directory; give a file name")
    folder = path.absolute().parent
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(
            f"no directory {path.parent} for {path}" if not folder.exists()
            else f"{path.parent} is not a directory")
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists()
                                                    and not os.access(path, os.W_OK)):
        raise argparse.ArgumentTypeError(f"cannot write {path}: not writable")
    return path


def store_url(text: str) -> str:
    """argparse type: a sample store argument of a form we open (it may not exist yet)."""
    _store_path(text)
    return text


def in_path(text: str) -> Path:
    """argparse type: a file or directory that exists."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text} does not exist")
    return path


def in_dir(text: str) -> Path:
    """argparse type: a directory that exists."""
    path = in_path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is not a directory")
    return path


def _store_path(text: str) -> str | None:
    from server.errors import StoreError
    from server.store_url import parse_store_url

    try:
        return parse_store_url(text).path
    except StoreError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def store_to_read(text: str) -> str:
    """argparse type: a sample store that exists (a SQLite file, or a URL)."""
    path = _store_path(text)
    if path is not None:
        if not os.path.exists(path):
            raise argparse.ArgumentTypeError(f"no sample store at {path}")
        if os.path.isdir(path):
            raise argparse.ArgumentTypeError(f"{path} is a directory, not a sample store")
    return text


def store_to_write(text: str) -> str:
    """argparse type: a sample store to open or create (a SQLite file in a directory
    that exists, or a URL)."""
    path = _store_path(text)
    if path is not None:
        try:
            out_file(path)
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"{exc} (the sample store)") from None
    return text


def checked(value: Any, option: str, kind: Callable[[str], Any]) -> Any:
    """``value`` (from the environment or a default, not parsed by argparse) checked as
    ``option``'s type would: a :class:`UsageError` naming the option if it fails."""
    if value is None or not isinstance(value, str):
        return value
    try:
        return kind(value)
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f"argument {option}: {exc}") from None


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


def check_case(args: argparse.Namespace) -> None:
    """The catalog names a command was given (``--scenario``, ``--planner``,
    ``--solver``, ``--rules``, ``--cost-structure``, whichever it has): an unknown one is
    one line naming its option (a UsageError), before anything runs."""
    import planners
    from sim.errors import unknown_name

    planner = getattr(args, "planner", None)
    for option, attr, known, of in (
            ("--scenario", "scenario", lambda: tuple(sim.SCENARIOS), None),
            ("--planner", "planner", planners.planner_names, None),
            ("--solver", "solver", lambda: planners.SOLVERS.get(str(planner), ()),
             f"planner {planner!r}"),
            ("--rules", "rules", lambda: tuple(sim.RULE_SETS), None),
            ("--cost-structure", "cost_structure", lambda: tuple(planners.COST_STRUCTURES),
             None)):
        value = getattr(args, attr, None)
        if not isinstance(value, str):
            continue  # not this command's, a list (checked by names()), or the default
        if attr == "solver" and (planner is None or planner not in planners.planner_names()):
            continue  # the planner's own check says more
        choices = known()
        if value not in choices:
            kind = {"rules": "rule set", "cost_structure": "cost structure"}.get(attr, attr)
            raise UsageError(f"argument {option}: {unknown_name(kind, value, choices, of)}")


# ------------------------------------------------------------------ case options
# Each command says in its own words what the option means to it (its help); the
# option's name, type and metavar are defined here only.


def add_scenario(p: argparse.ArgumentParser, default: str, help: str) -> None:
    """``--scenario NAME``: one spawn scenario (checked by :func:`check_case`)."""
    p.add_argument("--scenario", default=default, help=help)


def add_planner(p: argparse.ArgumentParser, default: str, help: str) -> None:
    """``--planner NAME``: one attacker planner (checked by :func:`check_case`)."""
    p.add_argument("--planner", default=default, help=help)


def add_cost_structure(p: argparse.ArgumentParser, default: str, help: str) -> None:
    """``--cost-structure NAME``: one cost structure (checked by :func:`check_case`)."""
    p.add_argument("--cost-structure", default=default, help=help)


def add_rules(p: argparse.ArgumentParser, help: str, *, default: str | None = None,
              many: bool = False, dest: str = "rules") -> None:
    """``--rules``: one rule set (checked by :func:`check_case`) or, with ``many``, a
    comma-separated list of them (checked when parsed; default None: the command's
    own)."""
    if many:
        p.add_argument("--rules", dest=dest, type=names("rule set"), default=None,
                       metavar="LIST", help=help)
    else:
        p.add_argument("--rules", dest=dest, default=default, help=help)


def add_server(p: argparse.ArgumentParser, help: str) -> None:
    """``--server URL``, repeatable, each a ws:// or wss:// URL (see :func:`server_url`)."""
    p.add_argument("--server", action="append", default=[], metavar="URL", type=server_url,
                   help=help)


def add_store(p: argparse.ArgumentParser, what: str, *, write: bool = False,
              **kwargs: Any) -> None:
    """``--store PATH_OR_DSN``: a sample store, a SQLite path or a postgresql:// URL;
    one that must exist, unless the command may create it (``write``)."""
    kwargs.setdefault("default", None)
    kwargs.setdefault("type", store_to_write if write else store_to_read)
    p.add_argument("--store", metavar="PATH_OR_DSN",
                   help=f"{what} (SQLite path or postgresql:// URL)", **kwargs)


def add_token(p: argparse.ArgumentParser, what: str) -> None:
    """``--token``: see :func:`token`."""
    p.add_argument("--token", default=None, help=f"{what} (default $RACEBOUND_TOKEN)")


def token(args: argparse.Namespace) -> str | None:
    """The token of ``--token`` when the command has it, else the environment's."""
    from server.access import env_token

    return getattr(args, "token", None) or env_token()


# ---------------------------------------------------------------------- clusters


def _cluster_address(text: str) -> Any:
    from server.runners.cluster import parse_address

    try:
        return parse_address(text, WORKERS_PER_CORE * cores())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


#: ``--cluster``'s type: a Dask scheduler address or ``local:N``.
cluster_address = _Typed(_cluster_address, "", "cluster address")


def add_cluster(p: argparse.ArgumentParser, insecure: bool = True) -> None:
    """``--cluster ADDRESS`` (and ``--insecure``, unless the command has one already)."""
    from server.runners.cluster import CONNECT_TIMEOUT_S, READY_TIMEOUT_S

    p.add_argument("--cluster", type=cluster_address, default=None, metavar="ADDRESS",
                   help="run the races on a Dask cluster: a scheduler, tcp://HOST:PORT or "
                        "tls://HOST:PORT (certificates from Dask's TLS settings, see "
                        "docs/cluster.md), or local:N for N local worker processes (N up to "
                        f"{WORKERS_PER_CORE} x the cores); workers run 'dask worker ADDRESS "
                        "--nthreads 1 --preload server.runners.dask_preload'. A scheduler "
                        f"that does not answer fails within {CONNECT_TIMEOUT_S:g} s, one "
                        f"without a usable worker within {READY_TIMEOUT_S:g} s (default: "
                        "local race processes)")
    if insecure:
        p.add_argument("--insecure", action="store_true",
                       help="allow a tcp:// --cluster scheduler beyond loopback (unencrypted "
                            "and unauthenticated: anyone on the network could run code on "
                            "its workers)")


def cluster_runner(args: argparse.Namespace, *, batch: int | None = None,
                   extensions: Sequence[str] = (), label: str = "") -> Any:
    """A function building the ``--cluster`` runner (None without ``--cluster``); it
    prints the scheduler, its workers and the dashboard on stderr once connected.
    UsageError for a refused address (``tcp://`` beyond loopback without ``--insecure``)
    or ``--workers`` beside ``--cluster``."""
    address = getattr(args, "cluster", None)
    if address is None:
        return None
    import sys

    from server.runners.cluster import BATCH, DaskRunner, exposure_refusal

    refused = exposure_refusal(address, bool(getattr(args, "insecure", False)))
    if refused:
        raise UsageError(refused)
    if getattr(args, "workers", None) is not None:
        raise UsageError("--workers is for the local race processes; with --cluster the "
                         "cluster's workers race (local:N for N local ones)")
    if getattr(args, "server", None):
        raise UsageError("--cluster and --server both say where races run: give one")
    prefix = f"racebound {label or args.command}"

    def announce(text: str) -> None:
        print(f"{prefix}: {text}", file=sys.stderr, flush=True)

    def make() -> Any:
        return DaskRunner(address, insecure=True, batch=batch or BATCH,
                          extensions=extensions, announce=announce)

    return make
