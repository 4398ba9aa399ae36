"""Which kernels run: the compiled C modules, or their reference implementations.

Every package with compiled inner loops (``planners``, ``sim``) has two modules of the
same functions, with the same arguments and the same outputs bit for bit:

* ``PACKAGE._kernels``: C (``PACKAGE/_kernels.c``), compiled at install when a C
  compiler is there (the extensions are optional: ``pip install`` succeeds without one);
* ``PACKAGE._reference``: Python with the ``math`` module, element by element, in the
  C's order of operations. It is the C's oracle (``tests/test_kernels_reference.py``)
  and what runs where the C was not built; typically 10-100 times slower.

The package's wrappers call ``KERNELS.impl.NAME(...)`` with ``KERNELS = load("PACKAGE")``.
The environment variable ``RACEBOUND_KERNELS`` chooses, when a package is first imported:

* unset, empty or ``auto``: the C where it is built, else the reference;
* ``c``: the C, and a :class:`KernelError` naming what is missing where it is not built;
* ``reference``: the reference everywhere, e.g. to test it on an install with the C.

A kernel is added by writing it in ``PACKAGE/_kernels.c``, its reference in
``PACKAGE/_reference.py`` (same name and arguments) and an input strategy for it in
``tests/test_kernels_reference.py``; that test fails for a function in one module and
not in the other, or without a strategy.
"""

from __future__ import annotations

import contextlib
import importlib
import os
from dataclasses import dataclass, field
from types import ModuleType
from typing import Iterator

ENV = "RACEBOUND_KERNELS"
#: The values ``RACEBOUND_KERNELS`` accepts ("" means auto).
CHOICES = ("auto", "c", "reference")
#: Kernel-set names as reported (``--version``, ``describe``, the server's log).
C, REFERENCE = "c", "reference"


class KernelError(ImportError):
    """The kernels asked for cannot be loaded (``RACEBOUND_KERNELS``); one line."""


@dataclass
class Kernels:
    """The two kernel modules of one package and the one in use (``impl``)."""

    package: str
    reference: ModuleType
    compiled: ModuleType | None
    why_not_compiled: str | None
    impl: ModuleType = field(init=False)
    name: str = field(init=False)

    def __post_init__(self) -> None:
        self.use(REFERENCE if self.compiled is None else C)

    def use(self, name: str) -> None:
        """Switch this package to the kernel set `name` (``"c"`` or ``"reference"``)."""
        if name == C:
            if self.compiled is None:
                raise KernelError(f"{ENV}=c: the C kernels of {self.package} are not built "
                                  f"({self.why_not_compiled}); install racebound with a C "
                                  f"compiler and Python's headers, or unset {ENV}")
            self.impl, self.name = self.compiled, C
        elif name == REFERENCE:
            self.impl, self.name = self.reference, REFERENCE
        else:
            raise KernelError(f"unknown kernel set {name!r}: expected {C!r} or {REFERENCE!r}")


_LOADED: dict[str, Kernels] = {}
#: The package the kernels' packages stand in (``racebound``), from this module's own name.
_TOP = __name__.split(".")[0]


def requested() -> str:
    """The choice ``RACEBOUND_KERNELS`` makes: ``auto``, ``c`` or ``reference``."""
    value = os.environ.get(ENV, "").strip().lower() or "auto"
    if value not in CHOICES:
        raise KernelError(f"{ENV}={os.environ.get(ENV)!r}: expected one of "
                          f"{', '.join(CHOICES)} (or unset)")
    return value


def load(package: str) -> Kernels:
    """The kernels of `package` (``PACKAGE._kernels`` / ``PACKAGE._reference``), chosen by
    ``RACEBOUND_KERNELS`` on the first call; later calls return the same object."""
    if package in _LOADED:
        return _LOADED[package]
    choice = requested()
    base = f"{_TOP}.{package}"
    reference = importlib.import_module(f"{base}._reference")
    compiled: ModuleType | None = None
    why: str | None = None
    try:
        compiled = importlib.import_module(f"{base}._kernels")
    except ImportError as exc:  # not built, or built for another Python
        why = f"{package}._kernels: {exc}"
    kernels = Kernels(package, reference, compiled, why)
    if choice != "auto":
        kernels.use(choice)  # "c" raises KernelError when it is not built
    _LOADED[package] = kernels
    return kernels


def in_use() -> dict[str, str]:
    """Package -> kernel set in use (``"c"`` or ``"reference"``), for the packages loaded."""
    return {name: k.name for name, k in sorted(_LOADED.items())}


def summary(kernels: dict[str, str] | None = None) -> str:
    """One phrase naming the kernels in use, e.g. ``"C (planners, sim)"`` or
    ``"reference (planners, sim: pure Python, slower)"``."""
    used = in_use() if kernels is None else kernels
    by_set: dict[str, list[str]] = {}
    for package, name in used.items():
        by_set.setdefault(name, []).append(package)
    parts = []
    for name in (C, REFERENCE):
        if name in by_set:
            label = "C" if name == C else "reference"
            tail = ": pure Python, slower" if name == REFERENCE else ""
            parts.append(f"{label} ({', '.join(by_set[name])}{tail})")
    return "; ".join(parts) or "none loaded"


@contextlib.contextmanager
def using(name: str) -> Iterator[None]:
    """Run every loaded package on kernel set `name` inside the block (tests, benchmarks);
    the previous choice is restored after it."""
    before = {package: k.name for package, k in _LOADED.items()}
    try:
        for k in _LOADED.values():
            k.use(name)
        yield
    finally:
        for package, previous in before.items():
            _LOADED[package].use(previous)
