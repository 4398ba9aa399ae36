"""racebound's math functions: the same double on every CPU and every C library.

The C library's ``sin``, ``cos``, ``exp``, ``atan2``, ``tan`` are not: glibc picks FMA
variants of them on CPUs that have FMA, and those differ from its SSE2 variants in the
last bit for a few arguments in ten thousand (``tests/test_fixed_arithmetic.py`` shows it
with glibc's FMA variants switched off); other C libraries differ again. These are written out in IEEE double operations alone (+, -,
*, /, comparisons, and the exact ``ldexp``, ``frexp``, ``fabs``, ``copysign``), so the
result is fixed by the definition, whatever runs it. ``planners/fixedmath.h`` is the
same definition in C, operation for operation (compiled without fused multiply-adds), for
the kernels; the kernel tests hold the two equal bit for bit.

The algorithms and coefficients are those of FreeBSD's msun / musl (from Sun's fdlibm),
accurate to within 1 ulp:

    Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
    Developed at SunPro, a Sun Microsystems, Inc. business.
    Permission to use, copy, modify, and distribute this software is freely granted,
    provided that this notice is preserved.

Departures, the same in C and here: every argument reduction for sin and cos takes the
"medium" path (Cody-Waite with three parts of pi/2, as fdlibm does above 9 pi/4), and
arguments of magnitude 2**20 * pi/2 (about 1.6e6 rad) and above, which no race or
exploration comes near, go to the C library (:data:`REDUCTION_LIMIT`); ``tan`` is
``sin / cos``; ``atan2`` decides its special cases by comparisons, not by bit patterns.
This module imports nothing of racebound; the explorer (sembas_client) imports it
for its rotations, the one module of planners it may use.
"""

from __future__ import annotations

import math

__all__ = ["REDUCTION_LIMIT", "atan", "atan2", "cos", "exp", "sin", "tan"]

_h = float.fromhex

# --- exp (fdlibm e_exp.c) ------------------------------------------------------------
_LN2_HI = _h("0x1.62e42fee00000p-1")
_LN2_LO = _h("0x1.a39ef35793c76p-33")
_INV_LN2 = _h("0x1.71547652b82fep+0")
_P1 = _h("0x1.555555555553ep-3")
_P2 = _h("-0x1.6c16c16bebd93p-9")
_P3 = _h("0x1.1566aaf25de2cp-14")
_P4 = _h("-0x1.bbd41c5d26bf1p-20")
_P5 = _h("0x1.6376972bea4d0p-25")
_EXP_BIG = _h("0x1.6232b00000000p+9")      # |x| at which overflow / underflow checks start
_EXP_OVER = _h("0x1.62e42fefa39efp+9")     # 709.78...: exp overflows above
_EXP_UNDER = _h("-0x1.74910d52d3051p+9")   # -745.13...: exp is 0 below
_HALF_LN2 = _h("0x1.62e4300000000p-2")     # |x| from which k != 0
_THREE_HALF_LN2 = _h("0x1.0a2b200000000p+0")
_TINY = _h("0x1.0000100000000p-28")


def exp(x: float) -> float:
    """e**x."""
    ax = abs(x)
    if ax >= _EXP_BIG:
        if x != x:
            return x
        if x > _EXP_OVER:
            return x * _h("0x1p1023")  # inf
        if x < _EXP_UNDER:
            return 0.0
    if ax >= _HALF_LN2:
        if ax >= _THREE_HALF_LN2:
            k = int(_INV_LN2 * x + (0.5 if x >= 0.0 else -0.5))
        else:
            k = 1 if x >= 0.0 else -1
        hi = x - k * _LN2_HI
        lo = k * _LN2_LO
        x = hi - lo
    elif ax >= _TINY:
        k, hi, lo = 0, x, 0.0
    else:
        return 1.0 + x
    xx = x * x
    c = x - xx * (_P1 + xx * (_P2 + xx * (_P3 + xx * (_P4 + xx * _P5))))
    y = 1.0 + (x * c / (2.0 - c) - lo + hi)
    return y if k == 0 else math.ldexp(y, k)


