"""PostgreSQL for the tests: one real local server per session (initdb + pg_ctl on a free
loopback port, as an unprivileged user when the tests run as root), a fresh database per
test, and ``store_url``: the same test against a SQLite file and a PostgreSQL database.

The tests require PostgreSQL (``.ci/run`` installs it); a missing server is an error,
not a skip, so CI cannot silently test one backend only.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from racebound.server.pg_local import LocalPostgres, start_local_postgres

BACKENDS = ("sqlite", "postgresql")
_db_names = itertools.count()


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[LocalPostgres]:
    # fsync off: these tests kill racebound processes, never PostgreSQL itself, and a
    # committed transaction survives its client's death either way.
    pg = start_local_postgres(fsync=False)
    try:
        yield pg
    finally:
        pg.stop()


def fresh_pg_database(pg: LocalPostgres, label: str = "t") -> str:
    """A new empty database on the session's server; returns its DSN."""
    return pg.create_database(f"{label}_{os.getpid()}_{next(_db_names)}")


@pytest.fixture
def pg_dsn(postgres_server: LocalPostgres) -> str:
    return fresh_pg_database(postgres_server)


def store_target(backend: str, request: pytest.FixtureRequest, directory: Path) -> str:
    """A fresh store for ``backend``: a SQLite path in ``directory`` or a new database.
    PostgreSQL is only started when a PostgreSQL case runs."""
    if backend == "sqlite":
        return str(directory / "samples.sqlite")
    return fresh_pg_database(request.getfixturevalue("postgres_server"))


@pytest.fixture(params=BACKENDS)
def store_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A fresh, empty sample store on each backend."""
    return store_target(request.param, request, tmp_path)
