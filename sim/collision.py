"""Exact intersection of car footprints (oriented rectangles): a separating-axis test on
the four edge normals, compiled in ``sim/_kernels.c`` (reference: ``sim/_reference.py``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from racebound.planners.kernels import load

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

KERNELS = load("sim")


def footprints_touch(xa: float, ya: float, ha: float, xb: float, yb: float, hb: float,
                     length: float, width: float) -> bool:
    """Whether two equal rectangles (centres, headings in rad, long axis along the
    heading) overlap or touch."""
    return KERNELS.impl.footprints_touch(xa, ya, ha, xb, yb, hb, length, width)


def rectangles_intersect(center_a: FloatArray, heading_a: FloatArray, center_b: FloatArray,
                         heading_b: FloatArray, length: float, width: float) -> BoolArray:
    """:func:`footprints_touch` over S pairs: centres (S, 2), headings (S,) -> (S,)."""
    center_a = np.ascontiguousarray(center_a, dtype=np.float64)
    out = np.empty(center_a.shape[0], dtype=np.bool_)
    KERNELS.impl.rectangles_intersect(center_a,
                                      np.ascontiguousarray(heading_a, dtype=np.float64),
                                      np.ascontiguousarray(center_b, dtype=np.float64),
                                      np.ascontiguousarray(heading_b, dtype=np.float64),
                                      float(length), float(width), out)
    return out
