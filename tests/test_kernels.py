"""The kernels (sim/_kernels.c, planners/_kernels.c, and their references
sim/_reference.py, planners/_reference.py): equal to independent references, and a
wrong array is a clear Python error, never a bad read or write. Every test runs on both
kernel sets (the C only where it is built)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oracles import brute_force_min_pair_distances
from planners import kernels, min_pair_distances
from sim import DEFAULT_CONFIG, ConfigError
from sim.collision import footprints_touch, rectangles_intersect
from sim.config import VehicleParams
from sim.dynamics import action_table, rollout
from sim.kernels import PLANNERS_KERNELS, SIM_KERNELS
from sim.race import ExecutedRound, execute
from sim.track import point_angle, radius, reference_total_angles, total_angles

LAP_FROM, LAP_TO = DEFAULT_CONFIG.lap_from, DEFAULT_CONFIG.lap_to
NOT_BUILT = ("the C kernels are not built here (an install without a C compiler); install "
             "racebound with gcc and Python's headers (python3-dev) to test them")


@pytest.fixture(autouse=True, params=[kernels.C, kernels.REFERENCE])
def kernel_set(request):
    """Run the test on one kernel set; the modules it calls directly, as planner_kernels
    and sim_kernels."""
    if request.param == kernels.C and (PLANNERS_KERNELS.compiled is None
                                       or SIM_KERNELS.compiled is None):
        pytest.skip(NOT_BUILT)
    with kernels.using(request.param):
        yield SimpleNamespace(planners=PLANNERS_KERNELS.impl, sim=SIM_KERNELS.impl)


def _circuit(seed: int, k: int, t: int) -> np.ndarray:
    """K paths of T points going round the track, some backwards for a while."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * math.pi) + np.cumsum(rng.uniform(-0.3, 0.6, (k, t)), axis=1)
    r = rng.uniform(20, 45, (k, t))
    return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=-1)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 9), t=st.integers(1, 60),
       start_laps=st.integers(0, 3))
def test_total_angles_apply_the_lap_rule_at_every_step(seed, k, t, start_laps):
    points = _circuit(seed, k, t)
    start = float(np.random.default_rng(seed + 1).uniform(0, 2 * math.pi))
    ref = reference_total_angles(points, start, start_laps, LAP_FROM, LAP_TO)
    totals, laps = total_angles(points, start, start_laps, LAP_FROM, LAP_TO)
    assert np.allclose(totals, ref, rtol=0, atol=1e-12)
    assert np.array_equal(laps, np.round((ref - np.mod(ref, 2 * math.pi)) / (2 * math.pi)))
    last, last_laps = total_angles(points, start, start_laps, LAP_FROM, LAP_TO, every_step=False)
    assert np.array_equal(last[:, 0], totals[:, -1]) and np.array_equal(last_laps[:, 0], laps[:, -1])


def _corners(x: float, y: float, h: float, length: float, width: float) -> np.ndarray:
    c, s = math.cos(h), math.sin(h)
    return np.array([[x + c * dl - s * dw, y + s * dl + c * dw]
                     for dl, dw in ((length / 2, width / 2), (-length / 2, width / 2),
                                    (-length / 2, -width / 2), (length / 2, -width / 2))])


def _polygons_intersect(a: np.ndarray, b: np.ndarray) -> bool:
    """Reference for convex quadrilaterals: an edge of one crosses an edge of the other,
    or a corner of one lies inside the other (an algorithm apart from the kernel's)."""
    def cross(o, p, q):
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    def inside(p, poly):
        signs = [cross(poly[i], poly[(i + 1) % 4], p) for i in range(4)]
        return all(s >= 0 for s in signs) or all(s <= 0 for s in signs)

    for i in range(4):
        p1, p2 = a[i], a[(i + 1) % 4]
        for j in range(4):
            q1, q2 = b[j], b[(j + 1) % 4]
            if (cross(p1, p2, q1) * cross(p1, p2, q2) < 0
                    and cross(q1, q2, p1) * cross(q1, q2, p2) < 0):
                return True
    return inside(a[0], b) or inside(b[0], a)


def test_footprints_touch_as_polygons_intersect():
    rng = np.random.default_rng(5)
    length, width = DEFAULT_CONFIG.vehicle.length, DEFAULT_CONFIG.vehicle.width
    centres_a, centres_b = rng.uniform(-4, 4, (3000, 2)), rng.uniform(-4, 4, (3000, 2))
    heads_a, heads_b = rng.uniform(-7, 7, 3000), rng.uniform(-7, 7, 3000)
    want = [_polygons_intersect(_corners(*ca, ha, length, width),
                                _corners(*cb, hb, length, width))
            for ca, cb, ha, hb in zip(centres_a, centres_b, heads_a, heads_b)]
    got = [footprints_touch(*ca, ha, *cb, hb, length, width)
           for ca, cb, ha, hb in zip(centres_a, centres_b, heads_a, heads_b)]
    assert got == want and 0.2 < np.mean(want) < 0.8
    # the vectorised form, fed strided views: the same answers
    both = np.hstack([centres_a, centres_b])
    assert rectangles_intersect(both[:, :2], heads_a, both[:, 2:], heads_b, length,
                                width).tolist() == want


