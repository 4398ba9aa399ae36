"""Reference implementations of the planners' kernels (``planners/_kernels.c``).

The same functions, arguments and outputs as the C, bit for bit: Python floats and the
math functions of :mod:`fixedmath` (``math.sqrt``, correctly rounded), element by element, each operation in the C's order (see
``planners/_arrays.py``). They are the C's oracle and what runs where the C was not
built (``planners.kernels``); they are much slower.
"""

from __future__ import annotations

import math
from typing import Any

from . import fixedmath as fm

from ._arrays import fill, take

INF = math.inf


def _boxes(points: list[Any], chunk: int, nc: int) -> tuple[list[list[float]],
                                                             list[list[list[float]]]]:
    """Per candidate: the whole box and the boxes of chunks, each (xlo, ylo, xhi, yhi)."""
    whole, parts = [], []
    for cand in points:
        t = len(cand)
        w: list[float] = []
        mine = []
        for c in range(nc):
            xlo = ylo = INF
            xhi = yhi = -INF
            for i in range(c * chunk, min((c + 1) * chunk, t)):
                x, y = cand[i]
                xlo = min(xlo, x)
                xhi = max(xhi, x)
                ylo = min(ylo, y)
                yhi = max(yhi, y)
            mine.append([xlo, ylo, xhi, yhi])
            if c == 0:
                w = [xlo, ylo, xhi, yhi]
            else:
                w = [min(w[0], xlo), min(w[1], ylo), max(w[2], xhi), max(w[3], yhi)]
        whole.append(w)
        parts.append(mine)
    return whole, parts


def _gap2(a: list[float], b: list[float]) -> float:
    dx = max(max(b[0] - a[2], a[0] - b[2]), 0.0)
    dy = max(max(b[1] - a[3], a[1] - b[3]), 0.0)
    return dx * dx + dy * dy


def min_pair_distances(own: Any, opp: Any, cutoff: float, chunk: int, out: Any, /) -> None:
    """See planners.geometry.min_pair_distances (the C's pruned search, step for step)."""
    cutoff, chunk = float(cutoff), int(chunk)
    if chunk < 1:
        raise ValueError(f"chunk: {chunk} is not positive")
    s_own, s_opp = [-1, -1, 2], [-1, -1, 2]
    a = take(own, "own", "d", 3, s_own)
    b = take(opp, "opp", "d", 3, s_opp)
    n, t1, m, t2 = s_own[0], s_own[1], s_opp[0], s_opp[1]
    res = take(out, "out", "d", 2, [n, m], writable=True)
    if n == 0 or m == 0:
        return
    if t1 == 0 or t2 == 0:
        raise ValueError("own, opp: a candidate has no points")
    nc1, nc2 = 1 + (t1 - 1) // chunk, 1 + (t2 - 1) // chunk
    own_pts, opp_pts = a.tolist(), b.tolist()
    box_o, parts_o = _boxes(own_pts, chunk, nc1)
    box_p, parts_p = _boxes(opp_pts, chunk, nc2)
    cut2 = cutoff * cutoff
    rows = []
    for k in range(n):
        ok = own_pts[k]
        row = []
        for l in range(m):  # noqa: E741 -- the C's index names
            pl = opp_pts[l]
            lb2 = _gap2(box_o[k], box_p[l])
            if lb2 >= cut2:
                row.append(max(math.sqrt(lb2), cutoff))
                continue
            best = INF  # squared; seeded by the first point of every chunk
            for ca in range(nc1):
                xa, ya = ok[ca * chunk]
                for cb in range(nc2):
                    xb, yb = pl[cb * chunk]
                    dx, dy = xa - xb, ya - yb
                    best = min(best, dx * dx + dy * dy)
            for ca in range(nc1):
                end_a = min((ca + 1) * chunk, t1)
                for cb in range(nc2):
                    if _gap2(parts_o[k][ca], parts_p[l][cb]) >= min(best, cut2):
                        continue
                    end_b = min((cb + 1) * chunk, t2)
                    for i in range(ca * chunk, end_a):
                        xa, ya = ok[i]
                        for j in range(cb * chunk, end_b):
                            xb, yb = pl[j]
                            dx, dy = xa - xb, ya - yb
                            best = min(best, dx * dx + dy * dy)
            row.append(math.sqrt(best))
        rows.append(row)
    fill(res, rows)


