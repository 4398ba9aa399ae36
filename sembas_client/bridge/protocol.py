"""Sans-I/O client side of the Rust SEMBAS remote-classifier wire protocol.

Byte-exact per docs/sembas.md §5. Feed received bytes to
``receive_data`` (and ``receive_eof`` at end of stream), act on the returned
events, answer each :class:`RequestReceived` with ``send_class``, and write out
``data_to_send()`` after every call. No sockets, no clocks.

Plain mode stream:  ->N  <-OK  (<-8N bytes  ->class byte)*  <-END
Phased mode stream: ->N  <-OK  <-PHASE  (<-PHASE ->CONT <-PHASE <-8N bytes ->class)*  <-END

Plain-mode END detection: ``END\\n`` is recognised where a request may start,
unless 8N bytes that decode to a valid point are already buffered (a request
whose first four bytes spell END\\n has probability ~2^-32).
"""

from __future__ import annotations

import enum
import re
import struct
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInputError
from ..structs import FloatArray

END_LINE = b"END\n"
CONT_LINE = b"CONT\n"
_PHASE_RE = re.compile(r"^[A-Za-z0-9_.:\-]{1,32}$")


class BridgeMode(enum.Enum):
    PLAIN = "plain"
    PHASED = "phased"


class EndReason(enum.Enum):
    """Why a bridge session ended; every end is clean and reported."""

    END = "end"
    """SEMBAS sent END (it dropped the classifier)."""
    CONNECTION_CLOSED = "connection_closed"
    """The socket closed between messages without END."""
    SHORT_READ = "short_read"
    """The socket closed in the middle of a message."""
    DIMENSION_MISMATCH = "dimension_mismatch"
    PROTOCOL_ERROR = "protocol_error"
    """SEMBAS sent bytes that break the protocol (garbage line, bad point)."""
    TIMEOUT = "timeout"
    CONNECT_FAILED = "connect_failed"
    CLASSIFIER_ERROR = "classifier_error"
    """Our classifier raised, timed out or returned a non-bool; nothing was sent."""
    CANCELLED = "cancelled"
    INTERNAL_ERROR = "internal_error"


@dataclass(frozen=True)
class Accepted:
    """SEMBAS answered OK to our dimension."""


@dataclass(frozen=True)
class PhaseChanged:
    """Phased mode: the current phase label (GS, SS, BE or another) changed."""

    previous: str | None
    phase: str


@dataclass(frozen=True, eq=False)
class RequestReceived:
    """A point to classify (in [0, 1]^N); answer with send_class()."""

    point: FloatArray
    phase: str | None


@dataclass(frozen=True)
class Ended:
    reason: EndReason
    message: str
    server_dims: int | None = None


Event = Accepted | PhaseChanged | RequestReceived | Ended


class _State(enum.Enum):
    HANDSHAKE = "handshake"
    INITIAL_PHASE = "initial_phase"
    PHASE_BEFORE_CONT = "phase_before_cont"
    PHASE_AFTER_CONT = "phase_after_cont"
    REQUEST = "request"
    AWAIT_CLASS = "await_class"
    ENDED = "ended"


