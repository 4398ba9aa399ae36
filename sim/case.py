"""One race's inputs as one frozen value: :class:`RaceCase`.

Every layer that names a race holds one: the wire's ``run`` request and the server's
validated request, the stored sample, the race result, the grid's tasks, an
exploration's template, the volume check and the runners that race them. Its defaults
are declared here once (:data:`DEFAULT_CASE`), its validation and canonical form in its
constructor, its cache key in :meth:`RaceCase.key`, its wire form in
:meth:`RaceCase.to_wire`, and the reading of rows and records written by older code in
:meth:`RaceCase.from_row` and :func:`recorded_rules`.

Standard library only (no numpy, no pydantic): a race worker, a client and a store
reader import it for nothing. What the case cannot check alone (that the scenario,
planner, solver and cost structure exist, how many weights the cost structure takes)
is checked where the registries are: ``sim.run_race`` and the server's catalogue.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError
from .outcome import METRICS, metric_order
from .rules import DEFAULT_RULES

#: The one rule for attacker weights accepted from users, by the ``racebound race``
#: command and by the validation server alike (its ``describe`` declares it): each in
#: [min, max]. (A case itself accepts any finite weight >= 0, as the planners do.)
WEIGHT_BOUNDS: tuple[float, float] = (0.0, 100.0)

#: What a row or record written before rule sets existed ran under: the model of that
#: code is today's ``corrected`` rule set. :func:`recorded_rules` applies it.
LEGACY_RULES = "corrected"


def weight_bounds_error(weights: Iterable[float],
                        bounds: tuple[float, float] = WEIGHT_BOUNDS) -> str | None:
    """Why ``weights`` break the bounds rule (one line), or None when they keep it."""
    lo, hi = bounds
    for i, w in enumerate(weights):
        if not math.isfinite(w):
            return f"weights[{i}] = {w!r} is not a finite number"
        if not lo <= w <= hi:
            return f"weights[{i}] = {w!r} is outside [{lo:g}, {hi:g}]"
    return None


def recorded_rules(name: str | None) -> str:
    """The rule set a stored row, record or table names, or :data:`LEGACY_RULES` when it
    names none (it was written before rule sets existed)."""
    return name or LEGACY_RULES


#: Every canonical metrics tuple (a subset of METRICS in their order), for the short way.
_CANONICAL_METRICS = frozenset(tuple(m for m, bit in zip(METRICS, bits) if bit)
                               for bits in itertools.product((0, 1), repeat=len(METRICS)))


def _canonical_weights(weights: Any) -> tuple[float, ...]:
    """``weights`` as a tuple of floats, each finite and >= 0, ``-0.0`` as ``0.0``;
    ConfigError naming the first that is not."""
    if type(weights) is tuple and weights and all(
            type(w) is float and 0.0 <= w < math.inf for w in weights):
        return tuple(w + 0.0 for w in weights)  # -0.0 -> 0.0: one key per race
    if isinstance(weights, (str, bytes)) or not isinstance(weights, Iterable):
        raise ConfigError(f"race case: weights must be numbers, got {weights!r}")
    out = []
    for i, w in enumerate(weights):
        if isinstance(w, bool) or not isinstance(w, (int, float)):
            raise ConfigError(f"race case: weights[{i}] = {w!r} is not a number")
        if not (math.isfinite(w) and w >= 0):
            raise ConfigError(f"race case: weights[{i}] = {w!r} must be finite and >= 0")
        out.append(float(w) + 0.0)
    if not out:
        raise ConfigError("race case: at least one weight is needed")
    return tuple(out)


@dataclass(frozen=True)
class RaceCase:
    """Everything that decides a race's answer, in canonical form: equal races compare
    equal and share one :meth:`key`.

    Attributes:
        scenario: spawn scenario name (``sim.SCENARIOS``).
        planner: attacker planner name (``planners.planner_names()``).
        weights: attacker objective weights theta, one per objective of the cost
            structure, finite and >= 0 (stored as floats, ``-0.0`` as ``0.0``).
        cost_structure: cost structure name (``planners.COST_STRUCTURES``).
        solver: the vector planner's solver; None: the planner's default (a server and
            a grid resolve it to the default's name before keying, see :meth:`resolved`).
        rules: rule set name (``sim.RULE_SETS``).
        metrics: stop the race at the end of the first round after which these
            classifications (``sim.METRICS``) are all decided; () runs all rounds.
            Canonical order, no duplicates.
        features: record the per-round features (the paper's named features).

    Raises:
        ConfigError: a name is empty, a weight is not a finite number >= 0 (or there is
            none), a metric is unknown, ``features`` is not a bool.
    """

    scenario: str = "inside_edge"
    planner: str = "scalar"
    weights: tuple[float, ...] = (1.0, 0.25, 0.25)
    cost_structure: str = "radial"
    solver: str | None = None
    rules: str = DEFAULT_RULES
    metrics: tuple[str, ...] = ()
    features: bool = False

    def __post_init__(self) -> None:
        # Every request builds a case (twice on a cache hit): the checks go the short
        # way for values already in canonical form and the long way only to say why not.
        for name in ("scenario", "planner", "cost_structure", "rules"):
            value = getattr(self, name)
            if type(value) is not str or not value:
                raise ConfigError(f"race case: {name} must be a non-empty name, got {value!r}")
        if self.solver is not None and (type(self.solver) is not str or not self.solver):
            raise ConfigError(f"race case: solver must be a name or None, got {self.solver!r}")
        object.__setattr__(self, "weights", _canonical_weights(self.weights))
        metrics = self.metrics
        if metrics != () and not (type(metrics) is tuple and all(type(m) is str for m in metrics)
                                  and metrics in _CANONICAL_METRICS):
            if not isinstance(metrics, str) and isinstance(metrics, Iterable):
                metrics = tuple(metrics)  # once: it may be an iterator
            if not isinstance(metrics, tuple) or not all(isinstance(m, str) for m in metrics):
                raise ConfigError(f"race case: metrics must be a list of names, got "
                                  f"{self.metrics!r}")
            try:
                object.__setattr__(self, "metrics", metric_order(metrics))
            except ValueError as exc:
                raise ConfigError(f"race case: {exc}") from None
        if type(self.features) is not bool:
            raise ConfigError(f"race case: features must be true or false, got "
                              f"{self.features!r}")

    def with_(self, **changes: Any) -> RaceCase:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def resolved(self, solvers: Mapping[str, Sequence[str]]) -> RaceCase:
        """This case with ``solver`` None replaced by the planner's default (the first of
        ``solvers[planner]``; a planner without solvers keeps None), so a request that
        names the default solver and one that leaves it out are one race, with one key."""
        if self.solver is not None:
            return self
        offered = solvers.get(self.planner, ())
        return self.with_(solver=offered[0]) if offered else self

    def key(self, fingerprint: str) -> str:
        """The race's identity under the model ``fingerprint``: the sample store's cache
        key and the grid's race key (64 hex digits). Everything that decides the answer
        is in it, canonical (weights as exact ``float.hex``, metrics as a set); resolve
        the solver first (:meth:`resolved`). The formula is the one the sample stores
        were written with: old stores keep answering from their rows."""
        payload = _CANONICAL({"f": fingerprint, "s": self.scenario, "p": self.planner,
                              "v": self.solver, "c": self.cost_structure,
                              "w": [w.hex() for w in self.weights],
                              "m": sorted(self.metrics), "x": self.features, "r": self.rules})
        return hashlib.sha256(payload.encode()).hexdigest()

    def to_wire(self) -> dict[str, Any]:
        """The case as the fields of a ``run`` message (``racebound.sim.wire.RunRequest``): a solver
        left to the planner's default is left out."""
        data: dict[str, Any] = {"scenario": self.scenario, "planner": self.planner,
                                "weights": list(self.weights),
                                "cost_structure": self.cost_structure,
                                "metrics": list(self.metrics), "features": self.features,
                                "rules": self.rules}
        if self.solver is not None:
            data["solver"] = self.solver
        return data

    @classmethod
    def from_wire(cls, data: Mapping[str, Any]) -> RaceCase:
        """The case in a ``run`` message's fields (other fields are ignored; a missing
        one takes its default). ConfigError names what is wrong."""
        given = {name: data[name] for name in CASE_FIELDS
                 if name in data and data[name] is not None}
        if "weights" in given:
            given["weights"] = _sequence(given["weights"], "weights")
        if "metrics" in given:
            given["metrics"] = _sequence(given["metrics"], "metrics")
        return cls(**given)

    @classmethod
    def from_row(cls, row: Mapping[str, Any]) -> RaceCase:
        """The one reader of the stored forms of a case: a sample store row (its
        ``features_requested`` column), a grid races-table row (weights in ``theta1``,
        ``theta2``...; solver ``""`` for none), a race record (``RaceResult.to_dict``),
        written by this code or an older one. A form without a rule set was written
        before rule sets existed and reads as :data:`LEGACY_RULES`; without metrics, as
        a full race; without the features flag, as none."""
        if "weights" in row:
            weights = _sequence(row["weights"], "weights")
        else:
            axes: list[Any] = []
            while f"theta{len(axes) + 1}" in row:
                axes.append(row[f"theta{len(axes) + 1}"])
            weights = tuple(axes)
        flag = row.get("features_requested", False)
        return cls(scenario=row["scenario"], planner=row["planner"], weights=tuple(weights),
                   cost_structure=row["cost_structure"], solver=row.get("solver") or None,
                   rules=recorded_rules(row.get("rules")),
                   metrics=tuple(_sequence(row.get("metrics") or (), "metrics")),
                   features=bool(flag))


#: The field names of a case, in order: also the names of its wire fields.
CASE_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(RaceCase))

