"""The explorer's geometry in pure Python: lists of floats and the ``math`` module.

An independent evaluation of what ``racebound.sembas_client.geometry``, ``shapes``, ``nn_index``
and ``volume`` compute with numpy, written the way the method states it, operation by
operation in the order the project fixes (sums in index order). ``tests/
test_fixed_arithmetic.py`` compares the two bit for bit, function by function and over a
whole exploration: if numpy's part of the arithmetic depended on the CPU (BLAS, SIMD
transcendental functions), these would differ somewhere.
"""

from __future__ import annotations

import math

from racebound.planners import fixedmath
from typing import Sequence

Vec = list[float]


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    total = a[0] * b[0]
    for i in range(1, len(a)):
        total = total + a[i] * b[i]
    return total


def norm(v: Sequence[float]) -> float:
    return math.sqrt(dot(v, v))


def sub(a: Sequence[float], b: Sequence[float]) -> Vec:
    return [x - y for x, y in zip(a, b)]


def normalize(v: Sequence[float]) -> Vec:
    length = norm(v)
    if length < 1e-12:
        raise ValueError("cannot normalise a zero vector")
    return [x / length for x in v]


def span(u: Sequence[float], v: Sequence[float]) -> tuple[Vec, Vec]:
    """Gram-Schmidt: (u/|u|, the unit part of v orthogonal to it)."""
    uu = normalize(u)
    along = dot(v, uu)
    return uu, normalize([x - along * y for x, y in zip(v, uu)])


def rotate(u: Sequence[float], w: Sequence[float], x: Sequence[float], theta: float) -> Vec:
    """R(theta) x = x + sin(theta)(u (w.x) - w (u.x)) + (cos(theta) - 1)(u (u.x) + w (w.x))."""
    xu, xw = dot(u, x), dot(w, x)
    s, c1 = fixedmath.sin(theta), fixedmath.cos(theta) - 1.0
    return [xi + s * (ui * xw - wi * xu) + c1 * (ui * xu + wi * xw)
            for xi, ui, wi in zip(x, u, w)]


def rotation_matrix(u: Sequence[float], w: Sequence[float], theta: float) -> list[Vec]:
    n = len(u)
    s, c1 = fixedmath.sin(theta), fixedmath.cos(theta) - 1.0
    return [[(1.0 if i == j else 0.0) + s * (u[i] * w[j] - w[i] * u[j])
             + c1 * (u[i] * u[j] + w[i] * w[j]) for j in range(n)] for i in range(n)]


def basis_aligned_with(n: Sequence[float]) -> list[Vec]:
    nn = normalize(n)
    dims = len(nn)
    e1 = [1.0] + [0.0] * (dims - 1)
    perp = [x - nn[0] * e for x, e in zip(nn, e1)]
    perp_norm = norm(perp)
    if perp_norm < 1e-12:
        if nn[0] > 0:
            return [[1.0 if i == j else 0.0 for j in range(dims)] for i in range(dims)]
        w = [0.0] * dims
        w[1] = 1.0
        return rotation_matrix(e1, w, math.pi)
    w = [x / perp_norm for x in perp]
    return rotation_matrix(e1, w, -fixedmath.atan2(perp_norm, nn[0]))


def cardinal_directions(n: Sequence[float]) -> list[Vec]:
    basis = basis_aligned_with(n)
    cols = [[basis[i][j] for i in range(len(basis))] for j in range(1, len(basis))]
    return cols + [[-x for x in c] for c in cols]


def sphere_classify(point: Sequence[float], centre: Sequence[float], radius: float) -> bool:
    return norm(sub(point, centre)) <= radius


def nearest_distance(points: Sequence[Sequence[float]], p: Sequence[float]) -> float:
    best = math.inf
    for q in points:
        d = sub(q, p)
        best = min(best, dot(d, d))
    return math.sqrt(best)


def predict(points: Sequence[Sequence[float]], normals: Sequence[Sequence[float]],
            p: Sequence[float], k: int) -> bool:
    """Behind each of its k nearest halfspaces (ties to the lowest index)."""
    offsets = [sub(p, b) for b in points]
    d2 = [dot(o, o) for o in offsets]
    near = sorted(range(len(points)), key=lambda i: d2[i])[:k]  # sorted() is stable
    return all(dot(offsets[i], normals[i]) < 0.0 for i in near)
