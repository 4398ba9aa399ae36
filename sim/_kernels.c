/* The simulator's inner loops: roll-out of constant actions, lap-aware progress, footprint
 * intersection and the step-by-step outcome of an executed round.
 *
 * Compiled when racebound is installed, so a process loads them in a millisecond; each
 * is wrapped, documented and tested in the Python module named beside it. Array checks,
 * and the rules that keep the arithmetic identical to the Python these loops were
 * written in: planners/_arrays.h.
 */
#include "_costs.h" /* the planners' cost numerics (planners/_costs.h); includes _arrays.h */

static const double PI = 3.14159265358979323846, TWO_PI = 2.0 * PI;

/* sim.dynamics: the rotation by the angle d (rad) as (cos d, sin d); a series for the
 * tiny per-step heading changes of this model (error < 1e-19 below 0.05 rad). */
static inline void turn_factors(double d, double *cd, double *sd) {
    if (fabs(d) < 0.05) {
        double d2 = d * d;
        *cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)));
        *sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0 * (1.0 - d2 / 72.0))));
    } else {
        *cd = fm_cos(d);
        *sd = fm_sin(d);
    }
}

/* Whether two doubles are the same bits (so a function of one gives the other's result:
 * -0.0 and 0.0 differ, a NaN never matches as no turn is NaN twice by accident). */
static inline int same_bits(double a, double b) {
    unsigned long long ua, ub;
    memcpy(&ua, &a, sizeof ua);
    memcpy(&ub, &b, sizeof ub);
    return ua == ub && a == a;
}

/* Doubles of scratch rollout_into needs for K candidates of `steps` steps. */
static inline Py_ssize_t rollout_scratch(Py_ssize_t k, Py_ssize_t steps) {
    return 4 * k * steps + k;
}

/* sim.dynamics: K candidates of `steps` steps from one state into points (K, steps, 2),
 * headings (K, steps) and final (K, 5). The course turns with the heading by the step's
 * turn (v / l_r) sin(beta) dt, rotated by turn_factors. Most of a roll-out's time is the
 * divisions of v / l_r and of the series, so each is computed once where the result is
 * known to be the same double:
 *
 * - v / l_r: the speed after t steps is a function of the state, the acceleration and the
 *   limits alone, so candidates of the same acceleration (the same bits) share it;
 * - the factors: a turn of the same bits as the step before's (a held or clipped speed,
 *   straight steering) reuses them; one of the same magnitude as an earlier candidate's
 *   at this step (the mirror steering: beta of -delta is -beta) takes its cosine and its
 *   sine negated where the turn is, as the series is even in cos and odd in sin.
 *
 * `scratch`: rollout_scratch(k, steps) doubles. */