#: The default race, the one place its defaults are written: the ``inside_edge`` spawn,
#: the scalar planner (the reference every other planner is compared against, and the
#: cheapest race) with weights (1, 0.25, 0.25) on the radial costs, the default rule set,
#: all 30 rounds, no features. ``racebound race``, ``sim.run_race``, the server's
#: ``describe`` and a worker's warm-up race all start from it.
DEFAULT_CASE = RaceCase()

#: The case an exploration explores unless told otherwise: the paper's headline study,
#: where the vector planner passes from ``inside_edge`` (each sample's race stops once
#: its pass is decided). It differs from :data:`DEFAULT_CASE` in the planner because the
#: paper explores the vector method; a single race defaults to the reference planner.
DEFAULT_EXPLORATION_CASE = DEFAULT_CASE.with_(planner="vector", metrics=("pass",))


def _sequence(value: Any, name: str) -> tuple[Any, ...]:
    """A JSON list (text, as a store keeps it) or a sequence, as a tuple."""
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except ValueError:
            raise ConfigError(f"race case: {name} is not a JSON list: {value[:40]!r}") from None
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"race case: {name} must be a list, got {value!r}")
    return tuple(value)


_CANONICAL = json.JSONEncoder(sort_keys=True, separators=(",", ":")).encode

__all__ = ["CASE_FIELDS", "DEFAULT_CASE", "DEFAULT_EXPLORATION_CASE", "LEGACY_RULES",
           "RaceCase", "WEIGHT_BOUNDS", "recorded_rules", "weight_bounds_error"]
