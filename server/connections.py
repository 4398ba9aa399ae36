"""Who may connect, which runs are admitted and which waiting race runs next: the
server's per-connection and server-wide policy as plain objects, no I/O.

:class:`Connections` takes events (a handshake arrives, a connection opens or closes,
a frame arrives or a reply is sent, a run is admitted or done), each with the clock
value ``now`` (monotonic seconds) passed in, and returns decisions (admit or refuse,
which idle connection to evict, whether a silent connection is closed). The service core
(:mod:`server.core`) owns one and the asyncio transport (:mod:`server.app`) carries
its decisions out. :class:`FairQueue` orders the races waiting for a runner slot. Every bound comes from :class:`~server.limits.Limits`.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Callable, Generic, Hashable, TypeVar

from .errors import ProtocolError
from .limits import Limits

H = TypeVar("H", bound=Hashable)
T = TypeVar("T")


@dataclass(eq=False)
class Connection(Generic[H]):
    """One open connection. ``handle`` is the transport's object for it (opaque here);
    ``in_flight`` holds the ids of its admitted runs not yet done."""

    handle: H
    client: str
    address: str
    last_active: float
    in_flight: set[str] = field(default_factory=set)
    requests: int = 0
    evicted: bool = False


@dataclass(frozen=True)
class Handshake(Generic[H]):
    """The decision on a handshake: ``accept`` it or not (a 503). ``reason`` and
    ``message`` say why there was no room: the refusal, or why ``evict`` (an idle
    connection, to close first) makes room; None when there was room."""

    accept: bool
    reason: str | None = None
    message: str | None = None
    evict: Connection[H] | None = None


class Connections(Generic[H]):
    """Every connection of one server and its runs in flight.

    Invariants (see tests/test_server_connection_state.py): runs in flight never exceed
    ``max_in_flight_per_connection`` on a connection nor ``max_in_flight_total`` on the
    server; an id is in flight at most once per connection; a connection with runs in
    flight is never evicted nor closed as idle.
    """

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        #: open connections, oldest first (so ties in eviction go to the oldest)
        self.open: dict[Connection[H], None] = {}
        # Handshakes accepted whose connection has not opened yet: handle -> (address, since)
        self._handshakes: dict[H, tuple[str, float]] = {}
        self.in_flight = 0
        self.closing = False

    def __len__(self) -> int:
        return len(self.open)

    # --- connections -----------------------------------------------------------------

    def handshake(self, handle: H, address: str, now: float) -> Handshake[H]:
        """May a connection from ``address`` open now? Accepting may first evict an idle
        connection (marked ``evicted``; the caller closes it)."""
        lim = self.limits
        for other, (_, since) in list(self._handshakes.items()):  # never opened
            if now - since > 2 * lim.handshake_timeout_s + lim.close_timeout_s:
                del self._handshakes[other]
        live = [c for c in self.open if not c.evicted]
        per_address = collections.Counter(c.address for c in live)
        per_address.update(a for a, _ in self._handshakes.values())
        total = len(live) + len(self._handshakes)
        mine = per_address[address]
        if mine >= lim.max_connections_per_address:
            reason = ("max_connections_per_address",
                      f"too many connections from {address} (limit "
                      f"{lim.max_connections_per_address})")
            victim = self._evictable(live, per_address, address, now)
        elif total >= lim.max_connections or (
                mine > 0 and total >= lim.max_connections - lim.reserved_connections):
            reason = ("max_connections", f"too many connections (limit {lim.max_connections}"
                                         f", {lim.reserved_connections} kept for new clients)")
            victim = self._evictable(live, per_address, None, now)
        else:
            self._handshakes[handle] = (address, now)
            return Handshake(accept=True)
        if victim is None:
            return Handshake(False, *reason)
        victim.evicted = True
        self._handshakes[handle] = (address, now)
        return Handshake(True, *reason, evict=victim)

    def _evictable(self, live: list[Connection[H]], per_address: collections.Counter[str],
                   address: str | None, now: float) -> Connection[H] | None:
        """The idle connection to close for room: no run in flight, silent for at least
        ``evict_idle_after_s``; from ``address`` if given, else from the address
        holding the most connections, the longest idle first."""
        age = self.limits.evict_idle_after_s
        candidates = [c for c in live if not c.in_flight and now - c.last_active >= age
                      and (address is None or c.address == address)]
        if not candidates:
            return None
        return max(candidates, key=lambda c: (per_address[c.address], now - c.last_active))

    def opened(self, handle: H, client: str, address: str, now: float) -> Connection[H]:
        self._handshakes.pop(handle, None)
        conn = Connection(handle, client, address, now)
        self.open[conn] = None
        return conn

    def closed(self, conn: Connection[H]) -> list[str]:
        """The connection is gone; returns the ids still in flight on it, which the
        caller cancels (each is then :meth:`done` as usual)."""
        self.open.pop(conn, None)
        return sorted(conn.in_flight)

    def received(self, conn: Connection[H], now: float) -> None:
        """A request frame arrived on ``conn``."""
        conn.requests += 1
        conn.last_active = now

    def sent(self, conn: Connection[H], now: float) -> None:
        """A reply left on ``conn``: it is not idle."""
        conn.last_active = now

    def idle_wait(self, conn: Connection[H], now: float) -> float:
        """Seconds left before a silent ``conn`` reaches ``idle_timeout_s`` (<= 0: now)."""
        return self.limits.idle_timeout_s - (now - conn.last_active)

    def idle_expired(self, conn: Connection[H], now: float) -> bool:
        """``conn`` stayed silent for ``idle_timeout_s``: True = close it as idle; a
        connection with runs in flight is kept (its silence restarts)."""
        if conn.in_flight:
            conn.last_active = now
            return False
        return True

    # --- runs ------------------------------------------------------------------------

    def admit(self, conn: Connection[H], rid: str, check: Callable[[], T]) -> T:
        """Admit run ``rid`` on ``conn`` or raise the :class:`ProtocolError` refusing it,
        in this order: ``shutting_down``; whatever ``check()`` (validation) raises;
        ``duplicate_id``; ``busy`` (per connection, then server-wide). Returns
        ``check()``'s value; an admitted id must be :meth:`done` exactly once."""
        if self.closing:
            raise ProtocolError("shutting_down", "the server is shutting down", rid)
        checked = check()
        if rid in conn.in_flight:
            raise ProtocolError("duplicate_id", f"request {rid!r} is still in flight", rid)
        lim = self.limits
        if len(conn.in_flight) >= lim.max_in_flight_per_connection:
            raise ProtocolError("busy", f"{len(conn.in_flight)} requests in flight on this "
                                        f"connection (limit {lim.max_in_flight_per_connection})",
                                rid)
        if self.in_flight >= lim.max_in_flight_total:
            raise ProtocolError("busy", f"server has {self.in_flight} requests in flight "
                                        f"(limit {lim.max_in_flight_total})", rid)
        conn.in_flight.add(rid)
        self.in_flight += 1
        return checked

    def done(self, conn: Connection[H], rid: str) -> bool:
        """Run ``rid`` on ``conn`` is answered (or cancelled); True when nothing is in
        flight on the server any more."""
        conn.in_flight.remove(rid)  # KeyError: done twice, or never admitted
        self.in_flight -= 1
        return self.in_flight == 0


