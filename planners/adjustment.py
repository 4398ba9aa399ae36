"""The cost-adjustment program shared by its solvers: result type and constraint check.

For a target ``(r, sigma)`` the program (docs/model.md §3.3, step 3) is

    minimise ||E||_F^2 over E, phi in R^{n x m}
    subject to  phi(r, sigma) = 0,  phi(i, j) >= eps for (i, j) != (r, sigma),
                (C1 + E)(i, j) - (C1 + E)(i', j) = phi(i, j) - phi(i', j),
                D2(i, j) - D2(i, j') = phi(i, j) - phi(i, j'),

so that phi is an exact potential of the game (C1 + E, D2) with its unique minimum at
``(r, sigma)``. ``C1`` is the ego's (weighted) progress matrix, ``D2`` the opponent's
composite in the ego's orientation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

OPTIMAL = "optimal"
INFEASIBLE = "infeasible"


@dataclass(frozen=True, eq=False)
class Adjustment:
    """One solve of the program.

    Attributes:
        feasible: a solution was found (``status == "optimal"``).
        status: ``"optimal"``, ``"infeasible"`` or the solver's own failure status.
        E: the adjustment (n, m), ``None`` unless feasible.
        phi: the potential (n, m), ``None`` unless feasible.
        k: row offsets with ``phi = D2 + k 1^T`` (n,), ``None`` unless available.
        a: column offsets with ``C1 + E = phi + 1 a^T`` (m,), ``None`` unless available.
        norm: ``||E||_F``, ``None`` unless feasible.
        solver: which numerical method produced the verdict (``"fast"``, ``"osqp"``,
            ``"clarabel"``).
    """

    feasible: bool
    status: str
    E: FloatArray | None = None
    phi: FloatArray | None = None
    k: FloatArray | None = None
    a: FloatArray | None = None
    norm: float | None = None
    solver: str = ""


def constraint_violation(progress: FloatArray, opponent_composite: FloatArray, row: int,
                         column: int, eps: float, E: FloatArray, phi: FloatArray) -> float:
    """Largest violation of any constraint of the program by ``(E, phi)`` (0 when satisfied).

    Checks the pin ``phi(row, column) = 0``, the bounds ``phi >= eps`` elsewhere and both
    exact-potential families over all pairs of rows and of columns.
    """
    c1 = np.asarray(progress, dtype=np.float64)
    d2 = np.asarray(opponent_composite, dtype=np.float64)
    lower = np.full(phi.shape, eps)
    lower[row, column] = -np.inf
    worst = max(abs(float(phi[row, column])), float(np.max(lower - phi, initial=0.0)))
    # (C1 + E) - phi constant down each column; phi - D2 constant along each row.
    col_family = (c1 + E) - phi
    row_family = phi - d2
    worst = max(worst, float(np.ptp(col_family, axis=0).max()),
                float(np.ptp(row_family, axis=1).max()))
    return worst