static void rollout_into(const double *state, const double *accel, const double *delta,
                         Py_ssize_t k, Py_ssize_t steps, double v_max, double dt, double l_r,
                         double l_f, double *points, double *headings, double *final,
                         double *scratch) {
    double *quot = scratch, *turns = quot + k * steps, *cds = turns + k * steps;
    double *sds = cds + k * steps, *betas = sds + k * steps;
    for (Py_ssize_t c = 0; c < k; c++) {
        double x = state[0], y = state[1], v = state[2], phi = state[3];
        double beta_new = fm_atan2(l_r * fm_tan(delta[c]), l_r + l_f);
        betas[c] = beta_new;
        Py_ssize_t same_speed = -1, mirror = -1;  /* earlier candidates to share with */
        for (Py_ssize_t p = 0; p < c; p++) {
            if (same_speed < 0 && same_bits(accel[p], accel[c])) same_speed = p;
            if (mirror < 0 && same_bits(fabs(betas[p]), fabs(beta_new))) mirror = p;
        }
        double sin_beta = fm_sin(state[4]);
        double cos_c = fm_cos(phi + state[4]), sin_c = fm_sin(phi + state[4]);
        double last_turn = NAN, cd = 1.0, sd = 0.0;
        double *p = points + c * steps * 2, *h = headings + c * steps;
        double *q = quot + c * steps, *tu = turns + c * steps, *cc = cds + c * steps;
        double *ss = sds + c * steps;
        const double *q_from = same_speed >= 0 ? quot + same_speed * steps : NULL;
        for (Py_ssize_t t = 0; t < steps; t++) {
            x += v * cos_c * dt;
            y += v * sin_c * dt;
            q[t] = q_from ? q_from[t] : v / l_r;
            double turn = q[t] * sin_beta * dt;
            phi += turn;
            v = py_min(py_max(v + accel[c] * dt, 0.0), v_max);
            if (t == 0) { /* the slip takes its new value after the first step */
                sin_beta = fm_sin(beta_new);
                cos_c = fm_cos(phi + beta_new);
                sin_c = fm_sin(phi + beta_new);
            } else { /* course = heading + constant slip, so it turns with the heading */
                if (!same_bits(turn, last_turn)) {
                    const double *m_turns = mirror >= 0 ? turns + mirror * steps : NULL;
                    if (m_turns && fabs(turn) < 0.05 && same_bits(turn, m_turns[t])) {
                        cd = cds[mirror * steps + t];
                        sd = sds[mirror * steps + t];
                    } else if (m_turns && fabs(turn) < 0.05 && same_bits(turn, -m_turns[t])) {
                        cd = cds[mirror * steps + t];
                        sd = -sds[mirror * steps + t];
                    } else {
                        turn_factors(turn, &cd, &sd);
                    }
                    last_turn = turn;
                }
                double c0 = cos_c, s0 = sin_c;
                cos_c = c0 * cd - s0 * sd;
                sin_c = s0 * cd + c0 * sd;
            }
            tu[t] = turn;
            cc[t] = cd;
            ss[t] = sd;
            p[2 * t] = x;
            p[2 * t + 1] = y;
            h[t] = phi;
        }
        double *f = final + 5 * c;
        f[0] = x;
        f[1] = y;
        f[2] = v;
        f[3] = phi;
        f[4] = beta_new;
    }
}

/* rollout(state (5,), accel (K,), delta (K,), v_max, steps, dt, l_r, l_f,
 *         points (K, steps, 2), headings (K, steps), final (K, 5)): see sim.dynamics. */
static PyObject *rollout(PyObject *self, PyObject *args) {
    PyObject *o_state, *o_accel, *o_delta, *o_points, *o_headings, *o_final;
    double v_max, dt, l_r, l_f;
    Py_ssize_t steps;
    if (!PyArg_ParseTuple(args, "OOOdnddd" "OOO", &o_state, &o_accel, &o_delta, &v_max, &steps,
                          &dt, &l_r, &l_f, &o_points, &o_headings, &o_final))
        return NULL;
    if (steps < 0) return PyErr_Format(PyExc_ValueError, "steps: %zd is negative", steps);
    Arrays a = {.held = 0};
    Py_ssize_t s_state[1] = {5}, s_accel[1] = {-1};
    const double *state = take_array(&a, o_state, "state", 'd', 1, s_state, 0);
    const double *accel = state ? take_array(&a, o_accel, "accel", 'd', 1, s_accel, 0) : NULL;
    Py_ssize_t k = s_accel[0];
    Py_ssize_t s_delta[1] = {k}, s_points[3] = {k, steps, 2}, s_head[2] = {k, steps};
    Py_ssize_t s_final[2] = {k, 5};
    const double *delta = accel ? take_array(&a, o_delta, "delta", 'd', 1, s_delta, 0) : NULL;
    double *points = delta ? take_array(&a, o_points, "points", 'd', 3, s_points, 1) : NULL;
    double *headings = points ? take_array(&a, o_headings, "headings", 'd', 2, s_head, 1) : NULL;
    double *final = headings ? take_array(&a, o_final, "final", 'd', 2, s_final, 1) : NULL;
    if (!final) {
        release_arrays(&a);
        return NULL;
    }
    double *scratch = PyMem_Malloc((rollout_scratch(k, steps) + 1) * sizeof(double));
    if (!scratch) {
        release_arrays(&a);
        return PyErr_NoMemory();
    }
    rollout_into(state, accel, delta, k, steps, v_max, dt, l_r, l_f, points, headings, final,
                 scratch);
    PyMem_Free(scratch);
    release_arrays(&a);
    Py_RETURN_NONE;
}

