"""The server's admission policy without sockets: :class:`server.connections.Connections`
(connection slots per address, eviction of idle connections, in-flight limits,
duplicate ids, idle closing) and :class:`FairQueue` (the dispatch order), driven by
events and clock values."""

from __future__ import annotations

import collections
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.stateful import (Bundle, RuleBasedStateMachine, consumes, invariant, precondition,
                                 rule)

from server import Limits, ProtocolError
from server.connections import Connection, Connections, FairQueue
from server_support import live_by_address

SMALL = Limits(max_connections=6, max_connections_per_address=3, reserved_connections=2,
               evict_idle_after_s=10.0, max_in_flight_per_connection=2, max_in_flight_total=3,
               idle_timeout_s=60.0)


def opened(conns: Connections[str], name: str, address: str, now: float) -> Connection[str]:
    decision = conns.handshake(name, address, now)
    assert decision.accept, decision
    return conns.opened(name, name, address, now)


def refusal(conns: Connections[str], conn: Connection[str], rid: str) -> str:
    with pytest.raises(ProtocolError) as info:
        conns.admit(conn, rid, lambda: None)
    return info.value.code


# --- runs ----------------------------------------------------------------------------

def test_busy_per_connection_then_server_wide_and_duplicates() -> None:
    conns: Connections[str] = Connections(SMALL)
    a, b = opened(conns, "a", "10.0.0.1", 0.0), opened(conns, "b", "10.0.0.2", 0.0)
    assert conns.admit(a, "1", lambda: "spec") == "spec"
    assert refusal(conns, a, "1") == "duplicate_id"
    conns.admit(a, "2", lambda: None)
    assert refusal(conns, a, "3") == "busy"  # 2 on this connection
    conns.admit(b, "1", lambda: None)  # ids are per connection
    assert refusal(conns, b, "2") == "busy"  # 3 on the server
    assert conns.in_flight == 3
    assert not conns.done(a, "1") and not conns.done(a, "2")
    assert conns.done(b, "1")  # nothing in flight any more
    conns.admit(a, "1", lambda: None)  # an answered id may be used again
    with pytest.raises(KeyError):
        conns.done(b, "1")  # released exactly once


def test_refusals_come_in_a_fixed_order() -> None:
    conns: Connections[str] = Connections(SMALL)
    a = opened(conns, "a", "10.0.0.1", 0.0)
    conns.admit(a, "1", lambda: None)
    conns.admit(a, "2", lambda: None)

    def invalid() -> None:
        raise ProtocolError("unknown_scenario", "no such scenario", "1")
    with pytest.raises(ProtocolError) as info:  # validation before duplicate and busy
        conns.admit(a, "1", invalid)
    assert info.value.code == "unknown_scenario"
    assert refusal(conns, a, "1") == "duplicate_id"  # duplicate before busy
    conns.closing = True
    assert refusal(conns, a, "1") == "shutting_down"  # before everything
    assert conns.in_flight == 2


def test_a_silent_connection_is_idle_only_without_runs_in_flight() -> None:
    conns: Connections[str] = Connections(SMALL)
    a = opened(conns, "a", "10.0.0.1", 0.0)
    conns.received(a, 5.0)
    assert conns.idle_wait(a, 30.0) == pytest.approx(35.0)
    conns.admit(a, "1", lambda: None)
    assert not conns.idle_expired(a, 70.0)  # work pending: kept, silence restarts
    assert conns.idle_wait(a, 70.0) == pytest.approx(60.0)
    conns.done(a, "1")
    conns.sent(a, 71.0)
    assert conns.idle_wait(a, 131.0) == pytest.approx(0.0)
    assert conns.idle_expired(a, 131.0)
    assert a.requests == 1
    assert conns.closed(a) == [] and len(conns) == 0


def test_closing_a_connection_returns_its_runs_to_cancel() -> None:
    conns: Connections[str] = Connections(SMALL)
    a = opened(conns, "a", "10.0.0.1", 0.0)
    conns.admit(a, "y", lambda: None)
    conns.admit(a, "x", lambda: None)
    assert conns.closed(a) == ["x", "y"] and len(conns) == 0
    conns.done(a, "x")
    assert conns.done(a, "y") and conns.in_flight == 0


# --- connection slots ----------------------------------------------------------------

