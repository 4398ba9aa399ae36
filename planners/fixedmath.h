/* racebound's math functions in C: fixedmath/__init__.py, operation for operation.
 *
 * The C library's sin, cos, exp, atan2, tan are not the same double on every CPU (glibc
 * picks FMA variants where the CPU has FMA; other C libraries differ again); these are
 * written in IEEE double operations alone, so the definition fixes every result. The
 * kernel modules include this header and are compiled without fused multiply-adds
 * (-ffp-contract=off): each line here rounds as the Python line it mirrors. Beyond
 * FM_REDUCTION_LIMIT sin and cos are the C library's, as in Python.
 *
 * The algorithms and coefficients are those of FreeBSD's msun / musl (from Sun's fdlibm):
 *
 *   Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
 *   Developed at SunPro, a Sun Microsystems, Inc. business.
 *   Permission to use, copy, modify, and distribute this software is freely granted,
 *   provided that this notice is preserved.
 */
#ifndef RACEBOUND_FIXEDMATH_H
#define RACEBOUND_FIXEDMATH_H

#include <math.h>

/* exp (fdlibm e_exp.c) */
static const double FM_LN2_HI = 0x1.62e42fee00000p-1, FM_LN2_LO = 0x1.a39ef35793c76p-33,
    FM_INV_LN2 = 0x1.71547652b82fep+0, FM_P1 = 0x1.555555555553ep-3,
    FM_P2 = -0x1.6c16c16bebd93p-9, FM_P3 = 0x1.1566aaf25de2cp-14,
    FM_P4 = -0x1.bbd41c5d26bf1p-20, FM_P5 = 0x1.6376972bea4d0p-25,
    FM_EXP_BIG = 0x1.6232b00000000p+9, FM_EXP_OVER = 0x1.62e42fefa39efp+9,
    FM_EXP_UNDER = -0x1.74910d52d3051p+9, FM_HALF_LN2 = 0x1.62e4300000000p-2,
    FM_THREE_HALF_LN2 = 0x1.0a2b200000000p+0, FM_TINY = 0x1.0000100000000p-28;

static inline double fm_exp(double x) {
    double ax = fabs(x), hi, lo;
    int k;
    if (ax >= FM_EXP_BIG) {
        if (x != x) return x;
        if (x > FM_EXP_OVER) return x * 0x1p1023;
        if (x < FM_EXP_UNDER) return 0.0;
    }
    if (ax >= FM_HALF_LN2) {
        if (ax >= FM_THREE_HALF_LN2)
            k = (int)(FM_INV_LN2 * x + (x >= 0.0 ? 0.5 : -0.5));
        else
            k = x >= 0.0 ? 1 : -1;
        hi = x - k * FM_LN2_HI;
        lo = k * FM_LN2_LO;
        x = hi - lo;
    } else if (ax >= FM_TINY) {
        k = 0, hi = x, lo = 0.0;
    } else {
        return 1.0 + x;
    }
    double xx = x * x;
    double c = x - xx * (FM_P1 + xx * (FM_P2 + xx * (FM_P3 + xx * (FM_P4 + xx * FM_P5))));
    double y = 1.0 + (x * c / (2.0 - c) - lo + hi);
    return k == 0 ? y : ldexp(y, k);
}

