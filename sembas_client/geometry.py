"""Rotation maths of the method: planar rotations and cardinal directions.

``R(theta) = I + sin(theta)(u w^T - w u^T) + (cos(theta) - 1)(u u^T + w w^T)``
for an orthonormal pair (u, w). With this sign convention R(theta) turns w toward
u (R w = sin(theta) u + cos(theta) w) and u toward -w; the adherers use u = n, so a
positive angle turns the travel direction toward the non-target side.

Arithmetic: every point the explorer asks for is the same double on any CPU. Dot
products and norms are sums in index order (:func:`dot`), not BLAS (whose kernels,
chosen by CPU, order a sum differently); sines, cosines and angles are racebound's own
(:mod:`fixedmath`), not numpy's SIMD versions or the C library's FMA variants; the rest
is elementwise +, -, *, / and sqrt, which IEEE 754 rounds correctly everywhere.
"""

from __future__ import annotations

import math

from racebound.planners import fixedmath
import numpy as np

from .errors import InvalidInputError
from .structs import FloatArray

_EPS = 1e-12


def dot(a: FloatArray, b: FloatArray) -> float:
    """``sum_i a_i b_i``, added in index order (``(a0 b0 + a1 b1) + a2 b2 ...``)."""
    xs = np.asarray(a, dtype=np.float64).tolist()
    ys = np.asarray(b, dtype=np.float64).tolist()
    if len(xs) != len(ys):
        raise InvalidInputError(f"vectors of lengths {len(xs)} and {len(ys)}")
    if not xs:
        return 0.0
    total = xs[0] * ys[0]
    for x, y in zip(xs[1:], ys[1:]):
        total = total + x * y
    return total


def norm(v: FloatArray) -> float:
    """Euclidean length: ``sqrt(dot(v, v))``."""
    return math.sqrt(dot(v, v))


def squared_distances(points: FloatArray, p: FloatArray) -> FloatArray:
    """``|points[i] - p|^2`` for points (M, N), each summed in coordinate order (M,)."""
    diff = np.asarray(points, dtype=np.float64) - np.asarray(p, dtype=np.float64)
    total = diff[..., 0] * diff[..., 0]
    for j in range(1, diff.shape[-1]):
        total = total + diff[..., j] * diff[..., j]
    return total


def normalize(v: FloatArray) -> FloatArray:
    """Unit vector along `v`; raises ValueError for a (near) zero vector."""
    length = norm(v)
    if length < _EPS:
        raise InvalidInputError("cannot normalise a zero vector")
    return np.asarray(v, dtype=np.float64) / length


class Span:
    """The plane spanned by u and v, orthonormalised by Gram-Schmidt (u first)."""

    __slots__ = ("u", "w")

    def __init__(self, u: FloatArray, v: FloatArray) -> None:
        self.u = normalize(u)
        w = np.asarray(v, dtype=np.float64) - dot(v, self.u) * self.u
        self.w = normalize(w)

    def rotate(self, x: FloatArray, theta: float) -> FloatArray:
        """R(theta) x, without forming the matrix (O(N))."""
        xu = dot(self.u, x)
        xw = dot(self.w, x)
        s, c1 = fixedmath.sin(theta), fixedmath.cos(theta) - 1.0
        return x + s * (self.u * xw - self.w * xu) + c1 * (self.u * xu + self.w * xw)

    def matrix(self, theta: float) -> FloatArray:
        """The N x N matrix R(theta)."""
        return rotation_matrix(self.u, self.w, theta)


def rotation_matrix(u: FloatArray, w: FloatArray, theta: float) -> FloatArray:
    """R(theta) for an orthonormal pair (u, w) (the caller orthonormalises)."""
    n = u.shape[0]
    return (np.eye(n) + fixedmath.sin(theta) * (np.outer(u, w) - np.outer(w, u))
            + (fixedmath.cos(theta) - 1.0) * (np.outer(u, u) + np.outer(w, w)))


def basis_aligned_with(n: FloatArray) -> FloatArray:
    """The standard basis rotated (in the plane of e1 and n) so that e1 maps onto the
    unit vector n. Returns the N x N matrix whose columns are the rotated basis."""
    n = normalize(n)
    dims = n.shape[0]
    e1 = np.zeros(dims)
    e1[0] = 1.0
    perp = n - n[0] * e1
    perp_norm = norm(perp)
    if perp_norm < 1e-12:
        if n[0] > 0:
            return np.eye(dims)
        w = np.zeros(dims)
        w[1] = 1.0
        return rotation_matrix(e1, w, math.pi)
    w = perp / perp_norm
    # R(theta) e1 = cos(theta) e1 - sin(theta) w must equal n = n1 e1 + |perp| w.
    theta = -fixedmath.atan2(perp_norm, float(n[0]))
    return rotation_matrix(e1, w, theta)


def cardinal_directions(n: FloatArray) -> list[FloatArray]:
    """The 2(N-1) unit directions orthogonal to n: columns 2..N of the basis aligned
    with n, then their negatives."""
    basis = basis_aligned_with(n)
    cols = [basis[:, j].copy() for j in range(1, basis.shape[0])]
    return cols + [-c for c in cols]


def in_unit_box(p: FloatArray) -> bool:
    return bool(np.all(p >= 0.0) and np.all(p <= 1.0))