/* sim.track: total angles along K paths of T points; `cols` is T (every step) or 1 (the
 * last point only). */
static void total_angles_into(const double *points, Py_ssize_t k, Py_ssize_t steps,
                              double start_angle, long long start_laps, double lap_from,
                              double lap_to, int every_step, double *totals, long long *laps) {
    Py_ssize_t cols = every_step ? steps : 1;
    for (Py_ssize_t c = 0; c < k; c++) {
        const double *p = points + c * steps * 2;
        double previous = start_angle;
        long long lap = start_laps;
        double prev_y = start_angle > PI ? -1.0 : 1.0;
        for (Py_ssize_t t = 0; t < steps; t++) {
            double y = p[2 * t + 1];
            int last = t == steps - 1;
            /* A wrap from above lap_from (> pi) to below lap_to (< pi) needs the path to
             * cross y = 0 upwards; elsewhere no angle is needed except where recorded. */
            int crossing = prev_y < 0.0 && 0.0 <= y;
            if (crossing || every_step || last) {
                double angle = py_mod(fm_atan2(y, p[2 * t]), TWO_PI);
                if (crossing) {
                    if (t > 0) previous = py_mod(fm_atan2(p[2 * t - 1], p[2 * t - 2]), TWO_PI);
                    if (previous > lap_from && angle < lap_to)  /* wraps as int64 does */
                        lap = (long long)((unsigned long long)lap + 1u);
                }
                if (every_step) {
                    totals[c * cols + t] = angle + TWO_PI * (double)lap;
                    laps[c * cols + t] = lap;
                } else if (last) {
                    totals[c * cols] = angle + TWO_PI * (double)lap;
                    laps[c * cols] = lap;
                }
            }
            prev_y = y;
        }
    }
}

/* total_angles(points (K, T, 2), start_angle, start_laps, lap_from, lap_to, every_step,
 *              totals (K, T or 1), laps int64 (K, T or 1)): see sim.track. */
static PyObject *total_angles(PyObject *self, PyObject *args) {
    PyObject *o_points, *o_totals, *o_laps;
    double start_angle, lap_from, lap_to;
    long long start_laps;
    int every_step;
    if (!PyArg_ParseTuple(args, "OdLddpOO", &o_points, &start_angle, &start_laps, &lap_from,
                          &lap_to, &every_step, &o_totals, &o_laps))
        return NULL;
    Arrays a = {.held = 0};
    Py_ssize_t s_points[3] = {-1, -1, 2};
    const double *points = take_array(&a, o_points, "points", 'd', 3, s_points, 0);
    Py_ssize_t k = s_points[0], steps = s_points[1];
    Py_ssize_t s_out[2] = {k, every_step ? steps : 1};  /* known lengths: never rewritten */
    double *totals = points ? take_array(&a, o_totals, "totals", 'd', 2, s_out, 1) : NULL;
    long long *laps = totals ? take_array(&a, o_laps, "laps", 'q', 2, s_out, 1) : NULL;
    if (laps && steps == 0 && k > 0 && !every_step) {
        PyErr_SetString(PyExc_ValueError, "points: no position to take the last angle of");
        laps = NULL;
    }
    if (!laps) {
        release_arrays(&a);
        return NULL;
    }
    total_angles_into(points, k, steps, start_angle, start_laps, lap_from, lap_to, every_step,
                      totals, laps);
    release_arrays(&a);
    Py_RETURN_NONE;
}