/* sin, cos (fdlibm k_sin.c, k_cos.c, e_rem_pio2.c) */
static const double FM_S1 = -0x1.5555555555549p-3, FM_S2 = 0x1.111111110f8a6p-7,
    FM_S3 = -0x1.a01a019c161d5p-13, FM_S4 = 0x1.71de357b1fe7dp-19,
    FM_S5 = -0x1.ae5e68a2b9cebp-26, FM_S6 = 0x1.5d93a5acfd57cp-33,
    FM_C1 = 0x1.555555555554cp-5, FM_C2 = -0x1.6c16c16c15177p-10,
    FM_C3 = 0x1.a01a019cb1590p-16, FM_C4 = -0x1.27e4f809c52adp-22,
    FM_C5 = 0x1.1ee9ebdb4b1c4p-29, FM_C6 = -0x1.8fae9be8838d4p-37,
    FM_TO_INT = 0x1.8p52, FM_INV_PIO2 = 0x1.45f306dc9c883p-1,
    FM_PIO2_1 = 0x1.921fb54400000p+0, FM_PIO2_1T = 0x1.0b4611a626331p-34,
    FM_PIO2_2 = 0x1.0b4611a600000p-34, FM_PIO2_2T = 0x1.3198a2e037073p-69,
    FM_PIO2_3 = 0x1.3198a2e000000p-69, FM_PIO2_3T = 0x1.b839a252049c1p-104,
    FM_PIO4 = 0x1.921fc00000000p-1, FM_SMALL = 0x1p-26,
    FM_REDUCTION_LIMIT = 0x1.921fb00000000p+20;

static inline double fm_sin_kernel(double x, double y, int with_tail) {
    double z = x * x, w = z * z;
    double r = FM_S2 + z * (FM_S3 + z * FM_S4) + z * w * (FM_S5 + z * FM_S6);
    double v = z * x;
    if (!with_tail) return x + v * (FM_S1 + z * r);
    return x - ((z * (0.5 * y - v * r) - y) - v * FM_S1);
}

static inline double fm_cos_kernel(double x, double y) {
    double z = x * x, w = z * z;
    double r = z * (FM_C1 + z * (FM_C2 + z * FM_C3)) + w * w * (FM_C4 + z * (FM_C5 + z * FM_C6));
    double hz = 0.5 * z;
    w = 1.0 - hz;
    return w + (((1.0 - w) - hz) + (z * r - x * y));
}

static inline int fm_exponent(double x) {
    int e;
    frexp(x, &e);
    return e;
}

/* x = n pi/2 + y[0] + y[1], |y[0]| <= pi/4, for |x| < FM_REDUCTION_LIMIT; returns n */
static inline int fm_reduce(double x, double *y) {
    double fn = x * FM_INV_PIO2 + FM_TO_INT - FM_TO_INT;  /* rint, in doubles */
    int n = (int)fn;
    double r = x - fn * FM_PIO2_1, w = fn * FM_PIO2_1T, t;
    double y0 = r - w;
    int ex = fm_exponent(x);
    if (ex - fm_exponent(y0) > 16) {
        t = r;
        w = fn * FM_PIO2_2;
        r = t - w;
        w = fn * FM_PIO2_2T - ((t - r) - w);
        y0 = r - w;
        if (ex - fm_exponent(y0) > 49) {
            t = r;
            w = fn * FM_PIO2_3;
            r = t - w;
            w = fn * FM_PIO2_3T - ((t - r) - w);
            y0 = r - w;
        }
    }
    y[0] = y0;
    y[1] = (r - y0) - w;
    return n;
}

static inline double fm_sin(double x) {
    double ax = fabs(x), y[2];
    if (ax < FM_PIO4) return ax < FM_SMALL ? x : fm_sin_kernel(x, 0.0, 0);
    if (!(ax < FM_REDUCTION_LIMIT)) return isinf(x) ? x - x : sin(x);
    switch (fm_reduce(x, y) & 3) {
        case 0: return fm_sin_kernel(y[0], y[1], 1);
        case 1: return fm_cos_kernel(y[0], y[1]);
        case 2: return -fm_sin_kernel(y[0], y[1], 1);
        default: return -fm_cos_kernel(y[0], y[1]);
    }
}

static inline double fm_cos(double x) {
    double ax = fabs(x), y[2];
    if (ax < FM_PIO4) return ax < FM_SMALL ? 1.0 : fm_cos_kernel(x, 0.0);
    if (!(ax < FM_REDUCTION_LIMIT)) return isinf(x) ? x - x : cos(x);
    switch (fm_reduce(x, y) & 3) {
        case 0: return fm_cos_kernel(y[0], y[1]);
        case 1: return -fm_sin_kernel(y[0], y[1], 1);
        case 2: return -fm_cos_kernel(y[0], y[1]);
        default: return fm_sin_kernel(y[0], y[1], 1);
    }
}

