"""The wire format, defined once: what a race's request and answer look like in transit.

Every layer that speaks or stores a race imports its vocabulary from here: the race
(``racebound.sim.race`` builds :class:`Outcome`), the server (parses requests, encodes results,
logs rows), the explorers and the grid (send requests, read results). The module loads
pydantic and the standard library only (never numpy), so an explorer that imports it
pulls in nothing of the race's numeric stack. The metrics and the outcome type are
defined in :mod:`racebound.sim.outcome`, without pydantic, so that a race worker never loads it;
they are re-exported here.

Contents: the metric list and the outcome type with its wire and row forms; the
protocol's messages (version 1, documented in ``docs/protocol.md``), its error and close
codes and the retry rule a client follows; one message for every unknown name.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, TypeAdapter

from .case import DEFAULT_CASE
from .errors import unknown_name
from .outcome import FIELDS, METRICS, Metric, Outcome, metric_order
from .rules import DEFAULT_RULES

PROTOCOL_VERSION = 1
#: Path of the websocket endpoint for this protocol version.
PATH = f"/v{PROTOCOL_VERSION}"
#: Longest accepted request id and label (exploration, phase), in characters.
MAX_ID_CHARS = 128
MAX_LABEL_CHARS = 128

#: Environment variable holding the bearer token, for servers and clients alike.
TOKEN_ENV = "RACEBOUND_TOKEN"

# --- messages --------------------------------------------------------------------

Identifier = Annotated[str, StringConstraints(min_length=1, max_length=MAX_ID_CHARS)]
Label = Annotated[str, StringConstraints(min_length=1, max_length=MAX_LABEL_CHARS)]
Name = Annotated[str, StringConstraints(min_length=1, max_length=64)]


class Message(BaseModel):
    """Base of every message: unknown fields rejected, no coercion, finite numbers."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class DescribeRequest(Message):
    """Ask what the server offers: scenarios, planners, bounds, limits."""

    type: Literal["describe"] = "describe"
    id: Identifier | None = None


class RunRequest(Message):
    """Run one race (or answer it from the sample log) and classify it. Its case fields
    are :class:`racebound.sim.case.RaceCase`'s, with its defaults (a server fills in the cost
    structure and the solver from its catalogue)."""

    type: Literal["run"] = "run"
    id: Identifier = Field(description="client-chosen id, echoed in the result or error")
    scenario: Name
    planner: Name
    weights: list[float] = Field(min_length=1, max_length=16,
                                 description="attacker weights theta, one per objective")
    cost_structure: Name | None = Field(None, description="default: the server's default")
    solver: Name | None = Field(None, description="default: the planner's first solver")
    metrics: list[Metric] = Field(
        default_factory=lambda: list(DEFAULT_CASE.metrics),  # type: ignore[arg-type]
        max_length=3,
        description="stop the race once these classifications are decided; empty = full race")
    features: bool = Field(DEFAULT_CASE.features,
                           description="record the per-round features in the log")
    exploration: Label | None = Field(None, description="exploration id, for the log")
    phase: Label | None = Field(None, description="exploration phase label, for the log")
    no_cache: bool = Field(False, description="run the race even if the log has the answer")
    rules: Name = Field(DEFAULT_CASE.rules, description="rule set the race follows (describe "
                                                        "lists them): authors (default) or "
                                                        "corrected")


class StatsRequest(Message):
    """Ask for server counters."""

    type: Literal["stats"] = "stats"
    id: Identifier | None = None


class PingRequest(Message):
    """Application-level liveness check; answered with ``pong``."""

    type: Literal["ping"] = "ping"
    id: Identifier | None = None


ClientMessage = Union[DescribeRequest, RunRequest, StatsRequest, PingRequest]
CLIENT_TYPES: dict[str, type[Message]] = {
    "describe": DescribeRequest, "run": RunRequest, "stats": StatsRequest, "ping": PingRequest}


class Classifications(Message):
    """True = the target (success) mode: passed, stayed on track, no collision."""

    pass_: bool = Field(alias="pass")
    bounds: bool
    collision: bool

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True,
                              populate_by_name=True)


class ResultMessage(Message):
    """The answer to a ``run``: classifications, outcome and where it is logged.

    After an early stop only the classifications in ``decided`` are final."""

    type: Literal["result"] = "result"
    id: Identifier
    classifications: Classifications
    decided: list[Metric]
    stopped_early: bool
    outcome: Outcome
    elapsed_ms: float = Field(description="race time in the worker (original time if cached)")
    cached: bool
    sample_id: str = Field(description="id of this answer's row in the sample log")
    cached_from: str | None = Field(None, description="row whose race answered it, if cached")
    fingerprint: str = Field(description="model, rule set and code version of the race")
    rules: str = Field(description="rule set the race followed")

    def classification(self, metric: str) -> bool:
        """The class of ``metric`` (one of :data:`METRICS`)."""
        return self.outcome.classifications()[metric]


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
    kernels: dict[str, str] = Field(
        default_factory=dict,
        description="package -> the kernels its races run on: 'c' (compiled) or "
                    "'reference' (pure Python; the same results bit for bit, slower)")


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
SERVER_TYPES: dict[str, type[Message]] = {
    "result": ResultMessage, "error": ErrorMessage, "describe": DescribeReply,
    "stats": StatsReply, "pong": Pong}
