"""The tests' raw protocol client: frames in, dicts out, nothing interpreted.

racebound's own client is :mod:`sembas_client.pipeline` (typed messages, retries,
many servers); this one exists so server tests see exactly what the wire carried.

Pipelining: :meth:`Client.request` sends a message with a fresh id and returns a future
resolved by the reader task when the reply with that id arrives, in any order. Replies
are plain dicts exactly as received (``type`` ``error`` included, never raised), so the
caller sees what the wire carried.
"""

from __future__ import annotations

import asyncio
import itertools
import json
from typing import Any

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed


class Client:
    """``async with Client(url, token=...) as c: reply = await c.run(...)``."""

    def __init__(self, url: str, *, token: str | None = None, open_timeout: float = 10.0,
                 max_size: int | None = 2 ** 20) -> None:
        self.url, self.token = url, token
        self._open_timeout, self._max_size = open_timeout, max_size
        self._ws: ClientConnection | None = None
        self._waiting: dict[str, asyncio.Future[dict[str, Any]]] = {}
        self._unmatched: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._reader: asyncio.Task[None] | None = None
        self._ids = itertools.count(1)
        self._sending: set[asyncio.Future[None]] = set()

    async def __aenter__(self) -> "Client":
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        self._ws = await connect(self.url, additional_headers=headers, compression=None,
                                 open_timeout=self._open_timeout, max_size=self._max_size)
        self._reader = asyncio.create_task(self._read())
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def ws(self) -> ClientConnection:
        assert self._ws is not None, "not connected"
        return self._ws

    async def close(self) -> None:
        if self._ws is not None:
            await self._ws.close()
        if self._reader is not None:
            await asyncio.gather(self._reader, return_exceptions=True)

    async def _read(self) -> None:
        try:
            async for frame in self.ws:
                msg = json.loads(frame)
                fut = (self._waiting.pop(str(msg.get("id")), None) if isinstance(msg, dict)
                       else None)
                if fut is not None and not fut.done():
                    fut.set_result(msg)
                else:
                    self._unmatched.put_nowait(msg)
        except ConnectionClosed:
            pass
        finally:
            for fut in self._waiting.values():
                if not fut.done():
                    fut.set_exception(ConnectionError("connection closed before the reply"))
            self._waiting.clear()

    def request(self, message: dict[str, Any]) -> asyncio.Future[dict[str, Any]]:
        """Send ``message`` (an ``id`` is added if missing) and return the reply future.
        Sending happens in a task; the future fails with ConnectionError if the
        connection closes first."""
        msg = dict(message)
        msg.setdefault("id", f"c{next(self._ids)}")
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._waiting[msg["id"]] = fut

        async def send() -> None:
            try:
                await self.ws.send(json.dumps(msg))
            except Exception as exc:  # closed, or a message that cannot be encoded
                if not fut.done():
                    self._waiting.pop(msg["id"], None)
                    fut.set_exception(exc if not isinstance(exc, ConnectionClosed)
                                      else ConnectionError(str(exc)))

        task = asyncio.ensure_future(send())
        self._sending.add(task)
        task.add_done_callback(self._sending.discard)
        return fut

    async def call(self, message: dict[str, Any]) -> dict[str, Any]:
        return await self.request(message)

    async def run(self, weights: list[float], **fields: Any) -> dict[str, Any]:
        fields.setdefault("scenario", "inside_edge")
        fields.setdefault("planner", "scalar")
        return await self.call({"type": "run", "weights": list(weights), **fields})

    async def describe(self) -> dict[str, Any]:
        return await self.call({"type": "describe"})

    async def stats(self) -> dict[str, Any]:
        return await self.call({"type": "stats"})

    async def ping(self) -> dict[str, Any]:
        return await self.call({"type": "ping"})

    async def send_raw(self, frame: str | bytes) -> None:
        """Send a frame as is (for tests of malformed input)."""
        await self.ws.send(frame)

    async def next_unmatched(self, timeout: float = 10.0) -> dict[str, Any]:
        """The next reply that matched no pending request (e.g. errors with no id)."""
        return await asyncio.wait_for(self._unmatched.get(), timeout)


__all__ = ["Client"]
