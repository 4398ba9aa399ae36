"""Structured logging: one JSON object per line, fields passed as ``extra={"fields": ...}``."""

from __future__ import annotations

import asyncio
import json
import logging
import sys
import time
from typing import Any

LOGGER_NAME = "racebound.server"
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
        return json.dumps(data, default=str, separators=(",", ":"))


def log_event(event: str, level: int = logging.INFO, exc_info: Any = False,
              **fields: Any) -> None:
    """One structured line; ``exc_info`` as for :mod:`logging` (True = the exception
    being handled, or an ``(type, value, traceback)`` tuple)."""
    if logger.isEnabledFor(level):
        logger.log(level, event, extra={"fields": fields}, exc_info=exc_info)


class ConciseRateLimit(logging.Filter):
    """For a third-party logger (websockets): every record becomes one short line (an
    exception is reduced to its type and message, no traceback) and at most ``per_s``
    lines a second pass; the rest are counted, and the next line that passes says how
    many were suppressed. Meant for noise a client can cause at will, such as TCP
    connections closed before their handshake."""

    def __init__(self, per_s: float) -> None:
        super().__init__()
        self.per_s = per_s
        self._tokens = per_s
        self._last = time.monotonic()
        self.suppressed = 0

    def filter(self, record: logging.LogRecord) -> bool:
        now = time.monotonic()
        self._tokens = min(self.per_s, self._tokens + (now - self._last) * self.per_s)
        self._last = now
        if self._tokens < 1.0:
            self.suppressed += 1
            return False
        self._tokens -= 1.0
        fields: dict[str, Any] = {"source": record.name}
        if record.exc_info and record.exc_info[1] is not None:
            exc = record.exc_info[1]
            fields["error"] = f"{type(exc).__name__}: {str(exc)[:200]}"
        record.exc_info = None
        record.exc_text = None
        if self.suppressed:
            fields["suppressed"], self.suppressed = self.suppressed, 0
        record.msg, record.args = record.getMessage()[:200], None
        record.fields = fields
        return True


class EventRateLimit:
    """Log lines a client can cause at will (refused or evicted connections): at most
    ``per_s`` lines a second per event; the next line that passes says how many were
    left out (``suppressed``)."""

    def __init__(self, per_s: float) -> None:
        self.per_s = per_s
        self._budget: dict[str, tuple[float, float, int]] = {}

    def log(self, event: str, level: int = logging.INFO, **fields: Any) -> None:
        now = time.monotonic()
        rate = self.per_s
        tokens, last, suppressed = self._budget.get(event, (rate, now, 0))
        tokens = min(rate, tokens + (now - last) * rate)
        if tokens < 1.0:
            self._budget[event] = (tokens, now, suppressed + 1)
            return
        if suppressed:
            fields["suppressed"] = suppressed
        self._budget[event] = (tokens - 1.0, now, 0)
        log_event(event, level=level, **fields)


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


__all__ = ["ConciseRateLimit", "EventRateLimit", "JsonFormatter", "LOGGER_NAME", "configure",
           "log_event", "log_task_failure", "logger"]
