"""The sample log: every answered ``run`` is one row, committed before its result is sent.

:class:`SampleStore` is the interface the server needs (record a batch atomically, look
up a cached answer, count, read back, export). :class:`SQLStore` holds all SQL, written
to run unchanged on SQLite and PostgreSQL (only ``?``-placeholders are rewritten and
column types mapped); :class:`SQLiteStore` holds every SQLite specific (WAL, pragmas,
checkpoints); :mod:`server.store_pg` the PostgreSQL ones, and
:func:`server.store_url.open_store` picks the backend from a path or URL.

Features are stored as the bytes of ``np.savez_compressed(**FeatureRecord.to_arrays())``
(float64, lossless, ~15-20 kB per race) when a request asks for them
(``features: true``); :func:`decode_features` reverses it and the export turns them into
columns with the paper's names. The blob is a cache, not the only copy: races are
deterministic, so the export (:func:`server.export.samples_frame`) recomputes the features
of any logged sample whose fingerprint matches the running code (one race, a few ms).
"""

from __future__ import annotations

import io
import json
import os
import sqlite3
import threading
import time
import uuid
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from sim.case import CASE_FIELDS, LEGACY_RULES, RaceCase
from sim.outcome import FIELDS as OUTCOME_FIELDS
from sim.outcome import Outcome

from .errors import StoreError


@dataclass(frozen=True)
class Sample:
    """One logged sample (one row). Times are UTC seconds since the epoch.

    ``case`` is the race asked for (solver resolved): its fields are the row's columns
    of their names, ``features_requested`` for its features flag; a row written before
    rule sets existed reads as :data:`sim.case.LEGACY_RULES` (``RaceCase.from_row``).
    ``cached_from`` is the id of the row whose race answered this request from the log
    (then ``features`` is None here and read from that row); None for a race that ran.
    The row holds the outcome's fields as columns of their names, and its
    classifications as ``cls_*`` columns (derived from the outcome, kept for queries).
    ``cache_key`` is ``case.key(fingerprint)``.
    """

    id: str
    created_at: float
    cache_key: str
    fingerprint: str
    client: str
    request_id: str
    exploration: str | None
    phase: str | None
    case: RaceCase
    decided: tuple[str, ...]
    stopped_early: bool
    outcome: Outcome
    duration_ms: float
    cached_from: str | None = None
    features: bytes | None = None

    @staticmethod
    def new_id() -> str:
        return uuid.uuid4().hex

    @property
    def classifications(self) -> dict[str, bool]:
        return self.outcome.classifications()


def encode_features(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]  # numpy's stub
    return buf.getvalue()


def decode_features(blob: bytes) -> Any:
    """Bytes from :func:`encode_features` -> a ``sim.FeatureRecord``."""
    from sim import FeatureRecord

    with np.load(io.BytesIO(blob), allow_pickle=False) as arrays:
        return FeatureRecord.from_arrays({k: arrays[k] for k in arrays.files})


def replay_case(sample: Sample) -> RaceCase:
    """The race that recomputes a logged sample's features: its case, with features."""
    return sample.case.with_(features=True)


def check_replay(sample: Sample, fingerprint: str) -> None:
    """StoreError unless a replay of ``sample`` that ran under ``fingerprint`` is its
    race: a sample logged by another model or code version cannot be reproduced."""
    if fingerprint != sample.fingerprint:
        raise StoreError(f"sample {sample.id} has no stored features and was logged by "
                         f"another model version (fingerprint {sample.fingerprint}, running "
                         f"code {fingerprint}): its features cannot be recomputed")


# Column name -> portable type; JSON-encoded tuples are stored as TEXT.
_COLUMNS: dict[str, str] = {
    "id": "TEXT PRIMARY KEY", "created_at": "DOUBLE", "cache_key": "TEXT NOT NULL",
    "fingerprint": "TEXT NOT NULL", "client": "TEXT", "request_id": "TEXT",
    "exploration": "TEXT", "phase": "TEXT", "scenario": "TEXT NOT NULL",
    "planner": "TEXT NOT NULL", "solver": "TEXT", "cost_structure": "TEXT NOT NULL",
    "weights": "TEXT NOT NULL", "metrics": "TEXT NOT NULL", "features_requested": "BOOL",
    "cls_pass": "BOOL", "cls_bounds": "BOOL", "cls_collision": "BOOL", "decided": "TEXT",
    "stopped_early": "BOOL", "passed": "BOOL", "out_of_bounds": "BOOL", "collision": "BOOL",
    "min_distance": "DOUBLE", "lead_fraction": "DOUBLE", "realised_costs": "TEXT",
    "adjustments": "INTEGER", "duration_ms": "DOUBLE", "cached_from": "TEXT",
    "features": "BLOB",
    # added with rule sets: rows of older stores read as sim.case.LEGACY_RULES
    "rules": f"TEXT NOT NULL DEFAULT '{LEGACY_RULES}'",
}

