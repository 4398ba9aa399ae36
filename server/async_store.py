"""The sample store seen from the event loop: calls run on one dedicated store thread,
records are group-committed, SQLite cache look-ups read on the loop itself."""

from __future__ import annotations

import asyncio
import contextlib
import sqlite3
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

from .logs import log_task_failure
from .store import _SELECTED, Sample, SampleStore, SQLiteStore, SQLStore


class AsyncStore:
    """Runs store calls on one dedicated thread, so the event loop never blocks on
    SQLite. Concurrent :meth:`record` calls are group-committed: whatever queued while
    a commit ran goes into the next transaction, and each caller resumes only after its
    row is committed.

    On SQLite, :meth:`lookup` reads through a second, read-only connection on the loop
    itself (WAL readers never wait for the writer; an indexed look-up takes tens of
    microseconds, less than a thread hand-off); should that reader ever be busy, the
    look-up goes to the store thread as on other backends."""

    def __init__(self, store: SampleStore) -> None:
        self.store = store
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="racebound-store")
        self._pending: list[tuple[Sample, asyncio.Future[None]]] = []
        self._flusher: asyncio.Task[None] | None = None
        self._reader = _sqlite_reader(store)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self._thread, fn, *args)

    async def lookup(self, key: str) -> Sample | None:
        if self._reader is not None:
            try:
                return self._reader.lookup(key)
            except sqlite3.Error:
                pass  # busy (e.g. WAL recovery by another process): use the store thread
        return await self.call(self.store.lookup, key)

    async def record(self, sample: Sample) -> None:
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        # A caller cancelled while waiting (its client left) never reads the outcome:
        # retrieve it here so a failed commit is never an unretrieved exception.
        fut.add_done_callback(lambda f: f.cancelled() or f.exception())
        self._pending.append((sample, fut))
        if self._flusher is None:
            self._flusher = asyncio.create_task(self._flush(), name="store flush")
            self._flusher.add_done_callback(log_task_failure)
        await asyncio.shield(fut)  # a cancelled caller does not cancel the commit

    async def _flush(self) -> None:
        try:
            while self._pending:
                batch, self._pending = self._pending, []
                try:
                    await self.call(self.store.record, [s for s, _ in batch])
                except Exception as exc:  # deliberate: every waiting caller gets the failure
                    for _, fut in batch:
                        if not fut.done():
                            fut.set_exception(exc)
                else:
                    for _, fut in batch:
                        if not fut.done():
                            fut.set_result(None)
        finally:
            self._flusher = None

    async def close(self) -> None:
        if self._flusher is not None:
            await self._flusher
        if self._reader is not None:
            reader, self._reader = self._reader, None
            with contextlib.suppress(sqlite3.Error):
                reader.close()
        await self.call(self.store.close)
        self._thread.shutdown(wait=True)


def _sqlite_reader(store: SampleStore) -> SQLStore | None:
    """A read-only second connection to a file-backed SQLite store, or None."""
    if type(store) is not SQLiteStore or str(store.path) in ("", ":memory:"):
        return None
    try:
        conn = sqlite3.connect(store.path, check_same_thread=False, timeout=0.0,
                               isolation_level=None)
        conn.execute("PRAGMA query_only=ON")
        return _Reader(conn, store.url)
    except sqlite3.Error:
        return None


class _Reader(SQLStore):
    """:class:`SQLStore`'s queries on a read-only connection (no schema creation)."""

    def __init__(self, conn: Any, url: str) -> None:
        self._conn, self.url = conn, url
        self._lock = threading.Lock()
        self._select = ", ".join(f"s.{n}" for n in _SELECTED[:-1])

    def record(self, samples: Any) -> None:
        raise sqlite3.OperationalError("read-only connection")


__all__ = ["AsyncStore"]
