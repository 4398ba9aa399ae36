"""The tests' raw protocol client: one request at a time, replies as the dicts received.

racebound's own client is :mod:`sembas_client.pipeline` (typed messages, retries, many
servers, pipelining); this one exists so server tests see exactly what the wire carried.
"""

from __future__ import annotations

import asyncio
import itertools
import json
from typing import Any

from websockets.asyncio.client import ClientConnection, connect


class Client:
    """``async with Client(url) as c: reply = await c.run(weights, **fields)``."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._ids = itertools.count(1)
        self._ws: ClientConnection | None = None

    async def __aenter__(self) -> Client:
        self._ws = await connect(self.url, compression=None)
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._ws is not None
        await self._ws.close()

    async def call(self, message: dict[str, Any]) -> dict[str, Any]:
        """Send ``message`` (with a fresh id) and return the reply with that id."""
        assert self._ws is not None, "not connected"
        msg = {"id": f"c{next(self._ids)}", **message}
        await self._ws.send(json.dumps(msg))
        while True:
            reply = json.loads(await asyncio.wait_for(self._ws.recv(), 60))
            if reply.get("id") == msg["id"]:
                return reply

    async def run(self, weights: list[float], **fields: Any) -> dict[str, Any]:
        return await self.call({"type": "run", "scenario": "inside_edge", "planner": "scalar",
                                "weights": list(weights), **fields})

    async def describe(self) -> dict[str, Any]:
        return await self.call({"type": "describe"})

    async def stats(self) -> dict[str, Any]:
        return await self.call({"type": "stats"})

    async def ping(self) -> dict[str, Any]:
        return await self.call({"type": "ping"})
