"""Reference implementations of the planners' kernels (``planners/_kernels.c``).

The same functions, arguments and outputs as the C, bit for bit: Python floats and the
math functions of :mod:`fixedmath` (``math.sqrt``, correctly rounded), element by element, each operation in the C's order (see
``planners/_arrays.py``). They are the C's oracle and what runs where the C was not
built (``racebound.planners.kernels``); they are much slower.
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


# ---- numpy's rounding (planners/_costs.h) -------------------------------------------------

def _np_power_of_ten(n: int) -> float:
    """numpy's power_of_ten: an exact table to 1e8, then 1e9 times 10 per further decimal."""
    if n < 9:
        return (1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8)[n]
    if n > 400:  # inf long before; the loop would only multiply inf by 10
        return INF
    ret = 1e9
    for _ in range(n - 9):
        ret *= 10.0
    return ret


def _rint(x: float) -> float:
    """C's rint in the default rounding mode: half to even, the sign of x kept (-0.3 ->
    -0.0), infinities and NaN unchanged."""
    if not math.isfinite(x):
        return x
    return math.copysign(float(round(x)), x)


def _np_rounding(decimals: int) -> tuple[float, bool]:
    """(f, divide_first) of ``np.round(x, decimals)``: f = 10^|decimals|."""
    return _np_power_of_ten(abs(decimals)), decimals < 0


def _np_round(x: float, rounding: tuple[float, bool]) -> float:
    """``np.round(x, decimals)`` of one float64 as numpy computes it:
    ``rint(x * f) / f`` (``rint(x / f) * f`` for negative decimals)."""
    f, divide_first = rounding
    return _rint(x / f) * f if divide_first else _rint(x * f) / f


def _check_rounding(pairs: list[list[int]], g: int) -> None:
    for h, d in pairs:
        if not 0 <= h < g:
            raise ValueError(f"rounding: objective index {h} out of range for {g} objectives")
        if not -2**31 <= d < 2**31:
            raise OverflowError(f"rounding: {d} decimals is out of range")


def round_objectives(costs: Any, rounding: Any, /) -> None:
    """See planners.costs.round_objectives (in place)."""
    s_costs, s_rounding = [-1, -1, -1], [-1, 2]
    c = take(costs, "costs", "d", 3, s_costs, writable=True)
    pairs = take(rounding, "rounding", "q", 2, s_rounding).tolist()
    _check_rounding(pairs, s_costs[0])
    values = c.tolist()
    for h, d in pairs:
        r = _np_rounding(d)
        values[h] = [[_np_round(x, r) for x in row] for row in values[h]]
    fill(c, values)


# ---- numpy's reductions and the decisions (planners/_game.h) -------------------------------

def _np_pairwise_sum(a: list[float]) -> float:
    """numpy's pairwise_sum of a run of doubles (see planners/_game.h)."""
    n = len(a)
    if n < 8:
        res = 0.0
        for x in a:
            res += x
        return res
    if n <= 128:
        r = a[:8]
        i = 8
        while i < n - (n % 8):
            for j in range(8):
                r[j] += a[i + j]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        for x in a[i:]:
            res += x
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _np_pairwise_sum(a[:n2]) + _np_pairwise_sum(a[n2:])


def _np_sum(a: list[float]) -> float:
    """``np.sum`` of a 1-d run (or a row): the identity 0.0 plus the pairwise sum."""
    return 0.0 + _np_pairwise_sum(a)


def _np_sum_axis0(rows: list[list[float]]) -> list[float]:
    """``np.sum(axis=0)`` of an (n, m) matrix: row after row into zeros; one column is
    summed as a contiguous run."""
    if len(rows[0]) == 1:
        return [_np_sum([row[0] for row in rows])]
    out = [0.0] * len(rows[0])
    for row in rows:
        out = [o + x for o, x in zip(out, row)]
    return out


def _np_maximum(a: float, b: float) -> float:
    """``np.maximum`` of two doubles: NaN wins, ties keep the first."""
    return a if (a >= b or a != a) else b


