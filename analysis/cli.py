"""The ``racebound`` command: one parser assembled from each package's subcommands.

Each module listed in :data:`COMMAND_MODULES` exposes ``register(subparsers)``, which adds
its subcommands and sets ``func`` (``args -> exit code``) on each; :data:`COMMANDS` says
which module defines which command, so running one command imports only its module
(``racebound --help`` imports them all). Errors a user can fix are reported as one line
on stderr with exit code 2, never a traceback or the whole usage.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import NoReturn, Sequence

COMMAND_MODULES = (
    "sim.cli",
    "server.cli",
    "analysis.commands",
    "analysis.explore",
    "analysis.campaign",
    "analysis.farm",
    "analysis.view.cli",
)

#: Command name -> the module whose ``register`` defines it.
COMMANDS = {
    "race": "sim.cli",
    "serve": "server.cli",
    "samples": "server.cli",
    "grid": "analysis.commands",
    "report": "analysis.commands",
    "explore": "analysis.explore",
    "bridge": "analysis.explore",
    "campaign": "analysis.campaign",
    "farm": "analysis.farm",
    "view": "analysis.view.cli",
}

#: Commands that start an embedded server unless given ``--server``: their race pool's
#: process server is started first thing, so it warms up while the command loads.
EMBEDDED_SERVER_COMMANDS = ("explore", "campaign")

#: Options whose value may start with "-" (e.g. ``--weights -1,0,0``): argparse would
#: take such a value for an option; they are passed on as ``--weights=-1,0,0``.
NEGATIVE_VALUE_OPTIONS = ("--weights", "--theta1", "--theta2", "--theta3")


class UsageError(Exception):
    """A bad argument value found after parsing; printed as one line, exit code 2."""


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1 (argparse turns the error into exit code 2)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {value}")
    return value


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (and a pointer to ``--help``)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``command`` only that command's module is imported."""
    parser = Parser(prog="racebound",
                    description="Validation service for game-theoretic motion planners.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    modules = [COMMANDS[command]] if command in COMMANDS else list(COMMAND_MODULES)
    for name in modules:
        importlib.import_module(name).register(sub)
    return parser


def _join_negative_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg in NEGATIVE_VALUE_OPTIONS and i + 1 < len(argv) and _negative(argv[i + 1]):
            out.append(f"{arg}={argv[i + 1]}")
            i += 2
            continue
        out.append(arg)
        i += 1
    return out


def _negative(value: str) -> bool:
    """``-1,0,0`` or ``-.5``: a value, not an option."""
    return len(value) > 1 and value[0] == "-" and (value[1].isdigit() or value[1] == ".")


def _command_of(argv: Sequence[str]) -> str | None:
    for arg in argv:
        if not arg.startswith("-"):
            return arg
        if arg in ("-h", "--help"):
            return None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # while starting up, before a command handles it
        print("interrupted", file=sys.stderr)
        return 130


def _main(argv: Sequence[str] | None) -> int:
    args_list = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    command = _command_of(args_list)
    if command in EMBEDDED_SERVER_COMMANDS and "--server" not in args_list \
            and not any(a in ("-h", "--help") for a in args_list):
        from .warmup import start_race_processes

        start_race_processes()
    parser = build_parser(command)
    args, extra = parser.parse_known_args(args_list)
    if extra:
        parser.exit(2, f"racebound {args.command}: error: unrecognized arguments: "
                       f"{' '.join(extra)} (see racebound {args.command} --help)\n")
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        parser.exit(2, f"racebound {args.command}: error: {exc}\n")
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `racebound serve --schema | head`: the reader left
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return 0


if __name__ == "__main__":
    sys.exit(main())
