"""The ``racebound`` command (also ``python -m analysis``): parsing and dispatch.

Each command is one module of this package, named as the command, with
``configure(parser)``: it adds the command's arguments and sets ``func`` (``args -> exit
code``). :data:`COMMANDS` holds every command's one-line help, so ``racebound --help``
imports no command module and running one command imports only its own.

This is the one place where errors become exit codes: a :class:`UsageError` (a bad
argument found after parsing) or an error of one of our packages' trees
(:data:`LIBRARY_ERRORS`: each is something the user can fix) is printed as one line on
stderr with exit code 2, never a traceback or the whole usage.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import Any, NoReturn, Sequence

#: Command name (also its module's name) -> its one-line help; in help order.
COMMANDS = {
    "race": "run one race and print its outcomes",
    "serve": "run the websocket validation server",
    "samples": "work with the sample log",
    "grid": "run the paper's grid search into a resumable run directory",
    "report": "write an HTML report and a markdown summary",
    "explore": "explore the success boundary in weight space (the main job)",
    "bridge": "let the Rust SEMBAS explore the simulator over its TCP protocol",
    "campaign": "the paper's 24 explorations (scenario x planner x outcome)",
    "farm": "many servers on one shared store (local or compose)",
    "view": "look at explorations in a browser while they run, replay any sample",
}

#: The base error of each package's tree (module, class): the errors a command may let
#: through to be printed as one line. Only trees whose module the command loaded are
#: looked up, so catching them costs no import.
LIBRARY_ERRORS = (("sim.errors", "SimError"), ("planners.errors", "PlannerError"),
                  ("server.errors", "ServerError"), ("sembas_client.errors", "SembasError"),
                  ("analysis.errors", "AnalysisError"))

#: Commands that race on local worker processes unless given ``--server`` (an embedded
#: server's, or the grid's), unless given ``--cluster``: their process runner's fork
#: server is started first thing,
#: so it warms up while the command loads.
RACE_PROCESS_COMMANDS = ("explore", "campaign", "grid")

#: Options whose value may start with "-" (e.g. ``--weights -1,0,0``): argparse would
#: take such a value for an option; they are passed on as ``--weights=-1,0,0``.
NEGATIVE_VALUE_OPTIONS = ("--weights", "--theta1", "--theta2", "--theta3")


class UsageError(Exception):
    """A bad argument value found after parsing; printed as one line, exit code 2."""


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help says its range (a type from :mod:`.args` that knows it) and
    its default, unless the help text says it already."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if text == argparse.SUPPRESS or not action.option_strings:
            return action.help
        parts = []
        bounds = getattr(action.type, "bounds", None)
        if bounds:
            parts.append(bounds)
        default = action.default
        if action.required:
            parts.append("required")
        elif ("default" not in text.lower() and action.nargs != 0
                and default not in (None, argparse.SUPPRESS, [], ())):
            parts.append("default %(default)s")
        return f"{text} ({'; '.join(parts)})".lstrip() if parts else text


class VersionAction(argparse.Action):
    """``racebound --version``: the version and the kernels races run on here (loading
    them: ``RACEBOUND_KERNELS`` and what the install built decide)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        from sim import __version__
        from sim.kernels import summary

        print(f"racebound {__version__}\nkernels: {summary()}")
        parser.exit(0)


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (and a pointer to ``--help``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (none for ``--help``)."""
    parser = Parser(prog="racebound",
                    description="Validation service for game-theoretic motion planners.")
    parser.add_argument("--version", action=VersionAction,
                        help="show the version and which kernels races run on, and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text[0].upper()
                           + help_text[1:] + ".")
        if name == command:
            importlib.import_module(f"{__name__}.{name}").configure(p)
    return parser


def library_errors() -> tuple[type[Exception], ...]:
    """The base errors of the packages loaded so far (see :data:`LIBRARY_ERRORS`)."""
    return tuple(getattr(sys.modules[module], name) for module, name in LIBRARY_ERRORS
                 if module in sys.modules)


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
        code = _main(argv)
    except KeyboardInterrupt:  # while starting up, before a command handles it
        print("interrupted", file=sys.stderr)
        code = 130
    except ImportError as exc:
        from planners.kernels import KernelError

        if not isinstance(exc, KernelError):
            raise
        # RACEBOUND_KERNELS asks for kernels this install cannot load (e.g. "c" where the
        # C was not built): the message names the variable and what to do.
        command = _command_of(list(sys.argv[1:] if argv is None else argv))
        print(f"racebound{' ' + command if command else ''}: error: {exc}", file=sys.stderr)
        code = 2
    settle_interrupt()
    return code


def settle_interrupt() -> None:
    """Let a handled Ctrl-C end the process with its exit code (130), not a signal.

    CPython 3.11 marks a KeyboardInterrupt that escapes code run by ``exec()`` of a
    string as unhandled, even once it is caught, and then ends a ``python -m analysis``
    run by raising SIGINT again (a parent sees -2, not 130). Imports do such ``exec()``
    calls (each dataclass builds its methods so): about a third of the Ctrl-Cs 0.3 s
    into a command landed in one. Evaluating a string resets that mark (CPython's
    ``run_eval_code_obj``), so this runs one, empty, on every way out."""
    exec("")  # noqa: S102 -- empty on purpose, see above


def _main(argv: Sequence[str] | None) -> int:
    args_list = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    command = _command_of(args_list)
    if command in RACE_PROCESS_COMMANDS and "--server" not in args_list \
            and not any(a == "--cluster" or a.startswith("--cluster=") for a in args_list) \
            and not any(a in ("-h", "--help") for a in args_list):
        from analysis.farm.warmup import start_race_processes

        start_race_processes()
    parser = build_parser(command)
    args, extra = parser.parse_known_args(args_list)
    if extra:
        parser.exit(2, f"racebound {args.command}: error: unrecognized arguments: "
                       f"{' '.join(extra)} (see racebound {args.command} --help)\n")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `racebound serve --schema | head`: the reader left
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as exc:
        if exc.filename is None:
            raise  # a bug: its traceback is what a report needs
        # A file the command could not read or write although its option was checked
        # when parsed (a full disk, a permission changed meanwhile): the machine's
        # trouble, not the user's argument, so exit 1.
        parser.exit(1, f"racebound {args.command}: error: {exc.filename}: "
                       f"{exc.strerror or exc}\n")
    except Exception as exc:
        # Looked up now, once the command has loaded every package it can raise from.
        if not isinstance(exc, (UsageError, *library_errors())):
            raise  # a bug: its traceback is what a report needs
        parser.exit(2, f"racebound {args.command}: error: {exc}\n")
