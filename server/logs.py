"""Structured logging: one JSON object per line, fields passed as ``extra={"fields": ...}``."""

from __future__ import annotations

import asyncio
import json
import logging
import sys
import time
from typing import Any

LOGGER_NAME = "racebound.server"
# One encoder for every line (json.dumps with arguments builds a new one each call).
_ENCODE = json.JSONEncoder(default=str, separators=(",", ":")).encode
logger = logging.getLogger(LOGGER_NAME)


class JsonFormatter(logging.Formatter):
    """``{"ts": ..., "level": ..., "event": <message>, **fields}``; an exception's
    traceback goes into ``"exc"`` (logs only, never to clients)."""

    def format(self, record: logging.LogRecord) -> str:
        data: dict[str, Any] = {"ts": round(record.created, 6), "level": record.levelname,
                                "event": record.getMessage()}
        fields = getattr(record, "fields", None)
        if isinstance(fields, dict):
            data.update(fields)
        if record.exc_info:
            data["exc"] = self.formatException(record.exc_info)
        return _ENCODE(data)


def log_event(event: str, level: int = logging.INFO, exc_info: Any = False,
              **fields: Any) -> None:
    """One structured line; ``exc_info`` as for :mod:`logging` (True = the exception
    being handled, or an ``(type, value, traceback)`` tuple)."""
    if logger.isEnabledFor(level):
        if exc_info is True:
            exc_info = sys.exc_info()
        # makeRecord + handle is logger.log without findCaller's walk up the stack (a
        # third of a line's cost): the formatter prints neither the file nor the line.
        logger.handle(logger.makeRecord(LOGGER_NAME, level, "", 0, event, (),
                                        exc_info or None, extra={"fields": fields}))


class RateLimit:
    """At most ``per_s`` lines a second per event (a token bucket each), for what a
    client can cause at will (refused or evicted connections, websockets' noise)."""

    def __init__(self, per_s: float) -> None:
        self.per_s = per_s
        self._budget: dict[str, tuple[float, float, int]] = {}

    def take(self, event: str) -> int | None:
        """None: over the limit (counted as suppressed); else how many lines of
        ``event`` were suppressed since the last one that passed."""
        now, rate = time.monotonic(), self.per_s
        tokens, last, suppressed = self._budget.get(event, (rate, now, 0))
        tokens = min(rate, tokens + (now - last) * rate)
        if tokens < 1.0:
            self._budget[event] = (tokens, now, suppressed + 1)
            return None
        self._budget[event] = (tokens - 1.0, now, 0)
        return suppressed

    def log(self, event: str, level: int = logging.INFO, **fields: Any) -> None:
        """:func:`log_event` within the limit; the next line that passes says how many
        were left out (``suppressed``)."""
        suppressed = self.take(event)
        if suppressed is not None:
            log_event(event, level=level, **fields, **({"suppressed": suppressed}
                                                        if suppressed else {}))


class ConciseRateLimit(logging.Filter):
    """For a third-party logger (websockets): every record becomes one short line (an
    exception is reduced to its type and message, no traceback) and at most ``per_s``
    lines a second pass (:class:`RateLimit`); the next line that passes says how many
    were suppressed. Meant for noise a client can cause at will, such as TCP
    connections closed before their handshake."""

    def __init__(self, per_s: float) -> None:
        super().__init__()
        self._limit = RateLimit(per_s)

    def filter(self, record: logging.LogRecord) -> bool:
        suppressed = self._limit.take("")  # one budget for all its lines
        if suppressed is None:
            return False
        fields: dict[str, Any] = {"source": record.name}
        if record.exc_info and record.exc_info[1] is not None:
            exc = record.exc_info[1]
            fields["error"] = f"{type(exc).__name__}: {str(exc)[:200]}"
        record.exc_info = None
        record.exc_text = None
        if suppressed:
            fields["suppressed"] = suppressed
        record.msg, record.args = record.getMessage()[:200], None
        record.fields = fields
        return True


def log_task_failure(task: "asyncio.Task[Any]") -> None:
    """Done callback of a task nobody awaits: its failure is logged with its traceback."""
    if task.cancelled():
        return
    exc = task.exception()
    if exc is not None:
        log_event("task_failed", level=logging.ERROR, task=task.get_name(),
                  exc_info=(type(exc), exc, exc.__traceback__))


def configure(level: int = logging.INFO, stream: Any = None) -> logging.Handler:
    """Send the server's log to ``stream`` (stderr) as JSON lines; returns the handler."""
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonFormatter())
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False
    return handler


__all__ = ["ConciseRateLimit", "JsonFormatter", "LOGGER_NAME", "RateLimit", "configure",
           "log_event", "log_task_failure", "logger"]
