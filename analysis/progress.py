"""A one-line progress display on stderr (rewritten in place on a terminal)."""

from __future__ import annotations

import asyncio
import sys
import time
from typing import Awaitable, Callable, TextIO, TypeVar

T = TypeVar("T")


class Progress:
    """Counts finished work items and shows ``label done/total pct | rate | eta``.

    On a terminal the line is redrawn at most every ``interval`` seconds; elsewhere
    (pipes, CI logs) a plain line is printed at most every ``log_interval`` seconds so
    logs stay short. ``close()`` prints the final line.
    """

    def __init__(self, total: int, label: str, *, stream: TextIO | None = None,
                 enabled: bool = True, interval: float = 0.2, log_interval: float = 10.0,
                 initial: int = 0) -> None:
        self.total, self.label, self.done = total, label, initial
        self._initial = initial
        self._stream = stream if stream is not None else sys.stderr
        self._enabled = enabled
        self._tty = bool(getattr(self._stream, "isatty", lambda: False)())
        self._interval = interval if self._tty else log_interval
        self._start = time.perf_counter()
        self._last = -float("inf")

    def update(self, count: int = 1) -> None:
        self.done += count
        now = time.perf_counter()
        if now - self._last >= self._interval:
            self._last = now
            self._draw(final=False)

    def line(self) -> str:
        elapsed = time.perf_counter() - self._start
        new = self.done - self._initial
        rate = new / elapsed if elapsed > 0 else 0.0
        pct = 100.0 * self.done / self.total if self.total else 100.0
        left = self.total - self.done
        eta = f"{left / rate:.0f}s" if rate > 0 else "?"
        return (f"{self.label} {self.done}/{self.total} {pct:5.1f}% | {rate:.1f}/s | "
                f"elapsed {elapsed:.0f}s | eta {eta}")

    def _draw(self, final: bool) -> None:
        if not self._enabled:
            return
        if self._tty:
            self._stream.write("\r\x1b[K" + self.line() + ("\n" if final else ""))
        else:
            self._stream.write(self.line() + "\n")
        self._stream.flush()

    def close(self) -> None:
        self._draw(final=True)


async def ticking(work: Awaitable[T], tick: Callable[[], None], interval_s: float) -> T:
    """Await ``work`` while calling ``tick`` every ``interval_s`` seconds (a progress
    line that must advance even when no answer arrives)."""
    async def ticker() -> None:
        while True:
            await asyncio.sleep(interval_s)
            tick()

    task = asyncio.create_task(ticker())
    try:
        return await work
    finally:
        task.cancel()