#: Columns added after the first schema: (name, DDL type); older stores gain them on open.
_ADDED_COLUMNS = (("rules", _COLUMNS["rules"]),)
_CLASSES = {"cls_pass": "pass", "cls_bounds": "bounds", "cls_collision": "collision"}
_JSON_TUPLES = ("weights", "metrics", "decided", "realised_costs")
_BOOLS = tuple(name for name, t in _COLUMNS.items() if t == "BOOL")
#: The case's fields -> their columns (the features flag: ``features_requested``, as the
#: ``features`` column holds the blob).
_CASE_COLUMNS = {name: "features_requested" if name == "features" else name
                 for name in CASE_FIELDS}
_NAMES = tuple(name for f in fields(Sample)
               for name in ((*_CLASSES, *OUTCOME_FIELDS) if f.name == "outcome"
                            else tuple(_CASE_COLUMNS.values()) if f.name == "case"
                            else (f.name,)))
_SPREAD = frozenset((*_CLASSES, *OUTCOME_FIELDS, *_CASE_COLUMNS.values()))
#: The Sample's own fields that are columns as they are.
_OWN = tuple(n for n in _NAMES if n not in _SPREAD)
assert set(_NAMES) == set(_COLUMNS), "Sample fields and table columns must agree"
#: Column order of every SELECT: the features blob last (it may come from a join).
_SELECTED = tuple(n for n in _NAMES if n != "features") + ("features",)


def _enable_wal(conn: sqlite3.Connection, patience_s: float = 30.0) -> None:
    """Switch to WAL. Several processes opening a new store at once can get "database
    is locked" here at once (SQLite does not wait on its busy handler while another
    connection switches the mode), so that is retried for up to ``patience_s``."""
    deadline, delay = time.monotonic() + patience_s, 0.001
    while True:
        try:
            conn.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(delay)
            delay = min(2 * delay, 0.05)


def _to_row(s: Sample) -> tuple[Any, ...]:
    # Field by field: dataclasses.asdict deep-copies every value (features included).
    d = {n: getattr(s, n) for n in _OWN}
    case = s.case
    d.update({column: getattr(case, name) for name, column in _CASE_COLUMNS.items()})
    d.update(s.outcome.to_wire())
    classes = s.outcome.classifications()
    d.update({column: classes[metric] for column, metric in _CLASSES.items()})
    for k in _JSON_TUPLES:
        d[k] = json.dumps(list(d[k]))
    for k in _BOOLS:
        d[k] = int(d[k])
    return tuple(d[n] for n in _NAMES)


def _from_row(row: Sequence[Any]) -> Sample:
    d = dict(zip(_SELECTED, row))
    for k in _JSON_TUPLES:
        d[k] = tuple(json.loads(d[k]))
    for k in _BOOLS:
        d[k] = bool(d[k])
    if d["features"] is not None:
        d["features"] = bytes(d["features"])
    for column in _CLASSES:
        del d[column]
    d["outcome"] = Outcome(**{n: d.pop(n) for n in OUTCOME_FIELDS})
    d["case"] = RaceCase.from_row({column: d.pop(column)
                                   for column in _CASE_COLUMNS.values()})
    return Sample(**d)