/* The authors' progress of K paths of `steps` >= 1 points into out (K,). */
static void angle_span_into(const double *points, Py_ssize_t k, Py_ssize_t steps,
                            double start_angle, long long start_laps, double *out) {
    for (Py_ssize_t c = 0; c < k; c++) {
        const double *p = points + c * steps * 2, *q = p + 2 * (steps - 1);
        double first = py_mod(fm_atan2(p[1], p[0]), TWO_PI);
        double last = py_mod(fm_atan2(q[1], q[0]), TWO_PI);
        double span = py_mod(last - first + PI, TWO_PI) - PI;
        out[c] = start_angle + span + TWO_PI * (double)start_laps;
    }
}

/* Whether n doubles are all finite. */
static inline int all_finite_points(const double *p, Py_ssize_t n) {
    for (Py_ssize_t i = 0; i < n; i++)
        if (!isfinite(p[i])) return 0;
    return 1;
}

/* angle_span(points (K, T, 2), start_angle, start_laps, out (K,)): the authors' progress
 * of each path (see sim.track.angle_span_progress). */
static PyObject *angle_span(PyObject *self, PyObject *args) {
    PyObject *o_points, *o_out;
    double start_angle;
    long long start_laps;
    if (!PyArg_ParseTuple(args, "OdLO", &o_points, &start_angle, &start_laps, &o_out))
        return NULL;
    Arrays a = {.held = 0};
    Py_ssize_t s_points[3] = {-1, -1, 2};
    const double *points = take_array(&a, o_points, "points", 'd', 3, s_points, 0);
    Py_ssize_t k = s_points[0], steps = s_points[1], s_out[1] = {k};
    double *out = points ? take_array(&a, o_out, "out", 'd', 1, s_out, 1) : NULL;
    if (out && steps == 0 && k > 0) {
        PyErr_SetString(PyExc_ValueError, "points: a candidate has no points");
        out = NULL;
    }
    if (!out) {
        release_arrays(&a);
        return NULL;
    }
    angle_span_into(points, k, steps, start_angle, start_laps, out);
    release_arrays(&a);
    Py_RETURN_NONE;
}

/* sim.collision: whether two equal rectangles (centres, headings in rad, long axis along
 * the heading) overlap or touch; separating-axis test on the four edge normals. */
static int touch(double xa, double ya, double ha, double xb, double yb, double hb,
                 double length, double width) {
    double hl = 0.5 * length, hw = 0.5 * width;
    double ca = fm_cos(ha), sa = fm_sin(ha), cb = fm_cos(hb), sb = fm_sin(hb);
    double dx = xb - xa, dy = yb - ya;
    const double axes[4][2] = {{ca, sa}, {-sa, ca}, {cb, sb}, {-sb, cb}};
    for (int i = 0; i < 4; i++) {
        double ux = axes[i][0], uy = axes[i][1];
        double reach_a = hl * fabs(ca * ux + sa * uy) + hw * fabs(-sa * ux + ca * uy);
        double reach_b = hl * fabs(cb * ux + sb * uy) + hw * fabs(-sb * ux + cb * uy);
        if (fabs(dx * ux + dy * uy) > reach_a + reach_b) return 0;
    }
    return 1;
}

/* footprints_touch(xa, ya, ha, xb, yb, hb, length, width) -> bool */
static PyObject *footprints_touch(PyObject *self, PyObject *args) {
    double xa, ya, ha, xb, yb, hb, length, width;
    if (!PyArg_ParseTuple(args, "dddddddd", &xa, &ya, &ha, &xb, &yb, &hb, &length, &width))
        return NULL;
    return PyBool_FromLong(touch(xa, ya, ha, xb, yb, hb, length, width));
}

/* rectangles_intersect(center_a (S, 2), heading_a (S,), center_b (S, 2), heading_b (S,),
 *                      length, width, out bool (S,)) */