def test_kernels_take_views_and_lists_through_their_wrappers():
    acc, steer = action_table(DEFAULT_CONFIG)
    state = np.array([0.0, 32.5, 0.5, math.pi, 0.0])
    a = rollout(state, acc, steer, 2.25, 50, 0.05, DEFAULT_CONFIG.vehicle)
    b = rollout(list(state), acc[::-1][::-1].tolist(), np.repeat(steer, 2)[::2], 2.25, 50, 0.05,
                DEFAULT_CONFIG.vehicle)
    assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ('points', 'headings', 'final'))
    own = np.asfortranarray(a.points[:4])
    assert np.array_equal(min_pair_distances(own, a.points[4:]),
                          min_pair_distances(a.points[:4].copy(), a.points[4:].copy()))
    # any chunk length, up to one chunk per candidate, gives the exact distances
    for chunk in (1, 7, 50, 2**62):
        assert np.array_equal(min_pair_distances(own, a.points[4:], chunk=chunk),
                              brute_force_min_pair_distances(own, a.points[4:]))


def test_empty_inputs_give_empty_outputs():
    acc = np.empty(0)
    roll = rollout(np.zeros(5), acc, acc, 2.0, 50, 0.05, DEFAULT_CONFIG.vehicle)
    assert roll.points.shape == (0, 50, 2) and roll.final.shape == (0, 5)
    assert min_pair_distances(np.empty((0, 5, 2)), np.ones((3, 5, 2))).shape == (0, 3)
    totals, laps = total_angles(np.empty((0, 4, 2)), 0.0, 0, LAP_FROM, LAP_TO)
    assert totals.shape == laps.shape == (0, 4)
    totals, laps = total_angles(np.empty((0, 0, 2)), 0.0, 0, LAP_FROM, LAP_TO, every_step=False)
    assert totals.shape == laps.shape == (0, 1)
    # no pair to measure: nothing is allocated, however many candidates the other side has
    assert min_pair_distances(np.empty((2**58, 0, 2)), np.empty((0, 3, 2))).shape == (2**58, 0)


def test_a_car_without_a_rear_axle_distance_is_refused():
    # the heading changes by (v / l_r) sin(beta) dt
    for bad in ({"l_r": 0.0}, {"l_f": -0.1}, {"length": float("nan")}):
        with pytest.raises(ConfigError, match="vehicle: .* l_r > 0"):
            VehicleParams(**bad)


def _rollout_args(**change):
    k = 3
    args = {"state": np.zeros(5), "accel": np.zeros(k), "delta": np.zeros(k), "v_max": 2.0,
            "steps": 10, "dt": 0.05, "l_r": 0.1, "l_f": 0.1, "points": np.empty((k, 10, 2)),
            "headings": np.empty((k, 10)), "final": np.empty((k, 5))}
    args.update(change)
    return tuple(args.values())


@pytest.mark.parametrize("change, error, message", [
    ({"state": np.zeros(5, dtype=np.int64)}, TypeError, "state: expected a 1-d float64 array"),
    ({"state": np.zeros(4)}, ValueError, "state: axis 0 has length 4, expected 5"),
    ({"accel": np.zeros((3, 1))}, TypeError, "accel: expected a 1-d float64 array, got 2-d"),
    ({"delta": np.zeros(2)}, ValueError, "delta: axis 0 has length 2, expected 3"),
    ({"delta": np.zeros(6)[::2]}, TypeError, "delta: expected a C-contiguous float64 array"),
    ({"points": np.empty((3, 9, 2))}, ValueError, "points: axis 1 has length 9, expected 10"),
    ({"final": np.empty((3, 5), dtype=np.float32)}, TypeError, "final: expected a 2-d float64"),
    ({"steps": -1}, ValueError, "steps: -1 is negative"),
    ({"headings": [[0.0] * 10] * 3}, TypeError, "headings: expected a C-contiguous, writable"),
])
def test_a_wrong_array_is_a_clear_error_naming_it(change, error, message, kernel_set):
    with pytest.raises(error, match=message.replace("(", r"\(")):
        kernel_set.sim.rollout(*_rollout_args(**change))