class SembasProtocol:
    """State machine of one connection to a SEMBAS remote classifier."""

    def __init__(self, dims: int, mode: BridgeMode | str = BridgeMode.PLAIN,
                 max_line_bytes: int = 256) -> None:
        if not isinstance(dims, int) or dims < 1:
            raise InvalidInputError(f"dims must be a positive integer, got {dims!r}")
        self.dims = dims
        self.mode = BridgeMode(mode)
        self.max_line_bytes = max_line_bytes
        self._state = _State.HANDSHAKE
        self._buffer = bytearray()
        self._out = bytearray(struct.pack(">q", dims))
        self.phase: str | None = None
        self.requests = 0
        self.end: Ended | None = None

    @property
    def ended(self) -> bool:
        return self._state is _State.ENDED

    def data_to_send(self) -> bytes:
        out, self._out = bytes(self._out), bytearray()
        return out

    def receive_data(self, data: bytes) -> list[Event]:
        if self.ended:
            return []
        self._buffer += data
        return self._parse()

    def receive_eof(self) -> list[Event]:
        if self.ended:
            return []
        partial = bool(self._buffer)
        if self._state is _State.HANDSHAKE:
            reason = EndReason.SHORT_READ if partial else EndReason.CONNECTION_CLOSED
            return [self._end(reason, "SEMBAS closed the connection before the handshake"
                              + (f" (partial reply {bytes(self._buffer)!r})" if partial else ""))]
        if self._state is _State.AWAIT_CLASS:
            return [self._end(EndReason.CONNECTION_CLOSED,
                              "SEMBAS closed the connection while a request was being "
                              "classified")]
        mid_exchange = self._state in (_State.PHASE_AFTER_CONT, _State.INITIAL_PHASE) or (
            self._state is _State.REQUEST and self.mode is BridgeMode.PHASED)
        if partial or mid_exchange:
            return [self._end(EndReason.SHORT_READ,
                              f"connection closed mid-message in state {self._state.value} "
                              f"with {len(self._buffer)} of the expected bytes")]
        return [self._end(EndReason.CONNECTION_CLOSED,
                          f"SEMBAS closed the connection without END after "
                          f"{self.requests} requests")]

    def send_class(self, cls: bool) -> list[Event]:
        """Answer the pending request (True: target mode) and parse any buffered data."""
        if self._state is not _State.AWAIT_CLASS:
            raise RuntimeError(f"no request awaits a class (state {self._state.value})")
        if not isinstance(cls, (bool, np.bool_)):
            raise TypeError(f"class must be a bool, got {cls!r}")
        self._out += b"\x01" if cls else b"\x00"
        self._state = (_State.REQUEST if self.mode is BridgeMode.PLAIN
                       else _State.PHASE_BEFORE_CONT)
        return self._parse()

    # ------------------------------------------------------------------ parsing
    def _end(self, reason: EndReason, message: str, server_dims: int | None = None) -> Ended:
        self._state = _State.ENDED
        self.end = Ended(reason, message, server_dims)
        return self.end

    def _line(self) -> str | None | Ended:
        """The next text line (without newline), None if incomplete, Ended on garbage."""
        idx = self._buffer.find(b"\n")
        if idx < 0:
            if len(self._buffer) > self.max_line_bytes:
                return self._end(EndReason.PROTOCOL_ERROR,
                                 f"expected a text line, got {len(self._buffer)} bytes "
                                 f"without a newline: {bytes(self._buffer[:32])!r}...")
            return None
        raw = bytes(self._buffer[:idx])
        del self._buffer[: idx + 1]
        try:
            return raw.decode("ascii").rstrip("\r")
        except UnicodeDecodeError:
            return self._end(EndReason.PROTOCOL_ERROR, f"non-ASCII line {raw[:32]!r}")

    def _phase_line(self, line: str) -> list[Event] | Ended:
        if line == "END":
            return self._end(EndReason.END, f"SEMBAS sent END after {self.requests} requests")
        if not _PHASE_RE.match(line):
            return self._end(EndReason.PROTOCOL_ERROR, f"garbage phase line {line!r:.60}")
        events: list[Event] = []
        if line != self.phase:
            events.append(PhaseChanged(self.phase, line))
            self.phase = line
        return events

    def _parse(self) -> list[Event]:
        events: list[Event] = []
        while not self.ended and self._state is not _State.AWAIT_CLASS:
            if self._state is _State.REQUEST:
                got = self._request()
                if got is None:
                    break
                events.append(got)
                continue
            line = self._line()
            if line is None:
                break
            if isinstance(line, Ended):
                events.append(line)
                break
            if self._state is _State.HANDSHAKE:
                events.append(self._handshake(line))
                continue
            result = self._phase_line(line)
            if isinstance(result, Ended):
                events.append(result)
                break
            events.extend(result)
            if self._state is _State.INITIAL_PHASE:
                self._state = _State.PHASE_BEFORE_CONT
            elif self._state is _State.PHASE_BEFORE_CONT:
                self._out += CONT_LINE
                self._state = _State.PHASE_AFTER_CONT
            else:
                self._state = _State.REQUEST
        return events

    def _handshake(self, line: str) -> Event:
        if line == "OK":
            self._state = (_State.REQUEST if self.mode is BridgeMode.PLAIN
                           else _State.INITIAL_PHASE)
            return Accepted()
        try:
            theirs = int(line)
        except ValueError:
            return self._end(EndReason.PROTOCOL_ERROR,
                             f"unexpected handshake reply {line!r:.60} (expected OK)")
        return self._end(EndReason.DIMENSION_MISMATCH,
                         f"SEMBAS expects {theirs} dimensions, this bridge has {self.dims}",
                         server_dims=theirs)

    def _request(self) -> Event | None:
        size = 8 * self.dims
        buf = self._buffer
        if self.mode is BridgeMode.PLAIN and buf[:4] == END_LINE:
            if len(buf) < size or not _valid(_decode(bytes(buf[:size]), self.dims)):
                return self._end(EndReason.END,
                                 f"SEMBAS sent END after {self.requests} requests")
        if len(buf) < size:
            return None
        point = _decode(bytes(buf[:size]), self.dims)
        del buf[:size]
        if not _valid(point):
            return self._end(EndReason.PROTOCOL_ERROR,
                             f"request point outside [0, 1]^{self.dims}: {point.tolist()}")
        self.requests += 1
        self._state = _State.AWAIT_CLASS
        return RequestReceived(point, self.phase)


def _decode(raw: bytes, dims: int) -> FloatArray:
    point = np.frombuffer(raw, dtype="<f8", count=dims).astype(np.float64)
    point.setflags(write=False)
    return point


def _valid(point: FloatArray) -> bool:
    return bool(np.all(np.isfinite(point)) and np.all(point >= 0.0) and np.all(point <= 1.0))
