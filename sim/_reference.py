"""Reference implementations of the simulator's kernels (``sim/_kernels.c``).

The same functions, arguments and outputs as the C, bit for bit: Python floats and the
math functions of :mod:`fixedmath`, element by element, each operation in the C's order (see
``planners/_arrays.py``). They are the C's oracle and what runs where the C was not
built (``racebound.planners.kernels``); they are much slower.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from racebound.planners import fixedmath as fm

from racebound.planners import _reference as costs_reference
from racebound.planners._arrays import fill, take

PI = math.pi
TWO_PI = 2.0 * PI
_INT64 = 1 << 64


def _wrap_int64(value: int) -> int:
    """An int64 as C's long long arithmetic leaves it (wraps modulo 2**64)."""
    return (value + (1 << 63)) % _INT64 - (1 << 63)


def _int64(value: Any) -> int:
    """A Python int argument the C takes as long long: OverflowError outside int64."""
    number = int(value)
    if _wrap_int64(number) != number:
        raise OverflowError("Python int too large to convert to C long")
    return number


def _turn_unit(cos_c: float, sin_c: float, d: float) -> tuple[float, float]:
    if abs(d) < 0.05:
        d2 = d * d
        cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)))
        sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0 * (1.0 - d2 / 72.0))))
    else:
        cd, sd = fm.cos(d), fm.sin(d)
    return cos_c * cd - sin_c * sd, sin_c * cd + cos_c * sd


def rollout(state: Any, accel: Any, delta: Any, v_max: float, steps: int, dt: float,
            l_r: float, l_f: float, points: Any, headings: Any, final: Any, /) -> None:
    """See sim.dynamics.rollout."""
    v_max, steps, dt, l_r, l_f = float(v_max), int(steps), float(dt), float(l_r), float(l_f)
    if steps < 0:
        raise ValueError(f"steps: {steps} is negative")
    s = take(state, "state", "d", 1, [5]).tolist()
    s_accel = [-1]
    acc = take(accel, "accel", "d", 1, s_accel).tolist()
    k = s_accel[0]
    dlt = take(delta, "delta", "d", 1, [k]).tolist()
    out_p = take(points, "points", "d", 3, [k, steps, 2], writable=True)
    out_h = take(headings, "headings", "d", 2, [k, steps], writable=True)
    out_f = take(final, "final", "d", 2, [k, 5], writable=True)
    all_p, all_h, all_f = [], [], []
    for c in range(k):
        x, y, v, phi = s[0], s[1], s[2], s[3]
        beta_new = fm.atan2(l_r * fm.tan(dlt[c]), l_r + l_f)
        sin_beta = fm.sin(s[4])
        cos_c, sin_c = fm.cos(phi + s[4]), fm.sin(phi + s[4])
        pts, hds = [], []
        for t in range(steps):
            x += v * cos_c * dt
            y += v * sin_c * dt
            turn = (v / l_r) * sin_beta * dt
            phi += turn
            v = min(max(v + acc[c] * dt, 0.0), v_max)
            if t == 0:  # the slip takes its new value after the first step
                sin_beta = fm.sin(beta_new)
                cos_c, sin_c = fm.cos(phi + beta_new), fm.sin(phi + beta_new)
            else:  # course = heading + constant slip, so it turns with the heading
                cos_c, sin_c = _turn_unit(cos_c, sin_c, turn)
            pts.append((x, y))
            hds.append(phi)
        all_p.append(pts)
        all_h.append(hds)
        all_f.append((x, y, v, phi, beta_new))
    fill(out_p, all_p)
    fill(out_h, all_h)
    fill(out_f, all_f)