def test_outputs_must_be_writable_and_the_shapes_agree(kernel_set):
    planner_kernels, sim_kernels = kernel_set.planners, kernel_set.sim
    frozen = np.empty((3, 5))
    frozen.flags.writeable = False
    with pytest.raises(TypeError, match="final: expected a C-contiguous, writable float64"):
        sim_kernels.rollout(*_rollout_args(final=frozen))
    with pytest.raises(ValueError, match="out: axis 1 has length 2, expected 3"):
        planner_kernels.min_pair_distances(np.ones((2, 4, 2)), np.ones((3, 4, 2)), 1.0, 10,
                                           np.empty((2, 2)))
    with pytest.raises(ValueError, match="chunk: 0 is not positive"):
        planner_kernels.min_pair_distances(np.ones((2, 4, 2)), np.ones((3, 4, 2)), 1.0, 0,
                                           np.empty((2, 3)))
    with pytest.raises(ValueError, match="a candidate has no points"):
        planner_kernels.min_pair_distances(np.ones((2, 0, 2)), np.ones((3, 4, 2)), 1.0, 10,
                                           np.empty((2, 3)))
    with pytest.raises(ValueError, match="dist: axis 0 has length 1, expected 2"):
        planner_kernels.radial(np.ones((2, 4, 2)), np.ones(2), np.ones(3), np.ones((1, 3)),
                               32.5, 20.5, 4.5, False, np.empty((3, 2, 3)))
    with pytest.raises(TypeError, match="out: expected a 1-d bool array, got 1-d of format .d."):
        sim_kernels.rectangles_intersect(np.ones((2, 2)), np.ones(2), np.ones((2, 2)),
                                         np.ones(2), 4.0, 2.0, np.empty(2))
    with pytest.raises(ValueError, match="at least one step"):
        sim_kernels.execute(np.empty((0, 2)), np.empty(0), np.empty((0, 2)), np.empty(0), 0.0,
                            0, 0.0, 0, False, False, LAP_FROM, LAP_TO, 25.0, 40.0, 4.0, 2.0)
    with pytest.raises(ValueError, match="no position to take the last angle of"):
        total_angles(np.empty((2, 0, 2)), 0.0, 0, LAP_FROM, LAP_TO, every_step=False)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60), laps=st.integers(0, 3),
       ahead=st.booleans(), touching=st.booleans(), side_by_side=st.booleans())
def test_execute_is_what_the_other_kernels_say_step_by_step(seed, n, laps, ahead, touching,
                                                           side_by_side):
    """The executed round's 18 fields, from total_angles, rectangles_intersect and the
    track's radius (an oracle of its own for execute)."""
    rng = np.random.default_rng(seed)
    start = float(rng.uniform(0, 2 * math.pi))
    angle_a = start + np.cumsum(rng.uniform(-0.02, 0.06, n))
    angle_d = start + rng.uniform(-0.3, 0.3) + np.cumsum(rng.uniform(-0.02, 0.06, n))
    r_a, r_d = rng.uniform(22, 43, n), rng.uniform(22, 43, n)
    if side_by_side:
        angle_d, r_d = angle_a + rng.uniform(-0.1, 0.1, n), r_a + rng.uniform(-3, 3, n)
    pa = np.stack([r_a * np.cos(angle_a), r_a * np.sin(angle_a)], axis=-1)
    pd = np.stack([r_d * np.cos(angle_d), r_d * np.sin(angle_d)], axis=-1)
    ha, hd = angle_a + math.pi / 2, angle_d + math.pi / 2
    start_a, start_d = start % (2 * math.pi), (start + 0.05) % (2 * math.pi)
    length, width, r_in, r_out = 4.0, 2.0, 25.0, 40.0
    done = execute(pa, ha, pd, hd, start_a, laps, start_d, laps + 1, ahead, touching,
                   LAP_FROM, LAP_TO, r_in, r_out, length, width)
    assert isinstance(done, ExecutedRound) and len(done) == 18
    tot_a, lap_a = total_angles(pa[None], start_a, laps, LAP_FROM, LAP_TO)
    tot_d, lap_d = total_angles(pd[None], start_d, laps + 1, LAP_FROM, LAP_TO)
    now = tot_a[0] > tot_d[0]
    before = np.concatenate([[ahead], now[:-1]])
    changed = now & ~before
    r = radius(pa)
    gaps = np.sqrt((pa[:, 0] - pd[:, 0]) ** 2 + (pa[:, 1] - pd[:, 1]) ** 2)
    touch = rectangles_intersect(pa, ha, pd, hd, length, width)
    touch &= gaps <= math.sqrt(length * length + width * width)
    onset = touch & ~np.concatenate([[touching], touch[:-1]])
    want = ExecutedRound(
        ahead_any=bool(now.any()), off_track=bool(((r < r_in) | (r > r_out)).any()),
        min_gap=float(gaps.min()), touched=bool(touch.any()), changes=int(changed.sum()),
        first_step_changed=bool(changed[0]), ahead_last=bool(now[-1]),
        onsets=int(onset.sum()), first_step_onset=bool(onset[0]),
        touching_last=bool(touch[-1]), total_a=float(tot_a[0, -1]), laps_a=int(lap_a[0, -1]),
        angle_a=float(tot_a[0, -1] - 2 * math.pi * lap_a[0, -1]),
        total_d=float(tot_d[0, -1]), laps_d=int(lap_d[0, -1]),
        angle_d=float(tot_d[0, -1] - 2 * math.pi * lap_d[0, -1]),
        first_angle_d=point_angle(*pd[0].tolist()), first_laps_d=int(lap_d[0, 0]))
    assert done == want