def _np_minimum(a: float, b: float) -> float:
    """``np.minimum`` of two doubles: NaN wins, ties keep the first."""
    return a if (a <= b or a != a) else b


def _np_argmin(values: list[float]) -> int:
    """``np.argmin``: the first NaN, else the first minimum."""
    mp, best = values[0], 0
    if mp != mp:
        return 0
    for i in range(1, len(values)):
        x = values[i]
        if not x >= mp:
            mp, best = x, i
            if mp != mp:
                break
    return best


def _row_max(row: list[float]) -> float:
    w = row[0]
    for x in row[1:]:
        w = _np_maximum(w, x)
    return w


def _security_row(matrix: list[list[float]]) -> int:
    """``np.argmin(d.max(axis=1))`` of an (n, m) matrix."""
    return _np_argmin([_row_max(row) for row in matrix])


def _security_column(matrix: list[list[float]]) -> int:
    """``np.argmin(d.max(axis=0))`` of an (n, m) matrix."""
    return _np_argmin([_row_max(list(col)) for col in zip(*matrix)])


def _weighted(costs: list[list[list[float]]], weights: list[float]) -> list[list[float]]:
    total = [[weights[0] * x for x in row] for row in costs[0]]
    for w, c in zip(weights[1:], costs[1:]):
        total = [[t + w * x for t, x in zip(trow, crow)] for trow, crow in zip(total, c)]
    return total


def _composite_arrays(costs: Any, weights: Any, out: Any
                      ) -> tuple[list[list[list[float]]], list[float], Any]:
    shape = [-1, -1, -1]
    c = take(costs, "costs", "d", 3, shape)
    w = take(weights, "weights", "d", 1, [shape[0]]).tolist()
    res = take(out, "out", "d", 2, [shape[1], shape[2]], writable=True)
    if 0 in shape:
        raise ValueError("costs: an empty tensor has no composite")
    return c.tolist(), w, res


def _finite(matrices: list[list[list[float]]]) -> bool:
    """Whether every entry of a list of matrices is finite."""
    return all(math.isfinite(x) for matrix in matrices for row in matrix for x in row)


def weighted_sum(costs: Any, weights: Any, out: Any, /) -> bool:
    """See planners.weighted_sum: False (out untouched) for non-finite costs."""
    c, w, res = _composite_arrays(costs, weights, out)
    if not _finite(c):
        return False
    fill(res, _weighted(c, w))
    return True


def scalar_decide(costs: Any, weights: Any, composite: Any, /) -> int:
    """See planners.ScalarPlanner: the security row of the weighted sum (-1: non-finite
    costs, composite untouched)."""
    c, w, res = _composite_arrays(costs, weights, composite)
    if not _finite(c):
        return -1
    total = _weighted(c, w)
    fill(res, total)
    return _security_row(total)


