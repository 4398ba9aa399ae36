"""The driver's bookkeeping (sembas_client.pipeline.Dispatch) and the work queues on it,
without sockets: whatever the servers do and in whatever order, every request ends
exactly once, and an exploration's record depends on its seed and look-ahead only."""

from __future__ import annotations

import json
import queue

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.campaigns.grid_server import GridQueue
from sembas_client import ExplorerConfig, run
from sembas_client.errors import DriverError, InvalidClassError
from sembas_client.explorer import Explorer
from sembas_client.pipeline import Dispatch, Verdict
from sembas_client.remote import ExplorationQueue, RemoteExploration
from sembas_client.shapes import Sphere

URLS = ["ws://a/v1", "ws://b/v1", "ws://c/v1"]


def result_frame(wire_id: str, passed: bool = True) -> str:
    return json.dumps({
        "type": "result", "id": wire_id, "decided": ["pass"], "stopped_early": True,
        "classifications": {"pass": passed, "bounds": True, "collision": True},
        "outcome": {"passed": passed, "out_of_bounds": False, "collision": False,
                    "min_distance": 1.0, "lead_fraction": 0.0, "realised_costs": [0.0],
                    "adjustments": 0},
        "elapsed_ms": 1.0, "cached": False, "sample_id": "s", "fingerprint": "f",
        "rules": "authors"})


def error_frame(wire_id: str, code: str) -> str:
    return json.dumps({"type": "error", "id": wire_id, "code": code, "message": "m"})


def grid(count: int) -> tuple[GridQueue, queue.Queue]:
    answers: queue.Queue = queue.Queue()
    return GridQueue([{"weights": [float(i)]} for i in range(count)], answers.put), answers


#: What a server does with one request in flight (or the connection with all of them).
EVENTS = ("result", "busy", "shutting_down", "internal_error", "race_failed", "timeout",
          "drop", "stray")


@settings(max_examples=150, deadline=None)
@given(count=st.integers(1, 12), window=st.integers(1, 4),
       script=st.lists(st.tuples(st.integers(0, 2), st.sampled_from(EVENTS),
                                 st.integers(0, 3)), max_size=80))
def test_any_interleaving_finishes_every_race_exactly_once(count, window, script):
    """Connections open, take, get any answer in any order, drop and reopen; then one
    server answers the rest. Every race is answered or failed exactly once, only for a
    code that fails it (race_failed, timeout, internal_error twice)."""
    grid_queue, answers = grid(count)
    d = Dispatch(grid_queue, URLS, window)
    flights: dict[int, list[str]] = {0: [], 1: [], 2: []}
    internal: dict[int, int] = {}
    for slot, event, pick in script:
        if not d.slots[slot].live:
            d.connected(slot)
        while (taken := d.take(slot)) is not None:
            flights[slot].append(taken[0])
        if event == "drop":
            d.dropped(slot, "gone")
            flights[slot].clear()
            continue
        if event == "stray":  # an answer to no request of ours: ignored
            assert d.receive(slot, result_frame("nobody")) == Verdict.GO_ON
            continue
        if not flights[slot]:
            continue
        wire_id = flights[slot].pop(pick % len(flights[slot]))
        index = d.slots[slot].in_flight[wire_id].ref
        if event == "internal_error":
            internal[index] = internal.get(index, 0) + 1
        verdict = d.receive(slot, result_frame(wire_id) if event == "result"
                            else error_frame(wire_id, event))
        assert verdict == {"busy": Verdict.PAUSE, "shutting_down": Verdict.CLOSE}.get(
            event, Verdict.GO_ON)
        if verdict == Verdict.CLOSE:
            d.dropped(slot, "shutting down")
            flights[slot].clear()
        if event == "result":  # the same answer again: not counted twice
            assert d.receive(slot, result_frame(wire_id)) == Verdict.GO_ON
    for slot in (0, 1, 2):
        d.dropped(slot, "gone")
    d.connected(0)
    while not grid_queue.done:
        taken = d.take(0)
        assert taken is not None, "work left but nothing to send"
        d.receive(0, result_frame(taken[0]))
    answered = []
    while not answers.empty():
        answered.append(answers.get()[0])
    assert len(answered) == len(set(answered))
    assert len(answered) + len(grid_queue.failures) == count
    assert d.take(0) is None and not d.retry
    for reason in grid_queue.failures:
        assert reason.split(": ")[1] in ("race_failed", "timeout", "internal_error")
    assert sum(1 for r in grid_queue.failures if ": internal_error:" in r) <= sum(
        1 for n in internal.values() if n >= 2)


