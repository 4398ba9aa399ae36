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
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Any, Mapping

from pydantic import ValidationError

from racebound.sim import rules as sim_rules
from racebound.sim.case import DEFAULT_CASE, RaceCase
from racebound.sim.wire import (CLIENT_TYPES, CLOSE_CODES, DEFAULT_RULES, ERROR_CODES, MAX_ID_CHARS,
                      METRICS, PATH, PROTOCOL_VERSION, SERVER_TYPES, ClientMessage,
                      CostStructureInfo, DescribeReply, ErrorMessage, PlannerInfo, RunRequest,
                      encode, unknown_name)

from .errors import ProtocolError
from .limits import Limits

# --- parsing ----------------------------------------------------------------------


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} is not allowed")


def _request_id(payload: Any) -> str | None:
    if isinstance(payload, dict):
        rid = payload.get("id")
        if isinstance(rid, str) and 0 < len(rid) <= MAX_ID_CHARS:
            return rid
    return None


def _check_structure(payload: Any, max_depth: int) -> None:
    """Iteratively (no recursion, whatever the input): nesting at most ``max_depth``
    deep, and every string (keys included) valid Unicode that can be sent back and
    stored: no lone surrogates (``"\\ud800"`` decodes to one), no NUL."""
    stack: list[tuple[Any, int]] = [(payload, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, str):
            _check_text(value)
        elif isinstance(value, (dict, list)):
            if depth > max_depth:
                raise ProtocolError("invalid_json", f"JSON nested deeper than {max_depth} "
                                                    "levels (max_json_depth)")
            if isinstance(value, dict):
                for k, v in value.items():
                    _check_text(k)
                    stack.append((v, depth + 1))
            else:
                stack.extend((v, depth + 1) for v in value)


def _check_text(text: str) -> None:
    if "\x00" in text:
        raise ProtocolError("invalid_message", "strings must not contain NUL (\\u0000)")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise ProtocolError("invalid_message", "strings must be valid Unicode (a lone "
                                               "surrogate such as \\ud800 is not)") from None


def parse_message(frame: str | bytes, limits: Limits) -> ClientMessage:
    """One received frame -> a typed client message.

    Raises:
        ProtocolError: ``binary_frame``, ``too_big``, ``invalid_json``, ``unknown_type``
            or ``invalid_message``; ``request_id`` is set when the id could be read (a
            valid string, so it can be echoed).
    """
    if isinstance(frame, (bytes, bytearray, memoryview)):
        raise ProtocolError("binary_frame", "binary frames are not accepted; send JSON text")
    if not isinstance(frame, str):
        raise ProtocolError("invalid_json", "a frame must be JSON text")
    try:
        size = len(frame.encode("utf-8", "surrogatepass"))
    except UnicodeError:  # not reachable from a websocket (UTF-8 is checked on receipt)
        raise ProtocolError("invalid_json", "the frame is not valid UTF-8 text") from None
    if size > limits.max_message_bytes:
        raise ProtocolError("too_big", f"frame of {size} bytes exceeds max_message_bytes "
                                       f"{limits.max_message_bytes}")
    try:
        payload = json.loads(frame, parse_constant=_reject_constant)
    except ValueError as exc:  # JSONDecodeError is a ValueError
        raise ProtocolError("invalid_json", f"not valid JSON: {exc}") from None
    except RecursionError:  # the C decoder's own depth guard
        raise ProtocolError("invalid_json", f"JSON nested deeper than "
                                            f"{limits.max_json_depth} levels (max_json_depth)"
                            ) from None
    rid = _request_id(payload)
    if rid is not None:  # echo the id only if it can be sent back and stored
        try:
            _check_text(rid)
        except ProtocolError:
            rid = None
    # A decoded string holds NUL or a lone surrogate only if the frame has a \u escape
    # or is not ASCII, and nesting is never deeper than the opening brackets: a typical
    # frame needs no walk.
    if not frame.isascii() or "\\u" in frame or \
            frame.count("{") + frame.count("[") > limits.max_json_depth:
        try:
            _check_structure(payload, limits.max_json_depth)
        except ProtocolError as exc:
            raise ProtocolError(exc.code, exc.message, rid) from None
    if not isinstance(payload, dict):
        raise ProtocolError("invalid_json", "a message must be a JSON object")
    kind = payload.get("type")
    model = CLIENT_TYPES.get(kind) if isinstance(kind, str) else None
    if "type" not in payload:
        raise ProtocolError("unknown_type", f"a message needs a \"type\" field, one of: "
                                            f"{', '.join(CLIENT_TYPES)}", rid)
    if model is None:
        raise ProtocolError("unknown_type", f"unknown message type {str(kind)[:40]!r}; known: "
                                            f"{', '.join(CLIENT_TYPES)}", rid)
    try:
        return model.model_validate(payload)  # type: ignore[return-value]
    except ValidationError as exc:
        raise ProtocolError("invalid_message", _summarise(exc), rid) from None
    except RecursionError:
        raise ProtocolError("invalid_json", "JSON nested too deeply", rid) from None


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
        rules: rule set name -> one-line description.
    """

    scenarios: Mapping[str, str]
    solvers: Mapping[str, tuple[str, ...]]
    cost_structures: Mapping[str, tuple[tuple[str, ...], str]]
    default_cost_structure: str = DEFAULT_CASE.cost_structure
    rules: Mapping[str, str] = dataclass_field(default_factory=sim_rules.rule_descriptions)

    @classmethod
    def from_registries(cls) -> "Catalog":
        from racebound.planners import COST_STRUCTURES, SOLVERS, planner_names
        from racebound.sim import SCENARIOS, rule_descriptions

        return cls({s.name: s.description for s in SCENARIOS.values()},
                   {p: tuple(SOLVERS.get(p, ())) for p in planner_names()},
                   {c.name: (tuple(c.objectives), c.description)
                    for c in COST_STRUCTURES.values()}, rules=rule_descriptions())

    def defaults(self) -> dict[str, Any]:
        """What ``describe`` declares as defaults: :data:`racebound.sim.case.DEFAULT_CASE` as this
        catalogue offers it (its weights trimmed or padded to the default cost
        structure's objective count)."""
        d = DEFAULT_CASE
        g = len(self.cost_structures[self.default_cost_structure][0])
        return {"scenario": d.scenario if d.scenario in self.scenarios
                else next(iter(self.scenarios)),
                "planner": d.planner, "cost_structure": self.default_cost_structure,
                "weights": [*d.weights[:g], *(d.weights[-1:] * max(0, g - len(d.weights)))],
                "metrics": list(d.metrics), "features": d.features, "rules": d.rules}

    def describe(self, rid: str | None, *, limits: Limits, version: str, fingerprint: str,
                 fingerprints: Mapping[str, str],
                 kernels: Mapping[str, str] | None = None) -> DescribeReply:
        """The ``describe`` answer of a server offering this catalogue."""
        planners = {name: PlannerInfo(solvers=list(solvers),
                                      default_solver=solvers[0] if solvers else None)
                    for name, solvers in self.solvers.items()}
        structures = {name: CostStructureInfo(objectives=list(obj), g=len(obj), description=desc)
                      for name, (obj, desc) in self.cost_structures.items()}
        return DescribeReply(
            id=rid, protocol=PROTOCOL_VERSION, server_version=version,
            fingerprint=fingerprint, fingerprints=dict(fingerprints),
            rules=dict(self.rules), scenarios=dict(self.scenarios),
            planners=planners, cost_structures=structures, metrics=list(METRICS),
            weight_bounds=(limits.weight_min, limits.weight_max),
            defaults=self.defaults(),
            limits=limits.to_dict(), error_codes=ERROR_CODES, kernels=dict(kernels or {}))


def check_run(req: RunRequest, catalog: Catalog, limits: Limits) -> RaceCase:
    """Apply the catalogue and weight bounds to a run request: the race it asks for,
    with every default filled in and the solver resolved (so equal requests share one
    cache key, :meth:`RaceCase.key`).

    Raises:
        ProtocolError: ``unknown_scenario``, ``unknown_planner``, ``unknown_solver``,
            ``unknown_cost_structure``, ``unknown_rules`` or ``invalid_weights``.
    """
    rid = req.id
    if req.rules not in catalog.rules:
        described = "; ".join(f"{name}: {desc}" for name, desc in catalog.rules.items() if desc)
        raise ProtocolError("unknown_rules", unknown_name("rule set", req.rules, catalog.rules)
                            + (f" ({described})" if described else ""), rid)
    if req.scenario not in catalog.scenarios:
        raise ProtocolError("unknown_scenario",
                            unknown_name("scenario", req.scenario, catalog.scenarios), rid)
    if req.planner not in catalog.solvers:
        raise ProtocolError("unknown_planner",
                            unknown_name("planner", req.planner, catalog.solvers), rid)
    offered = catalog.solvers[req.planner]
    if req.solver is None:
        solver = offered[0] if offered else None
    elif req.solver in offered:
        solver = req.solver
    else:
        raise ProtocolError("unknown_solver", unknown_name(
            "solver", req.solver, offered, of=f"planner {req.planner!r}"), rid)
    structure = req.cost_structure or catalog.default_cost_structure
    if structure not in catalog.cost_structures:
        raise ProtocolError("unknown_cost_structure", unknown_name(
            "cost structure", structure, catalog.cost_structures), rid)
    g = len(catalog.cost_structures[structure][0])
    if len(req.weights) != g:
        raise ProtocolError("invalid_weights", f"cost structure {structure!r} needs exactly {g} "
                                               f"weights, got {len(req.weights)}", rid)
    lo, hi = limits.weight_min, limits.weight_max
    for i, w in enumerate(req.weights):
        if not (math.isfinite(w) and lo <= w <= hi):
            raise ProtocolError("invalid_weights",
                                f"weights[{i}] = {w!r} is outside [{lo:g}, {hi:g}]", rid)
    # The case's canonical form: metrics order-free and without duplicates, -0.0 as 0.0.
    return RaceCase(req.scenario, req.planner, tuple(req.weights), structure, solver,
                    req.rules, tuple(req.metrics), req.features)


def error_frame(exc: ProtocolError) -> str:
    """The error frame for ``exc``; an id or message that cannot be encoded (never from
    :func:`parse_message`) is replaced, so an error frame can always be sent."""
    try:
        return encode(ErrorMessage(id=exc.request_id, code=exc.code, message=exc.message))
    except ValueError:  # pydantic's ValidationError and PydanticSerializationError
        message = exc.message.encode("utf-8", "replace").decode("utf-8")
        return encode(ErrorMessage(id=None, code=exc.code, message=message))


def json_schemas() -> dict[str, Any]:
    """The JSON Schema of every client and server message, keyed by direction and type."""
    client = {name: model.model_json_schema() for name, model in CLIENT_TYPES.items()}
    return {"protocol": PROTOCOL_VERSION, "path": PATH,
            "client": client,
            "server": {name: m.model_json_schema(by_alias=True)  # type: ignore[attr-defined]
                       for name, m in SERVER_TYPES.items()},
            "error_codes": ERROR_CODES,
            "rules": sim_rules.rule_descriptions(), "default_rules": DEFAULT_RULES,
            "close_codes": {str(k): v for k, v in CLOSE_CODES.items()}}


__all__ = ["Catalog", "check_run", "error_frame", "json_schemas",
           "parse_message"]
