"""Reference solver: the cost-adjustment program exactly as written, in cvxpy with OSQP.

This is the direct formulation of docs/model.md §3.3, step 3 (2nm unknowns E and phi),
kept as the oracle the fast solver of :mod:`planners.adjust_fast` is tested against
(docs/model.md §3.4).
One parameterised (DPP) problem is built per shape (n, m) and cached; every solve only
assigns parameters, so cvxpy compiles once. Every solve starts cold (``warm_start=False``):
a solve warm-started from the previous one in the process ends at another point within
the tolerances, which can turn a tie in the race's decision, so a race's answer depended
on the races its process had run before (measured: 2 of 16 races of a small grid changed
with the order they ran in).

The exact-potential families are imposed between consecutive rows (resp. columns); the
difference between any two rows is a sum of consecutive differences, so this is the same
feasible set as "for all i, i'" without redundant rows in the constraint matrix (which
would only slow OSQP down and make its polishing step ill-posed).

OSQP (first-order ADMM) solves the feasible programs to ~1e-10 in a few hundred
iterations, but when Theorem 2 fails only by a tie (the target row of D2 equals its pinned
entry elsewhere, so the program misses feasibility by exactly eps = 1e-6) it often cannot
certify infeasibility within any reasonable iteration budget. Its status is always
checked: when it is inconclusive (iteration limit, "inaccurate" statuses, solver error)
the same parameterised program is handed to Clarabel, an interior-point method whose
infeasibility certificates are reliable at this scale, and that verdict is returned
(``Adjustment.solver`` says which solver decided). No solver's "optimal" is taken on
trust: the returned (E, phi) must satisfy every constraint to ``VERIFY_TOLERANCE``,
otherwise the status is "optimal_unverified" and the next solver is asked.

cvxpy is imported on first use only: importing it costs about a second.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable

import numpy as np

from .adjustment import INFEASIBLE, OPTIMAL, Adjustment, FloatArray, constraint_violation
from .errors import InvalidGameError

#: OSQP settings of every reference solve (tight: the solution is compared with the exact
#: solver to 1e-7 on the constraints). The iteration cap bounds the time spent before
#: handing an undecided program to Clarabel; feasible programs need well under 1000.
OSQP_OPTIONS: dict[str, Any] = {
    "eps_abs": 1e-10,
    "eps_rel": 1e-10,
    "max_iter": 4000,
    "polishing": True,
}

#: Clarabel settings for the arbitration solves, tried in turn until one is conclusive:
#: its defaults give ~1e-9 accuracy here, but on a few tiny degenerate programs they stop
#: with "insufficient progress", which a stronger static regularisation cures.
_CLARABEL_TIGHT = {"tol_feas": 1e-10, "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10,
                   "tol_infeas_abs": 1e-10, "tol_infeas_rel": 1e-10, "max_iter": 400}
CLARABEL_ATTEMPTS: tuple[dict[str, Any], ...] = (
    _CLARABEL_TIGHT,
    dict(_CLARABEL_TIGHT, static_regularization_constant=1e-7),
)

#: A solver's "optimal" is only believed when the returned (E, phi) satisfies every
#: constraint to this tolerance (relative to the data's scale). It is far below the
#: program's margin eps = 1e-6, so a program missing feasibility by eps (a tie) cannot
#: pass, and far above the accuracy of a converged solve (~1e-10).
VERIFY_TOLERANCE = 1e-8


@dataclass(frozen=True)
class _Program:
    osqp: Any  # cp.Problem solved by OSQP
    clarabel: Any  # the same objective and constraints, a separate compilation cache
    E: Any
    phi: Any
    progress: Any
    opponent_composite: Any
    pin: Any
    lower: Any


@lru_cache(maxsize=128)
def _program(n: int, m: int) -> _Program:
    import cvxpy as cp

    E = cp.Variable((n, m), name="E")
    phi = cp.Variable((n, m), name="phi")
    c1 = cp.Parameter((n, m), name="C1")
    d2 = cp.Parameter((n, m), name="D2")
    pin = cp.Parameter((n, m), nonneg=True, name="pin")  # one-hot at (r, sigma)
    lower = cp.Parameter((n, m), name="lower")  # 0 at (r, sigma), eps elsewhere
    constraints = [cp.sum(cp.multiply(pin, phi)) == 0, phi >= lower]
    if n > 1:
        adjusted = c1 + E
        constraints.append(adjusted[1:, :] - adjusted[:-1, :] == phi[1:, :] - phi[:-1, :])
    if m > 1:
        constraints.append(d2[:, 1:] - d2[:, :-1] == phi[:, 1:] - phi[:, :-1])
    objective = cp.Minimize(cp.sum_squares(E))
    osqp_problem = cp.Problem(objective, constraints)
    clarabel_problem = cp.Problem(objective, constraints)
    if not osqp_problem.is_dcp(dpp=True):  # type: ignore[call-arg]  # (decorated signature)
        raise AssertionError("the reference program must be DPP")
    return _Program(osqp_problem, clarabel_problem, E, phi, c1, d2, pin, lower)


def _run(prog: _Program, problem: Any, solver: str, options: dict[str, Any],
         verify: Callable[[FloatArray, FloatArray], bool]) -> str:
    import cvxpy as cp

    try:
        problem.solve(solver=solver, **options)
    except cp.error.SolverError:
        return "solver_error"
    status = str(problem.status)
    if status == cp.OPTIMAL and (prog.E.value is None or prog.phi.value is None
                                 or not verify(prog.E.value, prog.phi.value)):
        return "optimal_unverified"
    return status


def solve_adjustment_cvxpy(progress: FloatArray, opponent_composite: FloatArray, row: int,
                           column: int, eps: float = 1e-6) -> Adjustment:
    """Solve the program for target ``(row, column)`` with cvxpy (OSQP, Clarabel to arbitrate).

    Returns ``status="infeasible"`` when a solver certifies infeasibility, ``"optimal"``
    with E, phi and ``||E||_F`` on success, and the last solver's status otherwise; never
    raises for a numerical outcome.
    """
    c1 = np.asarray(progress, dtype=np.float64)
    d2 = np.asarray(opponent_composite, dtype=np.float64)
    if c1.ndim != 2 or c1.shape != d2.shape or c1.size == 0:
        raise InvalidGameError(f"need equal non-empty (n, m) matrices, got {c1.shape}, {d2.shape}")
    n, m = c1.shape
    if not (0 <= row < n and 0 <= column < m):
        raise InvalidGameError(f"target {(row, column)} out of range for {(n, m)}")
    import cvxpy as cp

    prog = _program(n, m)
    pin = np.zeros((n, m))
    pin[row, column] = 1.0
    prog.progress.value = c1
    prog.opponent_composite.value = d2
    prog.pin.value = pin
    prog.lower.value = eps * (1.0 - pin)
    scale = max(1.0, float(np.abs(c1).max()), float(np.abs(d2).max()))

    def verify(E: FloatArray, phi: FloatArray) -> bool:
        return constraint_violation(c1, d2, row, column, eps, E, phi) <= VERIFY_TOLERANCE * scale

    solver = "osqp"
    status = _run(prog, prog.osqp, cp.OSQP, dict(OSQP_OPTIONS, warm_start=False), verify)
    for options in CLARABEL_ATTEMPTS:
        if status in (cp.OPTIMAL, cp.INFEASIBLE):
            break
        solver = "clarabel"
        status = _run(prog, prog.clarabel, cp.CLARABEL, dict(options, warm_start=False),
                      verify)
    if status == cp.INFEASIBLE:
        return Adjustment(False, INFEASIBLE, solver=solver)
    if status != cp.OPTIMAL or prog.E.value is None:
        return Adjustment(False, status, solver=solver)
    E = np.array(prog.E.value, dtype=np.float64)
    phi = np.array(prog.phi.value, dtype=np.float64)
    k = (phi - d2).mean(axis=1)
    a = ((c1 + E) - phi).mean(axis=0)
    return Adjustment(True, OPTIMAL, E, phi, k, a, float(np.linalg.norm(E)), solver)