# --- sin, cos (fdlibm k_sin.c, k_cos.c, e_rem_pio2.c) --------------------------------
_S1 = _h("-0x1.5555555555549p-3")
_S2 = _h("0x1.111111110f8a6p-7")
_S3 = _h("-0x1.a01a019c161d5p-13")
_S4 = _h("0x1.71de357b1fe7dp-19")
_S5 = _h("-0x1.ae5e68a2b9cebp-26")
_S6 = _h("0x1.5d93a5acfd57cp-33")
_C1 = _h("0x1.555555555554cp-5")
_C2 = _h("-0x1.6c16c16c15177p-10")
_C3 = _h("0x1.a01a019cb1590p-16")
_C4 = _h("-0x1.27e4f809c52adp-22")
_C5 = _h("0x1.1ee9ebdb4b1c4p-29")
_C6 = _h("-0x1.8fae9be8838d4p-37")
_TO_INT = 1.5 / 2.220446049250313e-16       # 1.5 * 2**52: adding it rounds to an integer
_INV_PIO2 = _h("0x1.45f306dc9c883p-1")
_PIO2_1 = _h("0x1.921fb54400000p+0")        # first 33 bits of pi/2
_PIO2_1T = _h("0x1.0b4611a626331p-34")      # pi/2 - _PIO2_1
_PIO2_2 = _h("0x1.0b4611a600000p-34")       # second 33 bits
_PIO2_2T = _h("0x1.3198a2e037073p-69")
_PIO2_3 = _h("0x1.3198a2e000000p-69")       # third 33 bits
_PIO2_3T = _h("0x1.b839a252049c1p-104")
_PIO4 = _h("0x1.921fc00000000p-1")          # |x| below this (just above pi/4): no reduction
_SMALL = _h("0x1p-26")
#: |x| from which sin and cos are the C library's (fdlibm's medium reduction ends here).
REDUCTION_LIMIT = _h("0x1.921fb00000000p+20")


def _sin_kernel(x: float, y: float, with_tail: bool) -> float:
    """sin(x + y) for |x + y| <= pi/4, y the tail of x."""
    z = x * x
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    v = z * x
    if not with_tail:
        return x + v * (_S1 + z * r)
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


def _cos_kernel(x: float, y: float) -> float:
    """cos(x + y) for |x + y| <= pi/4, y the tail of x."""
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


def _reduce(x: float) -> tuple[int, float, float]:
    """(n, y0, y1) with x = n pi/2 + y0 + y1, |y0| <= pi/4 (for |x| < REDUCTION_LIMIT)."""
    fn = x * _INV_PIO2 + _TO_INT - _TO_INT
    n = int(fn)
    r = x - fn * _PIO2_1
    w = fn * _PIO2_1T
    y0 = r - w
    ex = math.frexp(x)[1]
    if ex - math.frexp(y0)[1] > 16:  # cancellation: a second round, good to 118 bits
        t = r
        w = fn * _PIO2_2
        r = t - w
        w = fn * _PIO2_2T - ((t - r) - w)
        y0 = r - w
        if ex - math.frexp(y0)[1] > 49:  # a third, good to 151 bits: every case
            t = r
            w = fn * _PIO2_3
            r = t - w
            w = fn * _PIO2_3T - ((t - r) - w)
            y0 = r - w
    y1 = (r - y0) - w
    return n, y0, y1


def sin(x: float) -> float:
    """Sine of x (rad)."""
    ax = abs(x)
    if ax < _PIO4:
        return x if ax < _SMALL else _sin_kernel(x, 0.0, False)
    if not ax < REDUCTION_LIMIT:  # huge, inf or nan: not on a decision path (see above)
        return math.sin(x) if ax != math.inf else x - x  # not on a decision path
    n, y0, y1 = _reduce(x)
    quadrant = n & 3
    if quadrant == 0:
        return _sin_kernel(y0, y1, True)
    if quadrant == 1:
        return _cos_kernel(y0, y1)
    if quadrant == 2:
        return -_sin_kernel(y0, y1, True)
    return -_cos_kernel(y0, y1)


