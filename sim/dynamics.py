"""Kinematic bicycle dynamics and the closed-form roll-out of constant actions.

State vectors are ``(x, y, v, phi, beta)``: position (m), speed (m/s), heading (rad) and
slip angle (rad). One step, with every right-hand side at its old value::

    x'    = x + v cos(phi + beta) dt          y' = y + v sin(phi + beta) dt
    phi'  = phi + (v / l_r) sin(beta) dt      v' = clip(v + a dt, 0, v_max)
    beta' = atan2(l_r tan(delta), l_r + l_f)

Under a constant action the speed is a clipped line, the slip is constant after the
first step, and heading and position are running sums. The roll-out of all candidates is
one compiled loop (``sim/_kernels.c``; its reference: ``sim/_reference.py``): as numpy
array code it was ~40 calls on 9x50 arrays per car and round, where call overhead, not
arithmetic, dominated. Within it the course turns with the heading, by a series below
0.05 rad per step (error < 1e-19).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planners.kernels import load

from .config import RaceConfig, VehicleParams

FloatArray = NDArray[np.float64]
STATE_FIELDS = ("x", "y", "v", "phi", "beta")

KERNELS = load("sim")


def action_table(config: RaceConfig) -> tuple[FloatArray, FloatArray]:
    """Acceleration (m/s^2) and steering angle (rad) of actions 0..8.

    Index ``k = 3*(sa+1) + (sd+1)``: 0-2 slow down, 3-5 hold, 6-8 speed up, each ordered
    steering right, straight, left.
    """
    acc = np.repeat(np.asarray(config.accelerations, dtype=np.float64), 3)
    steer = np.tile(np.radians(np.asarray(config.steering_deg, dtype=np.float64)), 3)
    return acc, steer


@dataclass(frozen=True)
class Rollout:
    """Candidates of one car for one round.

    Attributes:
        points: positions after steps 1..T, shape (K, T, 2) (m).
        headings: heading after steps 1..T, shape (K, T) (rad).
        final: state after step T, shape (K, 5).
    """

    points: FloatArray
    headings: FloatArray
    final: FloatArray


def rollout(state: FloatArray, accel: FloatArray, delta: FloatArray, v_max: float,
            steps: int, dt: float, vehicle: VehicleParams) -> Rollout:
    """Roll out K constant actions (accelerations and steering angles, (K,)) for ``steps``
    steps from one state; the speed stays within [0, v_max]."""
    accel = np.ascontiguousarray(accel, dtype=np.float64)
    k = accel.shape[0]
    points, headings, final = np.empty((k, steps, 2)), np.empty((k, steps)), np.empty((k, 5))
    KERNELS.impl.rollout(np.ascontiguousarray(state, dtype=np.float64), accel,
                         np.ascontiguousarray(delta, dtype=np.float64), float(v_max),
                         int(steps), float(dt), vehicle.l_r, vehicle.l_f, points, headings,
                         final)
    return Rollout(points, headings, final)
