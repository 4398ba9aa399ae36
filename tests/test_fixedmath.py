"""fixedmath: racebound's math functions, accurate to the C library's within 1 ulp (2 for
tan), and in C (planners/fixedmath.h, through planners' ``fixed_math`` kernel) the same
doubles as in Python, bit for bit (tests/test_kernels_reference.py holds that for random
inputs; here: special values and the ranges that matter)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racebound.planners import fixedmath as fm
from racebound.planners import _reference

try:
    from racebound.planners import _kernels as compiled
except ImportError:
    compiled = None  # type: ignore[assignment]

ONE_ARG = {"exp": (fm.exp, math.exp, 1), "sin": (fm.sin, math.sin, 1),
           "cos": (fm.cos, math.cos, 1), "tan": (fm.tan, math.tan, 2),
           "atan": (fm.atan, math.atan, 1)}
finite = st.floats(allow_nan=False, allow_infinity=False)


def _ulps(a: float, b: float) -> float:
    if a == b or (a != a and b != b):
        return 0.0
    return abs(a - b) / math.ulp(max(abs(a), abs(b)))


def _libm(f, x: float) -> float:
    try:
        return f(x)
    except OverflowError:
        return math.inf
    except ValueError:  # sin(inf)
        return math.nan


@pytest.mark.parametrize("name", sorted(ONE_ARG))
@settings(max_examples=400, deadline=None)
@given(x=st.one_of(st.floats(-10.0, 10.0), st.floats(-800.0, 800.0), finite,
                   st.floats(-1e-6, 1e-6)))
def test_within_an_ulp_or_two_of_the_c_library(name: str, x: float) -> None:
    ours, theirs, ulps = ONE_ARG[name]
    if name in ("sin", "cos", "tan") and abs(x) >= fm.REDUCTION_LIMIT:
        # the C library's own, past the reduction (tan: its sin / its cos)
        assert ours(x) == (math.sin(x) / math.cos(x) if name == "tan" else theirs(x))
        return
    if name == "tan" and abs(fm.cos(x)) < 1e-8:
        return  # near a pole the quotient's error grows with 1/cos
    assert _ulps(ours(x), _libm(theirs, x)) <= ulps


@settings(max_examples=1000, deadline=None)
@given(y=st.one_of(finite, st.floats(-50, 50)), x=st.one_of(finite, st.floats(-50, 50)))
def test_atan2_within_an_ulp_of_the_c_library(y: float, x: float) -> None:
    assert _ulps(fm.atan2(y, x), math.atan2(y, x)) <= 1


SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, math.pi / 4, math.pi / 2, math.pi, 2 * math.pi,
           0.4375, 0.6875, 1.1875, 2.4375, 2.0**-27, 2.0**-26, 2.0**66, 709.7, -745.0,
           -745.2, 710.0, 1e-310, math.inf, -math.inf, math.nan, 1.6e6, -1e300]


@pytest.mark.parametrize("x", SPECIAL)
def test_special_values_are_the_c_librarys(x: float) -> None:
    for name, (ours, theirs, _) in ONE_ARG.items():
        got, want = ours(x), _libm(theirs, x)
        assert _ulps(got, want) <= 1 or (name == "tan" and abs(fm.cos(x)) < 1e-8), name
        if want == 0.0 and got == 0.0:
            assert math.copysign(1, got) == math.copysign(1, want), name
    for y in SPECIAL:
        got, want = fm.atan2(y, x), math.atan2(y, x)
        assert _ulps(got, want) <= 1, (y, x)
        if not math.isnan(want):
            assert math.copysign(1, got) == math.copysign(1, want), (y, x)


@pytest.mark.skipif(compiled is None, reason="the C kernels are not built here (an install "
                    "without a C compiler); install racebound with gcc and Python's headers "
                    "(python3-dev) to compare fixedmath's C with its Python")
@pytest.mark.parametrize("name", [*sorted(ONE_ARG), "atan2"])
def test_the_c_is_the_python_on_special_values_and_the_reduction(name: str) -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate([SPECIAL, rng.uniform(-20, 20, 20000),
                        rng.uniform(-2e6, 2e6, 2000), rng.uniform(-800, 800, 2000),
                        np.pi / 2 * np.arange(-40, 40)])  # near multiples of pi/2
    y = rng.permutation(x)
    out_c, out_py = np.empty_like(x), np.empty_like(x)
    compiled.fixed_math(name, x, y, out_c)
    _reference.fixed_math(name, x, y, out_py)
    assert out_c.tobytes() == out_py.tobytes()
    with pytest.raises(ValueError, match="name: no function log"):
        compiled.fixed_math("log", x, y, out_c)