_SERVER_MESSAGE: TypeAdapter[ServerMessage] = TypeAdapter(
    Annotated[ServerMessage, Field(discriminator="type")])


def parse_reply(frame: str | bytes) -> ServerMessage:
    """One frame a server sent -> its typed message (a client's side of the protocol).

    Raises:
        ValueError: the frame is not a well-formed server message (pydantic's
            ValidationError is a ValueError); a client treats that server as broken.
    """
    return _SERVER_MESSAGE.validate_json(frame)


def encode(message: Message) -> str:
    """A message as one compact JSON text frame."""
    return message.model_dump_json(by_alias=True)


# --- codes -----------------------------------------------------------------------

#: Every error code the server sends, with its meaning. Codes are stable API.
ERROR_CODES: dict[str, str] = {
    "invalid_json": "the text frame is not a JSON object (or has NaN/Infinity, or nests "
                    "deeper than max_json_depth)",
    "binary_frame": "binary frames are not accepted; send JSON text",
    "too_big": "the frame is longer than max_message_bytes",
    "unknown_type": "the message 'type' is missing or not a known client message",
    "invalid_message": "a field is missing, extra, of the wrong type or out of range, or a "
                       "string is not valid Unicode (lone surrogate, NUL)",
    "unknown_scenario": "the scenario is not offered (see describe)",
    "unknown_planner": "the planner is not offered (see describe)",
    "unknown_solver": "the solver is not offered for this planner",
    "unknown_cost_structure": "the cost structure is not offered",
    "unknown_metric": "a metric is not one of pass, bounds, collision",
    "unknown_rules": "the rule set is not offered (see describe: authors, corrected)",
    "invalid_weights": "wrong number of weights for the cost structure, or out of bounds",
    "duplicate_id": "a request with this id is still in flight on this connection",
    "busy": "too many requests in flight (on this connection or server-wide); retry later",
    "timeout": "the race exceeded the per-race time limit",
    "race_failed": "the race could not be run (the message says why, without internals)",
    "shutting_down": "the server is shutting down and accepts no new work",
    "internal_error": "the server failed unexpectedly while handling this request (logged "
                      "with its traceback); retry once, then give up on that request",
    "unauthorized": "missing or wrong token (HTTP 401 at the handshake, no frame)",
    "bad_request": "malformed handshake request, e.g. a query string (HTTP 400, no frame)",
    "upgrade_required": "the websocket path asked without a websocket upgrade, e.g. by a "
                        "browser (HTTP 426, no frame)",
}

#: What a client does with an error answer to a ``run``, by code (docs/protocol.md):
#: ``later``: send it again after a pause, to any live server; ``elsewhere``: this
#: server takes no more work, send it to another; ``once``: retry one time, then the
#: request has failed; ``failed``: this request (this race) failed, the others go on.
#: Any other code means the request itself is wrong: the whole run stops.
RETRY_RULES: dict[str, Literal["later", "elsewhere", "once", "failed"]] = {
    "busy": "later", "shutting_down": "elsewhere", "internal_error": "once",
    "race_failed": "failed", "timeout": "failed"}

#: Websocket close codes the server uses.
CLOSE_CODES: dict[int, str] = {
    1000: "normal closure, also after idle_timeout_s without traffic",
    1001: "server shutting down",
    1009: "frame larger than max_frame_bytes",
    1011: "keep-alive ping timed out, or the server could not send a reply",
}

__all__ = [
    "CLIENT_TYPES", "CLOSE_CODES", "Classifications", "ClientMessage", "CostStructureInfo",
    "DEFAULT_RULES",
    "DescribeReply", "DescribeRequest", "ERROR_CODES", "ErrorMessage", "FIELDS",
    "MAX_ID_CHARS", "MAX_LABEL_CHARS", "METRICS", "Message", "Metric", "Outcome", "PATH",
    "PROTOCOL_VERSION", "PingRequest", "PlannerInfo", "Pong", "RETRY_RULES", "ResultMessage",
    "RunRequest", "SERVER_TYPES", "ServerMessage", "StatsReply", "StatsRequest", "TOKEN_ENV",
    "encode",
    "metric_order", "parse_reply", "unknown_name",
]
