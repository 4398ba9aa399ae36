/* The cost numerics on raw arrays, shared by racebound's two kernel modules: the planners'
 * kernels (planners/_kernels.c: distances, cost matrices, rounding, composites) and the
 * simulator's round kernel (sim/_kernels.c: race_round rolls out both cars and builds both
 * cost tensors in one call), so a race computes every number with the very code the
 * planners' own kernels are tested with. Every function here mirrors a reference in
 * planners/_reference.py, operation for operation (see _arrays.h for the rules).
 */
#ifndef RACEBOUND_COSTS_H
#define RACEBOUND_COSTS_H

#include "_arrays.h"

/* ---- numpy's np.round(x, decimals) on float64 ----------------------------------------
 * numpy rounds a float to `decimals` by scaling (numpy/_core/src/multiarray/
 * calculation.c, PyArray_Round; documented under numpy.around): for decimals >= 0,
 * true_divide(rint(x * f), f), for decimals < 0, multiply(rint(x / f), f), with f = 10^|d|
 * from its power_of_ten (a table to 1e8, then 1e9 times 10 per further decimal). rint
 * rounds half to even in the default rounding mode, exactly on any CPU, and keeps the sign
 * of zero. Checked against numpy itself in tests/test_round_kernel.py. */
static inline double np_power_of_ten(long long n) {
    static const double p10[] = {1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8};
    if (n < 9) return p10[n];
    double ret = 1e9;
    while (n-- > 9) ret *= 10.;
    return ret;
}

/* The scale numpy rounds by for `decimals`: f = 10^|decimals|; `divide_first` is whether
 * x is divided by f (decimals < 0) rather than multiplied. */
typedef struct {
    double f;
    int divide_first;
} NpRounding;

static inline NpRounding np_rounding(long long decimals) {
    NpRounding r;
    r.divide_first = decimals < 0;
    /* |decimals| without overflow: numpy's decimals is a C int, whose range the callers
     * check; the loop above is then at most 2^31 multiplications, and inf after 300 */
    long long n = decimals < 0 ? -decimals : decimals;
    r.f = n > 400 ? INFINITY : np_power_of_ten(n);
    return r;
}

static inline double np_round(double x, NpRounding r) {
    return r.divide_first ? rint(x / r.f) * r.f : rint(x * r.f) / r.f;
}

static inline void np_round_into(const double *x, Py_ssize_t n, NpRounding r, double *out) {
    for (Py_ssize_t i = 0; i < n; i++) out[i] = np_round(x[i], r);
}

/* ---- pruned minimum distances (planners.geometry) ------------------------------------ */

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

/* Chunks per candidate of t points, without overflow for any chunk length. */
static inline Py_ssize_t chunks_of(Py_ssize_t t, Py_ssize_t chunk) {
    return t ? 1 + (t - 1) / chunk : 0;
}

/* Doubles of scratch min_pair_distances_into needs. */
static inline Py_ssize_t min_pair_scratch(Py_ssize_t n, Py_ssize_t t1, Py_ssize_t m,
                                          Py_ssize_t t2, Py_ssize_t chunk) {
    return 4 * (n + m) + 4 * (n * chunks_of(t1, chunk) + m * chunks_of(t2, chunk));
}

/* The distances of planners.geometry.min_pair_distances into out (n, m); n, m, t1, t2 > 0,
 * chunk >= 1, `scratch` of min_pair_scratch doubles. */
static void min_pair_distances_into(const double *own, Py_ssize_t n, Py_ssize_t t1,
                                    const double *opp, Py_ssize_t m, Py_ssize_t t2,
                                    double cutoff, Py_ssize_t chunk, double *scratch,
                                    double *out) {
    Py_ssize_t nc1 = chunks_of(t1, chunk), nc2 = chunks_of(t2, chunk);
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
}

/* ---- the cost structures (planners.costs) -------------------------------------------- */

/* The radial-basis structure into out (3, n, m): own (n, t, 2), own_progress (n,),
 * opp_progress (m,), dist (n, m). */
static void radial_into(const double *own, Py_ssize_t n, Py_ssize_t t, const double *own_p,
                        const double *opp_p, Py_ssize_t m, const double *dist, double r_center,
                        double s_b, double s_c, int squared, double *out) {
    for (Py_ssize_t k = 0; k < n; k++) {
        double worst = 0.0; /* the bounds cost is monotone in the distance to the centerline */
        for (Py_ssize_t i = 0; i < t; i++) {
            double x = own[(k * t + i) * 2], y = own[(k * t + i) * 2 + 1];
            worst = py_max(worst, fabs(sqrt(x * x + y * y) - r_center));
        }
        if (squared) worst = worst * worst;
        double scaled = 2.0 * worst / s_b;
        double bound = 1.0 - fm_exp(-(scaled * scaled));
        for (Py_ssize_t l = 0; l < m; l++) {
            out[k * m + l] = opp_p[l] - own_p[k];
            out[(n + k) * m + l] = bound;
            double d = dist[k * m + l];
            out[(2 * n + k) * m + l] = d < s_c ? fm_exp(-2.0 * (squared ? d * d : d) / s_c) : 0.0;
        }
    }
}

/* Distance outside the track and a linear proximity penalty into out (3, n, m). */
static void linear_into(const double *own, Py_ssize_t n, Py_ssize_t t, const double *own_p,
                        const double *opp_p, Py_ssize_t m, const double *dist, double r_inner,
                        double r_outer, double tau, double q, double *out) {
    for (Py_ssize_t k = 0; k < n; k++) {
        double worst = 0.0;
        for (Py_ssize_t i = 0; i < t; i++) {
            double x = own[(k * t + i) * 2], y = own[(k * t + i) * 2 + 1];
            double r = sqrt(x * x + y * y);
            worst = py_max(py_max(worst, r_inner - r), r - r_outer);
        }
        for (Py_ssize_t l = 0; l < m; l++) {
            out[k * m + l] = opp_p[l] - own_p[k];
            out[(n + k) * m + l] = worst;
            double d = dist[k * m + l];
            out[(2 * n + k) * m + l] = d < tau ? q - d : 0.0;
        }
    }
}

/* Objectives of a (g, n, m) tensor rounded in place as planners.round_objectives does:
 * `pairs` (r, 2) of (objective index, decimals), applied in order. The indices and
 * decimals are checked by the caller (check_rounding). */
static void round_objectives_into(double *costs, Py_ssize_t nm, const long long *pairs,
                                  Py_ssize_t r) {
    for (Py_ssize_t i = 0; i < r; i++) {
        double *c = costs + pairs[2 * i] * nm;
        np_round_into(c, nm, np_rounding(pairs[2 * i + 1]), c);
    }
}

/* NULL when every (index, decimals) pair is valid for g objectives, else an exception. */
static int check_rounding(const long long *pairs, Py_ssize_t r, Py_ssize_t g) {
    for (Py_ssize_t i = 0; i < r; i++) {
        long long h = pairs[2 * i], d = pairs[2 * i + 1];
        if (h < 0 || h >= g) {
            PyErr_Format(PyExc_ValueError, "rounding: objective index %lld out of range for "
                         "%zd objectives", h, g);
            return 0;
        }
        if (d < INT_MIN || d > INT_MAX) {  /* numpy takes decimals as a C int */
            PyErr_Format(PyExc_OverflowError, "rounding: %lld decimals is out of range", d);
            return 0;
        }
    }
    return 1;
}

#endif