def _angles(path: list[list[float]], start_angle: float, start_laps: int, lap_from: float,
            lap_to: float, every_step: bool) -> tuple[list[float], list[int]]:
    """Total angles and laps along one path: every step, or the last only."""
    totals: list[float] = []
    laps: list[int] = []
    previous, lap = start_angle, start_laps
    prev_y = -1.0 if start_angle > PI else 1.0
    steps = len(path)
    for t in range(steps):
        x, y = path[t]
        last = t == steps - 1
        # a wrap from above lap_from (> pi) to below lap_to (< pi) crosses y = 0 upwards
        crossing = prev_y < 0.0 and 0.0 <= y
        if crossing or every_step or last:
            angle = fm.atan2(y, x) % TWO_PI
            if crossing:
                if t > 0:
                    px, py = path[t - 1]
                    previous = fm.atan2(py, px) % TWO_PI
                if previous > lap_from and angle < lap_to:
                    lap = _wrap_int64(lap + 1)
            if every_step or last:
                totals.append(angle + TWO_PI * float(lap))
                laps.append(lap)
        prev_y = y
    return totals, laps


def total_angles(points: Any, start_angle: float, start_laps: int, lap_from: float,
                 lap_to: float, every_step: bool, totals: Any, laps: Any, /) -> None:
    """See sim.track.total_angles."""
    start_angle, start_laps = float(start_angle), _int64(start_laps)
    lap_from, lap_to, every_step = float(lap_from), float(lap_to), bool(every_step)
    s_points = [-1, -1, 2]
    pts = take(points, "points", "d", 3, s_points)
    k, steps = s_points[0], s_points[1]
    shape = [k, steps if every_step else 1]
    out_t = take(totals, "totals", "d", 2, shape, writable=True)
    out_l = take(laps, "laps", "q", 2, list(shape), writable=True)
    if steps == 0 and k > 0 and not every_step:
        raise ValueError("points: no position to take the last angle of")
    rows_t, rows_l = [], []
    for path in pts.tolist():
        t, lp = _angles(path, start_angle, start_laps, lap_from, lap_to, every_step)
        rows_t.append(t)
        rows_l.append(lp)
    fill(out_t, rows_t)
    fill(out_l, rows_l)


def angle_span(points: Any, start_angle: float, start_laps: int, out: Any, /) -> None:
    """See sim.track.angle_span_progress."""
    start_angle, start_laps = float(start_angle), _int64(start_laps)
    s_points = [-1, -1, 2]
    pts = take(points, "points", "d", 3, s_points)
    k, steps = s_points[0], s_points[1]
    res = take(out, "out", "d", 1, [k], writable=True)
    if steps == 0 and k > 0:
        raise ValueError("points: a candidate has no points")
    spans = []
    for path in pts.tolist():
        first = fm.atan2(path[0][1], path[0][0]) % TWO_PI
        last = fm.atan2(path[-1][1], path[-1][0]) % TWO_PI
        span = (last - first + PI) % TWO_PI - PI
        spans.append(start_angle + span + TWO_PI * float(start_laps))
    fill(res, spans)


def _touch(xa: float, ya: float, ha: float, xb: float, yb: float, hb: float, length: float,
           width: float) -> bool:
    hl, hw = 0.5 * length, 0.5 * width
    ca, sa, cb, sb = fm.cos(ha), fm.sin(ha), fm.cos(hb), fm.sin(hb)
    dx, dy = xb - xa, yb - ya
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        reach_a = hl * abs(ca * ux + sa * uy) + hw * abs(-sa * ux + ca * uy)
        reach_b = hl * abs(cb * ux + sb * uy) + hw * abs(-sb * ux + cb * uy)
        if abs(dx * ux + dy * uy) > reach_a + reach_b:
            return False
    return True


def footprints_touch(xa: float, ya: float, ha: float, xb: float, yb: float, hb: float,
                     length: float, width: float, /) -> bool:
    """See sim.collision.footprints_touch."""
    return _touch(float(xa), float(ya), float(ha), float(xb), float(yb), float(hb),
                  float(length), float(width))


def rectangles_intersect(center_a: Any, heading_a: Any, center_b: Any, heading_b: Any,
                         length: float, width: float, out: Any, /) -> None:
    """See sim.collision.rectangles_intersect."""
    length, width = float(length), float(width)
    s_ca = [-1, 2]
    ca = take(center_a, "center_a", "d", 2, s_ca)
    s = s_ca[0]
    ha = take(heading_a, "heading_a", "d", 1, [s])
    cb = take(center_b, "center_b", "d", 2, [s, 2])
    hb = take(heading_b, "heading_b", "d", 1, [s])
    res = take(out, "out", "?", 1, [s], writable=True)
    fill(res, [_touch(pa[0], pa[1], h1, pb[0], pb[1], h2, length, width)
               for pa, h1, pb, h2 in zip(ca.tolist(), ha.tolist(), cb.tolist(), hb.tolist())])


