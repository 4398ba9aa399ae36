/* The simulator's inner loops: roll-out of constant actions, lap-aware progress, footprint
 * intersection and the step-by-step outcome of an executed round.
 *
 * Compiled when racebound is installed, so a process loads them in a millisecond; each
 * is wrapped, documented and tested in the Python module named beside it. Array checks,
 * and the rules that keep the arithmetic identical to the Python these loops were
 * written in: planners/_arrays.h.
 */
#include "_arrays.h"

static const double PI = 3.14159265358979323846, TWO_PI = 2.0 * PI;

/* sim.dynamics: rotate the unit vector (cos_c, sin_c) by the angle d (rad); a series for
 * the tiny per-step heading changes of this model (error < 1e-19 below 0.05 rad). */
static inline void turn_unit(double *cos_c, double *sin_c, double d) {
    double cd, sd;
    if (fabs(d) < 0.05) {
        double d2 = d * d;
        cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)));
        sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0 * (1.0 - d2 / 72.0))));
    } else {
        cd = fm_cos(d);
        sd = fm_sin(d);
    }
    double c = *cos_c, s = *sin_c;
    *cos_c = c * cd - s * sd;
    *sin_c = s * cd + c * sd;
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
    for (Py_ssize_t c = 0; c < k; c++) {
        double x = state[0], y = state[1], v = state[2], phi = state[3];
        double beta_new = fm_atan2(l_r * fm_tan(delta[c]), l_r + l_f);
        double sin_beta = fm_sin(state[4]);
        double cos_c = fm_cos(phi + state[4]), sin_c = fm_sin(phi + state[4]);
        double *p = points + c * steps * 2, *h = headings + c * steps;
        for (Py_ssize_t t = 0; t < steps; t++) {
            x += v * cos_c * dt;
            y += v * sin_c * dt;
            double turn = (v / l_r) * sin_beta * dt;
            phi += turn;
            v = py_min(py_max(v + accel[c] * dt, 0.0), v_max);
            if (t == 0) { /* the slip takes its new value after the first step */
                sin_beta = fm_sin(beta_new);
                cos_c = fm_cos(phi + beta_new);
                sin_c = fm_sin(phi + beta_new);
            } else { /* course = heading + constant slip, so it turns with the heading */
                turn_unit(&cos_c, &sin_c, turn);
            }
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
    for (Py_ssize_t c = 0; c < k; c++) {
        const double *p = points + c * steps * 2, *q = p + 2 * (steps - 1);
        double first = py_mod(fm_atan2(p[1], p[0]), TWO_PI);
        double last = py_mod(fm_atan2(q[1], q[0]), TWO_PI);
        double span = py_mod(last - first + PI, TWO_PI) - PI;
        out[c] = start_angle + span + TWO_PI * (double)start_laps;
    }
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
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "sim._kernels",
    .m_doc = "The simulator's compiled inner loops; the modules of sim wrap and document them.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
