"""Result tables (ours beside the paper's) as plain data rendered to text, markdown, HTML."""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import pandas as pd

from analysis import paper

#: Readable labels of the paper's objective prefixes.
OBJECTIVE_LABELS = {"Prog": "progress", "Bound": "bounds", "Prox": "proximity"}


@dataclass(frozen=True)
class Table:
    """A titled table of already formatted cells, with notes printed under it."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_text(self) -> str:
        widths = [max(len(c), *(len(r[i]) for r in self.rows)) if self.rows else len(c)
                  for i, c in enumerate(self.columns)]
        line = lambda cells: "  ".join(  # noqa: E731
            (c.ljust(w) if i == 0 else c.rjust(w)) for i, (c, w) in enumerate(zip(cells, widths)))
        out = [self.title, line(self.columns), "  ".join("-" * w for w in widths)]
        out += [line(r) for r in self.rows]
        out += [f"  note: {n}" for n in self.notes]
        return "\n".join(out)

    def to_markdown(self) -> str:
        out = [f"### {self.title}", "", "| " + " | ".join(self.columns) + " |",
               "| " + " | ".join("---" for _ in self.columns) + " |"]
        out += ["| " + " | ".join(r) + " |" for r in self.rows]
        if self.notes:
            out += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(out)

    def to_html(self) -> str:
        head = "".join(f"<th>{html.escape(c)}</th>" for c in self.columns)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                       for r in self.rows)
        notes = "".join(f"<li>{html.escape(n)}</li>" for n in self.notes)
        return (f"<h3>{html.escape(self.title)}</h3><table><thead><tr>{head}</tr></thead>"
                f"<tbody>{body}</tbody></table>" + (f"<ul class='notes'>{notes}</ul>"
                                                    if notes else ""))


def fmt(value: Any, digits: int = 2) -> str:
    """A cell: integers as such, floats to ``digits`` places, missing as an en dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, str):
        return value
    if isinstance(value, (bool,)):
        return "yes" if value else "no"
    if float(value).is_integer() and not isinstance(value, float):
        return str(int(value))
    return f"{float(value):.{digits}f}"


def race_rules(races: pd.DataFrame) -> pd.Series:
    """The rule set of every row (a table written before rule sets has none: each row
    reads as :func:`sim.case.recorded_rules` says)."""
    from sim.case import recorded_rules

    if "rules" in races.columns:
        return races["rules"].astype(str)
    return pd.Series(recorded_rules(None), index=races.index)


def rule_set_order(names: Iterable[str]) -> list[str]:
    """The distinct rule sets among ``names``, in catalogue order (authors first), then
    any others."""
    import sim

    present = set(names)
    return [r for r in sim.RULE_SETS if r in present] + sorted(present - set(sim.RULE_SETS))


def departure_notes(rule_sets: Sequence[str]) -> list[str]:
    """One note per way ``corrected`` departs from ``authors``, when both are shown."""
    import sim

    if not {"authors", "corrected"} <= set(rule_sets):
        return []
    return [f"corrected differs: {line}." for line in sim.RULE_SETS["corrected"].departures]


def table_one_values(races: pd.DataFrame) -> dict[str, dict[tuple[str, str], float]]:
    """Table I figures per (planner, rule set) from a races table: metric label ->
    (planner, rules) -> value.

    Counts are totals; costs are the mean over races of each objective's realised cost
    (its rule set's accounting); the lead proportion is a percentage of rounds.
    """
    out: dict[str, dict[tuple[str, str], float]] = {}
    cost_cols = [c for c in races.columns if c.startswith("realised_")]
    frame = races.assign(_rules=race_rules(races))
    for (planner, rules), group in frame.groupby(["planner", "_rules"], sort=False,
                                                  observed=True):
        key = (str(planner), str(rules))
        vals: dict[str, float] = {
            "races": int(len(group)),
            "passes": int(group["passed"].sum()),
            "out of bounds": int(group["out_of_bounds"].sum()),
            "collisions": int(group["collision"].sum()),
            "average minimum distance (m)": float(group["min_distance"].mean()),
        }
        for col in cost_cols:
            label = OBJECTIVE_LABELS.get(col[9:], col[9:])
            vals[f"average {label} cost"] = float(group[col].mean())
        vals["proportion in lead (%)"] = 100.0 * float(group["lead_fraction"].mean())
        vals["adjusted rounds (%)"] = 100.0 * float(
            (group["adjustments"] / group["rounds"]).mean())
        vals["mean wall time per race (ms)"] = float(group["elapsed_ms"].mean())
        for metric, v in vals.items():
            out.setdefault(metric, {})[key] = v
    return out


def table_one(races: pd.DataFrame) -> Table:
    """Table I: attacker racing performance over the grid: per planner, the paper's
    figure beside each rule set's (authors first)."""
    values = table_one_values(races)
    planners = list(dict.fromkeys(races["planner"].astype(str)))
    rule_sets = rule_set_order(race_rules(races))
    columns = ["metric"]
    for p in planners:
        columns += [f"{p} paper", *(f"{p} {r}" for r in rule_sets)]
    rows = []
    paper_rows = dict(paper.TABLE_I)
    paper_rows["races"] = {p: paper.TABLE_I_RACES_PER_PLANNER for p in ("scalar", "vector")}
    for metric, cells in values.items():
        row = [metric]
        digits = 1 if metric == "mean wall time per race (ms)" else 2
        for p in planners:
            ref: Any = paper_rows.get(metric, {}).get(p)
            if metric == "mean wall time per race (ms)":
                ref = paper.TABLE_I["time complexity"].get(p)
            row.append(fmt(ref, digits))
            row += [fmt(cells.get((p, r)), digits) for r in rule_sets]
        rows.append(tuple(row))
    notes = [
        "authors reproduces the authors' code decision for decision (the rules behind the "
        "paper's figures); corrected follows the paper's mathematics (docs/model.md, "
        "\"Rule sets\"). Nothing is tuned to match.",
        *departure_notes(rule_sets),
        "Collisions are checked at every simulation step in both rule sets (as the authors' "
        "exploration code does); the authors' grid never moved the collision footprints, so "
        "the paper's 0 is not evidence.",
        "The authors' race table has no minimum distance; both columns give racebound's.",
        "The paper gives time complexity; we give measured wall time per race.",
    ]
    counts = values.get("races", {})
    if any(v != paper.TABLE_I_RACES_PER_PLANNER for v in counts.values()):
        notes.insert(0, "Counts are over " + ", ".join(
            f"{int(v)} {p} ({r})" for (p, r), v in counts.items())
            + f" races (the paper: {paper.TABLE_I_RACES_PER_PLANNER} per planner).")
    return Table("Table I: attacker racing performance (grid search)", tuple(columns),
                 tuple(rows), tuple(notes))