def cos(x: float) -> float:
    """Cosine of x (rad)."""
    ax = abs(x)
    if ax < _PIO4:
        return 1.0 if ax < _SMALL else _cos_kernel(x, 0.0)
    if not ax < REDUCTION_LIMIT:
        return math.cos(x) if ax != math.inf else x - x  # not on a decision path
    n, y0, y1 = _reduce(x)
    quadrant = n & 3
    if quadrant == 0:
        return _cos_kernel(y0, y1)
    if quadrant == 1:
        return -_sin_kernel(y0, y1, True)
    if quadrant == 2:
        return -_cos_kernel(y0, y1)
    return _sin_kernel(y0, y1, True)


def tan(x: float) -> float:
    """Tangent of x (rad): sin(x) / cos(x)."""
    return sin(x) / cos(x)


# --- atan, atan2 (fdlibm s_atan.c, e_atan2.c) ---------------------------------------
_ATAN_HI = (_h("0x1.dac670561bb4fp-2"), _h("0x1.921fb54442d18p-1"),
            _h("0x1.f730bd281f69bp-1"), _h("0x1.921fb54442d18p+0"))
_ATAN_LO = (_h("0x1.a2b7f222f65e2p-56"), _h("0x1.1a62633145c07p-55"),
            _h("0x1.007887af0cbbdp-56"), _h("0x1.1a62633145c07p-54"))
_AT = (_h("0x1.555555555550dp-2"), _h("-0x1.999999998ebc4p-3"), _h("0x1.24924920083ffp-3"),
       _h("-0x1.c71c6fe231671p-4"), _h("0x1.745cdc54c206ep-4"), _h("-0x1.3b0f2af749a6dp-4"),
       _h("0x1.10d66a0d03d51p-4"), _h("-0x1.dde2d52defd9ap-5"), _h("0x1.97b4b24760debp-5"),
       _h("-0x1.2b4442c6a6c2fp-5"), _h("0x1.0ad3ae322da11p-6"))
_PI = _h("0x1.921fb54442d18p+1")
_PI_LO = _h("0x1.1a62633145c07p-53")
_PIO2 = _ATAN_HI[3]


def atan(x: float) -> float:
    """Arc tangent of x, in [-pi/2, pi/2]."""
    if x != x:
        return x
    ax = abs(x)
    negative = x < 0.0
    if ax >= _h("0x1p66"):
        return -_PIO2 if negative else _PIO2
    if ax < 0.4375:
        if ax < _h("0x1p-27"):
            return x
        index = -1
    else:
        x = ax
        if ax < 1.1875:
            if ax < 0.6875:
                index, x = 0, (2.0 * x - 1.0) / (2.0 + x)
            else:
                index, x = 1, (x - 1.0) / (x + 1.0)
        elif ax < 2.4375:
            index, x = 2, (x - 1.5) / (1.0 + 1.5 * x)
        else:
            index, x = 3, -1.0 / x
    z = x * x
    w = z * z
    s1 = z * (_AT[0] + w * (_AT[2] + w * (_AT[4] + w * (_AT[6] + w * (_AT[8] + w * _AT[10])))))
    s2 = w * (_AT[1] + w * (_AT[3] + w * (_AT[5] + w * (_AT[7] + w * _AT[9]))))
    if index < 0:
        return x - x * (s1 + s2)
    z = _ATAN_HI[index] - (x * (s1 + s2) - _ATAN_LO[index] - x)
    return -z if negative else z


def atan2(y: float, x: float) -> float:
    """The angle of the point (x, y), in [-pi, pi]."""
    if x != x or y != y:
        return x + y
    if x == 1.0:
        return atan(y)
    y_negative = math.copysign(1.0, y) < 0.0
    x_negative = math.copysign(1.0, x) < 0.0
    if y == 0.0:
        if not x_negative:
            return y  # atan2(+-0, +anything) = +-0
        return -_PI if y_negative else _PI
    if x == 0.0:
        return -_PIO2 if y_negative else _PIO2
    if abs(x) == math.inf:
        if abs(y) == math.inf:
            z = 3.0 * _PI / 4.0 if x_negative else _PI / 4.0
        else:
            z = _PI if x_negative else 0.0
        return -z if y_negative else z
    if abs(y) == math.inf:
        return -_PIO2 if y_negative else _PIO2
    z = atan(abs(y / x))
    if not x_negative:
        return -z if y_negative else z
    return (z - _PI_LO) - _PI if y_negative else _PI - (z - _PI_LO)
