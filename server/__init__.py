"""The racebound validation server: websocket protocol, process pool, durable sample log.

Public API: :func:`running_server` / :class:`RaceServer` (start a server), :class:`Limits`
(every bound), :func:`open_store` / :class:`SampleStore` (the sample log), the protocol
models in :mod:`server.protocol`. Clients: :mod:`sembas_client.pipeline` (racebound's
driver); the tests speak the raw protocol through ``tests/server_support.ask``.
"""

from .app import RaceServer, running_server
from .errors import LimitsError, ProtocolError, ServerError, StoreError, StoreUnavailable
from .limits import DEFAULT_LIMITS, Limits
from .store import Sample, SampleStore, SQLiteStore
from .store_url import open_store

__all__ = ["DEFAULT_LIMITS", "Limits", "LimitsError", "ProtocolError", "RaceServer", "SQLiteStore",
           "Sample", "SampleStore", "ServerError", "StoreError", "StoreUnavailable", "open_store",
           "running_server"]
