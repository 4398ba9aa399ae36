"""Headless, deterministic two-car race simulator.

The main entry point is :func:`run_race`; everything it uses (dynamics, track, spawn
scenarios, collision tests, feature records) is importable for reuse.
"""

__version__ = "0.1.0"

from .config import (DEFAULT_CONFIG, WEIGHT_BOUNDS, RaceConfig, VehicleParams,
                     weight_bounds_error)
from .errors import ConfigError, SimError, UnknownRulesError, UnknownScenarioError
from .features import FeatureRecord, feature_names
from .race import METRICS, Outcome, RaceResult, RoundRecord, run_race
from .rules import (DEFAULT_RULES, RULE_SETS, CostNumerics, RuleSet, rule_descriptions,
                    rule_set)
from .scenarios import CENTERLINE_SCENARIOS, SCENARIOS, Scenario, get_scenario, register_scenario

__all__ = [
    "WEIGHT_BOUNDS", "weight_bounds_error",
    "CENTERLINE_SCENARIOS", "ConfigError", "CostNumerics", "DEFAULT_CONFIG", "DEFAULT_RULES",
    "FeatureRecord", "METRICS", "RULE_SETS", "RuleSet", "UnknownRulesError",
    "rule_descriptions", "rule_set",
    "Outcome", "RaceConfig", "RaceResult", "RoundRecord", "SCENARIOS", "Scenario", "SimError",
    "UnknownScenarioError", "VehicleParams", "feature_names", "get_scenario",
    "register_scenario", "run_race",
]