def execute(path_a: Any, head_a: Any, path_d: Any, head_d: Any, angle_a: float, laps_a: int,
            angle_d: float, laps_d: int, ahead_before: bool, touching_before: bool,
            lap_from: float, lap_to: float, r_in: float, r_out: float, length: float,
            width: float, /) -> tuple[Any, ...]:
    """See sim.race.execute (the 18 fields of sim.race.ExecutedRound, in order)."""
    angle_a, angle_d = float(angle_a), float(angle_d)
    laps_a, laps_d = _int64(laps_a), _int64(laps_d)
    ahead, touching = bool(ahead_before), bool(touching_before)
    lap_from, lap_to, r_in, r_out = float(lap_from), float(lap_to), float(r_in), float(r_out)
    length, width = float(length), float(width)
    s_pa = [-1, 2]
    pa = take(path_a, "path_a", "d", 2, s_pa)
    n = s_pa[0]
    ha = take(head_a, "head_a", "d", 1, [n]).tolist()
    pd = take(path_d, "path_d", "d", 2, [n, 2])
    hd = take(head_d, "head_d", "d", 1, [n]).tolist()
    if n == 0:
        raise ValueError("path_a: an executed round needs at least one step")
    a_pts, d_pts = pa.tolist(), pd.tolist()
    tot_a, lap_a = _angles(a_pts, angle_a, laps_a, lap_from, lap_to, True)
    tot_d, lap_d = _angles(d_pts, angle_d, laps_d, lap_from, lap_to, True)
    reach = math.sqrt(length * length + width * width)  # farther centres cannot touch
    ahead_any = off = hit = change_first = onset_first = False
    changes = onsets = 0
    gap = math.inf
    for t in range(n):
        xa, ya = a_pts[t]
        xd, yd = d_pts[t]
        now = tot_a[t] > tot_d[t]
        if now and not ahead:
            changes += 1
            change_first = change_first or t == 0
        ahead = now
        ahead_any = ahead_any or now
        r = math.sqrt(xa * xa + ya * ya)
        off = off or r < r_in or r > r_out
        dx, dy = xa - xd, ya - yd
        dist = math.sqrt(dx * dx + dy * dy)
        gap = min(gap, dist)
        t_now = dist <= reach and _touch(xa, ya, ha[t], xd, yd, hd[t], length, width)
        if t_now and not touching:
            onsets += 1
            onset_first = onset_first or t == 0
        touching = t_now
        hit = hit or t_now
    last = n - 1
    first_angle_d = fm.atan2(d_pts[0][1], d_pts[0][0]) % TWO_PI
    return (ahead_any, off, gap, hit, changes, change_first, ahead, onsets, onset_first,
            touching, tot_a[last], lap_a[last], tot_a[last] - TWO_PI * float(lap_a[last]),
            tot_d[last], lap_d[last], tot_d[last] - TWO_PI * float(lap_d[last]),
            first_angle_d, lap_d[0])