class _Adjuster:
    """racebound.planners.adjust_fast.FastAdjuster in numpy's order of operations, on lists."""

    def __init__(self, c1: list[list[float]], d2: list[list[float]], eps: float) -> None:
        self.d2, self.eps = d2, eps
        self.n, self.m = n, m = len(d2), len(d2[0])
        self.residual = [[d - c for d, c in zip(drow, crow)] for drow, crow in zip(d2, c1)]
        self.col_mean = [s / float(n) for s in _np_sum_axis0(self.residual)]
        row_sums = [_np_sum(row) for row in self.residual]
        centre = _np_sum(row_sums) / float(n)
        self.t_over_m = [(s - centre) / float(m) for s in row_sums]
        lows = []
        for row in d2:
            low = row[0]
            for x in row[1:]:
                low = _np_minimum(low, x)
            lows.append(low)
        self.lb = [eps - low for low in lows]
        unsorted = [lb + t for lb, t in zip(self.lb, self.t_over_m)]
        # a stable sort with NaN after every number, as np.argsort(kind="stable")
        self.order = sorted(range(n), key=lambda i: (unsorted[i] != unsorted[i],
                                                     0.0 if unsorted[i] != unsorted[i]
                                                     else unsorted[i]))
        self.breaks = [unsorted[i] for i in self.order]
        self.lb_sum = _np_sum(self.lb)

    def feasible(self, row: int, column: int) -> bool:
        d = self.d2[row]
        low = INF
        for j, x in enumerate(d):
            low = _np_minimum(low, INF if j == column else x - d[column])
        return low >= self.eps

    def solve(self, row: int, column: int) -> tuple[list[list[float]], float]:
        n = self.n
        k_row = -self.d2[row][column]
        num = k_row + self.lb_sum - self.lb[row]
        p = 0
        kbar = None
        for i, b in zip(self.order, self.breaks):
            if i == row:
                continue
            x = num / float(n - p)
            if x <= b:
                kbar = x
                break
            num -= b
            p += 1
        if kbar is None:
            kbar = num / float(n - p)
        k = [_np_maximum(lb, kbar - t) for lb, t in zip(self.lb, self.t_over_m)]
        k[row] = k_row
        shift = _np_sum(k) / float(n)
        a = [-(cm + shift) for cm in self.col_mean]
        e = [[r + ki + aj for r, aj in zip(rrow, a)] for rrow, ki in zip(self.residual, k)]
        return e, math.sqrt(math.fsum(x * x for row in e for x in row))


def _authors_candidates(costs: list[list[list[float]]], column: int) -> list[int]:
    n = len(costs[0])
    outcomes = [[c[k][column] for c in costs] for k in range(n)]
    keep = []
    for b in range(n):
        dominated = False
        for a in range(n):
            no_worse = all(va <= vb for va, vb in zip(outcomes[a], outcomes[b]))
            better = any(va < vb for va, vb in zip(outcomes[a], outcomes[b]))
            if no_worse and better:
                dominated = True
                break
        keep.append(not dominated)
    for c in costs:
        top = c[0][0]
        for row in c:
            for x in row:
                top = _np_maximum(top, x)
        for k, row in enumerate(c):
            if any(x == top for x in row):
                keep[k] = False
    return [k for k in range(n) if keep[k]]


def authors_vector_decide(costs: Any, d2: Any, weights: Any, eps: float, composite: Any, /
                          ) -> tuple[Any, ...]:
    """See planners.AuthorsVectorPlanner (the fast solver) and planners/_kernels.c."""
    eps = float(eps)
    c, w, res = _composite_arrays(costs, weights, composite)
    n, m = len(c[0]), len(c[0][0])
    opp = take(d2, "d2", "d", 2, [n, m]).tolist()
    if n != m:
        raise ValueError(f"costs: the authors' method needs n == m, got {n} x {m}")
    if not _finite(c):
        return (-1, "costs contain non-finite values", -1, None, None, None, None, None)
    if not _finite([opp]):
        return (-1, "opponent composite contains non-finite values", -1, None, None, None,
                None, None)
    column = _security_column(opp)
    candidates = _authors_candidates(c, column)
    tried: list[int] = []
    feasible: list[int] = []
    norms: list[float] = []
    accepted: list[int] = []
    reason: str | None = None
    action = -1
    if not candidates:
        reason = "empty_candidate_set"
    else:
        adj = _Adjuster(c[0], opp, eps)
        best_row, best_norm, best = -1, INF, None
        for r in candidates:
            if not adj.feasible(r, column):
                continue
            tried.append(r)
            e, norm = adj.solve(r, column)
            feasible.append(r)
            norms.append(norm)
            trial = [[p + x for p, x in zip(prow, erow)] for prow, erow in zip(c[0], e)]
            if _security_row(trial) != r:
                continue
            accepted.append(r)
            if norm < best_norm:
                best_row, best_norm, best = r, norm, trial
        if best is None:
            reason = "no_accepted_candidate" if feasible else "no_feasible_candidate"
        else:
            fill(res, best)
            action = best_row
    if reason is not None:
        total = _weighted(c, w)
        fill(res, total)
        action = _security_row(total)
    return (action, reason, column, candidates, tried, feasible, norms, accepted)
