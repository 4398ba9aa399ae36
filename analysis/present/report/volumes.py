"""Table II: the explorations' success volumes beside the paper's, and the envelope
comparison of the two planners."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import sim

from analysis import paper
from analysis.present.exploration import ExplorationView
from analysis.rundir import RunDir
from analysis.tables import Table, fmt, rule_set_order


#: Column label of explorations whose rule set is unknown (imported from elsewhere).
IMPORTED = "imported"


def volume_estimated(v: ExplorationView) -> bool:
    """False for one of our records cut short (``--max-samples``): a volume from part
    of the boundary is no estimate, so tables show none."""
    return bool(v.extra.get("volume_estimated", True))


def volume_of(v: ExplorationView) -> float | None:
    if not volume_estimated(v):
        return None
    vol = v.volume_reported
    if vol is None:
        vol = v.volume_from_boundary()
    if vol is None:
        vol = v.volume_from_samples()
    return vol


def table_two(views: Sequence[ExplorationView],
              checks: Mapping[tuple[str, str, str, str], Any] | None = None) -> list[Table]:
    """Table II (the paper's figure beside each rule set's) and the planners' envelope
    comparison per rule set; a note names explorations a sample cap cut short.
    ``checks`` (:mod:`analysis.campaigns.volume_check`, by (scenario, metric, planner, rules)) add
    a column per rule set with the directly measured success share."""
    from analysis.tables import departure_notes

    checks = checks or {}
    known = [v for v in views if v.scenario and v.planner and v.metric]
    if not known:
        return []
    truncated = [v.name for v in known if v.extra.get("done_reason") == "sample_budget"]
    order = rule_set_order(v.rules for v in known if v.rules)
    if any(v.rules is None for v in known):
        order.append(IMPORTED)
    ours: dict[tuple[str, str, str], dict[str, float | None]] = {}
    for v in known:
        key = (str(v.scenario), str(v.metric), str(v.planner))
        ours.setdefault(key, {})[v.rules or IMPORTED] = volume_of(v)
    keys = sorted(ours, key=lambda k: (k[0], sim.METRICS.index(k[1])
                                       if k[1] in sim.METRICS else 9, k[2]))
    checked = [r for r in order if any(k[3] == r for k in checks)]

    def check_cell(key: tuple[str, str, str], rules: str) -> str:
        found = checks.get((*key, rules))
        return found.label() if found is not None else "–"

    cut = {(str(v.scenario), str(v.metric), str(v.planner), v.rules or IMPORTED)
           for v in known if not volume_estimated(v)}

    def cell(key: tuple[str, str, str], rules: str) -> str:
        return "cut" if (*key, rules) in cut else fmt(ours[key].get(rules), 3)

    rows = tuple((*key, fmt(paper.TABLE_II.get(key), 3),
                  *(cell(key, r) for r in order),
                  *(check_cell(key, r) for r in checked)) for key in keys)
    notes = ["1.0 means no failure region's boundary was found.",
             "authors reproduces the authors' code decision for decision; corrected follows "
             "the paper's mathematics (docs/model.md, \"Rule sets\"). Nothing is tuned.",
             *departure_notes(order)]
    if IMPORTED in order:
        notes.append("imported: explorations read from files that do not say which rule set "
                     "produced them.")
    if truncated:
        notes.append(f"cut: {len(truncated)} exploration(s) were cut by --max-samples with "
                     f"part of their boundary found, too few boundary points to estimate a "
                     f"volume: "
                     f"{', '.join(sorted(truncated)[:4])}{' ...' if len(truncated) > 4 else ''}")
    if checked:
        n = max(c.samples for c in checks.values())
        notes.append(f"uniform check: the success share of {n} seeded uniform weight vectors "
                     "raced directly, with its 95 % Wilson interval (racebound campaign "
                     "--check-volume); where it disagrees with the SEMBAS estimate, the "
                     "explored boundary misses part of the failure region (or over-reaches).")
    tables = [Table("Table II: estimated success volume",
                    ("scenario", "outcome", "planner", "paper", *order,
                     *(f"{r} uniform check" for r in checked)), rows, tuple(notes))]
    comparison = envelope_comparison(known)
    if comparison:
        rows = tuple((s, m, r, fmt(b, 3), fmt(a, 3), fmt(c, 3)) for (s, m, r), (b, a, c)
                     in sorted(comparison.items(),
                               key=lambda kv: (kv[0][0], kv[0][1], order.index(kv[0][2])
                                               if kv[0][2] in order else 99)))
        tables.append(Table("Envelope comparison of the two planners (share of weight space)",
                            ("scenario", "outcome", "rules", "both succeed", "only scalar",
                             "only vector"), rows))
    return tables


def envelope_comparison(views: Sequence[ExplorationView]
                        ) -> dict[tuple[str, str, str], tuple[float, float, float]]:
    """(scenario, metric, rules) -> (both, only scalar, only vector) success volumes, for
    pairs of scalar and vector explorations of one rule set with halfspaces (or a
    no-boundary verdict)."""
    from sembas_client.structs import Halfspace
    from sembas_client.volume import Envelope, compare_envelopes

    def envelope(v: ExplorationView) -> Envelope | None:
        if not volume_estimated(v):
            return None  # part of a boundary: no envelope to compare
        if len(v.surface):
            hs = [Halfspace(b, n) for b, n in zip(v.boundary_points, v.surface)]
            return Envelope.from_halfspaces(hs, v.dims)
        if v.volume_reported in (0.0, 1.0) and not len(v.boundary_points):
            return Envelope.from_halfspaces([], v.dims, empty_is_target=v.volume_reported == 1.0)
        return None

    index = {(v.scenario, v.metric, v.planner, v.rules or IMPORTED): v for v in views}
    out = {}
    for (scen, metric, planner, rules), v in index.items():
        if planner != "scalar" or (scen, metric, "vector", rules) not in index:
            continue
        a, b = envelope(v), envelope(index[(scen, metric, "vector", rules)])
        if a is None or b is None:
            continue
        cmp = compare_envelopes(a, b)
        out[(str(scen), str(metric), str(rules))] = (float(cmp.both), float(cmp.only_a),
                                                     float(cmp.only_b))
    return out


def campaign_tables_text(run_dir: Path) -> str:
    """Table II of a campaign's run directory as text (``racebound campaign`` prints it
    when done)."""
    from analysis.campaigns.campaign import checks_path
    from analysis.campaigns.volume_check import load_checks
    from analysis.present.report.inputs import campaign_views

    views = campaign_views(RunDir(run_dir))
    # (Table II itself names the explorations a --max-samples cap cut short.)
    return "\n\n".join(t.to_text() for t in table_two(views, load_checks(checks_path(run_dir))))
