"""Where the viewer's data comes from: a sample store opened read-only, and the exploration
records a run directory holds. This is the viewer's only I/O besides the HTTP transport.

The store is never written: SQLite is opened through a ``mode=ro`` URI (no schema is
created, no journal mode set), PostgreSQL in a read-only session whose every read is its
own transaction. New rows are fetched incrementally: by ``rowid`` on SQLite (rowids grow
in commit order there, writers being serialised), and by a ``created_at`` window with
de-duplication on PostgreSQL (several servers may commit slightly out of time order).
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from analysis.errors import BadStore

#: The columns the viewer reads (never the feature blobs in bulk).
LIGHT_COLUMNS = ("id", "created_at", "exploration", "phase", "scenario", "planner", "solver",
                 "cost_structure", "weights", "metrics", "cls_pass", "cls_bounds",
                 "cls_collision", "passed", "out_of_bounds", "collision", "min_distance",
                 "fingerprint", "cached_from")
#: Optional columns: read when the store has them (``rules`` arrived with rule sets).
OPTIONAL_COLUMNS = ("rules",)
#: How far back (s) PostgreSQL polls look, for rows committed after a later-stamped one.
PG_LAG_S = 30.0


@dataclass(frozen=True)
class Rows:
    """A batch of rows: column names and one tuple per row (weights/metrics decoded)."""

    columns: tuple[str, ...]
    rows: list[tuple[Any, ...]]


class StoreSource:
    """A racebound sample store, read-only. Raises :class:`BadStore` with a
    message a user can act on (missing file, not SQLite, not a racebound store, server
    unreachable)."""

    url: str
    backend: str
    columns: tuple[str, ...]

    def fetch_new(self) -> Rows:
        """Rows committed since the previous call (all rows on the first call)."""
        raise NotImplementedError

    def fetch_sample(self, sample_id: str) -> dict[str, Any] | None:
        """Every column of one row (features from the row it was cached from), or None."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    @property
    def has_rules(self) -> bool:
        return "rules" in self.columns


def open_source(target: str | os.PathLike[str]) -> StoreSource:
    """A path or ``sqlite:///path`` -> SQLite; ``postgresql://`` -> PostgreSQL."""
    from server import StoreError
    from server.store_url import parse_store_url

    try:
        url = parse_store_url(target)
    except StoreError as exc:
        raise BadStore(str(exc)) from None
    if url.dsn is not None:
        return PostgresSource(url.dsn)
    assert url.path is not None
    return SQLiteSource(Path(url.path))


def _decode_all(columns: Sequence[str], raw: Sequence[Sequence[Any]]) -> list[tuple[Any, ...]]:
    """Rows with their JSON ``weights`` and ``metrics`` decoded: the weights of all rows
    in one ``json.loads`` (per-row calls dominate reading 100,000 rows), metrics memoised
    (an exploration repeats one list)."""
    if not raw:
        return []
    wi, mi = columns.index("weights"), columns.index("metrics")
    weights = json.loads("[" + ",".join(r[wi] or "[]" for r in raw) + "]")
    memo: dict[str, tuple[Any, ...]] = {}
    out = []
    for r, w in zip(raw, weights):
        row = list(r)
        m = row[mi] or "[]"
        if m not in memo:
            memo[m] = tuple(json.loads(m))
        row[wi], row[mi] = tuple(w), memo[m]
        out.append(tuple(row))
    return out


def _check_columns(found: set[str], where: str) -> tuple[str, ...]:
    if not found:
        raise BadStore(f"{where} is not a racebound sample store (no samples table)")
    missing = [c for c in LIGHT_COLUMNS if c not in found]
    if missing:
        raise BadStore(f"{where} is not a racebound sample store (its samples table "
                               f"lacks {', '.join(missing)})")
    return LIGHT_COLUMNS + tuple(c for c in OPTIONAL_COLUMNS if c in found)


