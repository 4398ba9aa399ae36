"""The in-process transport: a connection to a server from the same event loop, with
no socket.

An embedded server (``racebound explore``, ``racebound campaign``) and its explorers
share one process and one loop; over a loopback websocket every request and result
would cost two TCP sends and receives, websocket framing and masking, and two more
trips round the loop. A :func:`pair` of :class:`LocalEnd` objects carries the same
JSON text frames instead: the server handles them exactly as a websocket's (the same
parsing, admission, limits, store and log, see ``RaceServer.connect_local``), and the
driver reads them exactly as a websocket's (``racebound.sembas_client.pipeline.drive``'s
``connect``). Each end has the small part of the websockets connection API both sides
use (``send``, ``recv``, ``close``, ``remote_address``, ``async with``) and ends with
the same :class:`~websockets.exceptions.ConnectionClosed` exceptions.
"""

from __future__ import annotations

import asyncio
import itertools
from typing import Any

from websockets.exceptions import ConnectionClosed, ConnectionClosedError, ConnectionClosedOK
from websockets.frames import Close

#: The address a local connection reports: its admission limits count under it.
ADDRESS = "local"

_CLOSED = object()  # the end-of-stream marker in an inbox
_numbers = itertools.count(1)


class LocalEnd:
    """One end of an in-process connection. Frames sent at one end are received at the
    other in order; closing either end ends both (what is queued is dropped, as a
    websocket does after a close)."""

    def __init__(self, number: int = 0) -> None:
        #: ("local", n): the n-th local connection of this process, as a peer address
        self.remote_address = (ADDRESS, number)
        self._inbox: asyncio.Queue[Any] = asyncio.Queue()
        self._peer: LocalEnd = self
        self.sent: Close | None = None  # the close this end sent
        self.rcvd: Close | None = None  # the close this end received

    @property
    def closed(self) -> bool:
        return self.sent is not None or self.rcvd is not None

    def _ended(self) -> ConnectionClosed:
        code = (self.rcvd or self.sent or Close(1006, "")).code
        kind = ConnectionClosedOK if code in (1000, 1001) else ConnectionClosedError
        return kind(self.rcvd, self.sent)

    async def send(self, message: str) -> None:
        """Queue ``message`` for the other end; ConnectionClosed once either end closed."""
        self.send_nowait(message)

    def send_nowait(self, message: str) -> None:
        """:meth:`send` without the coroutine: the frame is queued at once (an
        in-process connection never makes its sender wait)."""
        if not isinstance(message, str):
            raise TypeError("a local connection carries text frames only")
        if self.closed:
            raise self._ended()
        self._peer._inbox.put_nowait(message)

    async def recv(self) -> str:
        """The next frame from the other end; ConnectionClosed once either end closed."""
        if self.closed:
            raise self._ended()
        message = await self._inbox.get()
        if message is _CLOSED:
            raise self._ended()
        return str(message)

    async def close(self, code: int = 1000, reason: str = "") -> None:
        """Close both ends (idempotent): a ``recv`` waiting at either end raises."""
        if self.closed:
            return
        frame = Close(code, reason)
        self.sent, self._peer.rcvd = frame, frame
        for end in (self, self._peer):
            end._inbox.put_nowait(_CLOSED)

    async def __aenter__(self) -> "LocalEnd":
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


def pair() -> tuple[LocalEnd, LocalEnd]:
    """Two connected ends: (the client's, the server's)."""
    number = next(_numbers)
    client, server = LocalEnd(number), LocalEnd(number)
    client._peer, server._peer = server, client
    return client, server


__all__ = ["ADDRESS", "LocalEnd", "pair"]
