/* The planners' decision numerics on raw arrays: weighted composites, security policies,
 * the authors' candidate sets and the exact solver of the cost adjustment
 * (planners.adjust_fast.FastAdjuster), for planners/_kernels.c.
 *
 * Each reproduces, operation for operation, the numpy code it replaces, so that a
 * decision is the same double whichever runs: numpy's reductions in numpy's own order
 * (add.reduce: 0.0 plus numpy's pairwise sum along a contiguous axis, a running sum
 * down the rows along axis 0; maximum.reduce and argmin propagating NaN, first index on
 * ties) and math.fsum's correctly rounded sum. Their references (planners/_reference.py)
 * are the same steps in Python; tests/test_decision_kernels.py holds both equal to the
 * numpy code (the planners' Python decision paths) on random games.
 */
#ifndef RACEBOUND_GAME_H
#define RACEBOUND_GAME_H

#include "_arrays.h"

/* ---- numpy's reductions ---------------------------------------------------------------*/

/* numpy's pairwise_sum of n doubles `stride` apart (numpy/_core/src/umath/
 * loops_utils.h.src): a plain running sum below 8 values, 8 running partial sums
 * combined as a tree up to 128, halves (the first a multiple of 8) above. */
static double np_pairwise_sum(const double *a, Py_ssize_t n, Py_ssize_t stride) {
    if (n < 8) {
        double res = 0.;
        for (Py_ssize_t i = 0; i < n; i++) res += a[i * stride];
        return res;
    }
    if (n <= 128) {
        double r[8];
        for (int j = 0; j < 8; j++) r[j] = a[j * stride];
        Py_ssize_t i;
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++) r[j] += a[(i + j) * stride];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++) res += a[i * stride];
        return res;
    }
    Py_ssize_t n2 = n / 2;
    n2 -= n2 % 8;
    return np_pairwise_sum(a, n2, stride) + np_pairwise_sum(a + n2 * stride, n - n2, stride);
}

/* np.sum of n contiguous doubles (or one row of a matrix): the identity 0.0 plus the
 * pairwise sum. */
static inline double np_sum(const double *a, Py_ssize_t n) {
    return 0.0 + np_pairwise_sum(a, n, 1);
}

/* np.sum(axis=0) of an (n, m) C-contiguous matrix into out (m,): numpy adds row after row
 * into the zeroed output, except for a single column, which it sums as one contiguous
 * run (pairwise, with stride m). */
static void np_sum_axis0(const double *a, Py_ssize_t n, Py_ssize_t m, double *out) {
    if (m == 1) {
        out[0] = 0.0 + np_pairwise_sum(a, n, 1);
        return;
    }
    for (Py_ssize_t j = 0; j < m; j++) out[j] = 0.0;
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = 0; j < m; j++) out[j] += a[i * m + j];
}

/* numpy's maximum and minimum of two doubles: NaN wins, ties keep the first. */
static inline double np_maximum(double a, double b) { return (a >= b || a != a) ? a : b; }
static inline double np_minimum(double a, double b) { return (a <= b || a != a) ? a : b; }

/* np.argmin of n doubles `stride` apart: the first NaN, else the first minimum. */
static Py_ssize_t np_argmin(const double *v, Py_ssize_t n, Py_ssize_t stride) {
    double mp = v[0];
    Py_ssize_t best = 0;
    if (mp != mp) return 0;
    for (Py_ssize_t i = 1; i < n; i++) {
        double x = v[i * stride];
        if (!(x >= mp)) {
            mp = x;
            best = i;
            if (mp != mp) break;
        }
    }
    return best;
}

/* The security policy over `lines` lines of `length` doubles, line i's element j at
 * d[i * line_stride + j * stride]: the first line whose maximum (NaN-propagating) is the
 * smallest, or the first line whose maximum is NaN (np.argmin of the maxima). */