class SQLiteSource(StoreSource):
    backend = "sqlite"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.url = f"sqlite:///{path}"
        if not path.exists():
            raise BadStore(f"no sample store at {path}")
        if not path.is_file():
            raise BadStore(f"{path} is not a file (a sample store is a SQLite file)")
        try:
            # mode=ro: SQLite itself refuses every write through this connection.
            self._conn = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True,
                                         check_same_thread=False, timeout=10.0)
            self._conn.execute("PRAGMA busy_timeout=10000")
            found = {r[1] for r in self._conn.execute("PRAGMA table_info(samples)")}
        except sqlite3.DatabaseError as exc:
            raise BadStore(f"{path} is not a SQLite database ({exc})") from None
        except sqlite3.Error as exc:
            raise BadStore(f"cannot open {path} read-only: {exc}") from None
        self.columns = _check_columns(found, str(path))
        self._lock = threading.Lock()
        self._last_rowid = 0
        self._select = ", ".join(self.columns)

    def _query(self, sql: str, args: Sequence[Any]) -> list[Any]:
        with self._lock:
            try:
                return self._conn.execute(sql, tuple(args)).fetchall()
            except sqlite3.Error as exc:
                raise BadStore(f"cannot read {self.path}: {exc}") from None

    def fetch_new(self) -> Rows:
        raw = self._query(f"SELECT rowid, {self._select} FROM samples WHERE rowid > ? "
                          "ORDER BY rowid", (self._last_rowid,))
        if raw:
            self._last_rowid = int(raw[-1][0])
        return Rows(self.columns, _decode_all(self.columns, [r[1:] for r in raw]))

    def fetch_sample(self, sample_id: str) -> dict[str, Any] | None:
        rows = self._query("SELECT s.*, o.features FROM samples s LEFT JOIN samples o "
                           "ON s.cached_from = o.id WHERE s.id = ?", (sample_id,))
        if not rows:
            return None
        with self._lock:
            names = [d[0] for d in self._conn.execute(
                "SELECT s.*, o.features FROM samples s LEFT JOIN samples o "
                "ON s.cached_from = o.id LIMIT 0").description]
        row = dict(zip(names[:-1], rows[0][:-1]))
        if row.get("features") is None:
            row["features"] = rows[0][-1]
        return row

    def close(self) -> None:
        with self._lock:
            self._conn.close()


class PostgresSource(StoreSource):
    backend = "postgresql"

    def __init__(self, dsn: str) -> None:
        import psycopg

        from server.store_pg import redact

        self._psycopg = psycopg
        self.dsn, self.url = dsn, redact(dsn)
        self._lock = threading.Lock()
        self._conn = self._connect()
        rows = self._query("SELECT column_name FROM information_schema.columns WHERE "
                           "table_name = 'samples' AND table_schema = current_schema()", ())
        self.columns = _check_columns({r[0] for r in rows}, self.url)
        self._select = ", ".join(self.columns)
        self._seen: set[str] = set()
        self._since: float | None = None

    def _connect(self) -> Any:
        psycopg = self._psycopg
        try:
            conn = psycopg.connect(self.dsn, connect_timeout=10,
                                   application_name="racebound-view")
            conn.read_only = True  # every transaction of this session is READ ONLY
        except psycopg.Error as exc:
            raise BadStore(f"cannot open PostgreSQL store {self.url!r}: "
                                   f"{str(exc).strip()}") from None
        return conn

    def _query(self, sql: str, args: Sequence[Any]) -> list[Any]:
        return self._query_named(sql, args)[0]

    def _query_named(self, sql: str, args: Sequence[Any]) -> tuple[list[Any], list[str]]:
        """Rows and column names of one read-only transaction."""
        psycopg = self._psycopg
        with self._lock:
            try:
                if self._conn.closed or self._conn.broken:
                    self._conn = self._connect()
                cur = self._conn.cursor()
                cur.execute(sql, tuple(args))
                names = [d[0] for d in cur.description or ()]
                rows = list(cur.fetchall())
                self._conn.rollback()  # end the read-only transaction
                return rows, names
            except psycopg.Error as exc:
                if not self._conn.broken:
                    self._conn.rollback()
                raise BadStore(f"cannot read {self.url}: {str(exc).strip()}") from None

    def fetch_new(self) -> Rows:
        if self._since is None:
            raw = self._query(f"SELECT {self._select} FROM samples ORDER BY created_at, id", ())
        else:
            raw = self._query(f"SELECT {self._select} FROM samples WHERE created_at >= %s "
                              "ORDER BY created_at, id", (self._since - PG_LAG_S,))
        fresh = [r for r in raw if r[0] not in self._seen]
        self._seen.update(r[0] for r in fresh)
        if raw:
            latest = max(float(r[1]) for r in raw)
            self._since = latest if self._since is None else max(self._since, latest)
        elif self._since is None:
            self._since = 0.0
        return Rows(self.columns, _decode_all(self.columns, fresh))

    def fetch_sample(self, sample_id: str) -> dict[str, Any] | None:
        rows, names = self._query_named(
            "SELECT s.*, o.features AS origin_features FROM samples s LEFT JOIN samples o "
            "ON s.cached_from = o.id WHERE s.id = %s", (sample_id,))
        if not rows:
            return None
        row = dict(zip(names, rows[0]))
        if row.get("features") is None:
            row["features"] = row.get("origin_features")
        row.pop("origin_features", None)
        return row

    def close(self) -> None:
        with self._lock:
            if not self._conn.closed:
                self._conn.close()


