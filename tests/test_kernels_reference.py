"""Every C kernel equals its reference implementation bit for bit (planners.kernels).

For each function of ``planners._kernels`` and ``sim._kernels``: random valid inputs
(hypothesis), the C and the reference (``racebound.planners._reference``, ``racebound.sim._reference``)
filling fresh outputs, compared as bytes (so -0.0, NaN payloads and the last bit count).
Then whole races on both kernel sets, which must be equal records. A kernel added to one
module and not the other, or without a strategy here, fails the first test.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import Any, Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racebound import sim
from racebound.planners import _reference as planners_reference
from racebound.planners import kernels
from racebound.sim import _reference as sim_reference
from racebound.sim import DEFAULT_CONFIG
from racebound.sim import kernels as sim_kernels  # noqa: F401 -- loads both packages' kernels

try:
    from racebound.planners import _kernels as planners_c
    from racebound.sim import _kernels as sim_c
except ImportError:  # an install without a C compiler: the references run alone
    planners_c = sim_c = None  # type: ignore[assignment]

needs_c = pytest.mark.skipif(
    planners_c is None or sim_c is None,
    reason="the C kernels are not built here (an install without a C compiler); install "
           "racebound with gcc and Python's headers (python3-dev) to compare them with "
           "their references")

LAP_FROM, LAP_TO = DEFAULT_CONFIG.lap_from, DEFAULT_CONFIG.lap_to
finite = st.floats(-60.0, 60.0, allow_nan=False, allow_infinity=False)


def _paths(draw: Any, k: int, t: int, wild: bool) -> np.ndarray:
    """K paths of T points round the track (or anywhere, some exactly on an axis)."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if wild:
        pts = rng.uniform(-45, 45, (k, t, 2))
        pts[rng.random((k, t)) < 0.05] = 0.0  # the origin, and points on the axes
        pts[..., 1][rng.random((k, t)) < 0.1] = 0.0
        return pts
    angle = rng.uniform(0, 2 * math.pi) + np.cumsum(rng.uniform(-0.3, 0.6, (k, t)), axis=1)
    r = rng.uniform(20, 45, (k, t))
    return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=-1)


@st.composite
def rollout_args(draw: Any) -> tuple[Any, ...]:
    k, steps = draw(st.integers(0, 9)), draw(st.integers(0, 60))
    state = np.array([draw(finite), draw(finite), draw(st.floats(0, 3)),
                      draw(st.floats(-20, 20)), draw(st.floats(-0.05, 0.05))])
    accel = np.array(draw(st.lists(st.floats(-1, 1), min_size=k, max_size=k)))
    delta = np.array(draw(st.lists(st.floats(-0.5, 0.5), min_size=k, max_size=k)))
    l_r, l_f = draw(st.floats(0.01, 2)), draw(st.floats(0, 2))
    return (state, accel.reshape(k), delta.reshape(k), draw(st.floats(0, 5)), steps,
            draw(st.floats(0.001, 0.2)), l_r, l_f, np.empty((k, steps, 2)),
            np.empty((k, steps)), np.empty((k, 5)))


@st.composite
def total_angles_args(draw: Any) -> tuple[Any, ...]:
    k, t, every = draw(st.integers(0, 9)), draw(st.integers(1, 60)), draw(st.booleans())
    pts = _paths(draw, k, t, draw(st.booleans()))
    cols = t if every else 1
    return (pts, draw(st.floats(0, 2 * math.pi, exclude_max=True)), draw(st.integers(-3, 5)),
            LAP_FROM, LAP_TO, every, np.empty((k, cols)), np.empty((k, cols), dtype=np.int64))


@st.composite
def angle_span_args(draw: Any) -> tuple[Any, ...]:
    k, t = draw(st.integers(0, 9)), draw(st.integers(1, 60))
    pts = _paths(draw, k, t, draw(st.booleans()))
    return (pts, draw(st.floats(0, 2 * math.pi, exclude_max=True)), draw(st.integers(0, 5)),
            np.empty(k))


