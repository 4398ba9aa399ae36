/* The planners' inner loops: pruned minimum distances between candidate trajectories, the
 * cost matrices of the two cost structures and their rounding, and the decisions of the
 * scalar planner and of the authors' vector-cost planner.
 *
 * Compiled when racebound is installed, so a process loads them in a millisecond; each
 * is wrapped, documented and tested in planners.geometry, planners.costs, planners.game,
 * planners.scalar or planners.vector_authors. Array checks,
 * and the rules that keep the arithmetic identical to the Python these loops were
 * written in: _arrays.h.
 */
#include "_costs.h" /* the cost numerics, shared with sim/_kernels.c; includes _arrays.h */
#include "_game.h"  /* composites, security policies, the adjustment solver */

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
    double *scratch = NULL;
    if (out) {
        scratch = PyMem_Malloc(min_pair_scratch(n, t1, m, t2, chunk) * sizeof(double));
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
    min_pair_distances_into(own, n, t1, opp, m, t2, cutoff, chunk, scratch, out);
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
    radial_into(c.own, c.n, c.t, c.own_progress, c.opp_progress, c.m, c.dist, r_center, s_b,
                s_c, squared, c.out);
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
    linear_into(c.own, c.n, c.t, c.own_progress, c.opp_progress, c.m, c.dist, r_inner,
                r_outer, tau, q, c.out);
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

/* round_objectives(costs (g, n, m), rounding int64 (r, 2)): each (objective index,
 * decimals) pair rounds that objective's matrix in place as np.round(x, decimals) (see
 * planners.costs.round_objectives). */
static PyObject *round_objectives(PyObject *self, PyObject *args) {
    PyObject *o_costs, *o_rounding;
    if (!PyArg_ParseTuple(args, "OO", &o_costs, &o_rounding)) return NULL;
    Arrays a = {.held = 0};
    Py_ssize_t s_costs[3] = {-1, -1, -1}, s_rounding[2] = {-1, 2};
    double *costs = take_array(&a, o_costs, "costs", 'd', 3, s_costs, 1);
    const long long *pairs = costs ? take_array(&a, o_rounding, "rounding", 'q', 2, s_rounding,
                                                0) : NULL;
    if (!pairs || !check_rounding(pairs, s_rounding[0], s_costs[0])) {
        release_arrays(&a);
        return NULL;
    }
    round_objectives_into(costs, s_costs[1] * s_costs[2], pairs, s_rounding[0]);
    release_arrays(&a);
    Py_RETURN_NONE;
}

/* The arrays of a composite: costs (g, n, m) with g, n, m >= 1, weights (g,), out (n, m). */
static int take_composite_arrays(Arrays *a, PyObject *o_costs, PyObject *o_weights,
                                 PyObject *o_out, const double **costs, const double **weights,
                                 double **out, Py_ssize_t *shape) {
    shape[0] = shape[1] = shape[2] = -1;
    if (!(*costs = take_array(a, o_costs, "costs", 'd', 3, shape, 0))) return 0;
    Py_ssize_t s_w[1] = {shape[0]}, s_out[2] = {shape[1], shape[2]};
    if (!(*weights = take_array(a, o_weights, "weights", 'd', 1, s_w, 0))) return 0;
    if (!(*out = take_array(a, o_out, "out", 'd', 2, s_out, 1))) return 0;
    if (shape[0] == 0 || shape[1] == 0 || shape[2] == 0) {
        PyErr_SetString(PyExc_ValueError, "costs: an empty tensor has no composite");
        return 0;
    }
    return 1;
}

/* weighted_sum and scalar_decide: the composite into out where the costs are all finite;
 * `decide`: also its security row. */
static PyObject *composite_kernel(PyObject *args, int decide) {
    PyObject *o_costs, *o_weights, *o_out;
    if (!PyArg_ParseTuple(args, "OOO", &o_costs, &o_weights, &o_out)) return NULL;
    Arrays a = {.held = 0};
    const double *costs, *weights;
    double *out;
    Py_ssize_t shape[3];
    if (!take_composite_arrays(&a, o_costs, o_weights, o_out, &costs, &weights, &out, shape)) {
        release_arrays(&a);
        return NULL;
    }
    Py_ssize_t nm = shape[1] * shape[2], action = -1;
    int finite = all_finite(costs, shape[0] * nm);
    if (finite) {
        weighted_sum_into(costs, shape[0], nm, weights, out);
        if (decide) action = security_row(out, shape[1], shape[2]);
    }
    release_arrays(&a);
    return decide ? PyLong_FromSsize_t(action) : PyBool_FromLong(finite);
}

/* weighted_sum(costs (g, n, m), weights (g,), out (n, m)) -> bool: the composite in priority
 * order into out; False (out untouched) where the costs hold a non-finite value (see
 * planners.weighted_sum). */
static PyObject *weighted_sum(PyObject *self, PyObject *args) {
    return composite_kernel(args, 0);
}

/* scalar_decide(costs (g, n, m), weights (g,), composite (n, m)) -> int: the scalar
 * planner's decision, the security policy of the weighted sum written into composite;
 * -1 (composite untouched) where the costs hold a non-finite value (see
 * planners.ScalarPlanner). */
static PyObject *scalar_decide(PyObject *self, PyObject *args) {
    return composite_kernel(args, 1);
}

/* A Python list of `count` indices. */
static PyObject *index_list(const Py_ssize_t *rows, Py_ssize_t count) {
    PyObject *list = PyList_New(count);
    if (!list) return NULL;
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *item = PyLong_FromSsize_t(rows[i]);
        if (!item) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, i, item);
    }
    return list;
}

