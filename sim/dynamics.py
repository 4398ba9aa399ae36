"""Kinematic bicycle dynamics and the closed-form roll-out of constant actions.

State vectors are ``(x, y, v, phi, beta)``: position (m), speed (m/s), heading (rad) and
slip angle (rad). One step, with every right-hand side at its old value::

    x'    = x + v cos(phi + beta) dt          y' = y + v sin(phi + beta) dt
    phi'  = phi + (v / l_r) sin(beta) dt      v' = clip(v + a dt, 0, v_max)
    beta' = atan2(l_r tan(delta), l_r + l_f)

Under a constant action the speed is a clipped line, the slip is constant after the
first step, and heading and position are running sums. The roll-out of all candidates is
one compiled loop (numba): as numpy array code it was ~40 calls on 9x50 arrays per car
and round, where call overhead, not arithmetic, dominated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from .config import RaceConfig, VehicleParams

FloatArray = NDArray[np.float64]
STATE_FIELDS = ("x", "y", "v", "phi", "beta")


def action_table(config: RaceConfig) -> tuple[FloatArray, FloatArray]:
    """Acceleration (m/s^2) and steering angle (rad) of actions 0..8.

    Index ``k = 3*(sa+1) + (sd+1)``: 0-2 slow down, 3-5 hold, 6-8 speed up, each ordered
    steering right, straight, left.
    """
    acc = np.repeat(np.asarray(config.accelerations, dtype=np.float64), 3)
    steer = np.tile(np.radians(np.asarray(config.steering_deg, dtype=np.float64)), 3)
    return acc, steer


def slip_angle(delta: FloatArray | float, vehicle: VehicleParams) -> FloatArray:
    """Slip angle beta (rad) produced by steering angle ``delta`` (rad)."""
    return np.arctan2(vehicle.l_r * np.tan(delta), vehicle.l_r + vehicle.l_f)


def step(state: FloatArray, accel: float, delta: float, v_max: float, dt: float,
         vehicle: VehicleParams) -> FloatArray:
    """One integration step (the reference the closed form is tested against)."""
    x, y, v, phi, beta = (float(s) for s in state)
    return np.array([
        x + v * math.cos(phi + beta) * dt,
        y + v * math.sin(phi + beta) * dt,
        min(max(v + accel * dt, 0.0), v_max),
        phi + (v / vehicle.l_r) * math.sin(beta) * dt,
        math.atan2(vehicle.l_r * math.tan(delta), vehicle.l_r + vehicle.l_f),
    ])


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


@numba.njit(cache=True, inline="always")
def _turn(cos_c: float, sin_c: float, d: float) -> tuple[float, float]:
    """Rotate the unit vector (cos_c, sin_c) by angle d (rad); a series for the tiny
    per-step heading changes of this model (error < 1e-19 below 0.05 rad)."""
    if abs(d) < 0.05:
        d2 = d * d
        cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)))
        sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0 * (1.0 - d2 / 72.0))))
    else:
        cd, sd = math.cos(d), math.sin(d)
    return cos_c * cd - sin_c * sd, sin_c * cd + cos_c * sd


@numba.njit(cache=True)
def _rollout(state: FloatArray, accel: FloatArray, delta: FloatArray, v_max: float, steps: int,
             dt: float, l_r: float, l_f: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    k = accel.shape[0]
    points = np.empty((k, steps, 2))
    headings = np.empty((k, steps))
    final = np.empty((k, 5))
    for c in range(k):
        x, y, v, phi = state[0], state[1], state[2], state[3]
        beta_new = math.atan2(l_r * math.tan(delta[c]), l_r + l_f)
        sin_beta = math.sin(state[4])
        cos_c, sin_c = math.cos(phi + state[4]), math.sin(phi + state[4])
        for t in range(steps):
            x += v * cos_c * dt
            y += v * sin_c * dt
            turn = (v / l_r) * sin_beta * dt
            phi += turn
            v = min(max(v + accel[c] * dt, 0.0), v_max)
            if t == 0:  # the slip takes its new value after the first step
                sin_beta = math.sin(beta_new)
                cos_c, sin_c = math.cos(phi + beta_new), math.sin(phi + beta_new)
            else:  # course = heading + constant slip, so it turns with the heading
                cos_c, sin_c = _turn(cos_c, sin_c, turn)
            points[c, t, 0], points[c, t, 1], headings[c, t] = x, y, phi
        final[c, 0], final[c, 1], final[c, 2], final[c, 3], final[c, 4] = x, y, v, phi, beta_new
    return points, headings, final


def rollout(state: FloatArray, accel: FloatArray, delta: FloatArray, v_max: float,
            steps: int, dt: float, vehicle: VehicleParams) -> Rollout:
    """Roll out K constant actions (accelerations and steering angles, (K,)) for ``steps``
    steps from one state; the speed stays within [0, v_max]."""
    points, headings, final = _rollout(np.asarray(state, dtype=np.float64),
                                       np.asarray(accel, dtype=np.float64),
                                       np.asarray(delta, dtype=np.float64), float(v_max),
                                       int(steps), float(dt), vehicle.l_r, vehicle.l_f)
    return Rollout(points, headings, final)


def integrate(state: FloatArray, accel: float, delta: float, v_max: float, steps: int,
              dt: float, vehicle: VehicleParams) -> FloatArray:
    """Step-by-step integration: states after steps 1..T, shape (T, 5)."""
    out = np.empty((steps, 5))
    s = np.asarray(state, dtype=np.float64)
    for t in range(steps):
        s = step(s, accel, delta, v_max, dt, vehicle)
        out[t] = s
    return out