def _footprint_pairs(draw: Any, s: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    return (rng.uniform(-4, 4, (s, 2)), rng.uniform(-7, 7, s), rng.uniform(-4, 4, (s, 2)),
            rng.uniform(-7, 7, s))


@st.composite
def footprints_touch_args(draw: Any) -> tuple[Any, ...]:
    ca, ha, cb, hb = _footprint_pairs(draw, 1)
    return (*ca[0].tolist(), float(ha[0]), *cb[0].tolist(), float(hb[0]),
            draw(st.floats(0, 6)), draw(st.floats(0, 3)))


@st.composite
def rectangles_intersect_args(draw: Any) -> tuple[Any, ...]:
    s = draw(st.integers(0, 40))
    ca, ha, cb, hb = _footprint_pairs(draw, s)
    return ca, ha, cb, hb, draw(st.floats(0, 6)), draw(st.floats(0, 3)), np.empty(s, dtype=bool)


@st.composite
def execute_args(draw: Any) -> tuple[Any, ...]:
    n = draw(st.integers(1, 60))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    start = rng.uniform(0, 2 * math.pi)
    angle_a = start + np.cumsum(rng.uniform(-0.02, 0.06, n))
    angle_d = start + draw(st.floats(-0.3, 0.3)) + np.cumsum(rng.uniform(-0.02, 0.06, n))
    r_a, r_d = rng.uniform(22, 43, n), rng.uniform(22, 43, n)
    if draw(st.booleans()):  # the cars side by side: footprints touch now and then
        angle_d, r_d = angle_a + rng.uniform(-0.1, 0.1, n), r_a + rng.uniform(-3, 3, n)
    path_a = np.stack([r_a * np.cos(angle_a), r_a * np.sin(angle_a)], axis=-1)
    path_d = np.stack([r_d * np.cos(angle_d), r_d * np.sin(angle_d)], axis=-1)
    head_a, head_d = angle_a + math.pi / 2, angle_d + math.pi / 2
    return (path_a, head_a, path_d, head_d, float(np.mod(start, 2 * math.pi)),
            draw(st.integers(0, 3)), float(np.mod(start + 0.05, 2 * math.pi)),
            draw(st.integers(0, 3)), draw(st.booleans()), draw(st.booleans()), LAP_FROM,
            LAP_TO, 25.0, 40.0, draw(st.floats(0, 6)), draw(st.floats(0, 3)))


@st.composite
def min_pair_distances_args(draw: Any) -> tuple[Any, ...]:
    n, m = draw(st.integers(0, 9)), draw(st.integers(0, 9))
    t1, t2 = draw(st.integers(1, 60)), draw(st.integers(1, 60))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    spread = draw(st.sampled_from([1.0, 5.0, 30.0]))
    own = rng.uniform(-spread, spread, (n, t1, 2)).cumsum(axis=1) / 10
    opp = rng.uniform(-spread, spread, (m, t2, 2)).cumsum(axis=1) / 10
    cutoff = draw(st.sampled_from([math.inf, 0.0, 0.5, 4.5, 50.0]))
    return own, opp, cutoff, draw(st.integers(1, 70)), np.empty((n, m))


@st.composite
def cost_args(draw: Any, radial: bool) -> tuple[Any, ...]:
    n, m, t = draw(st.integers(0, 9)), draw(st.integers(0, 9)), draw(st.integers(0, 60))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    own = rng.uniform(-45, 45, (n, t, 2))
    own_p, opp_p = rng.uniform(0, 20, n), rng.uniform(0, 20, m)
    dist = rng.uniform(0, 10, (n, m))
    dist[rng.random((n, m)) < 0.1] = 4.5  # exactly at the range
    if radial:
        constants: tuple[Any, ...] = (32.5, draw(st.floats(0.5, 30)), draw(st.floats(0.5, 10)),
                                      draw(st.booleans()))
    else:
        constants = (25.0, 40.0, draw(st.floats(0.5, 10)), draw(st.floats(0.5, 10)))
    return (own, own_p, opp_p, dist, *constants, np.empty((3, n, m)))


@st.composite
def fixed_math_args(draw: Any) -> tuple[Any, ...]:
    n = draw(st.integers(0, 200))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = draw(st.sampled_from([1e-9, 1.0, 10.0, 800.0, 1e5]))
    x, y = rng.uniform(-scale, scale, n), rng.uniform(-scale, scale, n)
    name = draw(st.sampled_from(["exp", "sin", "cos", "tan", "atan", "atan2"]))
    return name, x, y, np.empty(n)


def _tensor(rng: np.random.Generator, shape: tuple[int, ...], ties: bool) -> np.ndarray:
    """Random costs; with ties, few distinct values (as the authors' rounding makes), some
    zeros of either sign."""
    if ties:
        values = rng.integers(-3, 4, shape) * rng.choice([0.25, 1.0, 1e-5])
        values[rng.random(shape) < 0.1] = -0.0
        return values.astype(np.float64)
    return rng.uniform(-5, 5, shape) * 10.0 ** rng.integers(-6, 4, shape)


def _some_non_finite(rng: np.random.Generator, array: np.ndarray) -> np.ndarray:
    if array.size and rng.random() < 0.08:  # now and then an inf or a NaN
        array.reshape(-1)[rng.integers(array.size)] = rng.choice([math.inf, -math.inf,
                                                                  math.nan])
    return array


@st.composite
def round_objectives_args(draw: Any) -> tuple[Any, ...]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    g, n, m = draw(st.integers(0, 4)), draw(st.integers(0, 9)), draw(st.integers(0, 9))
    costs = rng.uniform(-50, 50, (g, n, m)) * 10.0 ** rng.integers(-8, 8, (g, n, m))
    halves = rng.random((g, n, m)) < 0.2  # exactly halfway at 3 and 5 decimals
    costs[halves] = (rng.integers(-10**6, 10**6, int(halves.sum())) + 0.5) / 1000.0
    costs = _some_non_finite(rng, costs)
    r = draw(st.integers(0, 4)) if g else 0
    pairs = np.array([[draw(st.integers(0, g - 1)), draw(st.integers(-3, 12))]
                      for _ in range(r)], dtype=np.int64).reshape(r, 2)
    return costs, pairs


@st.composite
def composite_args(draw: Any) -> tuple[Any, ...]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    g, n, m = draw(st.integers(1, 4)), draw(st.integers(1, 9)), draw(st.integers(1, 9))
    costs = _some_non_finite(rng, _tensor(rng, (g, n, m), draw(st.booleans())))
    weights = np.array(draw(st.lists(st.sampled_from([0.0, 0.25, 1.0, 0.3, 7.5]), min_size=g,
                                     max_size=g)))
    return costs, weights, np.empty((n, m))


@st.composite
def authors_vector_decide_args(draw: Any) -> tuple[Any, ...]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    g, n = draw(st.integers(1, 4)), draw(st.integers(1, 9))
    ties = draw(st.booleans())
    costs = _tensor(rng, (g, n, n), ties)
    if draw(st.booleans()):  # a race's progress: the opponent's minus the own, per column
        costs[0] = rng.uniform(0, 1, n)[None, :] - rng.uniform(0, 1, n)[:, None]
    d2 = _tensor(rng, (n, n), ties)
    if draw(st.booleans()):  # one low column: the security column, every target feasible
        d2 = rng.uniform(1, 2, (n, n))
        d2[:, rng.integers(n)] = rng.uniform(0, 0.5, n)
    d2 = _some_non_finite(rng, d2)
    weights = np.array(draw(st.lists(st.sampled_from([0.0, 0.25, 1.0]), min_size=g,
                                     max_size=g)))
    eps = draw(st.sampled_from([1e-6, 0.01, 0.5]))
    return _some_non_finite(rng, costs), d2, weights, eps, np.empty((n, n))


@st.composite
def race_round_args(draw: Any) -> tuple[Any, ...]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    k, t = draw(st.integers(1, 9)), draw(st.integers(1, 60))
    states = []
    for _ in range(2):
        angle, r = rng.uniform(0, 2 * math.pi), rng.uniform(24, 41)
        states.append(np.array([r * math.cos(angle), r * math.sin(angle), rng.uniform(0, 2.5),
                                angle + math.pi / 2 + rng.uniform(-0.1, 0.1),
                                rng.uniform(-0.01, 0.01)]))
    if draw(st.booleans()):  # side by side: the proximity costs are not all zero
        states[1][:2] = states[0][:2] + rng.uniform(-3, 3, 2)
    accel = rng.choice([-0.3, 0.0, 0.3], k)
    delta = rng.choice([-0.0175, 0.0, 0.0175, 0.3], k)
    r = draw(st.integers(0, 3))
    pairs = np.array([[draw(st.integers(0, 2)), draw(st.integers(-1, 6))] for _ in range(r)],
                     dtype=np.int64).reshape(r, 2)
    structure = draw(st.sampled_from(["radial", "linear"]))
    constants = ((32.5, draw(st.floats(0.5, 30)), draw(st.floats(0.5, 10)), 0.0,
                  draw(st.booleans())) if structure == "radial" else
                 (25.0, 40.0, draw(st.floats(0.5, 10)), draw(st.floats(0.5, 10)), False))
    return (states[0], states[1], accel, delta, draw(st.floats(0, 3)), draw(st.floats(0, 3)),
            draw(st.floats(0.001, 0.2)), draw(st.floats(0.01, 2)), draw(st.floats(0, 2)),
            draw(st.floats(0, 2 * math.pi, exclude_max=True)), draw(st.integers(-2, 4)),
            draw(st.floats(0, 2 * math.pi, exclude_max=True)), draw(st.integers(-2, 4)),
            draw(st.booleans()), LAP_FROM, LAP_TO, draw(st.integers(-1, 6)), draw(st.booleans()),
            draw(st.booleans()), structure, *constants,
            draw(st.sampled_from([0.0, 4.5, 50.0, math.inf])), draw(st.integers(1, 70)), pairs,
            np.empty((2, k, t, 2)), np.empty((2, k, t)), np.empty((2, k, 5)),
            np.empty((2, 3, k, k)))


#: module -> kernel -> valid-input strategy (every kernel of both modules needs one)
STRATEGIES: dict[str, dict[str, Callable[[], st.SearchStrategy[Any]]]] = {
    "planners": {"min_pair_distances": min_pair_distances_args,
                 "radial": lambda: cost_args(True), "linear": lambda: cost_args(False),
                 "fixed_math": fixed_math_args, "round_objectives": round_objectives_args,
                 "weighted_sum": composite_args, "scalar_decide": composite_args,
                 "authors_vector_decide": authors_vector_decide_args},
    "sim": {"rollout": rollout_args, "total_angles": total_angles_args,
            "angle_span": angle_span_args, "footprints_touch": footprints_touch_args,
            "rectangles_intersect": rectangles_intersect_args, "execute": execute_args,
            "race_round": race_round_args},
}
REFERENCES: dict[str, ModuleType] = {"planners": planners_reference, "sim": sim_reference}
CASES = [(package, name) for package, names in STRATEGIES.items() for name in names]


def _functions(module: ModuleType) -> set[str]:
    return {name for name in dir(module) if not name.startswith("_")
            and callable(getattr(module, name)) and getattr(getattr(module, name),
                                                            "__module__", None) in
            (None, module.__name__)}


@needs_c
@pytest.mark.parametrize("package", ["planners", "sim"])
def test_every_kernel_has_a_reference_and_a_strategy(package: str) -> None:
    compiled = {"planners": planners_c, "sim": sim_c}[package]
    assert _functions(compiled) == _functions(REFERENCES[package]) == set(STRATEGIES[package])


def _fresh(args: tuple[Any, ...]) -> tuple[Any, ...]:
    """The same inputs, with new (uninitialised) outputs: arrays are copied."""
    return tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args)


