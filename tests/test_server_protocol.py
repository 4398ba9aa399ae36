"""The protocol core without sockets: parsing, validation, schema, Limits."""

from __future__ import annotations

import dataclasses
import json

import pytest
from pydantic import ValidationError

from racebound.server import Limits, LimitsError, ProtocolError
from racebound.server.protocol import Catalog, check_run, json_schemas, parse_message
from racebound.sim.wire import CLIENT_TYPES, ERROR_CODES, ResultMessage, RunRequest

pytestmark = pytest.mark.timeout(30)
LIMITS = Limits()
CATALOG = Catalog.from_registries()


def run(**fields: object) -> str:
    base = {"type": "run", "id": "r1", "scenario": "inside_edge", "planner": "scalar",
            "weights": [1.0, 0.25, 0.25]}
    base.update(fields)
    return json.dumps({k: v for k, v in base.items() if v is not ...})


def code_of(frame: str | bytes, limits: Limits = LIMITS) -> str:
    with pytest.raises(ProtocolError) as info:
        msg = parse_message(frame, limits)
        if isinstance(msg, RunRequest):
            check_run(msg, CATALOG, limits)
    assert info.value.code in ERROR_CODES
    return info.value.code


def test_valid_run_fills_defaults_and_canonicalises_metrics() -> None:
    msg = parse_message(run(metrics=["collision", "pass"], weights=[1, 0, -0.0]), LIMITS)
    spec = check_run(msg, CATALOG, LIMITS)  # type: ignore[arg-type]
    assert spec.cost_structure == "radial" and spec.solver is None
    assert spec.metrics == ("pass", "collision")
    assert spec.weights == (1.0, 0.0, 0.0) and str(spec.weights[2]) == "0.0"


def test_vector_planner_gets_its_default_solver() -> None:
    spec = check_run(parse_message(run(planner="vector"), LIMITS), CATALOG, LIMITS)  # type: ignore[arg-type]
    assert spec.solver == "fast"


@pytest.mark.parametrize("frame, code", [
    (b'{"type":"ping"}', "binary_frame"),
    ("not json", "invalid_json"),
    ("[1, 2]", "invalid_json"),
    ('{"type": "run", "weights": [NaN]}', "invalid_json"),
    ('{"type": "ping", "id": Infinity}', "invalid_json"),
    ("{}", "unknown_type"),
    ('{"type": "launch"}', "unknown_type"),
    ('{"type": 3}', "unknown_type"),
    ('{"type": "ping", "extra": 1}', "invalid_message"),
    (run(weights="1,2,3"), "invalid_message"),
    (run(weights=[True, 0.2, 0.2]), "invalid_message"),
    (run(weights=["1", 0.2, 0.2]), "invalid_message"),
    (run(weights=[1.0, 0.2, 0.2]).replace("1.0", "1e999"), "invalid_message"),
    (run(weights=[]), "invalid_message"),
    (run(id=...), "invalid_message"),
    (run(id=""), "invalid_message"),
    (run(id="x" * 129), "invalid_message"),
    (run(id=7), "invalid_message"),
    (run(features="yes"), "invalid_message"),
    (run(metrics=["speed"]), "invalid_message"),
    (run(exploration="e" * 200), "invalid_message"),
    (run(scenario="moon"), "unknown_scenario"),
    (run(planner="oracle"), "unknown_planner"),
    (run(planner="vector", solver="gurobi"), "unknown_solver"),
    (run(solver="fast"), "unknown_solver"),
    (run(solver="none"), "unknown_solver"),  # scalar has no solver choice: omit it
    (run(cost_structure="cubic"), "unknown_cost_structure"),
    (run(weights=[1.0, 0.25]), "invalid_weights"),
    (run(weights=[1.0, 0.25, 0.25, 1.0]), "invalid_weights"),
    (run(weights=[1.0, -0.5, 0.25]), "invalid_weights"),
    (run(weights=[1.0, 0.25, 100.5]), "invalid_weights"),
])
def test_bad_frames_get_their_documented_code(frame: str | bytes, code: str) -> None:
    assert code_of(frame) == code


def test_oversized_frame_is_too_big_before_parsing() -> None:
    small = Limits(max_message_bytes=100, max_frame_bytes=1000)
    assert code_of(run(phase="p" * 120), small) == "too_big"
    assert code_of("é" * 60, small) == "too_big"  # counted in UTF-8 bytes


def test_error_carries_the_request_id_when_readable() -> None:
    with pytest.raises(ProtocolError) as info:
        check_run(parse_message(run(weights=[1.0]), LIMITS), CATALOG, LIMITS)  # type: ignore[arg-type]
    assert info.value.request_id == "r1"
    with pytest.raises(ProtocolError) as info:
        parse_message(run(features=1), LIMITS)
    assert info.value.request_id == "r1" and "features" in info.value.message


def test_weight_bounds_come_from_limits() -> None:
    tight = Limits(weight_min=0.5, weight_max=2.0)
    assert code_of(run(weights=[1.0, 0.25, 0.25]), tight) == "invalid_weights"
    check_run(parse_message(run(weights=[1.0, 0.5, 2.0]), tight), CATALOG, tight)  # type: ignore[arg-type]


def test_schema_covers_every_message() -> None:
    schemas = json_schemas()
    assert set(schemas["client"]) == set(CLIENT_TYPES)
    assert set(schemas["server"]) == {"result", "error", "describe", "stats", "pong"}
    run_schema = schemas["client"]["run"]
    assert run_schema["additionalProperties"] is False
    assert {"id", "scenario", "planner", "weights"} <= set(run_schema["required"])
    assert "pass" in json.dumps(schemas["server"]["result"])
    json.dumps(schemas)  # serialisable