def race_round(state_a: Any, state_d: Any, accel: Any, delta: Any, v_max_a: float,
               v_max_d: float, dt: float, l_r: float, l_f: float, angle_a: float, laps_a: int,
               angle_d: float, laps_d: int, angles_from_states: bool, lap_from: float,
               lap_to: float, point_decimals: int, round_points: bool, angle_span_progress: bool,
               structure: str, c1: float, c2: float, c3: float, c4: float, squared: bool,
               cutoff: float, chunk: int, rounding: Any, points: Any, headings: Any,
               final: Any, costs: Any, /) -> tuple[float, float, str | None]:
    """See sim.race (the round kernel): the same steps as the C, each by the reference of
    the kernel the C shares its code with."""
    v_max_a, v_max_d, dt, l_r, l_f = (float(v) for v in (v_max_a, v_max_d, dt, l_r, l_f))
    angle_a, angle_d, lap_from, lap_to = (float(v) for v in (angle_a, angle_d, lap_from,
                                                              lap_to))
    laps_a, laps_d, point_decimals = _int64(laps_a), _int64(laps_d), _int64(point_decimals)
    round_points, span, squared = bool(round_points), bool(angle_span_progress), bool(squared)
    c1, c2, c3, c4, cutoff, chunk = float(c1), float(c2), float(c3), float(c4), float(cutoff), \
        int(chunk)
    if structure not in ("radial", "linear"):
        raise ValueError(f"structure: no cost kernel {structure}")
    if chunk < 1:
        raise ValueError(f"chunk: {chunk} is not positive")
    if round_points and not -2**31 <= point_decimals < 2**31:
        raise OverflowError(f"point_decimals: {point_decimals} is out of range")
    sa = take(state_a, "state_a", "d", 1, [5])
    sd = take(state_d, "state_d", "d", 1, [5])
    s_accel = [-1]
    acc = take(accel, "accel", "d", 1, s_accel)
    k = s_accel[0]
    dlt = take(delta, "delta", "d", 1, [k])
    s_rounding = [-1, 2]
    pairs = take(rounding, "rounding", "q", 2, s_rounding)
    s_points = [2, k, -1, 2]
    out_p = take(points, "points", "d", 4, s_points, writable=True)
    t = s_points[2]
    out_h = take(headings, "headings", "d", 3, [2, k, t], writable=True)
    out_f = take(final, "final", "d", 3, [2, k, 5], writable=True)
    out_c = take(costs, "costs", "d", 4, [2, 3, k, k], writable=True)
    if k == 0 or t == 0:
        raise ValueError("accel: a round needs at least one candidate" if k == 0
                         else "points: a round needs at least one step")
    costs_reference._check_rounding(pairs.tolist(), 3)
    if angles_from_states:
        angle_a = fm.atan2(float(sa[1]), float(sa[0])) % TWO_PI
        angle_d = fm.atan2(float(sd[1]), float(sd[0])) % TWO_PI
    for car, (state, v_max) in enumerate(((sa, v_max_a), (sd, v_max_d))):
        rollout(state, acc, dlt, v_max, t, dt, l_r, l_f, out_p[car], out_h[car], out_f[car])
    for car, name in enumerate("ab"):
        if not all(math.isfinite(x) for x in out_p[car].reshape(-1).tolist()):
            return angle_a, angle_d, name
    if round_points:  # progress and proximity on points rounded as the authors round
        r = costs_reference._np_rounding(point_decimals)
        used = [np.asarray([costs_reference._np_round(x, r) for x in out_p[car].reshape(-1)
                            .tolist()]).reshape(out_p[car].shape) for car in (0, 1)]
    else:
        used = [out_p[0], out_p[1]]
    progress = [np.empty(k), np.empty(k)]
    for car, (angle, laps) in enumerate(((angle_a, laps_a), (angle_d, laps_d))):
        if span:
            angle_span(used[car], angle, laps, progress[car])
        else:
            totals = np.empty((k, 1))
            total_angles(used[car], angle, laps, lap_from, lap_to, False, totals,
                         np.empty((k, 1), dtype=np.int64))
            progress[car] = np.ascontiguousarray(totals[:, 0])
    dist = np.empty((k, k))
    costs_reference.min_pair_distances(used[0], used[1], cutoff, chunk, dist)
    dist_t = np.ascontiguousarray(dist.T)
    for car, (mine, theirs, d) in enumerate(((0, 1, dist), (1, 0, dist_t))):
        tensor = np.empty((3, k, k))
        if structure == "radial":
            costs_reference.radial(out_p[mine], progress[mine], progress[theirs], d, c1, c2,
                                   c3, squared, tensor)
        else:
            costs_reference.linear(out_p[mine], progress[mine], progress[theirs], d, c1, c2,
                                   c3, c4, tensor)
        costs_reference.round_objectives(tensor, pairs)
        out_c[car] = tensor
    return angle_a, angle_d, None