/* authors_vector_decide(costs (g, n, n), d2 (n, n), weights (g,), eps, composite (n, n))
 *   -> (action, reason, column, candidates, tried, feasible, norms, accepted)
 *
 * The decision of planners.AuthorsVectorPlanner with the fast solver, once the shapes are
 * checked: d2 is the opponent's composite in the opponent's own orientation (rows: its
 * actions), as the authors' code hands it over. reason is None when a candidate was
 * adjusted (composite: progress + E, action: that row), else the fallback's reason
 * ("empty_candidate_set", "no_feasible_candidate", "no_accepted_candidate"; composite:
 * the weighted sum, action: its security policy); the lists are the info lists of the
 * Python planner. action -1 with reason the message: the costs or d2 hold a non-finite
 * value (composite untouched). */
static PyObject *authors_vector_decide(PyObject *self, PyObject *args) {
    PyObject *o_costs, *o_d2, *o_weights, *o_out;
    double eps;
    if (!PyArg_ParseTuple(args, "OOOdO", &o_costs, &o_d2, &o_weights, &eps, &o_out))
        return NULL;
    Arrays a = {.held = 0};
    const double *costs, *weights;
    double *out;
    Py_ssize_t shape[3];
    if (!take_composite_arrays(&a, o_costs, o_weights, o_out, &costs, &weights, &out, shape)) {
        release_arrays(&a);
        return NULL;
    }
    Py_ssize_t g = shape[0], n = shape[1], m = shape[2], nm = n * m;
    Py_ssize_t s_d2[2] = {n, m};
    const double *d2 = take_array(&a, o_d2, "d2", 'd', 2, s_d2, 0);
    if (d2 && n != m) {
        PyErr_Format(PyExc_ValueError, "costs: the authors' method needs n == m, got %zd x %zd",
                     n, m);
        d2 = NULL;
    }
    if (!d2) {
        release_arrays(&a);
        return NULL;
    }
    if (!all_finite(costs, g * nm) || !all_finite(d2, nm)) {
        const char *why = all_finite(costs, g * nm) ? "opponent composite contains non-finite "
                                                      "values" : "costs contain non-finite values";
        release_arrays(&a);
        return Py_BuildValue("(nsnOOOOO)", (Py_ssize_t)-1, why, (Py_ssize_t)-1, Py_None,
                             Py_None, Py_None, Py_None, Py_None);
    }
    /* the defender's security index over its own columns, used as the ego's column */
    Py_ssize_t column = security_column(d2, n, m);
    Py_ssize_t *rows = PyMem_Malloc(5 * n * sizeof(Py_ssize_t) + n);
    double *norms = PyMem_Malloc((n + nm) * sizeof(double)), *trial = norms + n;
    Adjuster adj = {.block = NULL};
    PyObject *result = NULL;
    if (!rows || !norms) {
        PyErr_NoMemory();
        goto done;
    }
    Py_ssize_t *cands = rows, *tried = rows + n, *feas = rows + 2 * n, *acc = rows + 3 * n;
    char *keep = (char *)(rows + 5 * n);
    Py_ssize_t n_cands = 0, n_tried = 0, n_feas = 0, n_acc = 0;
    authors_candidate_rows(costs, g, n, m, column, keep);
    for (Py_ssize_t k = 0; k < n; k++)
        if (keep[k]) cands[n_cands++] = k;
    const char *reason = NULL;
    Py_ssize_t action = -1;
    if (n_cands == 0) {
        reason = "empty_candidate_set";
    } else {
        if (!adjuster_init(&adj, costs, d2, n, m, eps)) goto done;
        Py_ssize_t best_row = -1;
        double best_norm = INFINITY;
        for (Py_ssize_t c = 0; c < n_cands; c++) {
            Py_ssize_t r = cands[c];
            if (!adjuster_feasible(&adj, r, column)) continue;
            tried[n_tried++] = r;
            double norm;
            if (!adjuster_solve(&adj, r, column, &norm)) goto done;
            feas[n_feas] = r;
            norms[n_feas++] = norm;
            for (Py_ssize_t i = 0; i < nm; i++) trial[i] = costs[i] + adj.e[i];
            if (security_row(trial, n, m) != r) continue;
            acc[n_acc++] = r;
            if (norm < best_norm) {
                best_row = r;
                best_norm = norm;
                memcpy(out, trial, nm * sizeof(double));
            }
        }
        if (best_row < 0)
            reason = n_feas ? "no_accepted_candidate" : "no_feasible_candidate";
        else
            action = best_row;
    }
    if (reason) {
        weighted_sum_into(costs, g, nm, weights, out);
        action = security_row(out, n, m);
    }
    PyObject *l_cands = index_list(cands, n_cands), *l_tried = index_list(tried, n_tried);
    PyObject *l_feas = index_list(feas, n_feas), *l_acc = index_list(acc, n_acc);
    PyObject *l_norms = PyList_New(n_feas);
    if (l_norms)
        for (Py_ssize_t i = 0; i < n_feas; i++) {
            PyObject *item = PyFloat_FromDouble(norms[i]);
            if (!item) {
                Py_CLEAR(l_norms);
                break;
            }
            PyList_SET_ITEM(l_norms, i, item);
        }
    if (l_cands && l_tried && l_feas && l_acc && l_norms)
        result = Py_BuildValue("(nznOOOOO)", action, reason, column, l_cands, l_tried, l_feas,
                               l_norms, l_acc);
    Py_XDECREF(l_cands);
    Py_XDECREF(l_tried);
    Py_XDECREF(l_feas);
    Py_XDECREF(l_acc);
    Py_XDECREF(l_norms);
done:
    adjuster_free(&adj);
    PyMem_Free(rows);
    PyMem_Free(norms);
    release_arrays(&a);
    return result;
}

static PyMethodDef methods[] = {
    {"min_pair_distances", min_pair_distances, METH_VARARGS,
     "Pruned smallest distances between candidates (see planners.geometry)."},
    {"radial", radial, METH_VARARGS, "Radial-basis cost matrices (see planners.costs)."},
    {"linear", linear, METH_VARARGS, "Linear cost matrices (see planners.costs)."},
    {"round_objectives", round_objectives, METH_VARARGS,
     "Round objective matrices in place as numpy does (see planners.costs)."},
    {"weighted_sum", weighted_sum, METH_VARARGS,
     "The weighted composite in priority order (see planners.game)."},
    {"scalar_decide", scalar_decide, METH_VARARGS,
     "The scalar planner's decision (see planners.scalar)."},
    {"authors_vector_decide", authors_vector_decide, METH_VARARGS,
     "The authors' vector-cost decision, fast solver (see planners.vector_authors)."},
    {"fixed_math", fixed_math, METH_VARARGS,
     "racebound's math functions elementwise (see fixedmath)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "racebound.planners._kernels",
    .m_doc = "The planners' compiled inner loops; planners.geometry and planners.costs wrap them.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