# ------------------------------------------------------------------ run directories

@dataclass(frozen=True)
class RecordFile:
    """One exploration record found in a run directory, with the race it explored."""

    name: str
    path: Path
    record: Any  # sembas_client.record.ExplorationRecord
    scenario: str | None
    planner: str | None
    metric: str | None
    mtime: float


class RunDirRecords:
    """The exploration records under a run directory (``racebound explore --out`` and
    ``racebound campaign`` layouts), re-read when a file changes. A record that cannot be
    parsed is reported in :attr:`problems`, not raised: it may be mid-replacement."""

    def __init__(self, run_dir: Path | None) -> None:
        self.run_dir = run_dir
        self._cache: dict[Path, RecordFile] = {}
        self.problems: dict[str, str] = {}

    def files(self) -> list[Path]:
        if self.run_dir is None or not self.run_dir.is_dir():
            return []
        found = []
        for folder in (self.run_dir, self.run_dir / "campaign" / "explorations"):
            if folder.is_dir():
                found.extend(sorted(folder.glob("*.exploration.json")))
        return found

    def scan(self) -> dict[str, RecordFile]:
        from sembas_client.errors import SembasError
        from sembas_client.record import ExplorationRecord

        out: dict[str, RecordFile] = {}
        for path in self.files():
            try:
                mtime = path.stat().st_mtime
            except OSError:
                continue
            cached = self._cache.get(path)
            if cached is None or cached.mtime != mtime:
                name = path.name[: -len(".exploration.json")]
                try:
                    record = ExplorationRecord.from_json(json.loads(path.read_text()), str(path))
                except (OSError, ValueError, SembasError) as exc:
                    self.problems[str(path)] = str(exc)
                    continue
                self.problems.pop(str(path), None)
                spec = _meta_spec(path.with_name(f"{name}.meta.json"))
                cached = RecordFile(name, path, record, spec.get("scenario"),
                                    spec.get("planner"), spec.get("metric"), mtime)
                self._cache[path] = cached
            out[cached.name] = cached
        return out


def _meta_spec(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    spec = data.get("spec") if isinstance(data, dict) else None
    return spec if isinstance(spec, dict) else {}


def default_store(run_dir: Path) -> Path:
    """The store ``explore --out RUN_DIR`` or ``campaign RUN_DIR`` writes (the first that
    exists; else the explore layout's, which may appear once an exploration starts)."""
    for candidate in (run_dir / "samples.sqlite",
                      run_dir / "campaign" / "explorations" / "samples.sqlite"):
        if candidate.exists():
            return candidate
    return run_dir / "samples.sqlite"
