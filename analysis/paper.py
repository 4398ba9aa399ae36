"""The published figures (Toaz et al., 2025), kept as data for "paper" columns in reports.

These numbers are comparison targets only: nothing in racebound computes with them and
no test expects them. Source: docs/paper.md.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

#: Table I rows, in the paper's order: metric label -> {planner: value}. Counts are over
#: 500 races per planner; distances in m; costs are the paper's realised-cost averages.
TABLE_I: Mapping[str, Mapping[str, float | str]] = MappingProxyType({
    "passes": {"scalar": 318, "vector": 448},
    "out of bounds": {"scalar": 120, "vector": 50},
    "collisions": {"scalar": 0, "vector": 0},
    "average minimum distance (m)": {"scalar": 2.6, "vector": 3.9},
    "average progress cost": {"scalar": 7.09, "vector": 2.30},
    "average bounds cost": {"scalar": 4.35, "vector": 3.91},
    "average proximity cost": {"scalar": 0.76, "vector": 0.86},
    "proportion in lead (%)": {"scalar": 30.42, "vector": 42.28},
    "time complexity": {"scalar": "O(nmg)", "vector": "O(n^2 m + nmg)"},
})

#: Races per planner in the paper's grid search.
TABLE_I_RACES_PER_PLANNER = 500

#: Table II: estimated success volume per (scenario, outcome metric, planner); 1.0 means
#: no failure boundary was found within 500 samples.
TABLE_II: Mapping[tuple[str, str, str], float] = MappingProxyType({
    ("close_tail", "pass", "scalar"): 0.671, ("close_tail", "pass", "vector"): 0.866,
    ("close_tail", "bounds", "scalar"): 0.985, ("close_tail", "bounds", "vector"): 1.0,
    ("close_tail", "collision", "scalar"): 0.942, ("close_tail", "collision", "vector"): 1.0,
    ("far_tail", "pass", "scalar"): 0.510, ("far_tail", "pass", "vector"): 0.963,
    ("far_tail", "bounds", "scalar"): 0.935, ("far_tail", "bounds", "vector"): 0.985,
    ("far_tail", "collision", "scalar"): 0.934, ("far_tail", "collision", "vector"): 1.0,
    ("inside_edge", "pass", "scalar"): 0.472, ("inside_edge", "pass", "vector"): 0.920,
    ("inside_edge", "bounds", "scalar"): 0.961, ("inside_edge", "bounds", "vector"): 0.978,
    ("inside_edge", "collision", "scalar"): 0.923, ("inside_edge", "collision", "vector"): 0.974,
    ("outside_edge", "pass", "scalar"): 0.682, ("outside_edge", "pass", "vector"): 0.995,
    ("outside_edge", "bounds", "scalar"): 1.0, ("outside_edge", "bounds", "vector"): 1.0,
    ("outside_edge", "collision", "scalar"): 0.909, ("outside_edge", "collision", "vector"): 1.0,
})

#: Shannon entropy (nats) of the normalised mean |SHAP| distribution, target: the
#: attacker's chosen action; (planner, experiment) -> nats. Experiment 1 uses the
#: centerline spawns only, experiment 2 all four.
ENTROPY: Mapping[tuple[str, int], float] = MappingProxyType({
    ("scalar", 1): 1.233, ("scalar", 2): 1.409,
    ("vector", 1): 4.516, ("vector", 2): 3.924,
})

#: Qualitative findings the report can set beside ours.
FINDINGS: tuple[str, ...] = (
    "The attacker's speed (State1_v) ranks high in every case.",
    "The vector planner's failure boundary for passing lies near theta^1 = 0, while the "
    "scalar planner's roughly bisects the weight space (inside_edge).",
)

