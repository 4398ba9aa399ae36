"""The wire protocol (version 1): typed messages, parsing and validation, no I/O.

Every frame is a JSON text object with a ``type``. :func:`parse_message` turns one frame
(text or bytes, as received) into a typed client message or raises
:class:`~server.errors.ProtocolError` carrying a stable code; :func:`check_run` applies
the server's catalogue (known scenarios, planners, solvers, cost structures) and weight
bounds. Nothing here touches a socket, a process pool or the store, so the whole
protocol is testable with plain function calls.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, Mapping, Union

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError

from .errors import ProtocolError
from .limits import Limits

PROTOCOL_VERSION = 1
#: Path of the websocket endpoint for this protocol version.
PATH = f"/v{PROTOCOL_VERSION}"
#: Longest accepted request id and label (exploration, phase), in characters.
MAX_ID_CHARS = 128
MAX_LABEL_CHARS = 128

#: Every error code the server sends, with its meaning. Codes are stable API.
ERROR_CODES: dict[str, str] = {
    "invalid_json": "the text frame is not a JSON object (or has NaN/Infinity)",
    "binary_frame": "binary frames are not accepted; send JSON text",
    "too_big": "the frame is longer than max_message_bytes",
    "unknown_type": "the message 'type' is missing or not a known client message",
    "invalid_message": "a field is missing, extra, of the wrong type or out of range",
    "unknown_scenario": "the scenario is not offered (see describe)",
    "unknown_planner": "the planner is not offered (see describe)",
    "unknown_solver": "the solver is not offered for this planner",
    "unknown_cost_structure": "the cost structure is not offered",
    "unknown_metric": "a metric is not one of pass, bounds, collision",
    "unknown_rules": "the rule set is not offered (see describe)",
    "invalid_weights": "wrong number of weights for the cost structure, or out of bounds",
    "duplicate_id": "a request with this id is still in flight on this connection",
    "busy": "too many requests in flight (on this connection or server-wide); retry later",
    "timeout": "the race exceeded the per-race time limit",
    "race_failed": "the race could not be run (the message says why, without internals)",
    "shutting_down": "the server is shutting down and accepts no new work",
    "unauthorized": "missing or wrong token (HTTP 401 at the handshake, no frame)",
}

#: Websocket close codes the server uses.
CLOSE_CODES: dict[int, str] = {
    1000: "normal closure, also after idle_timeout_s without traffic",
    1001: "server shutting down",
    1009: "frame larger than max_frame_bytes",
    1011: "keep-alive ping timed out or internal error",
}

Identifier = Annotated[str, StringConstraints(min_length=1, max_length=MAX_ID_CHARS)]
Label = Annotated[str, StringConstraints(min_length=1, max_length=MAX_LABEL_CHARS)]
Name = Annotated[str, StringConstraints(min_length=1, max_length=64)]
Metric = Literal["pass", "bounds", "collision"]


class Message(BaseModel):
    """Base of every message: unknown fields rejected, no coercion, finite numbers."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


# --- client -> server -------------------------------------------------------------


class DescribeRequest(Message):
    """Ask what the server offers: scenarios, planners, bounds, limits."""

    type: Literal["describe"]
    id: Identifier | None = None


class RunRequest(Message):
    """Run one race (or answer it from the sample log) and classify it."""

    type: Literal["run"]
    id: Identifier = Field(description="client-chosen id, echoed in the result or error")
    scenario: Name
    planner: Name
    weights: list[float] = Field(min_length=1, max_length=16,
                                 description="attacker weights theta, one per objective")
    cost_structure: Name | None = Field(None, description="default: the server's default")
    solver: Name | None = Field(None, description="default: the planner's first solver")
    metrics: list[Metric] = Field(
        default_factory=list, max_length=3,
        description="stop the race once these classifications are decided; empty = full race")
    features: bool = Field(False, description="record the per-round features in the log")
    exploration: Label | None = Field(None, description="exploration id, for the log")
    phase: Label | None = Field(None, description="exploration phase label, for the log")
    no_cache: bool = Field(False, description="run the race even if the log has the answer")
    rules: Name = Field("authors", description="rule set: 'authors' (the authors' code, "
                                               "the default) or 'corrected' (see describe)")


