"""Where races run: the :class:`RaceRunner` interface and its implementations.

:mod:`.base` holds the interface and :class:`RaceAnswer`; :mod:`.pool` the process runner
(warmed-up worker processes on this machine), :mod:`.inline` the in-process runner;
:mod:`.worker` what runs inside a worker (also the one race function every runner
calls), :mod:`.warm` the fork server's preload; :mod:`.batch` drives a runner from
synchronous code. Names load on first use, so a race worker, which imports only
:mod:`.worker`, never loads asyncio's runners or the websocket server.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: public name -> submodule that defines it
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(("FEATURE_FORMS", "FeatureForm", "RaceAnswer", "RaceRunner"), "base"),
    "ProcessRunner": "pool", "InlineRunner": "inline", "run_cases": "batch",
}

if TYPE_CHECKING:  # what __getattr__ loads, for type checkers
    from .base import FEATURE_FORMS, FeatureForm, RaceAnswer, RaceRunner  # noqa: F401
    from .batch import run_cases  # noqa: F401
    from .inline import InlineRunner  # noqa: F401
    from .pool import ProcessRunner  # noqa: F401


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'server.runners' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


__all__ = sorted(_EXPORTS)
