"""A run directory: a manifest plus tables stored as Parquet parts, written atomically.

Layout::

    RUN_DIR/run.json              manifest (what was asked for, model fingerprint)
    RUN_DIR/races/part-00000.parquet      one row per race
    RUN_DIR/features/part-00000.parquet   one row per (race, round)

A chunk is committed by renaming its races part into place *after* its features part:
the races parts are the record of what is done, so a run killed at any moment leaves
either a whole chunk or a features part without its races part (an orphan, deleted on
the next open). Resuming skips every race key already in ``races/``; nothing is added
twice.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any, Iterable, Sequence

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from analysis.errors import RunDirError

_PART = re.compile(r"^part-(\d{5,})\.parquet$")
MANIFEST = "run.json"
TABLES = ("races", "features")
#: Integer columns of the features table that are not features.
FEATURE_ID_COLUMNS = ("key", "scenario", "planner", "rules", "round", "attacker_action",
                      "defender_action")
#: The folder of a run directory that ``racebound campaign`` fills (its explorations).
CAMPAIGN_DIR = "campaign"


class RunDir:
    """Tables of one run; open it with :meth:`open` (creates it) and hold the lock while
    writing (``with run.lock(): ...``)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    @classmethod
    def open(cls, path: str | os.PathLike[str], create: bool = True) -> "RunDir":
        run = cls(path)
        if run.path.exists() and not run.path.is_dir():
            raise RunDirError(f"{run.path} exists and is not a directory")
        if not run.path.exists():
            if not create:
                raise RunDirError(f"{run.path} does not exist")
            run.path.mkdir(parents=True)
        for table in TABLES:
            (run.path / table).mkdir(exist_ok=True)
        return run

    # manifest -----------------------------------------------------------------------

    def manifest(self) -> dict[str, Any]:
        file = self.path / MANIFEST
        if not file.exists():
            return {}
        try:
            data = json.loads(file.read_text())
        except json.JSONDecodeError as exc:
            raise RunDirError(f"{file} is not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise RunDirError(f"{file} must hold a JSON object")
        return data

    def write_manifest(self, data: dict[str, Any]) -> None:
        write_atomic(self.path / MANIFEST, json.dumps(data, indent=2, sort_keys=True))

    # locking ------------------------------------------------------------------------

    def lock(self) -> "_Lock":
        return _Lock(self.path / ".lock")

    # parts --------------------------------------------------------------------------

    def parts(self, table: str) -> dict[int, Path]:
        folder = self.path / table
        found: dict[int, Path] = {}
        if folder.is_dir():
            for entry in folder.iterdir():
                match = _PART.match(entry.name)
                if match:
                    found[int(match.group(1))] = entry
        return dict(sorted(found.items()))

    def clean(self) -> None:
        """Delete leftovers of an interrupted write: temporary files and feature parts
        whose races part never landed."""
        committed = set(self.parts("races"))
        for table in TABLES:
            for entry in (self.path / table).glob("*.tmp"):
                entry.unlink()
        for seq, part in self.parts("features").items():
            if seq not in committed:
                part.unlink()

    def next_part(self) -> int:
        used = [*self.parts("races"), *self.parts("features")]
        return max(used) + 1 if used else 0

    def write_chunk(self, races: pa.Table, features: pa.Table | None = None) -> int:
        """Commit one chunk: features first, then races (the commit marker)."""
        seq = self.next_part()
        name = f"part-{seq:05d}.parquet"
        if features is not None and features.num_rows:
            _atomic_write_table(self.path / "features" / name, features)
        _atomic_write_table(self.path / "races" / name, races)
        return seq

    def completed_keys(self) -> set[str]:
        keys: set[str] = set()
        for part in self.parts("races").values():
            keys.update(pq.read_table(part, columns=["key"]).column("key").to_pylist())
        return keys

    def has(self, table: str) -> bool:
        return bool(self.parts(table))

    def read(self, table: str, columns: Sequence[str] | None = None,
             keys: Iterable[str] | None = None) -> pd.DataFrame:
        """One table as a DataFrame (committed parts only, in write order), optionally
        only some columns and the rows of some race keys."""
        committed = set(self.parts("races"))
        parts = [p for seq, p in self.parts(table).items() if seq in committed]
        if not parts:
            raise RunDirError(f"{self.path} has no {table} table")
        filters = None
        if keys is not None:
            filters = [("key", "in", list(keys))]
        frames = [pq.read_table(p, columns=list(columns) if columns else None,
                                filters=filters) for p in parts]
        return pa.concat_tables(frames, promote_options="default").to_pandas()

    def schema(self, table: str) -> pa.Schema:
        parts = list(self.parts(table).values())
        if not parts:
            raise RunDirError(f"{self.path} has no {table} table")
        return pq.read_schema(parts[0])


class _Lock:
    """An exclusive lock file holding the owner's pid; a stale lock (dead pid) is taken
    over, so a killed run never blocks its own resumption."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self) -> "_Lock":
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                if _alive(self._owner()):
                    raise RunDirError(
                        f"{self.path.parent} is in use by process {self._owner()}") from None
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as handle:
                handle.write(str(os.getpid()))
            return self
        raise RunDirError(f"could not lock {self.path.parent}")

    def __exit__(self, *exc: object) -> None:
        self.path.unlink(missing_ok=True)

    def _owner(self) -> int | None:
        try:
            return int(self.path.read_text().strip())
        except (OSError, ValueError):
            return None


def _alive(pid: int | None) -> bool:
    if pid is None or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _atomic_write_table(path: Path, table: pa.Table) -> None:
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def write_atomic(path: Path, data: bytes | str) -> Path:
    """Write ``data`` beside ``path`` then rename it over ``path``: a reader sees the old
    file or the new one, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)
    return path
