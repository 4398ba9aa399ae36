/* Checked access to numpy arrays through the buffer protocol, for racebound's two
 * compiled kernel modules: planners/_kernels.c and sim/_kernels.c (sim builds on
 * planners, so it includes this header from here).
 *
 * A kernel takes every array it reads or writes as an argument; the Python wrapper
 * allocates the outputs. Each array is requested C-contiguous, with its format, and its
 * element type, rank and every dimension are checked before a single element is
 * touched: a wrong array is a Python exception naming the argument, never a bad read or
 * write. No numpy headers are needed, so the modules build with the C compiler alone.
 *
 * The arithmetic is that of the kernels' references (PACKAGE/_reference.py), operation
 * by operation and in the same order, with racebound's own math functions
 * (planners/fixedmath.h, not the C library's, which differ from CPU to CPU), and the
 * modules are compiled without contraction of a*b+c into fused multiply-adds: results
 * are the same IEEE doubles, bit for bit, on any CPU.
 */
#ifndef RACEBOUND_ARRAYS_H
#define RACEBOUND_ARRAYS_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#include "fixedmath.h" /* the math functions: fm_exp, fm_sin, fm_cos, fm_tan, fm_atan2 */

#define MAX_ARRAYS 12

/* The arrays a kernel call holds; released together whatever happens. */
typedef struct {
    Py_buffer view[MAX_ARRAYS];
    int held;
} Arrays;

static void release_arrays(Arrays *arrays) {
    for (int i = 0; i < arrays->held; i++) PyBuffer_Release(&arrays->view[i]);
    arrays->held = 0;
}

/* 'd' float64, 'q' int64, '?' bool, in native byte order. numpy names int64 'l' on
 * LP64 platforms. */
static int format_is(const Py_buffer *v, char kind) {
    const char *f = v->format ? v->format : "B";
#if PY_LITTLE_ENDIAN
    if (*f == '@' || *f == '=' || *f == '<') f++;
#else
    if (*f == '@' || *f == '=' || *f == '>' || *f == '!') f++;
#endif
    if (f[0] == '\0' || f[1] != '\0') return 0;
    switch (kind) {
        case 'd': return f[0] == 'd' && v->itemsize == 8;
        case 'q': return (f[0] == 'q' || f[0] == 'l') && v->itemsize == 8;
        case '?': return f[0] == '?' && v->itemsize == 1;
    }
    return 0;
}

static const char *kind_name(char kind) {
    return kind == 'd' ? "float64" : kind == 'q' ? "int64" : "bool";
}

/* The address an empty array reports, where its exporter gives none: NULL means error. */
static double empty_array_data;

/* Take `obj` as a C-contiguous array of `ndim` dimensions of `kind`; a negative entry
 * of `shape` accepts any length there and is replaced by the length found. Returns its
 * data, or NULL with an exception set. */
static void *take_array(Arrays *arrays, PyObject *obj, const char *name, char kind, int ndim,
                        Py_ssize_t *shape, int writable) {
    if (arrays->held == MAX_ARRAYS) {
        PyErr_SetString(PyExc_SystemError, "too many arrays for one kernel call");
        return NULL;
    }
    Py_buffer *v = &arrays->view[arrays->held];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, v, flags) < 0) {
        /* Not an array of that layout; any other failure (memory, Ctrl-C) stays as is. */
        if (PyErr_ExceptionMatches(PyExc_TypeError) || PyErr_ExceptionMatches(PyExc_ValueError)
                || PyErr_ExceptionMatches(PyExc_BufferError)) {
            PyErr_Clear();
            PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous%s %s array",
                         name, writable ? ", writable" : "", kind_name(kind));
        }
        return NULL;
    }
    arrays->held++;
    if (!format_is(v, kind) || v->ndim != ndim) {
        PyErr_Format(PyExc_TypeError, "%s: expected a %d-d %s array, got %d-d of format '%s'",
                     name, ndim, kind_name(kind), v->ndim, v->format ? v->format : "B");
        return NULL;
    }
    for (int i = 0; i < ndim; i++) {
        if (shape[i] < 0) {
            shape[i] = v->shape[i];
        } else if (v->shape[i] != shape[i]) {
            PyErr_Format(PyExc_ValueError, "%s: axis %d has length %zd, expected %zd",
                         name, i, v->shape[i], shape[i]);
            return NULL;
        }
    }
    if (v->buf == NULL) {
        if (v->len != 0) {
            PyErr_Format(PyExc_ValueError, "%s: the array has no data", name);
            return NULL;
        }
        return &empty_array_data;  /* never read or written: the array is empty */
    }
    return v->buf;
}

/* Python's max(a, b) and min(a, b) on floats: the first argument unless the second
 * compares greater (less). */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }

/* Python's float a % b: the remainder takes the sign of b. */
static inline double py_mod(double a, double b) {
    double mod = fmod(a, b);
    if (mod != 0.0) {
        if ((b < 0.0) != (mod < 0.0)) mod += b;
    } else {
        mod = copysign(0.0, b);
    }
    return mod;
}

#endif
