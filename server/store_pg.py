"""The PostgreSQL backend of the sample log (psycopg 3): the SQL of :class:`SQLStore`,
with PostgreSQL's placeholders, types, connection handling and schema lock.

Guarantees are those of :class:`~server.store.SampleStore`: :meth:`record` returns only
after its transaction is committed (``synchronous_commit`` is forced on for this
session, so the commit is flushed to the server's WAL before the result is sent); cache
look-ups read the shared table, so several servers writing to one database answer each
other's identical requests from the log. Sample ids are UUID4 under a primary key.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import psycopg

from .errors import StoreError, StoreUnavailable
from .store import Sample, SQLStore, _to_row

#: Any 64-bit constant: the advisory lock that serialises schema creation across
#: processes (``CREATE TABLE IF NOT EXISTS`` alone races on PostgreSQL's catalogues).
SCHEMA_LOCK_ID = 0x7261_6365_626F_756E  # "racebound"


def redact(dsn: str) -> str:
    """The DSN without its password, for logs (``postgresql://user:***@host/db``)."""
    return re.sub(r"(://[^:/@]+:)[^@]*@", r"\1***@", dsn)


class PostgresStore(SQLStore):
    """The sample log in a PostgreSQL database given by a libpq URL or DSN.

    One connection per store, used by one thread at a time (the server's store thread);
    several processes may share the database. A dropped connection is re-opened on the
    next call; a :meth:`record` whose commit failed raises :class:`StoreError` (the
    server then answers an error and sends no result), so nothing is acknowledged that
    is not in the database.
    """

    placeholder = "%s"
    types = {"DOUBLE": "DOUBLE PRECISION", "BOOL": "INTEGER", "BLOB": "BYTEA"}

    def __init__(self, dsn: str, *, connect_timeout_s: float = 10.0) -> None:
        self.dsn = dsn
        self._connect_timeout_s = connect_timeout_s
        super().__init__(self._connect(), redact(dsn))

    def _connect(self) -> psycopg.Connection[Any]:
        """Connect; :class:`StoreUnavailable` if the server cannot be reached (worth
        retrying), :class:`StoreError` if the database is unusable (not UTF-8)."""
        try:
            conn = psycopg.connect(self.dsn, connect_timeout=max(1, round(self._connect_timeout_s)),
                                   application_name="racebound-server")
        except psycopg.OperationalError as exc:  # refused, timed out, starting up...
            raise StoreUnavailable(f"cannot open PostgreSQL store {redact(self.dsn)!r}: "
                                   f"{str(exc).strip()}") from exc
        except psycopg.Error as exc:  # e.g. a malformed DSN: retrying cannot help
            raise StoreError(f"cannot open PostgreSQL store {redact(self.dsn)!r}: "
                             f"{str(exc).strip()}") from exc
        try:
            row = conn.execute("SHOW server_encoding").fetchone()
            value = row[0] if row else b"unknown"
            # a SQL_ASCII database hands text back as bytes
            encoding = value.decode("ascii", "replace") if isinstance(value, bytes) else str(value)
            if encoding.upper() not in ("UTF8", "UTF-8"):
                db = conn.info.dbname
                conn.close()
                raise StoreError(
                    f"PostgreSQL database {db!r} ({redact(self.dsn)}) has encoding {encoding}; "
                    "the sample log needs UTF8 (ids and labels are any Unicode, and text "
                    "must read back as sent). Create it with: CREATE DATABASE "
                    f"\"{db}\" ENCODING 'UTF8' TEMPLATE template0")
            conn.execute("SET client_encoding = 'UTF8'")
            conn.execute("SET synchronous_commit = on")
            conn.commit()
        except psycopg.Error as exc:
            conn.close()
            raise StoreUnavailable(f"cannot set up the PostgreSQL store {redact(self.dsn)!r}: "
                                   f"{str(exc).strip()}") from exc
        return conn

    def _create_schema(self, cur: Any) -> None:
        # Transaction-scoped: released by the caller's commit.
        cur.execute("SELECT pg_advisory_xact_lock(%s)", (SCHEMA_LOCK_ID,))
        super()._create_schema(cur)

    def _ensure_connected(self) -> None:
        if self._conn.closed or self._conn.broken:
            self._conn = self._connect()

    def record(self, samples: Sequence[Sample]) -> None:
        if not samples:
            return
        rows = [_to_row(s) for s in samples]
        with self._lock:
            self._ensure_connected()
            try:
                with self._conn.cursor() as cur:
                    cur.executemany(self._insert, rows)
                self._conn.commit()
            except psycopg.Error as exc:
                if not self._conn.broken:
                    self._conn.rollback()
                raise StoreError(f"cannot record {len(rows)} sample(s) in {self.url}: "
                                 f"{str(exc).strip()}") from exc

    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[Any]:
        with self._lock:
            self._ensure_connected()
            try:
                cur = self._conn.cursor()
                cur.execute(self._sql(sql), tuple(args))
                rows = list(cur.fetchall())
                self._conn.rollback()  # end the read transaction: no idle-in-transaction
                return rows
            except psycopg.Error as exc:
                if not self._conn.broken:
                    self._conn.rollback()
                raise StoreError(f"query failed on {self.url}: {str(exc).strip()}") from exc

    def close(self) -> None:
        with self._lock:
            if not self._conn.closed:
                self._conn.close()


__all__ = ["SCHEMA_LOCK_ID", "PostgresStore", "redact"]