def test_an_address_gets_its_share_and_evicts_its_own_longest_idle() -> None:
    conns: Connections[str] = Connections(SMALL)
    mine = [opened(conns, f"m{i}", "10.0.0.1", float(i)) for i in range(3)]
    conns.admit(mine[0], "busy", lambda: None)
    decision = conns.handshake("m3", "10.0.0.1", 5.0)  # none silent for 10 s yet
    assert (decision.accept, decision.reason) == (False, "max_connections_per_address")
    decision = conns.handshake("m3", "10.0.0.1", 12.0)
    # m0 is the longest idle but has a run in flight: m1 goes
    assert decision.accept and decision.evict is mine[1] and mine[1].evicted
    assert decision.reason == "max_connections_per_address"
    assert live_by_address(conns) == {"10.0.0.1": 2}


def test_the_last_slots_are_kept_for_new_addresses() -> None:
    conns: Connections[str] = Connections(SMALL)
    for i in range(4):  # max_connections 6, 2 reserved
        opened(conns, f"c{i}", f"10.0.0.{i % 2}", 0.0)
    refused = conns.handshake("c4", "10.0.0.0", 1.0)
    assert (refused.accept, refused.reason) == (False, "max_connections")
    opened(conns, "new1", "10.0.0.7", 1.0)  # a newcomer gets a reserved slot
    opened(conns, "new2", "10.0.0.8", 1.0)
    refused = conns.handshake("new3", "10.0.0.9", 1.0)
    assert not refused.accept  # full
    decision = conns.handshake("new3", "10.0.0.9", 20.0)  # idle long enough
    assert decision.accept and decision.reason == "max_connections"
    assert decision.evict is not None and decision.evict.address in ("10.0.0.0", "10.0.0.1")


def test_a_handshake_that_never_opens_frees_its_slot() -> None:
    conns: Connections[str] = Connections(SMALL)
    for i in range(3):
        assert conns.handshake(f"h{i}", "10.0.0.1", 0.0).accept
    assert not conns.handshake("h3", "10.0.0.1", 0.0).accept
    later = 2 * SMALL.handshake_timeout_s + SMALL.close_timeout_s + 1
    assert conns.handshake("h3", "10.0.0.1", later).accept


# --- properties ----------------------------------------------------------------------

class AdmissionMachine(RuleBasedStateMachine):
    """Random interleavings of handshakes, opens, closes, runs and clock ticks."""

    connections = Bundle("connections")

    def __init__(self) -> None:
        super().__init__()
        self.conns: Connections[int] = Connections(SMALL)
        self.now = 0.0
        self.handles = 0
        self.admitted: collections.Counter[tuple[int, str]] = collections.Counter()
        self.released: collections.Counter[tuple[int, str]] = collections.Counter()
        self.closed: list[Connection[int]] = []

    @rule(dt=st.floats(0.0, 30.0))
    def tick(self, dt: float) -> None:
        self.now += dt

    @rule(target=connections, address=st.sampled_from(["a", "b", "c", "d"]))
    def connect(self, address: str) -> Any:
        self.handles += 1
        busy_before = {c for c in self.conns.open if c.in_flight}
        decision = self.conns.handshake(self.handles, address, self.now)
        if decision.evict is not None:
            assert decision.evict not in busy_before, "evicted a connection with work"
            assert self.now - decision.evict.last_active >= SMALL.evict_idle_after_s
        if not decision.accept:
            return None
        return self.conns.opened(self.handles, str(self.handles), address, self.now)

    @rule(conn=connections, rid=st.sampled_from(["1", "2", "3"]))
    def run(self, conn: Connection[int] | None, rid: str) -> None:
        if conn is None or conn not in self.conns.open:
            return
        before = self.conns.in_flight
        try:
            self.conns.admit(conn, rid, lambda: None)
        except ProtocolError as exc:
            assert exc.code in ("busy", "duplicate_id") and self.conns.in_flight == before
            assert (exc.code == "duplicate_id") == (rid in conn.in_flight)
            return
        self.admitted[id(conn), rid] += 1

    @precondition(lambda self: self.conns.in_flight > 0)
    @rule(data=st.data())
    def finish(self, data: st.DataObject) -> None:
        owners = sorted((c for c in [*self.conns.open, *self.closed] if c.in_flight),
                        key=lambda c: c.handle)  # a set's order is not reproducible
        conn = data.draw(st.sampled_from(owners))
        rid = data.draw(st.sampled_from(sorted(conn.in_flight)))
        self.released[id(conn), rid] += 1
        assert self.conns.done(conn, rid) == (self.conns.in_flight == 0)

    @rule(conn=consumes(connections))
    def close(self, conn: Connection[int] | None) -> None:
        if conn is None or conn not in self.conns.open:
            return
        assert self.conns.closed(conn) == sorted(conn.in_flight)
        self.closed.append(conn)

    @rule(conn=connections)
    def silence(self, conn: Connection[int] | None) -> None:
        if conn is None or conn not in self.conns.open:
            return
        if self.conns.idle_wait(conn, self.now) <= 0 and self.conns.idle_expired(conn,
                                                                                  self.now):
            assert not conn.in_flight

    @invariant()
    def within_limits(self) -> None:
        everyone = list(self.conns.open) + self.closed
        assert all(len(c.in_flight) <= SMALL.max_in_flight_per_connection for c in everyone)
        assert self.conns.in_flight == sum(len(c.in_flight) for c in everyone)
        assert self.conns.in_flight <= SMALL.max_in_flight_total
        by_address = live_by_address(self.conns)
        assert all(n <= SMALL.max_connections_per_address for n in by_address.values())
        assert sum(by_address.values()) <= SMALL.max_connections

    def teardown(self) -> None:
        for conn in list(self.conns.open) + self.closed:
            for rid in sorted(conn.in_flight):
                self.released[id(conn), rid] += 1
                self.conns.done(conn, rid)
        # every admitted run is released exactly once (ids may be reused after release)
        assert self.admitted == self.released and self.conns.in_flight == 0


