"""Game maths on arrays: cost structures, security policies, scalar and vector-cost planners.

This package imports nothing else of racebound; inputs are plain numpy arrays.
"""

from .base import Decision, Planner
from .config import CostParams
from .costs import (COST_STRUCTURES, CostStructure, get_cost_structure, progress_cost,
                    register_cost_structure)
from .errors import InvalidGameError, PlannerError, SolverError, UnknownNameError
from .game import (column_security_policy, security_policy, validate_weights, weighted_sum)
from .geometry import brute_force_min_pair_distances, min_pair_distances
from .registry import SOLVERS, make_planner, planner_names, register_planner
from .scalar import ScalarPlanner

__all__ = [
    "COST_STRUCTURES", "CostParams", "CostStructure", "Decision", "InvalidGameError", "Planner",
    "PlannerError", "SOLVERS", "ScalarPlanner", "SolverError", "UnknownNameError",
    "brute_force_min_pair_distances", "column_security_policy", "get_cost_structure",
    "make_planner", "min_pair_distances", "planner_names", "progress_cost",
    "register_cost_structure", "register_planner", "security_policy", "validate_weights",
    "weighted_sum",
]