def _cost_arrays(own: Any, own_progress: Any, opp_progress: Any, dist: Any, out: Any
                 ) -> tuple[list[Any], list[float], list[float], list[list[float]], Any]:
    s_own, s_opp_p = [-1, -1, 2], [-1]
    pts = take(own, "own", "d", 3, s_own)
    opp_p = take(opp_progress, "opp_progress", "d", 1, s_opp_p)
    n, m = s_own[0], s_opp_p[0]
    own_p = take(own_progress, "own_progress", "d", 1, [n])
    d = take(dist, "dist", "d", 2, [n, m])
    res = take(out, "out", "d", 3, [3, n, m], writable=True)
    return pts.tolist(), own_p.tolist(), opp_p.tolist(), d.tolist(), res


def radial(own: Any, own_progress: Any, opp_progress: Any, dist: Any, r_center: float,
           s_b: float, s_c: float, squared: bool, out: Any, /) -> None:
    """See planners.costs (the radial-basis structure)."""
    r_center, s_b, s_c, squared = float(r_center), float(s_b), float(s_c), bool(squared)
    pts, own_p, opp_p, d, res = _cost_arrays(own, own_progress, opp_progress, dist, out)
    prog, bounds, prox = [], [], []
    for k, cand in enumerate(pts):
        worst = 0.0  # the bounds cost is monotone in the distance to the centerline
        for x, y in cand:
            worst = max(worst, abs(math.sqrt(x * x + y * y) - r_center))
        if squared:
            worst = worst * worst
        scaled = 2.0 * worst / s_b
        bound = 1.0 - fm.exp(-(scaled * scaled))
        prog.append([p - own_p[k] for p in opp_p])
        bounds.append([bound] * len(opp_p))
        prox.append([fm.exp(-2.0 * (dd * dd if squared else dd) / s_c) if dd < s_c else 0.0
                     for dd in d[k]])
    fill(res, [prog, bounds, prox])


def linear(own: Any, own_progress: Any, opp_progress: Any, dist: Any, r_inner: float,
           r_outer: float, tau: float, q: float, out: Any, /) -> None:
    """See planners.costs (distance outside the track, linear proximity)."""
    r_inner, r_outer, tau, q = float(r_inner), float(r_outer), float(tau), float(q)
    pts, own_p, opp_p, d, res = _cost_arrays(own, own_progress, opp_progress, dist, out)
    prog, bounds, prox = [], [], []
    for k, cand in enumerate(pts):
        worst = 0.0
        for x, y in cand:
            r = math.sqrt(x * x + y * y)
            worst = max(max(worst, r_inner - r), r - r_outer)
        prog.append([p - own_p[k] for p in opp_p])
        bounds.append([worst] * len(opp_p))
        prox.append([q - dd if dd < tau else 0.0 for dd in d[k]])
    fill(res, [prog, bounds, prox])


_FIXED = {"exp": fm.exp, "sin": fm.sin, "cos": fm.cos, "tan": fm.tan, "atan": fm.atan}


def fixed_math(name: str, x: Any, y: Any, out: Any, /) -> None:
    """:mod:`fixedmath`'s `name` (exp, sin, cos, tan, atan, or atan2 of (y, x))
    elementwise: what the C kernels call, for fixedmath's tests."""
    if name not in (*_FIXED, "atan2"):
        raise ValueError(f"name: no function {name}")
    s_x = [-1]
    xs = take(x, "x", "d", 1, s_x).tolist()
    ys = take(y, "y", "d", 1, [s_x[0]]).tolist()
    res = take(out, "out", "d", 1, [s_x[0]], writable=True)
    if name == "atan2":
        fill(res, [fm.atan2(b, a) for a, b in zip(xs, ys)])
    else:
        f = _FIXED[name]
        fill(res, [f(a) for a in xs])
