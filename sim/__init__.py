"""Headless, deterministic two-car race simulator.

The main entry point is :func:`run_race` (or :func:`run_case`, for a race given as one
:class:`RaceCase`, the inputs every layer passes around); everything it uses (dynamics, track, spawn
scenarios, collision tests, feature records) is importable for reuse. Names load on
first use, so ``import racebound.sim.wire`` (the wire format, for clients) costs no numpy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> submodule that defines it
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(("DEFAULT_CONFIG", "RaceConfig", "VehicleParams"), "config"),
    **dict.fromkeys(("DEFAULT_CASE", "DEFAULT_EXPLORATION_CASE", "LEGACY_RULES", "RaceCase",
                     "WEIGHT_BOUNDS", "recorded_rules", "weight_bounds_error"), "case"),
    **dict.fromkeys(("ConfigError", "SimError", "UnknownRulesError", "UnknownScenarioError"),
                    "errors"),
    **dict.fromkeys(("FeatureRecord", "feature_names"), "features"),
    **dict.fromkeys(("RaceResult", "RoundRecord", "run_case", "run_race"), "race"),
    **dict.fromkeys(("DEFAULT_RULES", "RULE_SETS", "CostNumerics", "RuleSet",
                     "rule_descriptions", "rule_set"), "rules"),
    **dict.fromkeys(("CENTERLINE_SCENARIOS", "SCENARIOS", "Scenario", "get_scenario",
                     "register_scenario"), "scenarios"),
    **dict.fromkeys(("METRICS", "Outcome"), "outcome"),
}

if TYPE_CHECKING:  # what __getattr__ loads, for type checkers
    from .case import DEFAULT_CASE, DEFAULT_EXPLORATION_CASE, LEGACY_RULES  # noqa: F401
    from .case import WEIGHT_BOUNDS, RaceCase, recorded_rules, weight_bounds_error  # noqa: F401
    from .config import DEFAULT_CONFIG, RaceConfig, VehicleParams  # noqa: F401
    from .errors import ConfigError, SimError  # noqa: F401
    from .errors import UnknownRulesError, UnknownScenarioError  # noqa: F401
    from .features import FeatureRecord, feature_names  # noqa: F401
    from .race import RaceResult, RoundRecord, run_case, run_race  # noqa: F401
    from .rules import DEFAULT_RULES, RULE_SETS, CostNumerics, RuleSet  # noqa: F401
    from .rules import rule_descriptions, rule_set  # noqa: F401
    from .scenarios import CENTERLINE_SCENARIOS, SCENARIOS, Scenario  # noqa: F401
    from .scenarios import get_scenario, register_scenario  # noqa: F401
    from .outcome import METRICS, Outcome  # noqa: F401


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


__all__ = sorted(_EXPORTS)