def test_work_spreads_over_every_live_connection():
    """With little work ready at once, no connection takes more while another live one
    with room has fewer in flight."""
    grid_queue, _ = grid(6)
    d = Dispatch(grid_queue, URLS, window=8)
    for slot in range(3):
        d.connected(slot)
    takes = [d.take(slot) for slot in (0, 0, 1, 2, 0, 1, 2)]
    assert [t is not None for t in takes] == [True, False, True, True, True, True, True]
    assert [d.in_flight(s) for s in range(3)] == [2, 2, 2]
    d.connected(1, max_in_flight=1)  # a server whose own limit is lower
    assert d.take(1) is None  # it is full at its limit ...
    d.dropped(1, "gone")
    assert d.take(0) is not None  # ... and a dead one holds nobody back


def test_a_request_the_server_calls_wrong_ends_the_run_and_garbage_drops_the_connection():
    grid_queue, _ = grid(2)
    d = Dispatch(grid_queue, URLS, window=2)
    d.connected(0)
    wire_id, _ = d.take(0)
    with pytest.raises(DriverError, match="ws://a/v1 refused a request: invalid_weights"):
        d.receive(0, error_frame(wire_id, "invalid_weights"))
    with pytest.raises(ValueError):
        d.receive(0, "not json")
    with pytest.raises(ValueError):
        d.receive(0, json.dumps({"type": "result", "id": "0-2"}))  # not a whole result


SPHERE = Sphere(3, 0.3)


def exploration(k: int, seed: int) -> RemoteExploration:
    config = ExplorerConfig.with_lookahead(k, boundary_points=12, max_global_samples=60,
                                           seed=seed)
    return RemoteExploration(f"sphere-{seed}", Explorer(config), {"scenario": "s"}, "pass")


def drive_by_hand(explorations, script, failing=frozenset()) -> None:
    """Answer the explorations' requests through a Dispatch in the order ``script``
    picks (dropping connections on the way); a point whose request id is in
    ``failing`` gets ``race_failed``."""
    q = ExplorationQueue(explorations)
    d = Dispatch(q, URLS[:2], window=4)
    flights: dict[int, list[str]] = {0: [], 1: []}
    steps = iter([*script, (1, 0, True)])  # then slot 0 answers the rest
    while not q.done:
        slot, pick, drop = next(steps, (0, 0, False))
        if not d.slots[slot].live:
            d.connected(slot)
        while (taken := d.take(slot)) is not None:
            flights[slot].append(taken[0])
        if drop:
            d.dropped(slot, "gone")
            flights[slot].clear()
            continue
        if not flights[slot]:
            continue
        wire_id = flights[slot].pop(pick % len(flights[slot]))
        _, req = d.slots[slot].in_flight[wire_id].ref
        frame = (error_frame(wire_id, "race_failed") if req.id in failing
                 else result_frame(wire_id, SPHERE.classify(req.point)))
        d.receive(slot, frame)


@settings(max_examples=25, deadline=None)
@given(k=st.sampled_from([1, 3, 8]),
       script=st.lists(st.tuples(st.integers(0, 1), st.integers(0, 7),
                                 st.integers(0, 9).map(lambda n: n == 0)), max_size=300))
def test_an_exploration_record_depends_on_seed_and_lookahead_only(k, script):
    """Answers in any order over two connections, drops and resends on the way: the
    records are exactly those of the synchronous driver with the same seed and K."""
    explorations = [exploration(k, seed) for seed in (1, 2)]
    drive_by_hand(explorations, script)
    for ex in explorations:
        reference = run(SPHERE.classify, ex.explorer.config)
        mine = ex.explorer
        assert [(s.id, s.point.tolist(), s.cls) for s in mine.samples if s.used] == [
            (s.id, s.point.tolist(), s.cls) for s in reference.samples]
        assert mine.volume() == reference.volume


