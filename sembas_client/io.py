"""File I/O for records, states and foreign formats; writes are atomic."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from .errors import FormatError
from .formats import SembasResult, to_sample_log, to_sembas_result
from .record import ExplorationRecord

PathLike = str | os.PathLike[str]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json_atomic(path: PathLike, data: Any) -> Path:
    """Write `data` as JSON to a temporary file beside `path`, fsync it, then
    os.replace it onto `path`: readers see the old file or the new one, never half."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        # mkstemp creates the file 0600; give it the mode any new file gets (umask).
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            # dumps, not dump: dump streams through the pure-Python encoder (~10x slower)
            fh.write(json.dumps(data, allow_nan=False))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return target


def read_json(path: PathLike) -> Any:
    """Parse a JSON file; invalid JSON or encoding raises FormatError (with line/col)."""
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except json.JSONDecodeError as exc:
        raise FormatError(f"line {exc.lineno} column {exc.colno}", f"invalid JSON: {exc.msg}",
                          str(path)) from None
    except UnicodeDecodeError as exc:
        raise FormatError("file", f"not UTF-8 text: {exc.reason}", str(path)) from None


def save_record(path: PathLike, record: ExplorationRecord) -> Path:
    return write_json_atomic(path, record.to_json())


def load_record(path: PathLike) -> ExplorationRecord:
    return ExplorationRecord.from_json(read_json(path), str(path))


def save_state(path: PathLike, state: dict[str, Any]) -> Path:
    """Save ``Explorer.to_state()``; resume with ``Explorer.from_state(load_state(path))``."""
    return write_json_atomic(path, state)


def load_state(path: PathLike) -> Any:
    return read_json(path)


def export_sembas_result(path: PathLike, record: ExplorationRecord | SembasResult) -> Path:
    return write_json_atomic(path, to_sembas_result(record))


def export_sample_log(path: PathLike, records: list[ExplorationRecord],
                      descriptions: list[str] | None = None) -> Path:
    return write_json_atomic(path, to_sample_log(records, descriptions))