class SampleStore(ABC):
    """What the server and the export need from a sample log. Implementations must make
    :meth:`record` durable (committed) before returning, and be safe to call from one
    thread at a time (the server uses a single store thread)."""

    url: str

    @abstractmethod
    def record(self, samples: Sequence[Sample]) -> None:
        """Insert the samples in one transaction and commit it."""

    @abstractmethod
    def lookup(self, key: str) -> Sample | None:
        """The latest row that ran a race (not itself cached) with this cache key."""

    @abstractmethod
    def get(self, sample_id: str) -> Sample | None: ...

    @abstractmethod
    def count(self) -> int: ...

    @abstractmethod
    def samples(self, exploration: str | None = None) -> Iterator[Sample]:
        """Every row in insertion order; cached rows carry their origin's features."""

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> "SampleStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SQLStore(SampleStore):
    """The portable SQL for a DB-API connection; subclasses connect and map types."""

    placeholder = "?"
    types = {"DOUBLE": "DOUBLE PRECISION", "BOOL": "INTEGER", "BLOB": "BLOB"}
    #: Columns of every SELECT but the features blob (which may come from a join).
    _select = ", ".join(f"s.{n}" for n in _SELECTED[:-1])

    def __init__(self, conn: Any, url: str) -> None:
        self._conn, self.url = conn, url
        self._lock = threading.Lock()  # DB-API connections are not safe across threads
        with self._lock:
            cur = self._conn.cursor()
            self._create_schema(cur)
            self._conn.commit()
        self._insert = self.insert_statement()

    @classmethod
    def insert_statement(cls) -> str:
        marks = ", ".join([cls.placeholder] * len(_NAMES))
        return f"INSERT INTO samples ({', '.join(_NAMES)}) VALUES ({marks})"

    def schema_statements(self) -> list[str]:
        """The portable DDL, idempotent (``IF NOT EXISTS``), in this dialect's types."""
        cols = ", ".join(f"{n} {self._type(t)}" for n, t in _COLUMNS.items())
        return [f"CREATE TABLE IF NOT EXISTS samples ({cols})",
                "CREATE INDEX IF NOT EXISTS samples_cache_key ON samples (cache_key)",
                "CREATE INDEX IF NOT EXISTS samples_exploration ON samples (exploration)"]

    def _create_schema(self, cur: Any) -> None:
        """Run :meth:`schema_statements` in the open transaction (committed by the
        caller), then migrate an older table (adds the ``rules`` column; its rows read
        as ``sim.case.LEGACY_RULES``). Backends where concurrent ``IF NOT EXISTS`` can still
        collide serialise this with a lock first."""
        for statement in self.schema_statements():
            cur.execute(statement)
        cur.execute("SELECT * FROM samples LIMIT 0")
        present = {column[0] for column in cur.description}
        for name, portable in _ADDED_COLUMNS:
            if name not in present:
                cur.execute(f"ALTER TABLE samples ADD COLUMN {name} {self._type(portable)}")

    def _type(self, portable: str) -> str:
        for key, real in self.types.items():
            portable = portable.replace(key, real) if portable.startswith(key) else portable
        return portable

    def _sql(self, text: str) -> str:
        return text.replace("?", self.placeholder)

    def record(self, samples: Sequence[Sample]) -> None:
        if samples:
            with self._lock:
                self.write(self._conn, self._insert, samples)

    @staticmethod
    def write(conn: Any, insert: str, samples: Sequence[Sample]) -> None:
        """Insert ``samples`` with ``conn`` and commit, or roll back and raise StoreError."""
        rows = [_to_row(s) for s in samples]
        try:
            conn.cursor().executemany(insert, rows)
            conn.commit()
        except (sqlite3.Error, ValueError) as exc:  # ValueError: unencodable text
            conn.rollback()
            raise StoreError(f"cannot record {len(rows)} sample(s): {exc}") from exc

    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[Any]:
        with self._lock:
            cur = self._conn.cursor()
            cur.execute(self._sql(sql), tuple(args))
            return list(cur.fetchall())

    def _features_sql(self) -> str:
        return (f"SELECT {self._select}, COALESCE(s.features, o.features) FROM samples s "
                "LEFT JOIN samples o ON s.cached_from = o.id")

    def lookup(self, key: str) -> Sample | None:
        rows = self._query(f"SELECT {self._select}, s.features FROM samples s "
                           "WHERE s.cache_key = ? AND s.cached_from IS NULL "
                           "ORDER BY s.created_at DESC LIMIT 1", (key,))
        return _from_row(rows[0]) if rows else None

    def get(self, sample_id: str) -> Sample | None:
        rows = self._query(self._features_sql() + " WHERE s.id = ?", (sample_id,))
        return _from_row(rows[0]) if rows else None

    def count(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM samples")[0][0])

    def samples(self, exploration: str | None = None) -> Iterator[Sample]:
        where, args = ("", ()) if exploration is None else (" WHERE s.exploration = ?",
                                                            (exploration,))
        for row in self._query(self._features_sql() + where + " ORDER BY s.created_at, s.id",
                               args):
            yield _from_row(row)

    def close(self) -> None:
        with self._lock:
            self._conn.close()


class SQLiteStore(SQLStore):
    """SQLite in WAL mode; readers never block the writer.

    ``synchronous="NORMAL"`` (default): a committed row survives the process being
    killed (the WAL is written before commit returns) but the last commits may be lost
    on an OS crash or power cut; ``"FULL"`` also fsyncs the WAL at every commit
    (survives power loss; costs ~0.5-1 ms per commit here, amortised by group commit).
    """

    def __init__(self, path: str | os.PathLike[str], synchronous: str = "NORMAL") -> None:
        if synchronous.upper() not in ("NORMAL", "FULL"):
            raise StoreError(f"synchronous must be NORMAL or FULL, got {synchronous!r}")
        self.synchronous = synchronous = synchronous.upper()
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            conn = sqlite3.connect(self.path, check_same_thread=False, timeout=30.0,
                                   isolation_level="DEFERRED")
            _enable_wal(conn)
            conn.execute(f"PRAGMA synchronous={synchronous}")
            conn.execute("PRAGMA busy_timeout=30000")
        except (OSError, sqlite3.Error) as exc:
            raise StoreError(f"cannot open SQLite store {str(path)!r}: {exc}") from exc
        super().__init__(conn, f"sqlite:///{self.path}")

    def checkpoint(self) -> None:
        """Copy the WAL into the database file as far as readers allow, without waiting
        (SQLite's own automatic checkpoint, for connections that turned it off)."""
        self._query("PRAGMA wal_checkpoint(PASSIVE)")

    def close(self) -> None:
        with self._lock:
            try:
                self._conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            except sqlite3.Error:
                pass  # another process may hold the database; the WAL stays valid
            self._conn.close()


__all__ = ["SQLStore", "SQLiteStore", "Sample", "SampleStore", "check_replay",
           "decode_features", "encode_features", "replay_case"]
