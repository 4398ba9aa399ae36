"""Track geometry: polar progress, laps and the track's edges.

Angles come from racebound's own ``atan2`` (:mod:`fixedmath`, ``fm_atan2`` in the
kernels), never numpy's or the C library's: numpy picks a SIMD ``arctan2`` by CPU, and
glibc an FMA variant of ``atan2``, whose last bits differ from one CPU to another (README,
"The same results on any machine").
"""

from __future__ import annotations

import math

from racebound.planners import fixedmath
import numpy as np
from numpy.typing import NDArray

from racebound.planners.kernels import load

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi

KERNELS = load("sim")


def point_angle(x: float, y: float) -> float:
    """Polar angle (rad) in [0, 2 pi) of the point (x, y) (m)."""
    return fixedmath.atan2(y, x) % TWO_PI


def polar_angle(points: FloatArray) -> FloatArray:
    """Polar angle in [0, 2 pi) of points (..., 2), increasing in the direction of travel
    (:func:`point_angle` of each)."""
    pts = np.asarray(points, dtype=np.float64)
    angles = [point_angle(x, y) for x, y in pts.reshape(-1, 2).tolist()]
    return np.asarray(angles, dtype=np.float64).reshape(pts.shape[:-1])


def total_angles(points: FloatArray, start_angle: float, start_laps: int,
                 lap_from: float, lap_to: float, every_step: bool = True
                 ) -> tuple[FloatArray, NDArray[np.int64]]:
    """Total angle (angle + 2 pi per completed lap) along K paths (K, T, 2).

    A lap completes when the angle wraps from above ``lap_from`` to below ``lap_to``
    (``lap_from > pi > lap_to``) between consecutive positions; the first position is
    compared with ``start_angle``. Returns (total angles, laps), each (K, T), or (K, 1) at
    the last position only when ``every_step`` is false.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    shape = points.shape[:2] if every_step else (points.shape[0], 1)
    totals, laps = np.empty(shape), np.empty(shape, dtype=np.int64)
    KERNELS.impl.total_angles(points, float(start_angle), int(start_laps), float(lap_from),
                              float(lap_to), bool(every_step), totals, laps)
    return totals, laps


def angle_span_progress(points: FloatArray, start_angle: float, start_laps: int) -> FloatArray:
    """Progress of K candidates (K, T, 2) as the authors' code measures it (rad), (K,).

    ``start_angle + wrap(angle(p_T) - angle(p_1)) + 2 pi * start_laps``: the polar angle
    at the round's start plus the wrapped angle from the candidate's first to its last
    point (wrap into [-pi, pi)), plus the laps completed before the round. Unlike the
    total angle at the last point, it leaves out the first step's progress.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    out = np.empty(points.shape[0])
    KERNELS.impl.angle_span(points, float(start_angle), int(start_laps), out)
    return out


def reference_total_angles(points: FloatArray, start_angle: float, start_laps: int,
                           lap_from: float, lap_to: float) -> FloatArray:
    """The lap rule applied literally at every step (the reference for tests)."""
    angle = polar_angle(points)
    previous = np.concatenate([np.full(angle.shape[:-1] + (1,), start_angle), angle[..., :-1]],
                              axis=-1)
    laps = start_laps + np.cumsum((previous > lap_from) & (angle < lap_to), axis=-1)
    return angle + TWO_PI * laps


def radius(points: FloatArray) -> FloatArray:
    """Distance (m) of points (..., 2) from the track centre: sqrt(x*x + y*y)."""
    pts = np.asarray(points, dtype=np.float64)
    return np.sqrt(pts[..., 0] * pts[..., 0] + pts[..., 1] * pts[..., 1])