static Py_ssize_t security_line(const double *d, Py_ssize_t lines, Py_ssize_t length,
                                Py_ssize_t line_stride, Py_ssize_t stride) {
    Py_ssize_t best = 0;
    double mp = 0.0;
    for (Py_ssize_t i = 0; i < lines; i++) {
        const double *line = d + i * line_stride;
        double w = line[0];
        for (Py_ssize_t j = 1; j < length; j++) w = np_maximum(w, line[j * stride]);
        if (i == 0) {
            mp = w;
            if (mp != mp) return 0;
        } else if (!(w >= mp)) {
            mp = w;
            best = i;
            if (mp != mp) return i;
        }
    }
    return best;
}

/* planners.security_policy: argmin over rows of the row maximum of an (n, m) matrix,
 * n, m >= 1 (np.argmin(d.max(axis=1))). */
static inline Py_ssize_t security_row(const double *d, Py_ssize_t n, Py_ssize_t m) {
    return security_line(d, n, m, m, 1);
}

/* The column player's security policy of an (n, m) matrix in the row player's
 * orientation: argmin over columns of the column maximum (np.argmin(d.max(axis=0))). */
static inline Py_ssize_t security_column(const double *d, Py_ssize_t n, Py_ssize_t m) {
    return security_line(d, m, n, 1, m);
}

/* Whether all n doubles are finite (np.isfinite(c).all()). */
static inline int all_finite(const double *c, Py_ssize_t n) {
    for (Py_ssize_t i = 0; i < n; i++)
        if (!isfinite(c[i])) return 0;
    return 1;
}

/* planners.weighted_sum: theta^1 C^1 + theta^2 C^2 + ... in priority order, each term an
 * elementwise product, into out (nm,). */
static void weighted_sum_into(const double *costs, Py_ssize_t g, Py_ssize_t nm,
                              const double *weights, double *out) {
    for (Py_ssize_t i = 0; i < nm; i++) out[i] = weights[0] * costs[i];
    for (Py_ssize_t h = 1; h < g; h++) {
        const double *c = costs + h * nm;
        for (Py_ssize_t i = 0; i < nm; i++) out[i] = out[i] + weights[h] * c[i];
    }
}

/* ---- math.fsum -----------------------------------------------------------------------*/

/* The correctly rounded sum of n doubles, by CPython's math.fsum algorithm (Shewchuk's
 * partials, its special values and its final half-even correction), so the result is
 * fsum's in every case. Returns 0 with OverflowError or ValueError set where fsum raises
 * them, or MemoryError. */
static int fsum(const double *values, Py_ssize_t count, double *result) {
    Py_ssize_t size = 32, n = 0;
    double stack[32], *p = stack;
    double special_sum = 0.0, inf_sum = 0.0, lo = 0.0;
    for (Py_ssize_t v = 0; v < count; v++) {
        double x = values[v], xsave = x;
        Py_ssize_t i = 0;
        for (Py_ssize_t j = 0; j < n; j++) {
            double y = p[j];
            if (fabs(x) < fabs(y)) {
                double t = x;
                x = y;
                y = t;
            }
            double hi = x + y, yr = hi - x;
            lo = y - yr;
            if (lo != 0.0) p[i++] = lo;
            x = hi;
        }
        n = i;
        if (x != 0.0) {
            if (!isfinite(x)) {
                if (isfinite(xsave)) {
                    PyErr_SetString(PyExc_OverflowError, "intermediate overflow in fsum");
                    if (p != stack) PyMem_Free(p);
                    return 0;
                }
                if (isinf(xsave)) inf_sum += xsave;
                special_sum += xsave;
                n = 0;
            } else {
                if (n >= size) {
                    double *grown = PyMem_Malloc(2 * size * sizeof(double));
                    if (!grown) {
                        PyErr_NoMemory();
                        if (p != stack) PyMem_Free(p);
                        return 0;
                    }
                    memcpy(grown, p, n * sizeof(double));
                    if (p != stack) PyMem_Free(p);
                    p = grown;
                    size *= 2;
                }
                p[n++] = x;
            }
        }
    }
    if (special_sum != 0.0) {
        if (p != stack) PyMem_Free(p);
        if (inf_sum != inf_sum) {
            PyErr_SetString(PyExc_ValueError, "-inf + inf in fsum");
            return 0;
        }
        *result = special_sum;
        return 1;
    }
    double hi = 0.0;
    if (n > 0) {
        hi = p[--n];
        while (n > 0) {
            double x = hi, y = p[--n];
            hi = x + y;
            double yr = hi - x;
            lo = y - yr;
            if (lo != 0.0) break;
        }
        if (n > 0 && ((lo < 0.0 && p[n - 1] < 0.0) || (lo > 0.0 && p[n - 1] > 0.0))) {
            double y = lo * 2.0, x = hi + y, yr = x - hi;
            if (y == yr) hi = x;
        }
    }
    if (p != stack) PyMem_Free(p);
    *result = hi;
    return 1;
}

