"""Headless, deterministic two-car race simulator.

The main entry point is :func:`run_race`; everything it uses (dynamics, track, spawn
scenarios, collision tests, feature records) is importable for reuse.
"""

__version__ = "0.1.0"

from .config import (DEFAULT_CONFIG, WEIGHT_BOUNDS, RaceConfig, VehicleParams,
                     weight_bounds_error)
from .errors import ConfigError, SimError, UnknownScenarioError
from .features import FeatureRecord, feature_names
from .race import METRICS, Outcome, RaceResult, RoundRecord, run_race
from .scenarios import CENTERLINE_SCENARIOS, SCENARIOS, Scenario, get_scenario, register_scenario

__all__ = [
    "WEIGHT_BOUNDS", "weight_bounds_error",
    "CENTERLINE_SCENARIOS", "ConfigError", "DEFAULT_CONFIG", "FeatureRecord", "METRICS",
    "Outcome", "RaceConfig", "RaceResult", "RoundRecord", "SCENARIOS", "Scenario", "SimError",
    "UnknownScenarioError", "VehicleParams", "feature_names", "get_scenario",
    "register_scenario", "run_race",
]
