"""The sample store seen from the event loop: calls run on one dedicated store thread,
records are group-committed, and on a file-backed SQLite store look-ups and commits run
on the loop itself whenever they need not wait."""

from __future__ import annotations

import asyncio
import contextlib
import sqlite3
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, Sequence

from .errors import StoreError, StoreUnavailable
from .logs import log_task_failure
from .store import Sample, SampleStore, SQLiteStore, SQLStore

class NotNow:
    """The marker of a look-up that cannot be done on the loop (:data:`NOT_NOW`)."""


NOT_NOW = NotNow()

#: Samples committed on the loop between two WAL checkpoints on the store thread (a
#: commit of one sample appends ~5 pages: about SQLite's own 1000-page default).
CHECKPOINT_EVERY = 200


class AsyncStore:
    """Runs store calls on one dedicated thread, so the event loop never waits for
    SQLite. Concurrent :meth:`record` calls are group-committed: whatever queued while
    a commit ran goes into the next transaction, and each caller resumes only after its
    row is committed (a batch that fails is retried sample by sample, so only the
    samples that cannot be stored fail).

    On a file-backed SQLite store with ``synchronous=NORMAL`` (no fsync per commit) a
    second connection does the work on the loop itself, because a thread hand-off costs
    more CPU than the work (~250 us against ~60 us for a commit, ~10 us for a look-up):
    it never waits for a lock (busy timeout 0) and never checkpoints (the store thread
    does, after every :data:`CHECKPOINT_EVERY` samples). When it would have to wait (another
    connection or process is writing, or WAL recovery), the call goes to the store
    thread as on other backends; a write failure is the caller's :class:`StoreError`
    as there."""

    def __init__(self, store: SampleStore, checkpoint_every: int = CHECKPOINT_EVERY) -> None:
        self.store = store
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="racebound-store")
        self._pending: list[tuple[Sample, asyncio.Future[None]]] = []
        self._flusher: asyncio.Task[None] | None = None
        self._commit_now = asyncio.Event()  # ends a lingering flusher's wait
        self._local = _loop_connection(store)
        self._checkpoint_every, self._uncheckpointed = checkpoint_every, 0

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self._thread, fn, *args)

    def lookup_now(self, key: str) -> Sample | None | NotNow:
        """The look-up done on the loop when it need not wait (a file-backed SQLite
        store): the sample or None; :data:`NOT_NOW` when it has to go to the store
        thread (:meth:`lookup`)."""
        if self._local is not None:
            try:
                return self._local.lookup(key)
            except sqlite3.Error:
                pass  # busy (e.g. WAL recovery by another process): use the store thread
        return NOT_NOW

    async def lookup(self, key: str) -> Sample | None:
        hit = self.lookup_now(key)
        if not isinstance(hit, NotNow):
            return hit
        return await self.call(self.store.lookup, key)  # type: ignore[no-any-return]

    def record_soon(self, sample: Sample, linger_s: float = 0.0) -> asyncio.Future[None] | None:
        """Commit ``sample``: None when it is committed already (on the loop, nothing
        queued before it), else a future that completes once it is (or fails with
        StoreError); StoreError at once if the commit on the loop fails. ``linger_s``:
        the caller expects more samples soon, and the commit may wait up to this long
        for them, so that one transaction holds several (a commit costs about ten page
        writes and lock calls whatever it holds). Cancelling the future does not cancel
        the commit."""
        if linger_s <= 0 and self._flusher is None and self._record_on_loop([sample]):
            return None  # nothing queued before it: committed at once
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        # A caller that stopped waiting (its client left) never reads the outcome:
        # retrieve it here so a failed commit is never an unretrieved exception.
        fut.add_done_callback(lambda f: f.cancelled() or f.exception())
        self._pending.append((sample, fut))
        if self._flusher is None:
            self._flusher = asyncio.create_task(self._flush(linger_s), name="store flush")
            self._flusher.add_done_callback(log_task_failure)
        elif linger_s <= 0:
            self._commit_now.set()  # a lingering flusher: this one may not wait
        return fut

    async def record(self, sample: Sample, linger_s: float = 0.0) -> None:
        """Return once ``sample`` is committed; StoreError if it cannot be (see
        :meth:`record_soon`)."""
        fut = self.record_soon(sample, linger_s)
        if fut is not None:
            await asyncio.shield(fut)  # a cancelled caller does not cancel the commit

    def _record_on_loop(self, samples: Sequence[Sample]) -> bool:
        """Commit ``samples`` on the loop: True if done, False if that would wait or a
        checkpoint is due (the caller uses the store thread). Raises StoreError as
        ``SampleStore.record``."""
        local = self._local
        if local is None or not local.writable or self._uncheckpointed >= self._checkpoint_every:
            return False
        try:
            local.record(samples)
        except _Busy:
            return False
        self._uncheckpointed += len(samples)
        return True

    def _record_and_checkpoint(self, samples: Sequence[Sample]) -> None:
        """On the store thread: commit, then copy the WAL into the database file. Nothing
        is written on the loop meanwhile (the batches queue), so the checkpoint completes
        unless another process reads an old snapshot, and the next commit restarts the
        WAL from its beginning instead of growing it."""
        assert isinstance(self.store, SQLiteStore)
        self.store.record(samples)
        self.store.checkpoint()

    async def _commit(self, samples: Sequence[Sample]) -> None:
        if not self._record_on_loop(samples):
            if self._uncheckpointed >= self._checkpoint_every:
                await self.call(self._record_and_checkpoint, samples)
                self._uncheckpointed = 0
            else:
                await self.call(self.store.record, samples)

    async def _flush(self, linger_s: float = 0.0) -> None:
        try:
            if linger_s > 0:
                self._commit_now.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(linger_s):
                        await self._commit_now.wait()
            while self._pending:
                batch, self._pending = self._pending, []
                try:
                    await self._commit([s for s, _ in batch])
                    outcomes: list[Exception | None] = [None] * len(batch)
                except Exception as exc:  # deliberate: the callers get the failure
                    outcomes = await self._one_by_one([s for s, _ in batch], exc)
                for (_, fut), failure in zip(batch, outcomes):
                    if fut.done():
                        continue
                    if failure is None:
                        fut.set_result(None)
                    else:
                        fut.set_exception(failure)
        finally:
            self._flusher = None

    async def _one_by_one(self, samples: list[Sample], failure: Exception
                          ) -> list[Exception | None]:
        """After ``samples`` failed as one transaction: commit them one by one, so a
        sample that cannot be stored fails alone; once the store is unreachable, the
        rest fail with that at once. Each sample's failure, or None."""
        outcomes: list[Exception | None] = []
        for sample in samples:
            if len(samples) == 1 or isinstance(failure, StoreUnavailable):
                outcomes.append(failure)
                continue
            try:
                await self._commit([sample])
                outcomes.append(None)
            except Exception as exc:  # deliberate: handed to this sample's caller
                outcomes.append(exc)
                failure = exc
        return outcomes

    async def close(self) -> None:
        if self._flusher is not None:
            await self._flusher
        if self._local is not None:
            local, self._local = self._local, None
            with contextlib.suppress(sqlite3.Error):
                local.close()
        await self.call(self.store.close)
        self._thread.shutdown(wait=True)


