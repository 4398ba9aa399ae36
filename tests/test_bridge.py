"""The SEMBAS bridge against an emulator of the Rust side written from docs/sembas.md §5."""

from __future__ import annotations

import asyncio
import json
import struct

import numpy as np
import pytest

from sembas_client.bridge import (
    Accepted,
    BridgeLimits,
    BridgeMode,
    Ended,
    EndReason,
    PhaseChanged,
    RequestReceived,
    SembasProtocol,
    run_bridge,
)

DIMS = 3
POINTS = [np.array(p) for p in ([0.1, 0.2, 0.3], [0.9, 0.5, 0.5], [0.25, 1.0, 0.0],
                                [0.0, 0.0, 0.0], [0.75, 0.3, 0.6])]


def encode_request(point) -> bytes:
    """The 8N request bytes SEMBAS sends for ``point``: N little-endian IEEE-754 doubles
    (docs/sembas.md §5.3)."""
    return struct.pack(f"<{len(point)}d", *(float(x) for x in point))


def below_half(p):
    return bool(p[0] < 0.5)


class Emulator:
    """One scripted SEMBAS session: the points and phases it sends, what it heard."""

    def __init__(self, script, mode="plain", dims=DIMS, send_end=True, after=None,
                 initial_phase=None):
        self.script = script  # list of (point, phase or None)
        self.mode = mode
        self.dims = dims
        self.send_end = send_end
        self.after = after  # optional coroutine(writer) run instead of the script's tail
        self.initial_phase = initial_phase
        self.client_dims = None
        self.classes: list[int] = []
        self.lines: list[bytes] = []
        self.trailing = b""

    async def handle(self, reader, writer):
        try:
            self.client_dims = struct.unpack(">q", await reader.readexactly(8))[0]
            if self.client_dims != self.dims:
                writer.write(f"{self.dims}\n".encode())
                return
            writer.write(b"OK\n")
            if self.mode == "phased":
                first = self.initial_phase or (self.script[0][1] if self.script else "GS")
                writer.write(f"{first}\n".encode())
            for point, phase in self.script:
                if self.mode == "phased":
                    writer.write(f"{phase}\n".encode())
                    await writer.drain()
                    self.lines.append(await reader.readline())
                    writer.write(f"{phase}\n".encode())
                writer.write(encode_request(point))
                await writer.drain()
                byte = await reader.read(1)
                if not byte:
                    return
                self.classes.append(byte[0])
            if self.after is not None:
                await self.after(writer)
                return
            if not self.send_end:
                return
            writer.write(b"END\n")
            await writer.drain()
            self.trailing = await asyncio.wait_for(reader.read(), 2)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass  # the bridge hung up first, which several tests provoke
        finally:
            writer.close()