/* ---- the exact solver of the cost adjustment (planners.adjust_fast) -------------------*/

/* What FastAdjuster precomputes for one (C1, D2), n x m, and one solve's scratch; the
 * arrays share one allocation. */
typedef struct {
    const double *c1, *d2;
    Py_ssize_t n, m;
    double eps, lb_sum;
    double *residual, *col_mean, *t_over_m, *lb, *breaks; /* breaks in ascending order */
    Py_ssize_t *order;
    double *k, *a, *e, *squares; /* a solve's row and column offsets, E and its squares */
    void *block;
} Adjuster;

static void adjuster_free(Adjuster *s) {
    PyMem_Free(s->block);
    s->block = NULL;
}

/* FastAdjuster(progress, opponent_composite, eps): R = D2 - C1, its column means, the
 * centred row sums over m, the bounds lb = eps - min_j D2, and the breakpoints lb + t/m
 * in stable ascending order. Returns 0 with MemoryError set. */
static int adjuster_init(Adjuster *s, const double *c1, const double *d2, Py_ssize_t n,
                         Py_ssize_t m, double eps) {
    s->c1 = c1, s->d2 = d2, s->n = n, s->m = m, s->eps = eps;
    size_t doubles = 3 * (size_t)(n * m) + 7 * (size_t)n + 2 * (size_t)m;
    s->block = PyMem_Malloc(doubles * sizeof(double) + (size_t)n * sizeof(Py_ssize_t));
    if (!s->block) {
        PyErr_NoMemory();
        return 0;
    }
    double *w = s->block;
    s->residual = w, w += n * m;
    s->e = w, w += n * m;
    s->squares = w, w += n * m;
    double *row_sums = w;
    w += n;
    double *unsorted = w;
    w += n;
    s->col_mean = w, w += m;
    s->a = w, w += m;
    s->t_over_m = w, w += n;
    s->lb = w, w += n;
    s->breaks = w, w += n;
    s->k = w, w += n;
    s->order = (Py_ssize_t *)w;
    for (Py_ssize_t i = 0; i < n * m; i++) s->residual[i] = d2[i] - c1[i];
    np_sum_axis0(s->residual, n, m, s->col_mean);
    for (Py_ssize_t j = 0; j < m; j++) s->col_mean[j] = s->col_mean[j] / (double)n;
    for (Py_ssize_t i = 0; i < n; i++) row_sums[i] = np_sum(s->residual + i * m, m);
    double centre = np_sum(row_sums, n) / (double)n;
    for (Py_ssize_t i = 0; i < n; i++) {
        s->t_over_m[i] = (row_sums[i] - centre) / (double)m;
        const double *row = d2 + i * m;
        double low = row[0];
        for (Py_ssize_t j = 1; j < m; j++) low = np_minimum(low, row[j]);
        s->lb[i] = eps - low;
        unsorted[i] = s->lb[i] + s->t_over_m[i];
    }
    /* np.argsort(kind="stable"): an insertion sort (n is small), NaN after every number */
    for (Py_ssize_t i = 0; i < n; i++) {
        Py_ssize_t j = i;
        double b = unsorted[i];
        while (j > 0) {
            double prev = unsorted[s->order[j - 1]];
            int goes_first = b == b && (prev != prev || b < prev);
            if (!goes_first) break;
            s->order[j] = s->order[j - 1];
            j--;
        }
        s->order[j] = i;
    }
    for (Py_ssize_t i = 0; i < n; i++) s->breaks[i] = unsorted[s->order[i]];
    s->lb_sum = np_sum(s->lb, n);
    return 1;
}