class StatsRequest(Message):
    """Ask for server counters."""

    type: Literal["stats"]
    id: Identifier | None = None


class PingRequest(Message):
    """Application-level liveness check; answered with ``pong``."""

    type: Literal["ping"]
    id: Identifier | None = None


ClientMessage = Union[DescribeRequest, RunRequest, StatsRequest, PingRequest]
CLIENT_TYPES: dict[str, type[Message]] = {
    "describe": DescribeRequest, "run": RunRequest, "stats": StatsRequest, "ping": PingRequest}


# --- server -> client -------------------------------------------------------------


class Classifications(Message):
    """True = the target (success) mode: passed, stayed on track, no collision."""

    pass_: bool = Field(alias="pass")
    bounds: bool
    collision: bool

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True,
                              populate_by_name=True)


class OutcomeMetrics(Message):
    passed: bool
    out_of_bounds: bool
    collision: bool
    min_distance: float = Field(description="m")
    lead_fraction: float
    realised_costs: list[float]
    adjustments: int


class ResultMessage(Message):
    """The answer to a ``run``: classifications, outcome metrics and where it is logged.

    After an early stop only the classifications in ``decided`` are final."""

    type: Literal["result"] = "result"
    id: Identifier
    classifications: Classifications
    decided: list[Metric]
    stopped_early: bool
    outcome: OutcomeMetrics
    elapsed_ms: float = Field(description="race time in the worker (original time if cached)")
    cached: bool
    sample_id: str = Field(description="id of this answer's row in the sample log")
    cached_from: str | None = Field(None, description="row whose race answered it, if cached")
    fingerprint: str = Field(description="model fingerprint of the race's rule set")
    rules: str = Field(description="the rule set the race followed")


class ErrorMessage(Message):
    type: Literal["error"] = "error"
    id: str | None = None
    code: str
    message: str


class PlannerInfo(Message):
    solvers: list[str]
    default_solver: str | None


class CostStructureInfo(Message):
    objectives: list[str]
    g: int
    description: str


class DescribeReply(Message):
    type: Literal["describe"] = "describe"
    id: str | None = None
    protocol: int
    server_version: str
    fingerprint: str = Field(description="model fingerprint of the default rule set")
    fingerprints: dict[str, str] = Field(description="rule set -> model fingerprint")
    rules: dict[str, str] = Field(description="rule set -> one-line description; the "
                                              "first is the default")
    scenarios: dict[str, str]
    planners: dict[str, PlannerInfo]
    cost_structures: dict[str, CostStructureInfo]
    metrics: list[str]
    weight_bounds: tuple[float, float]
    defaults: dict[str, Any]
    limits: dict[str, Any]
    error_codes: dict[str, str]


class StatsReply(Message):
    type: Literal["stats"] = "stats"
    id: str | None = None
    uptime_s: float
    connections: int
    in_flight: int
    workers: int
    requests: int
    results: int
    cached_results: int
    errors: int
    samples_stored: int


class Pong(Message):
    type: Literal["pong"] = "pong"
    id: str | None = None


ServerMessage = Union[ResultMessage, ErrorMessage, DescribeReply, StatsReply, Pong]


# --- parsing ----------------------------------------------------------------------


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} is not allowed")


def _request_id(payload: Any) -> str | None:
    if isinstance(payload, dict):
        rid = payload.get("id")
        if isinstance(rid, str) and 0 < len(rid) <= MAX_ID_CHARS:
            return rid
    return None


