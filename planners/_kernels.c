/* The planners' inner loops: pruned minimum distances between candidate trajectories and
 * the cost matrices of the two cost structures.
 *
 * Compiled when racebound is installed, so a process loads them in a millisecond; each
 * is wrapped, documented and tested in planners.geometry or planners.costs. Array checks,
 * and the rules that keep the arithmetic identical to the Python these loops were
 * written in: _arrays.h.
 */
#include "_arrays.h"

/* Per candidate of `points` (n, t, 2): the whole box (n, 4) and the boxes of chunks of
 * `chunk` consecutive points (n, nc, 4), as (xlo, ylo, xhi, yhi). */
static void boxes(const double *points, Py_ssize_t n, Py_ssize_t t, Py_ssize_t chunk,
                  Py_ssize_t nc, double *whole, double *parts) {
    for (Py_ssize_t k = 0; k < n; k++) {
        double *w = whole + 4 * k;
        for (Py_ssize_t c = 0; c < nc; c++) {
            double xlo = INFINITY, ylo = INFINITY, xhi = -INFINITY, yhi = -INFINITY;
            Py_ssize_t end = (c + 1) * chunk < t ? (c + 1) * chunk : t;
            for (Py_ssize_t i = c * chunk; i < end; i++) {
                double x = points[(k * t + i) * 2], y = points[(k * t + i) * 2 + 1];
                xlo = py_min(xlo, x);
                xhi = py_max(xhi, x);
                ylo = py_min(ylo, y);
                yhi = py_max(yhi, y);
            }
            double *p = parts + (k * nc + c) * 4;
            p[0] = xlo;
            p[1] = ylo;
            p[2] = xhi;
            p[3] = yhi;
            if (c == 0) {
                w[0] = xlo, w[1] = ylo, w[2] = xhi, w[3] = yhi;
            } else {
                w[0] = py_min(w[0], xlo), w[1] = py_min(w[1], ylo);
                w[2] = py_max(w[2], xhi), w[3] = py_max(w[3], yhi);
            }
        }
    }
}

/* Squared distance between two boxes (0 when they overlap). */
static inline double gap2(const double *a, const double *b) {
    double dx = py_max(py_max(b[0] - a[2], a[0] - b[2]), 0.0);
    double dy = py_max(py_max(b[1] - a[3], a[1] - b[3]), 0.0);
    return dx * dx + dy * dy;
}

/* min_pair_distances(own (n, t1, 2), opp (m, t2, 2), cutoff, chunk, out (n, m)): see
 * planners.geometry. */
static PyObject *min_pair_distances(PyObject *self, PyObject *args) {
    PyObject *o_own, *o_opp, *o_out;
    double cutoff;
    Py_ssize_t chunk;
    if (!PyArg_ParseTuple(args, "OOdnO", &o_own, &o_opp, &cutoff, &chunk, &o_out)) return NULL;
    if (chunk < 1) return PyErr_Format(PyExc_ValueError, "chunk: %zd is not positive", chunk);
    Arrays a = {.held = 0};
    Py_ssize_t s_own[3] = {-1, -1, 2}, s_opp[3] = {-1, -1, 2};
    const double *own = take_array(&a, o_own, "own", 'd', 3, s_own, 0);
    const double *opp = own ? take_array(&a, o_opp, "opp", 'd', 3, s_opp, 0) : NULL;
    Py_ssize_t n = s_own[0], t1 = s_own[1], m = s_opp[0], t2 = s_opp[1];
    Py_ssize_t s_out[2] = {n, m};
    double *out = opp ? take_array(&a, o_out, "out", 'd', 2, s_out, 1) : NULL;
    if (out && (n == 0 || m == 0)) {  /* no pair to measure */
        release_arrays(&a);
        Py_RETURN_NONE;
    }
    if (out && (t1 == 0 || t2 == 0)) {
        PyErr_SetString(PyExc_ValueError, "own, opp: a candidate has no points");
        out = NULL;
    }
    /* chunks per candidate, without overflow for any chunk length */
    Py_ssize_t nc1 = t1 ? 1 + (t1 - 1) / chunk : 0, nc2 = t2 ? 1 + (t2 - 1) / chunk : 0;
    double *scratch = NULL;
    if (out) {
        scratch = PyMem_Malloc((4 * (n + m) + 4 * (n * nc1 + m * nc2)) * sizeof(double));
        if (!scratch) {
            PyErr_NoMemory();
            out = NULL;
        }
    }
    if (!out) {
        PyMem_Free(scratch);
        release_arrays(&a);
        return NULL;
    }
    double *box_o = scratch, *box_p = box_o + 4 * n;
    double *parts_o = box_p + 4 * m, *parts_p = parts_o + 4 * n * nc1;
    boxes(own, n, t1, chunk, nc1, box_o, parts_o);
    boxes(opp, m, t2, chunk, nc2, box_p, parts_p);
    double cut2 = cutoff * cutoff;
    for (Py_ssize_t k = 0; k < n; k++) {
        const double *ok = own + k * t1 * 2;
        for (Py_ssize_t l = 0; l < m; l++) {
            const double *pl = opp + l * t2 * 2;
            double lb2 = gap2(box_o + 4 * k, box_p + 4 * l);
            if (lb2 >= cut2) {
                out[k * m + l] = py_max(sqrt(lb2), cutoff);
                continue;
            }
            double best = INFINITY; /* squared; seeded by the first point of every chunk */
            for (Py_ssize_t ca = 0; ca < nc1; ca++) {
                double xa = ok[ca * chunk * 2], ya = ok[ca * chunk * 2 + 1];
                for (Py_ssize_t cb = 0; cb < nc2; cb++) {
                    double dx = xa - pl[cb * chunk * 2], dy = ya - pl[cb * chunk * 2 + 1];
                    best = py_min(best, dx * dx + dy * dy);
                }
            }
            for (Py_ssize_t ca = 0; ca < nc1; ca++) {
                Py_ssize_t end_a = (ca + 1) * chunk < t1 ? (ca + 1) * chunk : t1;
                for (Py_ssize_t cb = 0; cb < nc2; cb++) {
                    if (gap2(parts_o + (k * nc1 + ca) * 4, parts_p + (l * nc2 + cb) * 4)
                            >= py_min(best, cut2))
                        continue;
                    Py_ssize_t end_b = (cb + 1) * chunk < t2 ? (cb + 1) * chunk : t2;
                    for (Py_ssize_t i = ca * chunk; i < end_a; i++) {
                        double xa = ok[2 * i], ya = ok[2 * i + 1];
                        for (Py_ssize_t j = cb * chunk; j < end_b; j++) {
                            double dx = xa - pl[2 * j], dy = ya - pl[2 * j + 1];
                            best = py_min(best, dx * dx + dy * dy);
                        }
                    }
                }
            }
            out[k * m + l] = sqrt(best);
        }
    }
    PyMem_Free(scratch);
    release_arrays(&a);
    Py_RETURN_NONE;
}