/* FastAdjuster.feasible: Theorem 2 for target (row, column). */
static int adjuster_feasible(const Adjuster *s, Py_ssize_t row, Py_ssize_t column) {
    const double *d = s->d2 + row * s->m;
    double low = INFINITY;
    for (Py_ssize_t j = 0; j < s->m; j++) {
        double gap = j == column ? INFINITY : d[j] - d[column];
        low = np_minimum(low, gap);
    }
    return low >= s->eps;
}

/* FastAdjuster.solve_feasible: E into s->e and its Frobenius norm (fsum of the squares);
 * returns 0 with an exception set where fsum raises. */
static int adjuster_solve(Adjuster *s, Py_ssize_t row, Py_ssize_t column, double *norm) {
    Py_ssize_t n = s->n, m = s->m;
    double k_row = -s->d2[row * m + column];
    /* _mean_offset: the fixed point kbar with k_row pinned */
    double num = k_row + s->lb_sum - s->lb[row], kbar = 0.0;
    Py_ssize_t p = 0;
    int found = 0;
    for (Py_ssize_t q = 0; q < n; q++) {
        if (s->order[q] == row) continue;
        double x = num / (double)(n - p), b = s->breaks[q];
        if (x <= b) {
            kbar = x;
            found = 1;
            break;
        }
        num -= b;
        p++;
    }
    if (!found) kbar = num / (double)(n - p);
    for (Py_ssize_t i = 0; i < n; i++) s->k[i] = np_maximum(s->lb[i], kbar - s->t_over_m[i]);
    s->k[row] = k_row;
    double shift = np_sum(s->k, n) / (double)n;
    for (Py_ssize_t j = 0; j < m; j++) s->a[j] = -(s->col_mean[j] + shift);
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = 0; j < m; j++)
            s->e[i * m + j] = s->residual[i * m + j] + s->k[i] + s->a[j];
    /* ||E||_F from the correctly rounded sum of the squares, as math.fsum adds them */
    for (Py_ssize_t i = 0; i < n * m; i++) s->squares[i] = s->e[i] * s->e[i];
    double total;
    if (!fsum(s->squares, n * m, &total)) return 0;
    *norm = sqrt(total);
    return 1;
}

/* ---- the authors' candidate sets (planners.vector_authors) ----------------------------*/

/* authors_candidates(costs (g, n, m), column) into keep (n,): Pareto rows on `column`
 * that hold no whole objective matrix's maximum (exact comparisons). */
static void authors_candidate_rows(const double *costs, Py_ssize_t g, Py_ssize_t n,
                                   Py_ssize_t m, Py_ssize_t column, char *keep) {
    Py_ssize_t nm = n * m;
    for (Py_ssize_t b = 0; b < n; b++) {
        int dominated = 0;
        for (Py_ssize_t a = 0; a < n && !dominated; a++) {
            int no_worse = 1, better = 0;
            for (Py_ssize_t h = 0; h < g; h++) {
                double va = costs[h * nm + a * m + column], vb = costs[h * nm + b * m + column];
                no_worse = no_worse && va <= vb;
                better = better || va < vb;
            }
            dominated = no_worse && better;
        }
        keep[b] = !dominated;
    }
    for (Py_ssize_t h = 0; h < g; h++) {
        const double *c = costs + h * nm;
        double top = c[0];
        for (Py_ssize_t i = 1; i < nm; i++) top = np_maximum(top, c[i]);
        for (Py_ssize_t k = 0; k < n; k++)
            for (Py_ssize_t l = 0; l < m; l++)
                if (c[k * m + l] == top) keep[k] = 0;
    }
}

#endif