def parse_message(frame: str | bytes, limits: Limits) -> ClientMessage:
    """One received frame -> a typed client message.

    Raises:
        ProtocolError: ``binary_frame``, ``too_big``, ``invalid_json``, ``unknown_type``
            or ``invalid_message``; ``request_id`` is set when the id could be read.
    """
    if isinstance(frame, (bytes, bytearray, memoryview)):
        raise ProtocolError("binary_frame", "binary frames are not accepted; send JSON text")
    size = len(frame.encode("utf-8")) if len(frame) * 4 > limits.max_message_bytes else len(frame)
    if size > limits.max_message_bytes:
        raise ProtocolError("too_big", f"frame of {size} bytes exceeds max_message_bytes "
                                       f"{limits.max_message_bytes}")
    try:
        payload = json.loads(frame, parse_constant=_reject_constant)
    except ValueError as exc:  # JSONDecodeError is a ValueError
        raise ProtocolError("invalid_json", f"not valid JSON: {exc}") from None
    rid = _request_id(payload)
    if not isinstance(payload, dict):
        raise ProtocolError("invalid_json", "a message must be a JSON object")
    kind = payload.get("type")
    model = CLIENT_TYPES.get(kind) if isinstance(kind, str) else None
    if model is None:
        raise ProtocolError("unknown_type", f"unknown message type {str(kind)[:40]!r}; known: "
                                            f"{', '.join(CLIENT_TYPES)}", rid)
    try:
        return model.model_validate(payload)  # type: ignore[return-value]
    except ValidationError as exc:
        raise ProtocolError("invalid_message", _summarise(exc), rid) from None


def _summarise(exc: ValidationError) -> str:
    """A short, safe description of the first few validation problems."""
    parts = []
    for err in exc.errors(include_url=False, include_input=False)[:3]:
        where = ".".join(str(p) for p in err["loc"]) or "message"
        parts.append(f"{where}: {err['msg']}")
    more = exc.error_count() - len(parts)
    return "; ".join(parts) + (f" (+{more} more)" if more > 0 else "")


@dataclass(frozen=True)
class Catalog:
    """What the server offers; plain data, built from the registries at start-up.

    Attributes:
        scenarios: name -> description.
        solvers: planner -> accepted solvers (first = default).
        cost_structures: name -> (objective names, description).
        default_cost_structure: used when a request names none.
    """

    scenarios: Mapping[str, str]
    solvers: Mapping[str, tuple[str, ...]]
    cost_structures: Mapping[str, tuple[tuple[str, ...], str]]
    default_cost_structure: str = "radial"
    rules: Mapping[str, str] = field(default_factory=lambda: {"authors": "", "corrected": ""})

    @classmethod
    def from_registries(cls) -> "Catalog":
        from planners import COST_STRUCTURES, SOLVERS, planner_names
        from sim import SCENARIOS, rule_descriptions

        return cls({s.name: s.description for s in SCENARIOS.values()},
                   {p: tuple(SOLVERS.get(p, ())) for p in planner_names()},
                   {c.name: (tuple(c.objectives), c.description)
                    for c in COST_STRUCTURES.values()},
                   rules=dict(rule_descriptions()))


@dataclass(frozen=True)
class RaceSpec:
    """A validated run request with every default filled in: the race's full input."""

    scenario: str
    planner: str
    solver: str | None
    cost_structure: str
    weights: tuple[float, ...]
    metrics: tuple[str, ...]
    features: bool
    rules: str = "authors"

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "planner": self.planner, "solver": self.solver,
                "cost_structure": self.cost_structure, "weights": list(self.weights),
                "metrics": list(self.metrics), "features": self.features,
                "rules": self.rules}


