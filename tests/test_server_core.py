"""The service core without sockets, processes or a store (server.core.ServiceCore):
events in, actions out, the clock passed in. A hypothesis state machine plays a
transport that carries the actions out in any order, with any outcome, and checks that
every admitted request is answered exactly once (a result or an error), that no run is
committed twice and no result is sent before its commit, that the runner is never given
more than its capacity nor left idle while runs wait, and that a free slot goes to the
connection with the fewest races running. Then the sequence itself, case by case."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any

import pytest
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from racebound.server import protocol as P
from racebound.server.connections import Connection
from racebound.server.core import (Commit, Log, Lookup, Run, Send, ServiceCore, StartRaces, StoreRetry,
                         result_message)
from racebound.server.errors import (RaceRejected, RaceTimeout, StoreError, WorkerCrashed, WorkerError)
from racebound.server.limits import Limits
from racebound.server.runners.base import RaceAnswer
from racebound.server.store import Sample
from racebound.sim import wire
from racebound.sim.outcome import Outcome

CATALOG = P.Catalog({"inside_edge": "", "close_tail": ""},
                    {"scalar": (), "vector": ("fast", "cvxpy")},
                    {"radial": (("Prog", "Bound", "Prox"), "")})
FINGERPRINTS = {"authors": "fp-authors", "corrected": "fp-corrected"}
LIMITS = Limits(max_in_flight_per_connection=3, max_in_flight_total=5, group_commit_s=0.02,
                progress_log_s=10.0)
OUTCOME = Outcome(True, False, False, 1.5, 0.25, (1.0, 2.0, 3.0), 0)


def new_core(limits: Limits = LIMITS, capacity: int = 2, workers: int = 1,
             levels: int = logging.INFO) -> ServiceCore[str]:
    ids = iter(range(10 ** 9))
    core: ServiceCore[str] = ServiceCore(limits, CATALOG, FINGERPRINTS, version="test", now=0.0,
                                         wall_clock=lambda: 1.7e9,
                                         new_id=lambda: f"s{next(ids)}",
                                         log_enabled=lambda level: level >= levels)
    core.started(0, capacity, workers, 0.0)
    return core


def run_frame(rid: str, weight: float = 0.25, **fields: Any) -> str:
    return json.dumps({"type": "run", "id": rid, "scenario": "inside_edge", "planner": "scalar",
                       "weights": [1.0, weight, 0.25], **fields})


def answer_for(run: Run[str], **changes: Any) -> RaceAnswer:
    values = {"outcome": OUTCOME, "decided": ("pass", "bounds", "collision"),
              "stopped_early": False, "rounds": 30, "fingerprint": run.fingerprint,
              "solver": run.case.solver, "duration_ms": 4.0, "features": None}
    values.update(changes)
    return RaceAnswer(**values)


def frames(actions: list[Any]) -> list[dict[str, Any]]:
    return [json.loads(a.frame) for a in actions if isinstance(a, Send)]


def of(kind: type, actions: list[Any]) -> list[Any]:
    return [a for a in actions if isinstance(a, kind)]


# --- the state machine ----------------------------------------------------------------

@dataclass(eq=False)
class Admission:
    """One admitted request as the test saw it."""

    conn: Connection[str]
    rid: str
    run: Run[str]
    answers: list[dict[str, Any]] = field(default_factory=list)
    closed_first: bool = False  # its connection closed before it was answered


class CoreMachine(RuleBasedStateMachine):
    """A transport with three pending lists (look-ups, races, commits) that carries them
    out in whatever order and with whatever outcome hypothesis picks."""

    def __init__(self) -> None:
        super().__init__()
        self.core = new_core(capacity=2, workers=2)
        self.capacity = 2
        self.now = 0.0
        self.conns: list[Connection[str]] = []
        self.names = iter(range(10 ** 6))
        self.lookups: list[Run[str]] = []
        self.races: list[Run[str]] = []
        self.commits: list[Run[str]] = []
        self.store: dict[str, Sample] = {}  # committed, by sample id
        self.by_key: dict[str, Sample] = {}  # latest race that ran, by cache key
        self.committed_runs: set[int] = set()
        self.admissions: list[Admission] = []
        self.current: dict[tuple[int, str], Admission] = {}
        self.running: dict[int, int] = {}  # races in the runner, per connection

    # -- carrying actions out -------------------------------------------------------

    def carry_out(self, receiving: Connection[str] | None = None) -> None:
        """Take every action the core decided; Sends answer admissions (or, after a
        frame arrived on ``receiving``, that frame: a receive answers nothing else)."""
        for action in self.core.actions():
            if isinstance(action, Send):
                msg = json.loads(action.frame)
                self.deliver(action.conn, msg, receiving)
            elif isinstance(action, Lookup):
                self.lookups.append(action.run)
            elif isinstance(action, StartRaces):
                self.start_races(list(action.runs))
            elif isinstance(action, Commit):
                run = action.run
                assert id(run) not in self.committed_runs, "a run committed twice"
                assert run.sample is not None and run.sample.id not in self.store
                self.committed_runs.add(id(run))
                self.commits.append(run)
            else:
                assert isinstance(action, Log)

    def deliver(self, conn: Connection[str], msg: dict[str, Any],
                receiving: Connection[str] | None) -> None:
        if msg["type"] not in ("result", "error"):
            return  # describe, stats, pong
        rid = msg.get("id")
        if receiving is conn:
            assert msg["type"] == "error"  # the refusal of the frame just received
            return
        adm = self.current.get((id(conn), rid))
        assert adm is not None, f"an answer to nothing admitted: {msg}"
        adm.answers.append(msg)
        if msg["type"] == "result":
            assert msg["sample_id"] in self.store, "a result sent before its commit"
            wire.ResultMessage.model_validate(msg)

    def start_races(self, runs: list[Run[str]]) -> None:
        # Fairness: each pick is a run of a connection with the fewest races running
        # among those with runs waiting (the rest of this batch still waited then).
        still_waiting = self.all_waiting()
        for i, run in enumerate(runs):
            candidates = {id(r.conn) for r in still_waiting + runs[i:]}
            least = min(self.running.get(c, 0) for c in candidates)
            assert self.running.get(id(run.conn), 0) == least, "an unfair pick"
            self.running[id(run.conn)] = self.running.get(id(run.conn), 0) + 1
        self.races.extend(runs)
        assert len(self.races) <= self.capacity, "more races than the runner's capacity"

    def all_waiting(self) -> list[Run[str]]:
        from racebound.server.core import RunState

        return [a.run for a in self.admissions if a.run.state is RunState.WAITING]

    # -- rules -----------------------------------------------------------------------

    @rule()
    def open_connection(self) -> None:
        name = f"c{next(self.names)}"
        decision = self.core.handshake(name, f"10.0.0.{len(self.conns) % 3}", self.now)
        if decision.accept:
            self.conns.append(self.core.opened(name, name, "10.0.0.1", self.now))
        self.carry_out()

    @precondition(lambda self: self.core.connections.open)
    @rule(data=st.data(), rid=st.sampled_from("abcd"), weight=st.sampled_from([0.1, 0.2]),
          no_cache=st.booleans(), bad=st.sampled_from([None, None, None, "scenario", "json"]))
    def send_run(self, data: st.DataObject, rid: str, weight: float, no_cache: bool,
                 bad: str | None) -> None:
        conn = data.draw(st.sampled_from(list(self.core.connections.open)))
        frame = run_frame(rid, weight, no_cache=no_cache)
        if bad == "scenario":
            frame = run_frame(rid, weight, scenario="moon")
        elif bad == "json":
            frame = "{not json"
        before = self.core.run(conn, rid)
        self.core.receive(conn, frame, self.now)
        run = self.core.run(conn, rid)
        if run is not None and run is not before:
            adm = Admission(conn, rid, run)
            self.admissions.append(adm)
            self.current[id(conn), rid] = adm
            assert bad is None
        self.carry_out(receiving=conn)

    @precondition(lambda self: self.core.connections.open)
    @rule(data=st.data(), kind=st.sampled_from(["describe", "stats", "ping"]))
    def send_other(self, data: st.DataObject, kind: str) -> None:
        conn = data.draw(st.sampled_from(list(self.core.connections.open)))
        self.core.receive(conn, json.dumps({"type": kind, "id": "x"}), self.now)
        self.carry_out()

    @precondition(lambda self: self.lookups)
    @rule(data=st.data(), outcome=st.sampled_from(["auto", "miss", "fail"]))
    def finish_lookup(self, data: st.DataObject, outcome: str) -> None:
        run = self.lookups.pop(data.draw(st.integers(0, len(self.lookups) - 1)))
        if outcome == "fail":
            self.core.failed(run, StoreError("disk full"), "lookup", self.now)
        else:
            hit = self.by_key.get(run.key) if outcome == "auto" else None
            self.core.looked_up(run, hit, self.now)
        self.carry_out()

    @precondition(lambda self: self.races)
    @rule(data=st.data(), outcome=st.sampled_from(
        ["ok", "ok", "ok", "timeout", "crash", "bug", "rejected", "model", "other"]))
    def finish_race(self, data: st.DataObject, outcome: str) -> None:
        run = self.races.pop(data.draw(st.integers(0, len(self.races) - 1)))
        self.running[id(run.conn)] -= 1
        self.now += 0.5
        if outcome == "ok":
            self.core.raced(run, answer_for(run), self.now)
        elif outcome == "model":
            self.core.raced(run, answer_for(run, fingerprint="another"), self.now)
        else:
            error = {"timeout": RaceTimeout(30.0), "crash": WorkerCrashed("gone"),
                     "bug": WorkerError("Traceback ..."), "rejected": RaceRejected("no"),
                     "other": RuntimeError("a runner's bug")}[outcome]
            self.core.race_failed(run, error, self.now)
        self.carry_out()

    @precondition(lambda self: self.commits)
    @rule(data=st.data(), ok=st.booleans())
    def finish_commit(self, data: st.DataObject, ok: bool) -> None:
        run = self.commits.pop(data.draw(st.integers(0, len(self.commits) - 1)))
        assert run.sample is not None
        if ok or not data.draw(st.booleans()):
            self.store[run.sample.id] = run.sample
            if run.sample.cached_from is None:
                self.by_key[run.key] = run.sample
            self.core.committed(run, self.now)
        else:
            self.core.failed(run, StoreError("locked"), "commit", self.now)
        self.carry_out()

    @precondition(lambda self: self.core.connections.open)
    @rule(data=st.data())
    def close_connection(self, data: st.DataObject) -> None:
        conn = data.draw(st.sampled_from(list(self.core.connections.open)))
        for adm in self.admissions:
            if adm.conn is conn and not adm.answers:
                adm.closed_first = True
        self.core.closed(conn, self.now)
        self.carry_out()

    @rule(capacity=st.integers(0, 4))
    def capacity_changes(self, capacity: int) -> None:
        self.capacity = max(capacity, len(self.races))  # a runner never loses what it runs
        self.core.capacity_changed(self.capacity, max(self.capacity // 2, 1), self.now)
        self.carry_out()

    @precondition(lambda self: not self.core.closing)
    @rule()
    def shutdown(self) -> None:
        self.core.begin_shutdown(self.now)
        self.carry_out()

    @precondition(lambda self: self.core.closing)
    @rule()
    def shutdown_times_out(self) -> None:
        self.core.abandon_all(self.now)
        self.carry_out()

    # -- invariants ------------------------------------------------------------------

    @invariant()
    def answered_at_most_once_and_exactly_once_when_done(self) -> None:
        for adm in self.admissions:
            assert len(adm.answers) <= 1, adm.answers
            if adm.run.released and not adm.closed_first:
                assert len(adm.answers) == 1, (adm.rid, adm.run.state)

    @invariant()
    def the_runner_is_fed_while_runs_wait(self) -> None:
        assert self.core.racing == len(self.races)
        if self.core.racing < self.capacity:
            assert self.core.waiting == 0

    @invariant()
    def in_flight_is_what_is_unanswered(self) -> None:
        live = [a for a in self.admissions if not a.run.released]
        assert self.core.in_flight == len(live)

    def teardown(self) -> None:
        """Every pending action carried out successfully: nothing stays in flight, and
        every admitted request whose connection is open was answered once."""
        for _ in range(1000):
            if self.lookups:
                self.core.looked_up(self.lookups.pop(), None, self.now)
            elif self.races:
                run = self.races.pop()
                self.running[id(run.conn)] -= 1
                self.core.raced(run, answer_for(run), self.now)
            elif self.commits:
                run = self.commits.pop()
                assert run.sample is not None
                self.store[run.sample.id] = run.sample
                self.core.committed(run, self.now)
            else:
                if self.capacity == 0 and self.core.waiting:
                    self.capacity = 2
                    self.core.capacity_changed(2, 1, self.now)
                else:
                    break
            self.carry_out()
        assert self.core.in_flight == 0 and self.core.racing == 0
        for adm in self.admissions:
            assert len(adm.answers) == (0 if adm.closed_first else 1), adm.answers


CoreMachine.TestCase.settings = settings(max_examples=150, stateful_step_count=60,
                                         deadline=None)
test_the_core_answers_every_admitted_request_once_and_fairly = CoreMachine.TestCase


# --- the sequence, case by case ---------------------------------------------------------

def open_conn(core: ServiceCore[str], name: str = "a") -> Connection[str]:
    assert core.handshake(name, "10.0.0.1", 0.0).accept
    return core.opened(name, f"{name}:1", "10.0.0.1", 0.0)


def test_a_miss_is_raced_committed_then_answered_with_the_one_result_schema() -> None:
    core = new_core()
    conn = open_conn(core)
    core.receive(conn, run_frame("r1", exploration="ex", phase="GS"), 1.0)
    [lookup] = core.actions()
    assert isinstance(lookup, Lookup) and lookup.run.case.weights == (1.0, 0.25, 0.25)
    assert lookup.run.key == lookup.run.case.key("fp-authors")
    core.looked_up(lookup.run, None, 1.0)
    [start] = core.actions()
    assert isinstance(start, StartRaces) and start.runs == (lookup.run,)
    core.raced(lookup.run, answer_for(lookup.run), 2.0)
    [commit] = core.actions()  # the frame is not sent before the commit
    assert isinstance(commit, Commit) and commit.linger_s == 0.0
    sample = commit.run.sample
    assert sample is not None and sample.case == lookup.run.case
    assert (sample.exploration, sample.phase, sample.cache_key) == ("ex", "GS", lookup.run.key)
    core.committed(commit.run, 2.5)
    [result] = frames(core.actions())
    assert wire.ResultMessage.model_validate(result) == result_message("r1", sample)
    assert result["cached"] is False and result["sample_id"] == sample.id
    assert core.in_flight == 0 and core.counters.results == 1


def test_a_hit_answers_from_the_log_without_a_race() -> None:
    core = new_core()
    conn = open_conn(core)
    core.receive(conn, run_frame("r1"), 0.0)
    [lookup] = core.actions()
    hit = Sample(id="old", created_at=1.0, cache_key=lookup.run.key, fingerprint="fp-authors",
                 client="x", request_id="q", exploration=None, phase=None,
                 case=lookup.run.case, decided=("pass",), stopped_early=True,
                 outcome=OUTCOME, duration_ms=3.0, features=b"blob")
    core.looked_up(lookup.run, hit, 0.0)
    [commit] = core.actions()
    assert isinstance(commit, Commit)
    cached = commit.run.sample
    assert cached is not None and cached.cached_from == "old" and cached.features is None
    assert cached.id != "old" and cached.request_id == "r1"
    core.committed(commit.run, 0.0)
    [result] = frames(core.actions())
    assert result["cached"] and result["cached_from"] == "old"
    assert core.counters.cached_results == 1


def test_no_cache_skips_the_look_up_and_the_solver_is_resolved() -> None:
    core = new_core()
    conn = open_conn(core)
    core.receive(conn, run_frame("r1", planner="vector", no_cache=True), 0.0)
    [start] = core.actions()
    assert isinstance(start, StartRaces) and start.runs[0].case.solver == "fast"


@pytest.mark.parametrize("error, code", [
    (RaceTimeout(30.0), "timeout"), (RaceRejected("weights refused"), "race_failed"),
    (WorkerCrashed("worker 7 died"), "race_failed"), (WorkerError("Traceback: ..."),
                                                      "internal_error"),
    (RuntimeError("a bug"), "internal_error")])
def test_a_failed_race_is_one_error_frame_without_internals(error: Exception,
                                                            code: str) -> None:
    core = new_core()
    conn = open_conn(core)
    core.receive(conn, run_frame("r1", no_cache=True), 0.0)
    [start] = core.actions()
    core.race_failed(start.runs[0], error, 1.0)
    actions = core.actions()
    [reply] = frames(actions)
    assert (reply["type"], reply["id"], reply["code"]) == ("error", "r1", code)
    assert "Traceback" not in reply["message"] and "worker 7" not in reply["message"]
    if code == "timeout":
        assert "30 s" in reply["message"]
    assert core.in_flight == 0 and core.counters.errors == 1
    if isinstance(error, (WorkerError, RuntimeError)):
        [log] = [a for a in of(Log, actions) if a.event == "internal_error"]
        assert core.counters.internal_errors == 1 and log.level == logging.ERROR


def test_a_failed_commit_is_internal_error_and_no_result() -> None:
    core = new_core()
    conn = open_conn(core)
    core.receive(conn, run_frame("r1", no_cache=True), 0.0)
    [start] = core.actions()
    core.raced(start.runs[0], answer_for(start.runs[0]), 0.0)
    [commit] = core.actions()
    core.failed(commit.run, StoreError("disk I/O error"), "commit", 0.0)
    actions = core.actions()
    [reply] = frames(actions)
    assert reply["code"] == "internal_error" and core.counters.results == 0
    [log] = [a for a in of(Log, actions) if a.event == "internal_error"]
    assert isinstance(log.exc_info, StoreError) and log.fields["where"] == "commit"


def test_results_share_a_commit_only_while_runs_wait_for_every_worker() -> None:
    core = new_core(capacity=2, workers=2)
    conn, other = open_conn(core, "a"), open_conn(core, "b")
    for i in range(3):
        core.receive(conn, run_frame(f"a{i}", 0.01 * i, no_cache=True), 0.0)
    for i in range(2):
        core.receive(other, run_frame(f"b{i}", 0.01 * i, no_cache=True), 0.0)
    started = [r for a in of(StartRaces, core.actions()) for r in a.runs]
    assert [r.id for r in started] == ["a0", "a1"] and core.waiting == 3
    core.raced(started[0], answer_for(started[0]), 0.0)
    actions = core.actions()
    [nxt] = [r for a in of(StartRaces, actions) for r in a.runs]
    assert nxt.id == "b0"  # the free slot goes to the connection with none running
    assert isinstance(actions[0], StartRaces)  # before the commit: the runner stays fed
    [commit] = of(Commit, actions)
    assert commit.linger_s == LIMITS.group_commit_s  # 2 still waiting >= 2 workers
    core.raced(started[1], answer_for(started[1]), 0.0)
    actions = core.actions()
    [commit] = of(Commit, actions)
    assert commit.linger_s == 0.0  # 1 waiting < 2 workers: the answer goes out now


def test_a_closed_connection_is_never_answered_and_frees_its_queue() -> None:
    core = new_core(capacity=1)
    conn, other = open_conn(core, "a"), open_conn(core, "b")
    core.receive(conn, run_frame("a0", no_cache=True), 0.0)
    core.receive(conn, run_frame("a1", 0.5, no_cache=True), 0.0)
    core.receive(other, run_frame("b0", 0.7, no_cache=True), 0.0)
    [start] = of(StartRaces, core.actions())
    running = start.runs[0]
    assert core.closed(conn, 1.0) == 2 and core.in_flight == 1 and core.waiting == 1
    core.raced(running, answer_for(running), 2.0)  # the race ends: dropped, slot reused
    actions = core.actions()
    assert not frames(actions) and not of(Commit, actions)
    assert [r.id for a in of(StartRaces, actions) for r in a.runs] == ["b0"]


def test_shutdown_refuses_new_work_and_a_timeout_answers_the_rest() -> None:
    core = new_core(capacity=1)
    conn = open_conn(core)
    core.receive(conn, run_frame("r0", no_cache=True), 0.0)
    core.receive(conn, run_frame("r1", 0.5, no_cache=True), 0.0)
    [start] = of(StartRaces, core.actions())
    core.begin_shutdown(1.0)
    assert not core.ready and core.health()["status"] == "stopping"
    core.receive(conn, run_frame("late", 0.9), 1.0)
    [late] = frames(core.actions())
    assert late["code"] == "shutting_down" and late["id"] == "late"
    assert core.abandon_all(2.0) == 2
    replies = frames(core.actions())
    assert sorted(r["id"] for r in replies) == ["r0", "r1"]
    assert {r["code"] for r in replies} == {"shutting_down"} and core.in_flight == 0
    core.raced(start.runs[0], answer_for(start.runs[0]), 3.0)  # too late: nothing more
    assert not frames(core.actions()) and core.racing == 0


def test_an_answer_from_another_model_is_never_stored() -> None:
    core = new_core()
    conn = open_conn(core)
    core.receive(conn, run_frame("r1", no_cache=True), 0.0)
    [start] = core.actions()
    core.raced(start.runs[0], answer_for(start.runs[0], fingerprint="elsewhere"), 0.0)
    actions = core.actions()
    assert not of(Commit, actions) and frames(actions)[0]["code"] == "internal_error"


def test_refusals_bad_frames_and_internal_errors_are_each_one_error_frame() -> None:
    core = new_core()
    conn = open_conn(core)
    for frame, code in ((b"\x00", "binary_frame"), ("[", "invalid_json"),
                        ('{"type": "fly"}', "unknown_type"),
                        (run_frame("r", scenario="moon"), "unknown_scenario")):
        core.receive(conn, frame, 0.0)
        [reply] = frames(core.actions())
        assert reply["code"] == code
    core.receive(conn, run_frame("d"), 0.0)
    core.receive(conn, run_frame("d", 0.9), 0.0)  # the same id, still in flight
    [dup] = frames(core.actions())
    assert dup["code"] == "duplicate_id" and core.in_flight == 1
    core.internal_error(conn, "x", "dispatch", RuntimeError("boom"))
    [reply] = frames(core.actions())
    assert reply["code"] == "internal_error" and "boom" not in reply["message"]
    assert core.counters.requests == 6 and core.counters.errors == 6


def test_describe_stats_and_the_per_sample_debug_line() -> None:
    core = new_core(levels=logging.DEBUG)
    conn = open_conn(core)
    core.receive(conn, json.dumps({"type": "describe", "id": "d"}), 0.0)
    [describe] = frames(core.actions())
    reply = wire.parse_reply(json.dumps(describe))
    assert isinstance(reply, wire.DescribeReply)
    assert reply.defaults["planner"] == "scalar" and reply.fingerprints == FINGERPRINTS
    core.receive(conn, run_frame("r1", no_cache=True), 0.0)
    [start] = core.actions()
    core.raced(start.runs[0], answer_for(start.runs[0]), 1.0)
    [commit] = core.actions()
    core.committed(commit.run, 11.0)
    actions = core.actions()
    [line] = [a for a in of(Log, actions) if a.event == "sample"]
    assert line.level == logging.DEBUG and line.fields["request_id"] == "r1"
    [progress] = [a for a in of(Log, actions) if a.event == "progress"]
    assert progress.fields["results"] == 1  # at most one line per progress_log_s
    stats = core.stats("s", 12.5)
    assert (stats.uptime_s, stats.results, stats.requests, stats.workers) == (12.5, 1, 2, 1)


def test_http_routing_decides_health_paths_tokens_and_readiness() -> None:
    core: ServiceCore[str] = ServiceCore(LIMITS, CATALOG, FINGERPRINTS, version="t", now=0.0)
    core.starting("store")
    health = core.route("/healthz", True)
    assert health is not None and health.status == HTTPStatus.SERVICE_UNAVAILABLE
    assert health.body["status"] == "starting" and health.body["waiting_for"] == "store"
    starting = core.route(wire.PATH, True)
    assert starting is not None and starting.body["error"] == "starting"
    core.started(10, 4, 2, 1.0)
    assert core.route(wire.PATH, True) is None  # upgrade
    ok = core.route("/healthz", False)  # health needs no token
    assert ok is not None and ok.status == HTTPStatus.OK and ok.body["workers"] == 2
    refused = core.route(wire.PATH, False)
    assert refused is not None and refused.status == HTTPStatus.UNAUTHORIZED
    assert refused.refused == "unauthorized"
    for path, status in (("/v1?x=1", HTTPStatus.BAD_REQUEST), ("/v2", HTTPStatus.NOT_FOUND)):
        answer = core.route(path, True)
        assert answer is not None and answer.status == status
    plain = core.route(wire.PATH, True, upgrade=False)  # a browser's GET: JSON, not text
    assert plain is not None and plain.status == HTTPStatus.UPGRADE_REQUIRED
    assert plain.body["error"] == "upgrade_required"
    core.begin_shutdown(2.0)
    stopping = core.route(wire.PATH, True)
    assert stopping is not None and stopping.body["error"] == "shutting_down"


def test_an_unreachable_store_is_retried_with_backoff_within_its_bound() -> None:
    retry = StoreRetry(wait_s=3.0, started=0.0)
    pauses = []
    now = 0.0
    while (pause := retry.failed(now)) is not None:
        pauses.append(pause)
        now += pause
    assert pauses[:4] == [0.25, 0.5, 1.0, 1.25] and sum(pauses) == pytest.approx(3.0)
    assert retry.attempts == len(pauses) + 1
    long = StoreRetry(wait_s=60.0, started=0.0)
    assert max(long.failed(t) or 0 for t in range(0, 30, 5)) <= 5.0
