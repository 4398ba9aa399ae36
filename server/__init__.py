"""The racebound validation server: websocket protocol, process pool, durable sample log.

Public API: :func:`running_server` / :class:`RaceServer` (start a server), :class:`Limits`
(every bound), :func:`open_store` / :class:`SampleStore` (the sample log), the protocol
models in :mod:`racebound.server.protocol`. Clients: :mod:`racebound.sembas_client.pipeline` (racebound's
driver); the tests speak the raw protocol through ``tests/server_support.ask``.

Names load on first use, so a race worker (which imports only :mod:`server.worker`) and
its fork server never import the websocket server, the protocol models or the store
backends.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: public name -> submodule that defines it
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(("RaceServer", "running_server"), "app"),
    **dict.fromkeys(("LimitsError", "ProtocolError", "ServerError", "StoreError",
                     "StoreUnavailable"), "errors"),
    **dict.fromkeys(("DEFAULT_LIMITS", "Limits"), "limits"),
    **dict.fromkeys(("Sample", "SampleStore", "SQLiteStore"), "store"),
    "open_store": "store_url",
}

if TYPE_CHECKING:  # what __getattr__ loads, for type checkers
    from .app import RaceServer, running_server  # noqa: F401
    from .errors import LimitsError, ProtocolError, ServerError  # noqa: F401
    from .errors import StoreError, StoreUnavailable  # noqa: F401
    from .limits import DEFAULT_LIMITS, Limits  # noqa: F401
    from .store import Sample, SampleStore, SQLiteStore  # noqa: F401
    from .store_url import open_store  # noqa: F401


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'server' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


__all__ = sorted(_EXPORTS)
