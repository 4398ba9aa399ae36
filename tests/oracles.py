"""Slow, literal re-derivations of what production code computes fast, for tests only.

Each function here follows its specification operation by operation (no pruning, no
closed form, no compiled kernel), so a test comparing it with the production function
checks the shortcut, not a copy of it. None is used outside ``tests/``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planners import fixedmath
from sim.config import VehicleParams

FloatArray = NDArray[np.float64]


def brute_force_min_pair_distances(own: FloatArray, opp: FloatArray) -> FloatArray:
    """d_kl with every point pair measured (O(n m T^2)): ``[k, l]`` is the smallest
    distance (m) between a point of own candidate k (n, T, 2) and one of opponent
    candidate l (m, T, 2), ``sqrt(dx*dx + dy*dy)`` as the kernel computes it (docs/model.md
    §2.5 prunes what this measures)."""
    d = own[:, None, :, None, :] - opp[None, :, None, :, :]
    return np.sqrt((d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]).min(axis=(2, 3)))


def theorem2_holds(opponent_composite: FloatArray, row: int, column: int,
                   eps: float = 1e-6) -> bool:
    """The paper's Theorem 2 as docs/model.md §3.3 step 3 states it: the adjustment for
    target ``(row, column)`` exists exactly when ``D2(row, j) - D2(row, column) >= eps``
    for every ``j != column``, checked entry by entry."""
    d2 = np.asarray(opponent_composite, dtype=np.float64)
    return all(float(d2[row, j]) - float(d2[row, column]) >= eps
               for j in range(d2.shape[1]) if j != column)


def step(state: FloatArray, accel: float, delta: float, v_max: float, dt: float,
         vehicle: VehicleParams) -> FloatArray:
    """One integration step of docs/model.md §1.3, every right-hand side at the old
    values (state ``(x, y, v, phi, beta)`` in m, m/s, rad; ``accel`` m/s^2, ``delta``
    rad, ``dt`` s), in the roll-out's :mod:`fixedmath` functions."""
    x, y, v, phi, beta = (float(s) for s in state)
    return np.array([
        x + v * fixedmath.cos(phi + beta) * dt,
        y + v * fixedmath.sin(phi + beta) * dt,
        min(max(v + accel * dt, 0.0), v_max),
        phi + (v / vehicle.l_r) * fixedmath.sin(beta) * dt,
        fixedmath.atan2(vehicle.l_r * fixedmath.tan(delta), vehicle.l_r + vehicle.l_f),
    ])


def integrate(state: FloatArray, accel: float, delta: float, v_max: float, steps: int,
              dt: float, vehicle: VehicleParams) -> FloatArray:
    """:func:`step` repeated: the states after steps 1..T, shape (T, 5)."""
    out = np.empty((steps, 5))
    s = np.asarray(state, dtype=np.float64)
    for t in range(steps):
        s = step(s, accel, delta, v_max, dt, vehicle)
        out[t] = s
    return out


def slip_angle(delta: FloatArray | float, vehicle: VehicleParams) -> FloatArray:
    """Slip angle beta (rad) produced by steering angle ``delta`` (rad), each element as
    :func:`step` computes it."""
    d = np.asarray(delta, dtype=np.float64)
    slips = [fixedmath.atan2(vehicle.l_r * fixedmath.tan(x), vehicle.l_r + vehicle.l_f)
             for x in d.reshape(-1).tolist()]
    return np.asarray(slips, dtype=np.float64).reshape(d.shape)
