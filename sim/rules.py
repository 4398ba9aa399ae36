"""Rule sets: which reading of the model a race follows, as data.

A rule set decides three things the race loop consults and never hard-codes:

* **cost numerics**: whether candidate points are rounded before progress and
  proximity, how a candidate's progress is measured and which objectives are rounded;
* **the vector method**: which variant of the vector-cost planner the ``vector`` name
  builds (and the options of the other planners);
* **outcome accounting**: whether pass and out-of-bounds are checked at every
  integration step or at the decision points only, as the authors' race table does.

Two are defined: ``authors`` (the default: the authors' code, decision for decision,
docs/authors.md) and ``corrected`` (the paper's mathematics as docs/model.md §7.3 states
it); docs/model.md §7.1 sets them side by side. A third is one more :class:`RuleSet` in
:data:`RULE_SETS`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal, Mapping

from .errors import UnknownRulesError

ProgressMeasure = Literal["total_angle", "angle_span"]
Accounting = Literal["every_step", "decision_points"]


@dataclass(frozen=True)
class CostNumerics:
    """How cost matrices are computed from the roll-outs.

    Attributes:
        point_decimals: round candidate points (m) to this many decimals before measuring
            progress and proximity (``None``: use them as integrated). Bounds always use
            the unrounded points.
        progress: ``"total_angle"``: a candidate's progress is the total angle at its last
            point (docs/model.md §2.2); ``"angle_span"``: the polar angle at the round's
            start plus the wrapped angle from the candidate's first to its last point plus
            2 pi per completed lap (the authors' code, docs/authors.md §1.2).
        objective_decimals: objectives (by feature prefix) rounded to decimals after they
            are computed, e.g. ``(("Prog", 5), ("Prox", 5))``.

    Weighted sums are added in priority order under every rule set
    (:func:`planners.weighted_sum`), the only order that is the same on every CPU.
    """

    point_decimals: int | None = None
    progress: ProgressMeasure = "total_angle"
    objective_decimals: tuple[tuple[str, int], ...] = ()


@dataclass(frozen=True)
class RuleSet:
    """One reading of the model.

    Attributes:
        name: identifier used by every entry point (``rules=`` / ``--rules``).
        description: one line for listings.
        costs: cost numerics.
        vector_method: which vector-cost variant the planner name ``vector`` builds
            (``planners.VECTOR_METHODS``).
        accounting: ``"every_step"`` (docs/model.md §4.1) or ``"decision_points"``
            (docs/authors.md §4: pass and lead checked at the start of each round,
            out of bounds and realised costs from rounds 1..R-1 only).
        departures: one line per way this rule set departs from the other, for the notes
            of tables and reports.
    """

    name: str
    description: str
    costs: CostNumerics
    vector_method: str
    accounting: Accounting
    departures: tuple[str, ...] = ()

    def planner_options(self, planner: str) -> dict[str, Any]:
        """Constructor options this rule set gives the named built-in planner."""
        if planner == "vector":
            return {"method": self.vector_method}
        return {}

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


AUTHORS = RuleSet(
    name="authors",
    description="the authors' code decision for decision (the paper's published figures)",
    costs=CostNumerics(point_decimals=3, progress="angle_span",
                       objective_decimals=(("Prog", 5), ("Prox", 5))),
    vector_method="authors",
    accounting="decision_points",
)

CORRECTED = RuleSet(
    name="corrected",
    description="the paper's mathematics: transposed opponent matrix, exact costs, "
                "outcomes at every step",
    costs=CostNumerics(),
    vector_method="corrected",
    accounting="every_step",
    departures=(
        "the defender's matrix is transposed into the attacker's orientation (the authors "
        "index the attacker's columns by the defender's security index)",
        "a worst row attains an objective's maximum on the opponent's security column, "
        "and a constant objective marks no row as worst (the authors: any row holding a "
        "whole matrix's maximum, so C = 0 empties the candidate set in most rounds)",
        "weights scale the objectives the vector method works on (the authors: only the "
        "fallback sees them)",
        "identical opponent actions count once (hold and accelerate at the speed limit)",
        "costs from exact points, unrounded (the authors round points to 1 mm and progress "
        "and proximity to 5 decimals, which turns near-ties into ties)",
        "pass and out of bounds checked at every step of all 30 rounds (the authors: pass "
        "at the 30 decision points, out of bounds in rounds 1-29 only)",
    ),
)

#: The rule sets by name; the first is the default.
RULE_SETS: dict[str, RuleSet] = {r.name: r for r in (AUTHORS, CORRECTED)}
DEFAULT_RULES = AUTHORS.name


def rule_set(rules: str | RuleSet) -> RuleSet:
    """Look a rule set up by name (or pass one through)."""
    if isinstance(rules, RuleSet):
        return rules
    try:
        return RULE_SETS[rules]
    except (KeyError, TypeError):
        raise UnknownRulesError(str(rules), tuple(RULE_SETS)) from None


def rule_descriptions() -> Mapping[str, str]:
    """Name -> one-line description, in catalogue order."""
    return {name: r.description for name, r in RULE_SETS.items()}