/* The arrays both cost kernels take: own (n, t, 2), own_progress (n,), opp_progress (m,),
 * dist (n, m) and out (3, n, m). */
typedef struct {
    const double *own, *own_progress, *opp_progress, *dist;
    double *out;
    Py_ssize_t n, t, m;
} CostArrays;

static int take_cost_arrays(Arrays *a, PyObject *o_own, PyObject *o_own_p, PyObject *o_opp_p,
                            PyObject *o_dist, PyObject *o_out, CostArrays *c) {
    Py_ssize_t s_own[3] = {-1, -1, 2}, s_opp_p[1] = {-1};
    if (!(c->own = take_array(a, o_own, "own", 'd', 3, s_own, 0))) return 0;
    if (!(c->opp_progress = take_array(a, o_opp_p, "opp_progress", 'd', 1, s_opp_p, 0)))
        return 0;
    c->n = s_own[0], c->t = s_own[1], c->m = s_opp_p[0];
    Py_ssize_t s_own_p[1] = {c->n}, s_dist[2] = {c->n, c->m}, s_out[3] = {3, c->n, c->m};
    if (!(c->own_progress = take_array(a, o_own_p, "own_progress", 'd', 1, s_own_p, 0)))
        return 0;
    if (!(c->dist = take_array(a, o_dist, "dist", 'd', 2, s_dist, 0))) return 0;
    return (c->out = take_array(a, o_out, "out", 'd', 3, s_out, 1)) != NULL;
}

/* radial(own, own_progress, opp_progress, dist, r_center, s_b, s_c, squared, out): the
 * radial-basis structure (see planners.costs). */
static PyObject *radial(PyObject *self, PyObject *args) {
    PyObject *o_own, *o_own_p, *o_opp_p, *o_dist, *o_out;
    double r_center, s_b, s_c;
    int squared;
    if (!PyArg_ParseTuple(args, "OOOOdddpO", &o_own, &o_own_p, &o_opp_p, &o_dist, &r_center,
                          &s_b, &s_c, &squared, &o_out))
        return NULL;
    Arrays a = {.held = 0};
    CostArrays c;
    if (!take_cost_arrays(&a, o_own, o_own_p, o_opp_p, o_dist, o_out, &c)) {
        release_arrays(&a);
        return NULL;
    }
    Py_ssize_t n = c.n, t = c.t, m = c.m;
    for (Py_ssize_t k = 0; k < n; k++) {
        double worst = 0.0; /* the bounds cost is monotone in the distance to the centerline */
        for (Py_ssize_t i = 0; i < t; i++) {
            double x = c.own[(k * t + i) * 2], y = c.own[(k * t + i) * 2 + 1];
            worst = py_max(worst, fabs(sqrt(x * x + y * y) - r_center));
        }
        if (squared) worst = worst * worst;
        double scaled = 2.0 * worst / s_b;
        double bound = 1.0 - fm_exp(-(scaled * scaled));
        for (Py_ssize_t l = 0; l < m; l++) {
            c.out[k * m + l] = c.opp_progress[l] - c.own_progress[k];
            c.out[(n + k) * m + l] = bound;
            double d = c.dist[k * m + l];
            c.out[(2 * n + k) * m + l] = d < s_c ? fm_exp(-2.0 * (squared ? d * d : d) / s_c) : 0.0;
        }
    }
    release_arrays(&a);
    Py_RETURN_NONE;
}