static PyObject *rectangles_intersect(PyObject *self, PyObject *args) {
    PyObject *o_ca, *o_ha, *o_cb, *o_hb, *o_out;
    double length, width;
    if (!PyArg_ParseTuple(args, "OOOOddO", &o_ca, &o_ha, &o_cb, &o_hb, &length, &width, &o_out))
        return NULL;
    Arrays a = {.held = 0};
    Py_ssize_t s_ca[2] = {-1, 2};
    const double *ca = take_array(&a, o_ca, "center_a", 'd', 2, s_ca, 0);
    Py_ssize_t s = s_ca[0], s_cb[2] = {s, 2}, s_h[1] = {s};
    const double *ha = ca ? take_array(&a, o_ha, "heading_a", 'd', 1, s_h, 0) : NULL;
    const double *cb = ha ? take_array(&a, o_cb, "center_b", 'd', 2, s_cb, 0) : NULL;
    const double *hb = cb ? take_array(&a, o_hb, "heading_b", 'd', 1, s_h, 0) : NULL;
    char *out = hb ? take_array(&a, o_out, "out", '?', 1, s_h, 1) : NULL;
    if (!out) {
        release_arrays(&a);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < s; i++)
        out[i] = (char)touch(ca[2 * i], ca[2 * i + 1], ha[i], cb[2 * i], cb[2 * i + 1], hb[i],
                             length, width);
    release_arrays(&a);
    Py_RETURN_NONE;
}

/* execute(path_a (T, 2), head_a (T,), path_d (T, 2), head_d (T,), angle_a, laps_a, angle_d,
 *         laps_d, ahead_before, touching_before, lap_from, lap_to, r_in, r_out, length,
 *         width) -> the 18 fields of sim.race.ExecutedRound, in order: see sim.race.execute. */
static PyObject *execute(PyObject *self, PyObject *args) {
    PyObject *o_pa, *o_ha, *o_pd, *o_hd;
    double angle_a, angle_d, lap_from, lap_to, r_in, r_out, length, width;
    long long laps_a, laps_d;
    int ahead, touching;
    if (!PyArg_ParseTuple(args, "OOOOdLdLppdddddd", &o_pa, &o_ha, &o_pd, &o_hd, &angle_a,
                          &laps_a, &angle_d, &laps_d, &ahead, &touching, &lap_from, &lap_to,
                          &r_in, &r_out, &length, &width))
        return NULL;
    Arrays a = {.held = 0};
    Py_ssize_t s_pa[2] = {-1, 2};
    const double *pa = take_array(&a, o_pa, "path_a", 'd', 2, s_pa, 0);
    Py_ssize_t n = s_pa[0], s_pd[2] = {n, 2}, s_h[1] = {n};
    const double *ha = pa ? take_array(&a, o_ha, "head_a", 'd', 1, s_h, 0) : NULL;
    const double *pd = ha ? take_array(&a, o_pd, "path_d", 'd', 2, s_pd, 0) : NULL;
    const double *hd = pd ? take_array(&a, o_hd, "head_d", 'd', 1, s_h, 0) : NULL;
    if (hd && n == 0) {
        PyErr_SetString(PyExc_ValueError, "path_a: an executed round needs at least one step");
        hd = NULL;
    }
    double *tot = NULL;
    long long *lap = NULL;
    if (hd) {
        tot = PyMem_Malloc(2 * n * sizeof(double));
        lap = PyMem_Malloc(2 * n * sizeof(long long));
        if (!tot || !lap) PyErr_NoMemory();
    }
    if (!tot || !lap) {
        PyMem_Free(tot);
        PyMem_Free(lap);
        release_arrays(&a);
        return NULL;
    }
    double *tot_a = tot, *tot_d = tot + n;
    long long *lap_a = lap, *lap_d = lap + n;
    total_angles_into(pa, 1, n, angle_a, laps_a, lap_from, lap_to, 1, tot_a, lap_a);
    total_angles_into(pd, 1, n, angle_d, laps_d, lap_from, lap_to, 1, tot_d, lap_d);
    /* sqrt of a sum of squares, not hypot: libm's hypot is not the same on every C
     * library, and the reference (sim/_reference.py) computes exactly this */
    double reach = sqrt(length * length + width * width); /* farther centres cannot touch */
    int ahead_any = 0, off = 0, hit = 0, change_first = 0, onset_first = 0;
    long long changes = 0, onsets = 0;
    double gap = INFINITY;
    for (Py_ssize_t t = 0; t < n; t++) {
        double xa = pa[2 * t], ya = pa[2 * t + 1], xd = pd[2 * t], yd = pd[2 * t + 1];
        int now = tot_a[t] > tot_d[t];
        if (now && !ahead) {
            changes += 1;
            change_first = change_first || t == 0;
        }
        ahead = now;
        ahead_any = ahead_any || now;
        double r = sqrt(xa * xa + ya * ya);
        off = off || r < r_in || r > r_out;
        double dx = xa - xd, dy = ya - yd;
        double dist = sqrt(dx * dx + dy * dy);
        gap = py_min(gap, dist);
        int t_now = dist <= reach && touch(xa, ya, ha[t], xd, yd, hd[t], length, width);
        if (t_now && !touching) {
            onsets += 1;
            onset_first = onset_first || t == 0;
        }
        touching = t_now;
        hit = hit || t_now;
    }
    Py_ssize_t last = n - 1;
    double first_angle_d = py_mod(fm_atan2(pd[1], pd[0]), TWO_PI);
    PyObject *result = Py_BuildValue(
        "(NNdNLNNLNNdLddLddL)", PyBool_FromLong(ahead_any), PyBool_FromLong(off), gap,
        PyBool_FromLong(hit), changes, PyBool_FromLong(change_first), PyBool_FromLong(ahead),
        onsets, PyBool_FromLong(onset_first), PyBool_FromLong(touching), tot_a[last],
        lap_a[last], tot_a[last] - TWO_PI * (double)lap_a[last], tot_d[last], lap_d[last],
        tot_d[last] - TWO_PI * (double)lap_d[last], first_angle_d, lap_d[0]);
    PyMem_Free(tot);
    PyMem_Free(lap);
    release_arrays(&a);
    return result;
}

