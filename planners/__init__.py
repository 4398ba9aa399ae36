"""Game maths on arrays: cost structures, security policies, scalar and vector-cost planners.

This package imports nothing else of racebound; inputs are plain numpy arrays.
"""

from .base import Decision, Planner
from .config import CostParams
from .costs import (COST_STRUCTURES, CostStructure, get_cost_structure,
                    register_cost_structure, round_objectives)
from .errors import InvalidGameError, PlannerError, SolverError, UnknownNameError
from .game import (column_security_policy, security_policy, validate_weights, weighted_sum)
from .geometry import min_pair_distances
from .registry import (SOLVERS, VECTOR_METHODS, make_planner, make_vector_planner, planner_names,
                       register_planner)
from .scalar import ScalarPlanner

__all__ = [
    "COST_STRUCTURES", "CostParams", "CostStructure", "Decision", "InvalidGameError", "Planner",
    "PlannerError", "SOLVERS", "VECTOR_METHODS", "ScalarPlanner", "SolverError", "UnknownNameError",
    "column_security_policy", "get_cost_structure",
    "make_planner", "make_vector_planner", "min_pair_distances", "planner_names",
    "register_cost_structure", "register_planner", "round_objectives", "security_policy",
    "validate_weights",
    "weighted_sum",
]

# Vector-cost planner (issue 3). cvxpy is imported only when the reference solver runs.
from .adjust_cvxpy import solve_adjustment_cvxpy  # noqa: E402
from .adjust_fast import FastAdjuster  # noqa: E402
from .adjustment import Adjustment, constraint_violation  # noqa: E402
from .vector import VECTOR_SOLVERS, VectorCostPlanner  # noqa: E402
from .vector_authors import (AuthorsVectorPlanner, authors_candidates,  # noqa: E402
                             whole_matrix_worst_rows)
from .vector_sets import (moderate_rows, opponent_security_policy, pareto_rows,  # noqa: E402
                          worst_case_rows)

__all__ += [
    "Adjustment", "AuthorsVectorPlanner", "FastAdjuster", "authors_candidates",
    "whole_matrix_worst_rows", "VECTOR_SOLVERS", "VectorCostPlanner", "constraint_violation",
    "moderate_rows", "opponent_security_policy", "pareto_rows", "solve_adjustment_cvxpy",
    "worst_case_rows",
]