static inline double fm_tan(double x) { return fm_sin(x) / fm_cos(x); }

/* atan, atan2 (fdlibm s_atan.c, e_atan2.c) */
static const double FM_ATAN_HI[4] = {0x1.dac670561bb4fp-2, 0x1.921fb54442d18p-1,
                                     0x1.f730bd281f69bp-1, 0x1.921fb54442d18p+0};
static const double FM_ATAN_LO[4] = {0x1.a2b7f222f65e2p-56, 0x1.1a62633145c07p-55,
                                     0x1.007887af0cbbdp-56, 0x1.1a62633145c07p-54};
static const double FM_AT[11] = {
    0x1.555555555550dp-2, -0x1.999999998ebc4p-3, 0x1.24924920083ffp-3, -0x1.c71c6fe231671p-4,
    0x1.745cdc54c206ep-4, -0x1.3b0f2af749a6dp-4, 0x1.10d66a0d03d51p-4, -0x1.dde2d52defd9ap-5,
    0x1.97b4b24760debp-5, -0x1.2b4442c6a6c2fp-5, 0x1.0ad3ae322da11p-6};
static const double FM_PI = 0x1.921fb54442d18p+1, FM_PI_LO = 0x1.1a62633145c07p-53,
    FM_PIO2 = 0x1.921fb54442d18p+0;

static inline double fm_atan(double x) {
    if (x != x) return x;
    double ax = fabs(x), z, w, s1, s2;
    int negative = x < 0.0, index;
    if (ax >= 0x1p66) return negative ? -FM_PIO2 : FM_PIO2;
    if (ax < 0.4375) {
        if (ax < 0x1p-27) return x;
        index = -1;
    } else {
        x = ax;
        if (ax < 1.1875) {
            if (ax < 0.6875) {
                index = 0;
                x = (2.0 * x - 1.0) / (2.0 + x);
            } else {
                index = 1;
                x = (x - 1.0) / (x + 1.0);
            }
        } else if (ax < 2.4375) {
            index = 2;
            x = (x - 1.5) / (1.0 + 1.5 * x);
        } else {
            index = 3;
            x = -1.0 / x;
        }
    }
    z = x * x;
    w = z * z;
    s1 = z * (FM_AT[0] + w * (FM_AT[2] + w * (FM_AT[4] + w * (FM_AT[6] + w * (FM_AT[8]
                                                                               + w * FM_AT[10])))));
    s2 = w * (FM_AT[1] + w * (FM_AT[3] + w * (FM_AT[5] + w * (FM_AT[7] + w * FM_AT[9]))));
    if (index < 0) return x - x * (s1 + s2);
    z = FM_ATAN_HI[index] - (x * (s1 + s2) - FM_ATAN_LO[index] - x);
    return negative ? -z : z;
}

static inline double fm_atan2(double y, double x) {
    if (x != x || y != y) return x + y;
    if (x == 1.0) return fm_atan(y);
    int y_negative = copysign(1.0, y) < 0.0, x_negative = copysign(1.0, x) < 0.0;
    double z;
    if (y == 0.0) {
        if (!x_negative) return y;
        return y_negative ? -FM_PI : FM_PI;
    }
    if (x == 0.0) return y_negative ? -FM_PIO2 : FM_PIO2;
    if (isinf(x)) {
        if (isinf(y))
            z = x_negative ? 3.0 * FM_PI / 4.0 : FM_PI / 4.0;
        else
            z = x_negative ? FM_PI : 0.0;
        return y_negative ? -z : z;
    }
    if (isinf(y)) return y_negative ? -FM_PIO2 : FM_PIO2;
    z = fm_atan(fabs(y / x));
    if (!x_negative) return y_negative ? -z : z;
    return y_negative ? (z - FM_PI_LO) - FM_PI : FM_PI - (z - FM_PI_LO);
}

#endif
