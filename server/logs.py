"""Structured logging: one JSON object per line, fields passed as ``extra={"fields": ...}``."""

from __future__ import annotations

import json
import logging
import sys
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


def log_event(event: str, level: int = logging.INFO, exc_info: bool = False,
              **fields: Any) -> None:
    if logger.isEnabledFor(level):
        logger.log(level, event, extra={"fields": fields}, exc_info=exc_info)


def configure(level: int = logging.INFO, stream: Any = None) -> logging.Handler:
    """Send the server's log to ``stream`` (stderr) as JSON lines; returns the handler."""
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonFormatter())
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False
    return handler




__all__ = ["JsonFormatter", "LOGGER_NAME", "configure", "log_event", "logger"]