def test_failed_samples_count_outside_the_target_mode_and_are_recorded():
    """A failed race is a non-target sample (no evidence of success), marked failed in
    the record and its state; the exploration goes on exactly as if those samples had
    been classified False."""
    from sembas_client.record import ExplorationRecord

    failing = frozenset({0, 2, 5, 40})
    ex = exploration(3, 1)
    drive_by_hand([ex], [], failing)
    reference = Explorer(ex.explorer.config)
    while not reference.done:
        for req in reference.ask():
            reference.tell(req.id, False if req.id in failing else SPHERE.classify(req.point))
    record = ExplorationRecord.from_explorer(ex.explorer)
    expected = ExplorationRecord.from_explorer(reference)
    assert [(s.id, s.cls) for s in record.samples] == [(s.id, s.cls) for s in expected.samples]
    used = {s.id for s in record.samples}
    assert {s.id for s in record.samples if s.failed} == failing & used
    assert record.failed == len(failing & used) >= 3 and expected.failed == 0
    assert ex.failures[:3] == ["ws://a/v1: race_failed: m"] * 3
    again = ExplorationRecord.from_json(json.loads(json.dumps(record.to_json())))
    assert [s.failed for s in again.samples] == [s.failed for s in record.samples]
    resumed = Explorer.from_state(json.loads(json.dumps(ex.explorer.to_state())))
    assert [(s.id, s.failed) for s in resumed.samples] == [
        (s.id, s.failed) for s in ex.explorer.samples]
    with pytest.raises(InvalidClassError):
        Explorer(ex.explorer.config).tell(0, True, failed=True)


def test_bad_exploration_arguments_are_the_explorers_input_errors() -> None:
    from sembas_client.errors import InvalidInputError
    from sembas_client.remote import RemoteClassifier

    ex = exploration(1, 3)
    with pytest.raises(InvalidInputError, match="metric must be one of pass, bounds, "
                                                "collision, got 'speed'"):
        RemoteExploration("x", ex.explorer, {}, "speed")
    with pytest.raises(InvalidInputError, match="may not set 'weights'"):
        RemoteExploration("x", ex.explorer, {"weights": [1.0]}, "pass")
    with pytest.raises(InvalidInputError, match="names must be unique"):
        ExplorationQueue([ex, exploration(1, 3)])
    with pytest.raises(InvalidInputError, match="got 'speed'"):
        RemoteClassifier(["ws://127.0.0.1:1/v1"], {}, "speed", None)


def test_a_connection_that_stops_answering_is_dropped_after_the_reply_timeout():
    """A server that answers ``describe`` and then nothing: its connection is dropped
    once requests have waited ``reply_timeout_s``, and with no server left the run
    ends with a one-line DriverError naming the silence."""
    import asyncio
    import time

    from sembas_client.pipeline import describe, drive
    from server.local import pair
    from sim.wire import DescribeReply

    describe_frame = DescribeReply(
        id="describe", protocol=1, server_version="x", fingerprint="f", fingerprints={},
        rules={}, scenarios={}, planners={}, cost_structures={}, metrics=[],
        weight_bounds=(0.0, 100.0), defaults={}, limits={}, error_codes={}).model_dump_json()
    queue_, _ = grid(3)

    async def main():
        async def silent_server(end):
            await end.recv()  # describe
            await end.send(describe_frame)
            while True:
                await end.recv()  # every run: no answer

        servers = []

        async def connect(url):
            client, end = pair()
            servers.append(asyncio.create_task(silent_server(end)))
            return client, await describe(client, url)

        t0 = time.monotonic()
        with pytest.raises(DriverError, match="no answer for 0.3 s"):
            await drive(queue_, ["ws://silent/v1"], connect=connect, reply_timeout_s=0.3,
                        reconnects=0)
        for task in servers:
            task.cancel()
        return time.monotonic() - t0

    elapsed = asyncio.run(asyncio.wait_for(main(), 30))
    assert 0.3 <= elapsed < 3