/* The car's polar angle at the round's start: py_mod(atan2(y, x), 2 pi) of a state. */
static inline double state_angle(const double *state) {
    return py_mod(fm_atan2(state[1], state[0]), TWO_PI);
}

/* race_round(state_a (5,), state_d (5,), accel (K,), delta (K,), v_max_a, v_max_d, dt, l_r,
 *            l_f, angle_a, laps_a, angle_d, laps_d, angles_from_states, lap_from, lap_to,
 *            point_decimals, round_points, angle_span, structure, c1, c2, c3, c4, squared,
 *            cutoff, chunk, rounding int64 (R, 2), points (2, K, T, 2), headings (2, K, T),
 *            final (2, K, 5), costs (2, 3, K, K)) -> (angle_a, angle_d, bad)
 *
 * One decision round of sim.race.run_race up to the decisions: both cars' roll-outs
 * (attacker first) into points, headings and final; the polar angles at the start (from
 * the states when angles_from_states, else the given ones); the candidate points rounded
 * as np.round(x, point_decimals) when round_points; each candidate's progress (the
 * authors' angle span when angle_span, else the total angle at its last point) and the
 * pruned distances between the cars' candidates, both on those points; both cost tensors
 * of `structure` ("radial": c1..c4 = r_center, s_b, s_c, unused, and squared; "linear":
 * r_inner, r_outer, tau, q) from the integrated points, attacker's then defender's,
 * rounded per `rounding` (planners.round_objectives). Returns the start angles and bad:
 * None, or "a" / "b" when that car's candidate points are not all finite (the costs are
 * then not computed), as planners.CostStructure.evaluate_both refuses them. */