/* linear(own, own_progress, opp_progress, dist, r_inner, r_outer, tau, q, out): distance
 * outside the track and a linear proximity penalty (see planners.costs). */
static PyObject *linear(PyObject *self, PyObject *args) {
    PyObject *o_own, *o_own_p, *o_opp_p, *o_dist, *o_out;
    double r_inner, r_outer, tau, q;
    if (!PyArg_ParseTuple(args, "OOOOddddO", &o_own, &o_own_p, &o_opp_p, &o_dist, &r_inner,
                          &r_outer, &tau, &q, &o_out))
        return NULL;
    Arrays a = {.held = 0};
    CostArrays c;
    if (!take_cost_arrays(&a, o_own, o_own_p, o_opp_p, o_dist, o_out, &c)) {
        release_arrays(&a);
        return NULL;
    }
    Py_ssize_t n = c.n, t = c.t, m = c.m;
    for (Py_ssize_t k = 0; k < n; k++) {
        double worst = 0.0;
        for (Py_ssize_t i = 0; i < t; i++) {
            double x = c.own[(k * t + i) * 2], y = c.own[(k * t + i) * 2 + 1];
            double r = sqrt(x * x + y * y);
            worst = py_max(py_max(worst, r_inner - r), r - r_outer);
        }
        for (Py_ssize_t l = 0; l < m; l++) {
            c.out[k * m + l] = c.opp_progress[l] - c.own_progress[k];
            c.out[(n + k) * m + l] = worst;
            double d = c.dist[k * m + l];
            c.out[(2 * n + k) * m + l] = d < tau ? q - d : 0.0;
        }
    }
    release_arrays(&a);
    Py_RETURN_NONE;
}

/* fixed_math(name, x (n,), y (n,), out (n,)): racebound's math function `name` (exp, sin,
 * cos, tan, atan, or atan2 of (y, x)) elementwise, as every kernel calls it: the C side of
 * fixedmath, for its tests. */
static PyObject *fixed_math(PyObject *self, PyObject *args) {
    PyObject *o_x, *o_y, *o_out;
    const char *name;
    if (!PyArg_ParseTuple(args, "sOOO", &name, &o_x, &o_y, &o_out)) return NULL;
    static const char *names[] = {"exp", "sin", "cos", "tan", "atan", "atan2"};
    int f = -1;
    for (int i = 0; i < 6; i++)
        if (strcmp(name, names[i]) == 0) f = i;
    if (f < 0) return PyErr_Format(PyExc_ValueError, "name: no function %s", name);
    Arrays a = {.held = 0};
    Py_ssize_t s_x[1] = {-1};
    const double *x = take_array(&a, o_x, "x", 'd', 1, s_x, 0);
    Py_ssize_t s_n[1] = {s_x[0]};
    const double *y = x ? take_array(&a, o_y, "y", 'd', 1, s_n, 0) : NULL;
    double *out = y ? take_array(&a, o_out, "out", 'd', 1, s_n, 1) : NULL;
    if (!out) {
        release_arrays(&a);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < s_x[0]; i++) {
        double v = x[i];
        out[i] = f == 0 ? fm_exp(v) : f == 1 ? fm_sin(v) : f == 2 ? fm_cos(v)
                 : f == 3 ? fm_tan(v) : f == 4 ? fm_atan(v) : fm_atan2(y[i], v);
    }
    release_arrays(&a);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"min_pair_distances", min_pair_distances, METH_VARARGS,
     "Pruned smallest distances between candidates (see planners.geometry)."},
    {"radial", radial, METH_VARARGS, "Radial-basis cost matrices (see planners.costs)."},
    {"linear", linear, METH_VARARGS, "Linear cost matrices (see planners.costs)."},
    {"fixed_math", fixed_math, METH_VARARGS,
     "racebound's math functions elementwise (see fixedmath)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "planners._kernels",
    .m_doc = "The planners' compiled inner loops; planners.geometry and planners.costs wrap them.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
