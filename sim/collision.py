"""Exact intersection of car footprints (oriented rectangles)."""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@numba.njit(cache=True)
def footprints_touch(xa: float, ya: float, ha: float, xb: float, yb: float, hb: float,
                     length: float, width: float) -> bool:
    """Whether two equal rectangles (centres, headings in rad, long axis along the
    heading) overlap or touch: separating-axis test on the four edge normals."""
    hl, hw = 0.5 * length, 0.5 * width
    ca, sa, cb, sb = math.cos(ha), math.sin(ha), math.cos(hb), math.sin(hb)
    dx, dy = xb - xa, yb - ya
    axes = ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb))
    for ux, uy in axes:
        reach_a = hl * abs(ca * ux + sa * uy) + hw * abs(-sa * ux + ca * uy)
        reach_b = hl * abs(cb * ux + sb * uy) + hw * abs(-sb * ux + cb * uy)
        if abs(dx * ux + dy * uy) > reach_a + reach_b:
            return False
    return True


@numba.njit(cache=True)
def rectangles_intersect(center_a: FloatArray, heading_a: FloatArray, center_b: FloatArray,
                         heading_b: FloatArray, length: float, width: float) -> BoolArray:
    """:func:`footprints_touch` over S pairs: centres (S, 2), headings (S,) -> (S,)."""
    s = center_a.shape[0]
    out = np.empty(s, dtype=np.bool_)
    for i in range(s):
        out[i] = footprints_touch(center_a[i, 0], center_a[i, 1], heading_a[i],
                                  center_b[i, 0], center_b[i, 1], heading_b[i], length, width)
    return out
