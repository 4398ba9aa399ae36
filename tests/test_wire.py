"""The wire format (sim.wire): one outcome type, one metric list, typed server messages."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from racebound.sim import wire
from racebound.sim.wire import METRICS, Outcome

outcomes = st.builds(
    Outcome, passed=st.booleans(), out_of_bounds=st.booleans(), collision=st.booleans(),
    min_distance=st.floats(0, 1e3), lead_fraction=st.floats(0, 1),
    realised_costs=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=16).map(tuple),
    adjustments=st.integers(0, 30))


def test_importing_the_wire_format_loads_no_numeric_stack() -> None:
    code = ("import sys, sim.wire; heavy = [m for m in ('numpy', 'numba', 'planners', "
            "'scipy', 'cvxpy') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


@given(outcomes)
def test_an_outcome_survives_its_wire_form_and_a_json_trip(o: Outcome) -> None:
    assert Outcome.from_wire(o.to_wire()) == o
    assert Outcome.from_wire(json.loads(json.dumps(o.to_wire()))) == o
    assert set(o.to_wire()) == set(wire.FIELDS)


@given(outcomes)
def test_classifications_are_the_target_modes_in_metric_order(o: Outcome) -> None:
    cls = o.classifications()
    assert tuple(cls) == METRICS
    assert cls == {"pass": o.passed, "bounds": not o.out_of_bounds,
                   "collision": not o.collision}


@pytest.mark.parametrize("change, field", [
    ({"extra": 1}, "extra"), ({"min_distance": math.nan}, "min_distance"),
    ({"passed": None}, "passed"), ({"realised_costs": "1,2"}, "realised_costs")])
def test_a_malformed_outcome_names_its_field(change: dict[str, object], field: str) -> None:
    data = {**Outcome(True, False, False, 1.0, 0.5, (1.0,), 0).to_wire(), **change}
    with pytest.raises(ValueError, match=field):
        Outcome.from_wire(data)


def test_a_missing_outcome_field_is_named() -> None:
    data = Outcome(True, False, False, 1.0, 0.5, (1.0,), 0).to_wire()
    del data["adjustments"]
    with pytest.raises(ValueError, match="adjustments"):
        Outcome.from_wire(data)


@given(st.lists(st.sampled_from(METRICS)))
def test_metric_order_is_canonical_and_duplicate_free(metrics: list[str]) -> None:
    assert wire.metric_order(metrics) == tuple(m for m in METRICS if m in metrics)


def test_metric_order_names_an_unknown_metric() -> None:
    with pytest.raises(ValueError, match="unknown metric 'speed'; known: pass, bounds, "
                                         "collision"):
        wire.metric_order(["pass", "speed"])


@given(outcomes, st.booleans())
def test_a_result_frame_parses_back_to_the_same_typed_message(o: Outcome, cached: bool) -> None:
    msg = wire.ResultMessage(
        id="r1", classifications=wire.Classifications.model_validate(o.classifications()),
        decided=list(METRICS), stopped_early=False, outcome=o, elapsed_ms=1.25, cached=cached,
        sample_id="s1", cached_from="s0" if cached else None, fingerprint="f", rules="authors")
    back = wire.parse_reply(wire.encode(msg))
    assert back == msg and isinstance(back, wire.ResultMessage)
    assert {m: back.classification(m) for m in METRICS} == o.classifications()


@pytest.mark.parametrize("frame", [
    "not json", "[]", '{"type": "nope"}', '{"type": "error", "code": "busy"}',
    '{"type": "pong", "id": null, "extra": 1}'])
def test_a_malformed_server_frame_is_a_value_error(frame: str) -> None:
    with pytest.raises(ValueError):
        wire.parse_reply(frame)


def test_every_retry_rule_names_a_documented_code() -> None:
    assert set(wire.RETRY_RULES) <= set(wire.ERROR_CODES)
    assert set(wire.RETRY_RULES.values()) <= {"later", "elsewhere", "once", "failed"}
