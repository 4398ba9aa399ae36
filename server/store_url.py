"""Where a sample log lives: the one parser of a store argument (a file path,
``sqlite:///path[?synchronous=full]`` or ``postgresql://...``), the default location,
and :func:`open_store`, which opens the backend it names. It sits above both backends
(:mod:`racebound.server.store`, :mod:`racebound.server.store_pg`), so neither imports the other."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from .errors import StoreError
from .store import SampleStore, SQLiteStore


@dataclass(frozen=True)
class StoreURL:
    """A parsed store argument: ``backend`` ``"sqlite"`` (``path``, ``synchronous``) or
    ``"postgresql"`` (``dsn``, the libpq URL as given)."""

    backend: str
    path: str | None = None
    dsn: str | None = None
    synchronous: str = "NORMAL"


def default_store_path() -> Path:
    """``$RACEBOUND_DATA_DIR/samples.sqlite``, else under ``$XDG_DATA_HOME/racebound``."""
    base = os.environ.get("RACEBOUND_DATA_DIR")
    if base is None:
        xdg = os.environ.get("XDG_DATA_HOME") or os.path.join(Path.home(), ".local", "share")
        base = os.path.join(xdg, "racebound")
    return Path(base) / "samples.sqlite"


def parse_store_url(url_or_path: str | os.PathLike[str] | None = None) -> StoreURL:
    """Parse a store argument (None: :func:`default_store_path`); :class:`StoreError` for
    another scheme or an unknown SQLite option."""
    target = str(url_or_path) if url_or_path is not None else str(default_store_path())
    if target.startswith(("postgresql://", "postgres://")):
        return StoreURL("postgresql", dsn=target)
    synchronous = "NORMAL"
    if target.startswith("sqlite:///"):
        target, _, query = target[len("sqlite:///"):].partition("?")
        for part in filter(None, query.split("&")):
            name, _, value = part.partition("=")
            if name != "synchronous":
                raise StoreError(f"unknown SQLite store option {name!r}")
            synchronous = value
    elif "://" in target:
        raise StoreError(f"unsupported store URL {target!r}; use a path, sqlite:/// or "
                         "postgresql://")
    return StoreURL("sqlite", path=target, synchronous=synchronous)


def open_store(url_or_path: str | os.PathLike[str] | None = None) -> SampleStore:
    """Open a sample log: a file path or ``sqlite:///path[?synchronous=full]`` ->
    :class:`~server.store.SQLiteStore`; ``postgresql://...`` -> the PostgreSQL backend
    (same guarantees)."""
    url = parse_store_url(url_or_path)
    if url.dsn is not None:
        try:
            from .store_pg import PostgresStore
        except ImportError as exc:  # psycopg missing or broken
            raise StoreError(f"the PostgreSQL store needs psycopg 3: {exc}") from None
        return PostgresStore(url.dsn)
    assert url.path is not None
    return SQLiteStore(url.path, url.synchronous)


__all__ = ["StoreURL", "default_store_path", "open_store", "parse_store_url"]