class FairQueue(Generic[T]):
    """Waiting items of several owners: :meth:`pop` returns the oldest item of the owner
    with the fewest items running (popped and not yet :meth:`finished`); among those, an
    owner with nothing running or waiting before (a newcomer) goes first, then the owner
    served least recently. So the next free worker takes a newcomer's item, whatever
    backlog others have queued."""

    def __init__(self) -> None:
        self._waiting: dict[Hashable, collections.deque[T]] = {}
        self._running: collections.Counter[Hashable] = collections.Counter()
        self._turn: dict[Hashable, int] = {}
        self._clock = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def _line(self, owner: Hashable) -> collections.deque[T]:
        queue = self._waiting.get(owner)
        if queue is None:
            queue = self._waiting[owner] = collections.deque()
            self._turn.setdefault(owner, 0)  # a newcomer: before anyone already served
        return queue

    def push(self, owner: Hashable, item: T) -> None:
        self._line(owner).append(item)
        self._size += 1

    def pop(self) -> tuple[Hashable, T] | None:
        """The next ``(owner, item)`` to run (counted as running), or None if empty."""
        if not self._waiting:
            return None
        owner = min(self._waiting, key=lambda o: (self._running[o], self._turn[o]))
        queue = self._waiting[owner]
        item = queue.popleft()
        if not queue:
            del self._waiting[owner]
        self._size -= 1
        self._running[owner] += 1
        self._clock += 1
        self._turn[owner] = self._clock
        return owner, item

    def finished(self, owner: Hashable) -> None:
        """An item of ``owner`` returned by :meth:`pop` is done (or was dropped)."""
        self._running[owner] -= 1
        if self._running[owner] <= 0:
            del self._running[owner]
            if owner not in self._waiting:
                self._turn.pop(owner, None)

    def remove(self, owner: Hashable, item: T) -> bool:
        """Take a waiting ``item`` of ``owner`` out of its line (it will not run); False
        if it is not waiting."""
        queue = self._waiting.get(owner)
        if queue is None:
            return False
        try:
            queue.remove(item)
        except ValueError:
            return False
        self._size -= 1
        if not queue:
            del self._waiting[owner]
            if owner not in self._running:
                self._turn.pop(owner, None)
        return True

    def drain(self) -> list[T]:
        """Remove and return every waiting item (oldest owner first)."""
        items = [item for queue in self._waiting.values() for item in queue]
        self._waiting.clear()
        self._size = 0
        return items


__all__ = ["Connection", "Connections", "FairQueue", "Handshake"]