def _bytes(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, float):
        return ("float", value.hex() if math.isfinite(value) else repr(value),
                math.copysign(1.0, value))
    if isinstance(value, (tuple, list)):
        return (type(value).__name__, tuple(_bytes(v) for v in value))
    return (type(value).__name__, value)


@needs_c
@pytest.mark.parametrize("package, name", CASES)
def test_c_and_reference_agree_bit_for_bit(package: str, name: str) -> None:
    compiled = {"planners": planners_c, "sim": sim_c}[package]

    @settings(max_examples=40, deadline=None)
    @given(args=STRATEGIES[package][name]())
    def check(args: tuple[Any, ...]) -> None:
        c_args, ref_args = _fresh(args), _fresh(args)
        got_c = getattr(compiled, name)(*c_args)
        got_ref = getattr(REFERENCES[package], name)(*ref_args)
        assert _bytes(got_c) == _bytes(got_ref)
        assert [_bytes(a) for a in c_args] == [_bytes(a) for a in ref_args]  # the outputs

    check()


RACES = [("inside_edge", "vector", (1.0, 0.25, 0.25), "radial", "authors"),
         ("close_tail", "vector", (0.5, 1.0, 0.75), "radial", "corrected"),
         ("outside_edge", "scalar", (0.05, 0.6, 0.3), "linear", "authors"),
         ("far_tail", "scalar", (1.0, 0.0, 1.0), "linear", "corrected")]


@needs_c
@pytest.mark.parametrize("scenario, planner, weights, structure, rules", RACES)
def test_a_race_on_the_reference_kernels_is_the_race_on_the_c(scenario: str, planner: str,
                                                                weights: tuple[float, ...],
                                                                structure: str,
                                                                rules: str) -> None:
    with kernels.using("c"):
        on_c = sim.run_race(scenario, planner, weights, structure, rules=rules, features=True)
    with kernels.using("reference"):
        on_reference = sim.run_race(scenario, planner, weights, structure, rules=rules,
                                    features=True)
        assert kernels.in_use() == {"planners": "reference", "sim": "reference"}
    assert on_reference.to_json() == on_c.to_json()


def test_the_kernel_choice_is_checked_and_restored() -> None:
    before = kernels.in_use()
    with pytest.raises(kernels.KernelError, match="unknown kernel set 'fast'"):
        with kernels.using("fast"):
            pass
    assert kernels.in_use() == before
    with kernels.using("reference"):
        assert set(kernels.in_use().values()) == {"reference"}
        assert kernels.summary() == "reference (planners, sim: pure Python, slower)"
    assert kernels.in_use() == before