def test_result_message_validates_the_wire_shape() -> None:
    frame = {"type": "result", "id": "a", "classifications": {"pass": True, "bounds": True,
                                                              "collision": False},
             "decided": ["pass"], "stopped_early": True,
             "outcome": {"passed": True, "out_of_bounds": False, "collision": True,
                         "min_distance": 1.0, "lead_fraction": 0.5, "realised_costs": [1.0],
                         "adjustments": 0},
             "elapsed_ms": 1.0, "cached": False, "sample_id": "s", "cached_from": None,
             "fingerprint": "f", "rules": "authors"}
    assert ResultMessage.model_validate(frame).model_dump(mode="json", by_alias=True) == frame
    for part, name in (("outcome", "min_distance"), ("classifications", "pass")):
        broken = json.loads(json.dumps(frame))
        del broken[part][name]
        with pytest.raises(ValidationError, match=name):
            ResultMessage.model_validate(broken)
    with pytest.raises(ValidationError, match="extra"):
        ResultMessage.model_validate({**frame, "extra": 1})


@pytest.mark.parametrize("changes", [
    {"max_message_bytes": 0}, {"max_connections": -1}, {"race_timeout_s": float("nan")},
    {"max_frame_bytes": 10, "max_message_bytes": 20}, {"weight_min": -1.0},
    {"weight_min": 5.0, "weight_max": 1.0}, {"max_in_flight_total": 1},
    {"max_connections": 2.5}, {"idle_timeout_s": True},
])
def test_limits_reject_nonsense(changes: dict[str, object]) -> None:
    with pytest.raises(LimitsError):
        Limits(**changes)  # type: ignore[arg-type]


def test_limits_are_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        LIMITS.max_connections = 3  # type: ignore[misc]


# --- rule sets ---------------------------------------------------------------------

def test_rules_default_to_the_simulators_default_and_are_validated() -> None:
    from racebound import sim

    assert set(CATALOG.rules) == set(sim.RULE_SETS)
    spec = check_run(parse_message(run(), LIMITS), CATALOG, LIMITS)  # type: ignore[arg-type]
    assert spec.rules == "authors" and spec.to_wire()["rules"] == "authors"
    spec = check_run(parse_message(run(rules="corrected"), LIMITS), CATALOG,  # type: ignore[arg-type]
                     LIMITS)
    assert spec.rules == "corrected"


@pytest.mark.parametrize("value, code", [
    ("paper", "unknown_rules"), ("Authors", "unknown_rules"), ("authors ", "unknown_rules"),
    ("", "invalid_message"), (None, "invalid_message"), (1, "invalid_message"),
    (["authors"], "invalid_message"), ("x" * 65, "invalid_message")])
def test_bad_rules_are_clear_errors(value: object, code: str) -> None:
    with pytest.raises(ProtocolError) as info:
        check_run(parse_message(run(rules=value), LIMITS), CATALOG, LIMITS)  # type: ignore[arg-type]
    assert info.value.code == code and info.value.request_id == "r1"
    if code == "unknown_rules":
        msg = info.value.message
        assert "authors" in msg and "corrected" in msg and repr(value) in msg
        from racebound import sim
        assert all(r.description in msg for r in sim.RULE_SETS.values())


def test_rules_are_part_of_the_cache_key() -> None:
    a = check_run(parse_message(run(), LIMITS), CATALOG, LIMITS)  # type: ignore[arg-type]
    b = check_run(parse_message(run(rules="corrected"), LIMITS), CATALOG, LIMITS)  # type: ignore[arg-type]
    assert a.key("fp") != b.key("fp")
    assert a.key("fp") == check_run(parse_message(run(rules="authors"), LIMITS),  # type: ignore[arg-type]
                                    CATALOG, LIMITS).key("fp")


def test_schema_lists_rule_sets_with_descriptions() -> None:
    from racebound import sim

    schemas = json_schemas()
    assert schemas["rules"] == {n: r.description for n, r in sim.RULE_SETS.items()}
    assert schemas["default_rules"] == "authors"
    props = schemas["client"]["run"]["properties"]
    assert props["rules"]["default"] == "authors"
    assert "unknown_rules" in schemas["error_codes"]
    assert "rules" in schemas["server"]["result"]["required"]


def test_docs_list_every_limit_with_its_default() -> None:
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| ([^|]+) \|", doc, flags=re.M))
    defaults = Limits().to_dict()
    for name, value in defaults.items():
        if name in ("weight_min", "weight_max"):
            assert f"| {defaults['weight_min']}, {defaults['weight_max']} |" in doc
            continue
        assert name in rows, f"docs/protocol.md does not list Limits.{name}"
        assert rows[name].strip() == str(value), (name, rows[name], value)


def test_an_error_frame_can_always_be_sent() -> None:
    from racebound.server.protocol import error_frame
    from racebound.sim.wire import ErrorMessage, parse_reply

    ok = parse_reply(error_frame(ProtocolError("busy", "later", "r1")))
    assert ok == ErrorMessage(id="r1", code="busy", message="later")
    for exc in (ProtocolError("race_failed", "bad \ud800 text", "r2"),
                ProtocolError("race_failed", "fine \ud800", "id \udfff")):
        back = parse_reply(error_frame(exc))
        assert isinstance(back, ErrorMessage) and back.id is None
        assert back.code == "race_failed" and "\ud800" not in back.message