TestAdmission = AdmissionMachine.TestCase
TestAdmission.settings = settings(max_examples=150, stateful_step_count=40, deadline=None)


# --- dispatch order ------------------------------------------------------------------

def test_fair_queue_serves_the_owner_with_fewest_running_first() -> None:
    q: FairQueue[str] = FairQueue()
    for i in range(100):
        q.push("A", f"a{i}")
    assert q.pop() == ("A", "a0") and q.pop() == ("A", "a1")  # two workers busy with A
    q.push("B", "b0")
    q.push("B", "b1")
    assert q.pop() == ("B", "b0")  # the next free worker goes to B
    q.finished("A")
    # A: 1 running, B: 1 running; A's turn is older
    assert q.pop() == ("A", "a2")
    q.finished("A")
    q.finished("B")
    assert q.pop() == ("B", "b1")
    q.push("C", "c0")
    q.finished("A")
    # A and C have nothing running; C is a newcomer, A was served before
    assert q.pop() == ("C", "c0")
    assert q.pop() == ("A", "a3")
    assert len(q) == 96


def test_fair_queue_round_robin_between_equal_owners() -> None:
    q: FairQueue[int] = FairQueue()
    for owner in "ABC":
        for i in range(3):
            q.push(owner, i)
    order = []
    while len(q):
        popped = q.pop()
        assert popped is not None
        order.append(str(popped[0]))
        q.finished(popped[0])  # one worker: each finishes before the next pop
    assert order == list("ABCABCABC")
    assert q.drain() == [] and q.pop() is None


def test_fair_queue_drain_returns_every_waiting_item() -> None:
    q: FairQueue[int] = FairQueue()
    for i in range(5):
        q.push(i % 2, i)
    assert sorted(q.drain()) == [0, 1, 2, 3, 4] and len(q) == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["push", "pop", "finish"]),
                          st.sampled_from("ABCD")), max_size=60))
def test_fair_queue_pops_each_item_once_fifo_per_owner_fewest_running_first(
        ops: list[tuple[str, str]]) -> None:
    q: FairQueue[tuple[str, int]] = FairQueue()
    waiting: dict[str, list[tuple[str, int]]] = collections.defaultdict(list)
    running: collections.Counter[str] = collections.Counter()
    for n, (op, owner) in enumerate(ops):
        if op == "push":
            q.push(owner, (owner, n))
            waiting[owner].append((owner, n))
        elif op == "pop":
            got = q.pop()
            if not any(waiting.values()):
                assert got is None
                continue
            assert got is not None
            who, item = got
            fewest = min(running[o] for o, items in waiting.items() if items)
            assert running[str(who)] == fewest
            assert item == waiting[str(who)].pop(0)  # oldest of that owner
            running[str(who)] += 1
        elif running[owner]:
            q.finished(owner)
            running[owner] -= 1
        assert len(q) == sum(map(len, waiting.values()))
    assert sorted(q.drain()) == sorted(i for items in waiting.values() for i in items)
