"""Thin asyncio TCP glue: connect to a SEMBAS listener as its function under test."""

from __future__ import annotations

import asyncio
import inspect
import logging
import os
from collections import deque
from collections.abc import Awaitable, Callable
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..domain import Domain
from ..errors import InvalidInputError
from ..io import write_json_atomic
from ..structs import FloatArray
from .protocol import (
    BridgeMode,
    Ended,
    EndReason,
    Event,
    RequestReceived,
    SembasProtocol,
)
from .record import BridgeRecord, BridgeRecorder

log = logging.getLogger(__name__)

BridgeClassifier = Callable[[FloatArray], bool] | Callable[[FloatArray], Awaitable[bool]]


@dataclass(frozen=True)
class BridgeLimits:
    """Every bound the bridge enforces, in seconds and bytes."""

    connect_timeout_s: float = 10.0
    read_timeout_s: float = 120.0
    """Longest silence from SEMBAS while we wait for its next message."""
    classify_timeout_s: float | None = None
    """Longest one classification may take (None: unbounded)."""
    close_timeout_s: float = 2.0
    max_line_bytes: int = 256

    def __post_init__(self) -> None:
        for name in ("connect_timeout_s", "read_timeout_s", "close_timeout_s"):
            if not getattr(self, name) > 0:
                raise InvalidInputError(f"{name} must be > 0 seconds")
        if self.classify_timeout_s is not None and not self.classify_timeout_s > 0:
            raise InvalidInputError("classify_timeout_s must be > 0 seconds or None")
        if self.max_line_bytes < 8:
            raise InvalidInputError("max_line_bytes must be >= 8")


@dataclass(frozen=True, eq=False)
class BridgeResult:
    reason: EndReason
    message: str
    record: BridgeRecord
    record_path: Path | None

    @property
    def clean_end(self) -> bool:
        """True when SEMBAS ended the session with END."""
        return self.reason is EndReason.END


class _ClassifierFailed(Exception):
    pass


async def run_bridge(host: str, port: int, dims: int, classifier: BridgeClassifier,
                     mode: BridgeMode | str = "plain", *, domain: Domain | None = None,
                     limits: BridgeLimits | None = None, record_path: str | os.PathLike[str]
                     | None = None, description: str = "",
                     on_event: Callable[[Event], None] | None = None) -> BridgeResult:
    """Serve SEMBAS at host:port as its classifier until the session ends.

    `classifier` receives each request as a normalised point in [0, 1]^dims and
    returns a bool (sync callables run in a worker thread; async ones are
    awaited). Compose with ``domain.to_weights`` to evaluate in weight units.
    Every way the session can end (END, closed socket, short read, dimension
    mismatch, protocol garbage, timeouts, a failing classifier) returns a
    BridgeResult with a reason and message, after the record was saved to
    `record_path` (atomically) when given; nothing is raised for them.
    """
    mode = BridgeMode(mode)
    limits = limits or BridgeLimits()
    domain = domain or Domain.default_for(dims)
    if domain.dims != dims:
        raise InvalidInputError(f"domain has {domain.dims} dimensions, dims is {dims}")
    protocol = SembasProtocol(dims, mode, limits.max_line_bytes)
    recorder = BridgeRecorder()
    classify = _as_async(classifier, limits.classify_timeout_s)
    ended: Ended | None = None
    writer: asyncio.StreamWriter | None = None
    try:
        try:
            reader, connected = await asyncio.wait_for(asyncio.open_connection(host, port),
                                                       limits.connect_timeout_s)
            writer = connected
        except (TimeoutError, OSError) as exc:
            ended = Ended(EndReason.CONNECT_FAILED,
                          f"cannot connect to SEMBAS at {host}:{port}: {exc or 'timeout'}")
        else:
            try:
                ended = await _session(reader, connected, protocol, recorder, classify, limits,
                                       on_event)
            except Exception as exc:  # a bug of ours must still end with a saved record
                log.debug("bridge session failed", exc_info=True)
                ended = Ended(EndReason.INTERNAL_ERROR,
                              f"internal error: {type(exc).__name__}: {exc}")
    except asyncio.CancelledError:
        ended = Ended(EndReason.CANCELLED, "the bridge was cancelled")
        raise
    finally:
        if writer is not None:
            writer.close()
            with suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), limits.close_timeout_s)
        if ended is None:
            ended = Ended(EndReason.INTERNAL_ERROR, "the bridge stopped unexpectedly")
        record = BridgeRecord(host, port, dims, mode, domain, ended.reason, ended.message,
                              tuple(recorder.explorations), description)
        saved = None
        if record_path is not None:
            saved = write_json_atomic(record_path, record.to_json())
    return BridgeResult(ended.reason, ended.message, record, saved)


async def _session(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                   protocol: SembasProtocol, recorder: BridgeRecorder,
                   classify: Callable[[FloatArray], Awaitable[bool]], limits: BridgeLimits,
                   on_event: Callable[[Event], None] | None) -> Ended:
    async def flush() -> None:
        data = protocol.data_to_send()
        if data:
            writer.write(data)
            await writer.drain()

    try:
        await flush()
        pending: deque[Event] = deque()
        while True:
            while pending:
                event = pending.popleft()
                if on_event is not None:
                    on_event(event)
                if isinstance(event, Ended):
                    return event
                if isinstance(event, RequestReceived):
                    try:
                        cls = await classify(event.point)
                    except _ClassifierFailed as exc:
                        return Ended(EndReason.CLASSIFIER_ERROR, str(exc))
                    recorder.add(event.point, cls, event.phase)
                    pending.extend(protocol.send_class(cls))
                await flush()
            try:
                data = await asyncio.wait_for(reader.read(65536), limits.read_timeout_s)
            except TimeoutError:
                return Ended(EndReason.TIMEOUT, f"SEMBAS sent nothing for "
                             f"{limits.read_timeout_s} s after {protocol.requests} requests")
            pending.extend(protocol.receive_data(data) if data else protocol.receive_eof())
            if data:
                await flush()  # e.g. CONT, which comes with no event of its own
    except (ConnectionError, OSError) as exc:
        return Ended(EndReason.CONNECTION_CLOSED, f"connection lost: {exc!r}")


def _as_async(classifier: BridgeClassifier, timeout: float | None
              ) -> Callable[[FloatArray], Awaitable[bool]]:
    is_async = inspect.iscoroutinefunction(classifier) or inspect.iscoroutinefunction(
        type(classifier).__call__)  # an object whose __call__ is a coroutine function

    async def call(point: FloatArray) -> bool:
        try:
            if is_async:
                result: Any = await asyncio.wait_for(classifier(point), timeout)  # type: ignore[arg-type]
            else:
                result = await asyncio.wait_for(asyncio.to_thread(classifier, point), timeout)
        except TimeoutError:
            raise _ClassifierFailed(f"classifier took longer than {timeout} s") from None
        except Exception as exc:  # the classifier is foreign code: report, never crash
            log.debug("classifier raised", exc_info=True)
            raise _ClassifierFailed(f"classifier raised {type(exc).__name__}: {exc}") from None
        if not isinstance(result, (bool, np.bool_)):
            raise _ClassifierFailed(f"classifier returned {result!r}, not a bool; "
                                    "nothing was sent to SEMBAS")
        return bool(result)

    return call