def _loop_connection(store: SampleStore) -> _LoopConnection | None:
    """A second, never-waiting connection to a file-backed SQLite store, or None;
    read-only unless the store commits without fsync (``synchronous=NORMAL``)."""
    if type(store) is not SQLiteStore or str(store.path) in ("", ":memory:"):
        return None
    writable = store.synchronous == "NORMAL"
    try:
        conn = sqlite3.connect(store.path, check_same_thread=False, timeout=0.0,
                               isolation_level=None)
        if writable:
            conn.execute("PRAGMA synchronous=NORMAL")
            conn.execute("PRAGMA wal_autocheckpoint=0")  # checkpoints: the store thread
        else:
            conn.execute("PRAGMA query_only=ON")
        return _LoopConnection(conn, store.url, writable)
    except sqlite3.Error:
        return None


class _Busy(Exception):
    """The loop connection would have to wait for a lock."""


class _LoopConnection(SQLStore):
    """:class:`SQLStore`'s queries on the loop's connection (no schema creation); its
    :meth:`record` raises :class:`_Busy` rather than wait."""

    def __init__(self, conn: sqlite3.Connection, url: str, writable: bool) -> None:
        self._conn, self.url, self.writable = conn, url, writable
        self._lock = threading.Lock()
        self._insert = self.insert_statement()

    def record(self, samples: Sequence[Sample]) -> None:
        conn = self._conn
        try:
            conn.execute("BEGIN IMMEDIATE")  # takes the write lock now, or fails at once
            SQLStore.write(conn, self._insert, samples)
        except (sqlite3.Error, StoreError) as exc:
            cause = exc.__cause__ if isinstance(exc, StoreError) else exc
            code = getattr(cause, "sqlite_errorcode", None) or 0  # None: not from SQLite
            if code & 0xFF in (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED):
                raise _Busy() from None  # rolled back: the store thread will wait
            if isinstance(exc, StoreError):
                raise
            raise StoreError(f"cannot record {len(samples)} sample(s): {exc}") from exc
        finally:
            if conn.in_transaction:  # whatever failed before the commit
                with contextlib.suppress(sqlite3.Error):
                    conn.execute("ROLLBACK")


__all__ = ["NOT_NOW", "AsyncStore", "NotNow"]