def check_run(req: RunRequest, catalog: Catalog, limits: Limits) -> RaceSpec:
    """Apply the catalogue and weight bounds to a run request.

    Raises:
        ProtocolError: ``unknown_scenario``, ``unknown_planner``, ``unknown_solver``,
            ``unknown_cost_structure``, ``unknown_rules`` or ``invalid_weights``.
    """
    rid = req.id
    if req.rules not in catalog.rules:
        raise ProtocolError("unknown_rules", f"unknown rule set {req.rules!r}; known: "
                                             f"{', '.join(catalog.rules)}", rid)
    if req.scenario not in catalog.scenarios:
        raise ProtocolError("unknown_scenario", f"unknown scenario {req.scenario!r}; known: "
                                                f"{', '.join(catalog.scenarios)}", rid)
    if req.planner not in catalog.solvers:
        raise ProtocolError("unknown_planner", f"unknown planner {req.planner!r}; known: "
                                               f"{', '.join(catalog.solvers)}", rid)
    offered = catalog.solvers[req.planner]
    # Planners without a real solver choice list "none"; they run with solver None.
    real = tuple(s for s in offered if s != "none")
    if req.solver is None or (req.solver == "none" and not real):
        solver = real[0] if real else None
    elif req.solver in real:
        solver = req.solver
    else:
        raise ProtocolError("unknown_solver", f"planner {req.planner!r} offers solvers: "
                                              f"{', '.join(offered)}; got {req.solver!r}", rid)
    structure = req.cost_structure or catalog.default_cost_structure
    if structure not in catalog.cost_structures:
        raise ProtocolError("unknown_cost_structure",
                            f"unknown cost structure {structure!r}; known: "
                            f"{', '.join(catalog.cost_structures)}", rid)
    g = len(catalog.cost_structures[structure][0])
    if len(req.weights) != g:
        raise ProtocolError("invalid_weights", f"cost structure {structure!r} needs exactly {g} "
                                               f"weights, got {len(req.weights)}", rid)
    lo, hi = limits.weight_min, limits.weight_max
    for i, w in enumerate(req.weights):
        if not (math.isfinite(w) and lo <= w <= hi):
            raise ProtocolError("invalid_weights",
                                f"weights[{i}] = {w!r} is outside [{lo:g}, {hi:g}]", rid)
    # Order-independent and duplicate-free, so equal requests share one cache key.
    metrics = tuple(m for m in ("pass", "bounds", "collision") if m in req.metrics)
    return RaceSpec(req.scenario, req.planner, solver, structure,
                    tuple(float(w) + 0.0 for w in req.weights), metrics, req.features,  # -0.0 -> 0.0
                    req.rules)


def encode(message: Message) -> str:
    """A server message as one compact JSON text frame."""
    return message.model_dump_json(by_alias=True)


def error_frame(exc: ProtocolError) -> str:
    return encode(ErrorMessage(id=exc.request_id, code=exc.code, message=exc.message))


def json_schemas() -> dict[str, Any]:
    """The JSON Schema of every client and server message, keyed by direction and type."""
    client = {name: model.model_json_schema() for name, model in CLIENT_TYPES.items()}
    server = {"result": ResultMessage, "error": ErrorMessage, "describe": DescribeReply,
              "stats": StatsReply, "pong": Pong}
    return {"protocol": PROTOCOL_VERSION, "path": PATH,
            "client": client,
            "server": {name: m.model_json_schema(by_alias=True)  # type: ignore[attr-defined]
                       for name, m in server.items()},
            "error_codes": ERROR_CODES,
            "close_codes": {str(k): v for k, v in CLOSE_CODES.items()}}


__all__ = [
    "CLIENT_TYPES", "CLOSE_CODES", "Catalog", "ClientMessage", "DescribeReply",
    "DescribeRequest", "ERROR_CODES", "ErrorMessage", "MAX_ID_CHARS", "MAX_LABEL_CHARS",
    "PATH", "PROTOCOL_VERSION", "PingRequest", "Pong", "RaceSpec", "ResultMessage",
    "RunRequest", "ServerMessage", "StatsReply", "StatsRequest", "check_run", "encode",
    "error_frame", "json_schemas", "parse_message",
]