async def bridged(emulator, classifier=below_half, mode="plain", **kwargs):
    server = await asyncio.start_server(emulator.handle, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    limits = kwargs.pop("limits", BridgeLimits(connect_timeout_s=2, read_timeout_s=2))
    async with server:
        result = await run_bridge("127.0.0.1", port, kwargs.pop("dims", DIMS), classifier, mode,
                                  limits=limits, **kwargs)
    return result


def bridge(emulator, **kwargs):
    return asyncio.run(asyncio.wait_for(bridged(emulator, **kwargs), 20))


def test_plain_mode_answers_every_request_with_one_class_byte(tmp_path):
    emu = Emulator([(p, None) for p in POINTS])
    result = bridge(emu, record_path=tmp_path / "bridge.json")
    assert result.reason is EndReason.END and result.clean_end
    assert emu.client_dims == DIMS
    assert emu.classes == [1 if below_half(p) else 0 for p in POINTS]
    assert emu.trailing == b""  # nothing but class bytes was ever sent
    (exploration,) = result.record.explorations
    assert [s.cls for s in exploration.samples] == [bool(c) for c in emu.classes]
    assert np.allclose([s.point for s in exploration.samples], POINTS)
    saved = json.loads((tmp_path / "bridge.json").read_text())
    assert saved["end_reason"] == "end" and saved["mode"] == "plain"
    assert saved["explorations"][0]["samples"][0]["weights"][0] == pytest.approx(
        0.001 + 0.1 * 0.999)


def test_phased_mode_sends_cont_and_splits_explorations_at_be_to_gs(tmp_path):
    phases = ["GS", "GS", "SS", "BE", "BE", "GS", "SS", "BE"]
    pts = [np.random.default_rng(i).random(DIMS) for i in range(len(phases))]
    emu = Emulator(list(zip(pts, phases)), mode="phased")
    result = bridge(emu, mode="phased", record_path=tmp_path / "b.json", description="case")
    assert result.reason is EndReason.END
    assert emu.lines == [b"CONT\n"] * len(phases)
    assert len(emu.classes) == len(phases)
    first, second = result.record.explorations
    assert [s.phase for s in first.samples] == ["GS", "GS", "SS", "BE", "BE"]
    assert [s.phase for s in second.samples] == ["GS", "SS", "BE"]


def test_async_classifiers_are_awaited():
    async def classify(p):
        await asyncio.sleep(0)
        return bool(p[1] > 0.4)

    emu = Emulator([(p, None) for p in POINTS])
    result = bridge(emu, classifier=classify)
    assert emu.classes == [1 if p[1] > 0.4 else 0 for p in POINTS]
    assert result.reason is EndReason.END


def test_early_close_mid_request_is_a_short_read_with_the_record_kept(tmp_path):
    async def half_request(writer):
        writer.write(encode_request(POINTS[0])[:-3])
        await writer.drain()

    emu = Emulator([(p, None) for p in POINTS[:2]], after=half_request)
    result = bridge(emu, record_path=tmp_path / "short.json")
    assert result.reason is EndReason.SHORT_READ
    assert result.record.sample_count == 2
    assert json.loads((tmp_path / "short.json").read_text())["end_reason"] == "short_read"


def test_close_between_requests_without_end_is_reported():
    emu = Emulator([(p, None) for p in POINTS[:3]], send_end=False)
    result = bridge(emu)
    assert result.reason is EndReason.CONNECTION_CLOSED
    assert "without END after 3 requests" in result.message


def test_dimension_mismatch_ends_cleanly_naming_both_dimensions():
    emu = Emulator([], dims=4)
    result = bridge(emu)
    assert result.reason is EndReason.DIMENSION_MISMATCH
    assert "4" in result.message and "3" in result.message
    assert result.record.sample_count == 0


def test_garbage_phase_line_is_a_protocol_error():
    async def garbage(writer):
        writer.write(b"\xff\xfe\x00\x01\n")
        await writer.drain()

    emu = Emulator([(POINTS[0], "GS")], mode="phased", after=garbage)
    result = bridge(emu, mode="phased")
    assert result.reason is EndReason.PROTOCOL_ERROR
    assert result.record.sample_count == 1


def test_unknown_but_well_formed_phases_are_allowed():
    emu = Emulator([(POINTS[0], "GS"), (POINTS[1], "XPLORE")], mode="phased")
    result = bridge(emu, mode="phased")
    assert result.reason is EndReason.END
    assert [s.phase for s in result.record.explorations[0].samples] == ["GS", "XPLORE"]


@pytest.mark.parametrize("bad", ["yes", None, 2])
def test_a_garbage_class_from_the_classifier_is_never_sent(bad):
    emu = Emulator([(p, None) for p in POINTS])
    result = bridge(emu, classifier=lambda p: bad)
    assert result.reason is EndReason.CLASSIFIER_ERROR
    assert "not a bool" in result.message
    assert emu.classes == []


def test_a_raising_classifier_ends_the_session_with_its_message():
    def explode(p):
        raise RuntimeError("simulator crashed")

    result = bridge(Emulator([(POINTS[0], None)]), classifier=explode)
    assert result.reason is EndReason.CLASSIFIER_ERROR
    assert "simulator crashed" in result.message


def test_a_silent_server_times_out_instead_of_hanging():
    async def silence(writer):
        await asyncio.sleep(3)

    emu = Emulator([(POINTS[0], None)], after=silence)
    result = bridge(emu, limits=BridgeLimits(read_timeout_s=0.3))
    assert result.reason is EndReason.TIMEOUT


def test_nobody_listening_is_a_connect_failure():
    async def closed_port():
        server = await asyncio.start_server(lambda r, w: None, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        server.close()
        await server.wait_closed()
        return await run_bridge("127.0.0.1", port, DIMS, below_half,
                                limits=BridgeLimits(connect_timeout_s=1))

    assert asyncio.run(closed_port()).reason is EndReason.CONNECT_FAILED


# ----------------------------------------------------------- sans-I/O protocol
def test_protocol_handshake_bytes_are_big_endian_int64():
    proto = SembasProtocol(3)
    assert proto.data_to_send() == b"\x00\x00\x00\x00\x00\x00\x00\x03"
    assert SembasProtocol(10).data_to_send() == struct.pack(">q", 10)


def test_protocol_events_do_not_depend_on_how_bytes_are_split():
    stream = (b"OK\nGS\nGS\n" + b"GS\n" + encode_request(POINTS[0]))
    whole = SembasProtocol(3, "phased")
    whole.data_to_send()
    events = whole.receive_data(stream)
    assert isinstance(events[0], Accepted) and isinstance(events[1], PhaseChanged)
    assert isinstance(events[-1], RequestReceived) and events[-1].phase == "GS"
    assert whole.data_to_send() == b"CONT\n"
    trickle = SembasProtocol(3, "phased")
    got = []
    for i in range(len(stream)):
        got += trickle.receive_data(stream[i:i + 1])
    assert [type(e) for e in got] == [type(e) for e in events]
    assert np.array_equal(got[-1].point, events[-1].point)
    assert whole.send_class(True) == [] and whole.data_to_send() == b"\x01"
    assert whole.receive_data(b"BE\n") == [PhaseChanged("GS", "BE")]
    assert whole.data_to_send() == b"CONT\n"
    end = whole.receive_data(b"END\n")
    assert isinstance(end[0], Ended) and end[0].reason is EndReason.END


def test_plain_protocol_tells_end_from_a_request():
    proto = SembasProtocol(2)
    proto.receive_data(b"OK\n")
    (req,) = proto.receive_data(encode_request([0.5, 0.25]))
    assert req.point.tolist() == [0.5, 0.25]
    proto.send_class(True)
    with pytest.raises(RuntimeError):
        proto.send_class(True)  # only one answer per request
    # A whole, valid request whose first bytes happen to spell END\n is a request...
    lookalike = b"END\n\x00\x00\xe0\x3f" + encode_request([0.25])
    (odd,) = proto.receive_data(lookalike)
    assert isinstance(odd, RequestReceived) and 0 <= odd.point[0] <= 1
    proto.send_class(False)
    # ...while END\n on its own ends the session.
    (end,) = proto.receive_data(b"END\n")
    assert end.reason is EndReason.END
    assert proto.data_to_send().endswith(b"\x01\x00")


def test_protocol_rejects_points_outside_the_unit_box_and_overlong_lines():
    proto = SembasProtocol(2)
    proto.receive_data(b"OK\n")
    (bad,) = proto.receive_data(encode_request([1.5, 0.0]))
    assert bad.reason is EndReason.PROTOCOL_ERROR
    phased = SembasProtocol(2, BridgeMode.PHASED, max_line_bytes=16)
    events = phased.receive_data(b"OK\n" + b"G" * 40)
    assert events[-1].reason is EndReason.PROTOCOL_ERROR
    odd = SembasProtocol(2)
    assert odd.receive_data(b"HELLO\n")[0].reason is EndReason.PROTOCOL_ERROR


def test_protocol_eof_reasons():
    p = SembasProtocol(2)
    p.receive_data(b"OK\n" + encode_request([0.1, 0.1])[:5])
    assert p.receive_eof()[0].reason is EndReason.SHORT_READ
    q = SembasProtocol(2)
    assert q.receive_eof()[0].reason is EndReason.CONNECTION_CLOSED
    r = SembasProtocol(2)
    r.receive_data(b"OK\n" + encode_request([0.1, 0.1]))
    assert r.receive_eof()[0].reason is EndReason.CONNECTION_CLOSED