static PyObject *race_round(PyObject *self, PyObject *args) {
    PyObject *o_sa, *o_sd, *o_accel, *o_delta, *o_rounding, *o_points, *o_head, *o_final,
        *o_costs;
    double v_max_a, v_max_d, dt, l_r, l_f, angle_a, angle_d, lap_from, lap_to, c1, c2, c3, c4,
        cutoff;
    long long laps_a, laps_d, point_decimals;
    int from_states, round_points, span, squared;
    const char *structure;
    Py_ssize_t chunk;
    if (!PyArg_ParseTuple(args, "OOOOddddddLdLpddLppsddddpdnOOOOO", &o_sa, &o_sd, &o_accel,
                          &o_delta, &v_max_a, &v_max_d, &dt, &l_r, &l_f, &angle_a, &laps_a,
                          &angle_d, &laps_d, &from_states, &lap_from, &lap_to, &point_decimals,
                          &round_points, &span, &structure, &c1, &c2, &c3, &c4, &squared,
                          &cutoff, &chunk, &o_rounding, &o_points, &o_head, &o_final, &o_costs))
        return NULL;
    int radial_costs = strcmp(structure, "radial") == 0;
    if (!radial_costs && strcmp(structure, "linear") != 0)
        return PyErr_Format(PyExc_ValueError, "structure: no cost kernel %s", structure);
    if (chunk < 1) return PyErr_Format(PyExc_ValueError, "chunk: %zd is not positive", chunk);
    if (round_points && (point_decimals < INT_MIN || point_decimals > INT_MAX))
        return PyErr_Format(PyExc_OverflowError, "point_decimals: %lld is out of range",
                            point_decimals);
    Arrays a = {.held = 0};
    Py_ssize_t s_state[1] = {5}, s_accel[1] = {-1}, s_rounding[2] = {-1, 2};
    const double *sa = take_array(&a, o_sa, "state_a", 'd', 1, s_state, 0);
    const double *sd = sa ? take_array(&a, o_sd, "state_d", 'd', 1, s_state, 0) : NULL;
    const double *accel = sd ? take_array(&a, o_accel, "accel", 'd', 1, s_accel, 0) : NULL;
    Py_ssize_t k = s_accel[0], s_delta[1] = {k};
    const double *delta = accel ? take_array(&a, o_delta, "delta", 'd', 1, s_delta, 0) : NULL;
    const long long *pairs = delta ? take_array(&a, o_rounding, "rounding", 'q', 2, s_rounding,
                                                0) : NULL;
    Py_ssize_t s_points[4] = {2, k, -1, 2};
    double *points = pairs ? take_array(&a, o_points, "points", 'd', 4, s_points, 1) : NULL;
    Py_ssize_t t = s_points[2], s_head[3] = {2, k, t}, s_final[3] = {2, k, 5};
    Py_ssize_t s_costs[4] = {2, 3, k, k};
    double *headings = points ? take_array(&a, o_head, "headings", 'd', 3, s_head, 1) : NULL;
    double *final = headings ? take_array(&a, o_final, "final", 'd', 3, s_final, 1) : NULL;
    double *costs = final ? take_array(&a, o_costs, "costs", 'd', 4, s_costs, 1) : NULL;
    if (costs && (k == 0 || t == 0)) {
        PyErr_SetString(PyExc_ValueError, k == 0 ? "accel: a round needs at least one candidate"
                                                 : "points: a round needs at least one step");
        costs = NULL;
    }
    if (costs && !check_rounding(pairs, s_rounding[0], 3)) costs = NULL;
    if (!costs) {
        release_arrays(&a);
        return NULL;
    }
    Py_ssize_t kt2 = k * t * 2, kk = k * k;
    double *pa = points, *pd = points + kt2;
    if (from_states) {
        angle_a = state_angle(sa);
        angle_d = state_angle(sd);
    }
    Py_ssize_t pair_n = min_pair_scratch(k, t, k, t, chunk), roll_n = rollout_scratch(k, t);
    Py_ssize_t scratch_n = pair_n > roll_n ? pair_n : roll_n;
    double *work = PyMem_Malloc((2 * kt2 + 2 * k + 2 * kk + scratch_n) * sizeof(double)
                                + k * sizeof(long long));
    if (!work) {
        release_arrays(&a);
        return PyErr_NoMemory();
    }
    double *scratch = work + 2 * kt2 + 2 * k + 2 * kk;
    rollout_into(sa, accel, delta, k, t, v_max_a, dt, l_r, l_f, pa, headings, final, scratch);
    rollout_into(sd, accel, delta, k, t, v_max_d, dt, l_r, l_f, pd, headings + k * t,
                 final + 5 * k, scratch);
    const char *bad = !all_finite_points(pa, kt2) ? "a" : !all_finite_points(pd, kt2) ? "b"
                                                                                      : NULL;
    if (bad) {
        PyMem_Free(work);
        release_arrays(&a);
        return Py_BuildValue("(dds)", angle_a, angle_d, bad);
    }
    double *ra = work, *rd = ra + kt2, *prog_a = rd + kt2, *prog_d = prog_a + k;
    double *dist = prog_d + k, *dist_t = dist + kk;
    long long *laps_out = (long long *)(scratch + scratch_n);
    if (round_points) { /* progress and proximity on points rounded as the authors round */
        NpRounding r = np_rounding(point_decimals);
        np_round_into(pa, kt2, r, ra);
        np_round_into(pd, kt2, r, rd);
    } else {
        ra = pa, rd = pd;
    }
    if (span) {
        angle_span_into(ra, k, t, angle_a, laps_a, prog_a);
        angle_span_into(rd, k, t, angle_d, laps_d, prog_d);
    } else {
        total_angles_into(ra, k, t, angle_a, laps_a, lap_from, lap_to, 0, prog_a, laps_out);
        total_angles_into(rd, k, t, angle_d, laps_d, lap_from, lap_to, 0, prog_d, laps_out);
    }
    min_pair_distances_into(ra, k, t, rd, k, t, cutoff, chunk, scratch, dist);
    for (Py_ssize_t i = 0; i < k; i++)
        for (Py_ssize_t j = 0; j < k; j++) dist_t[j * k + i] = dist[i * k + j];
    double *ca = costs, *cd = costs + 3 * kk;
    if (radial_costs) {
        radial_into(pa, k, t, prog_a, prog_d, k, dist, c1, c2, c3, squared, ca);
        radial_into(pd, k, t, prog_d, prog_a, k, dist_t, c1, c2, c3, squared, cd);
    } else {
        linear_into(pa, k, t, prog_a, prog_d, k, dist, c1, c2, c3, c4, ca);
        linear_into(pd, k, t, prog_d, prog_a, k, dist_t, c1, c2, c3, c4, cd);
    }
    round_objectives_into(ca, kk, pairs, s_rounding[0]);
    round_objectives_into(cd, kk, pairs, s_rounding[0]);
    PyMem_Free(work);
    release_arrays(&a);
    return Py_BuildValue("(ddO)", angle_a, angle_d, Py_None);
}

static PyMethodDef methods[] = {
    {"rollout", rollout, METH_VARARGS, "Roll out K constant actions (see sim.dynamics)."},
    {"total_angles", total_angles, METH_VARARGS, "Total angles along paths (see sim.track)."},
    {"angle_span", angle_span, METH_VARARGS,
     "The authors' progress of each path (see sim.track)."},
    {"footprints_touch", footprints_touch, METH_VARARGS,
     "Whether two car footprints overlap or touch (see sim.collision)."},
    {"rectangles_intersect", rectangles_intersect, METH_VARARGS,
     "footprints_touch over S pairs (see sim.collision)."},
    {"execute", execute, METH_VARARGS, "Outcomes of an executed round (see sim.race)."},
    {"race_round", race_round, METH_VARARGS,
     "Both cars' roll-outs and cost tensors for one round (see sim.race)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "racebound.sim._kernels",
    .m_doc = "The simulator's compiled inner loops; the modules of sim wrap and document them.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
