"""Each method stage on its own: rotation maths, search, adherers, mesh, volume."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sembas_client import (
    BinarySearchAdherer,
    BoundaryLost,
    ConstantAdherer,
    Envelope,
    FoundBoundary,
    Halfspace,
    OutOfDomain,
    Searching,
    compare_envelopes,
    estimate_volume,
)
from sembas_client.adherers import BinarySearchAdhererFactory
from sembas_client.geometry import Span, basis_aligned_with, cardinal_directions, rotation_matrix
from sembas_client.global_search import GlobalSearch, global_sample_points
from sembas_client.mesh import MeshExplorer
from sembas_client.structs import BoundaryPair, OutOfMode, WithinMode
from sembas_client.surface_search import BisectionSurfaceSearch

finite = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def plane_pairs(draw):
    dims = draw(st.integers(2, 10))
    u = np.array(draw(st.lists(finite, min_size=dims, max_size=dims)))
    v = np.array(draw(st.lists(finite, min_size=dims, max_size=dims)))
    if np.linalg.norm(u) < 1e-3:
        u[0] = 1.0
    w = v - np.dot(v, u) / np.dot(u, u) * u
    if np.linalg.norm(w) < 1e-3:
        w = np.zeros(dims)
        k = int(np.argmin(np.abs(u)))
        w[k] = 1.0
    return u, w


@given(plane_pairs(), st.floats(-2 * math.pi, 2 * math.pi))
def test_rotation_is_orthogonal_with_unit_determinant(pair, theta):
    span = Span(*pair)
    r = span.matrix(theta)
    assert np.allclose(r @ r.T, np.eye(r.shape[0]), atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-9)


@given(plane_pairs(), st.floats(0.01, math.pi - 0.01))
def test_rotation_turns_w_toward_u_by_theta_and_leaves_the_rest(pair, theta):
    span = Span(*pair)
    u, w = span.u, span.w
    rw = span.matrix(theta) @ w
    assert np.allclose(rw, math.sin(theta) * u + math.cos(theta) * w, atol=1e-9)
    assert math.acos(np.clip(np.dot(rw, u), -1, 1)) == pytest.approx(abs(math.pi / 2 - theta),
                                                                       abs=1e-7)
    # Vectors orthogonal to the plane are fixed; the vector form matches the matrix.
    x = np.random.default_rng(0).normal(size=u.shape[0])
    x_perp = x - np.dot(x, u) * u - np.dot(x, w) * w
    assert np.allclose(span.matrix(theta) @ x_perp, x_perp, atol=1e-9)
    assert np.allclose(span.rotate(x, theta), span.matrix(theta) @ x, atol=1e-9)


@given(st.integers(2, 10).flatmap(
    lambda n: st.lists(finite, min_size=n, max_size=n)))
def test_aligned_basis_maps_e1_onto_n_and_cardinals_are_orthogonal(values):
    n = np.array(values)
    if np.linalg.norm(n) < 1e-3:
        n[0] = -1.0
    n = n / np.linalg.norm(n)
    basis = basis_aligned_with(n)
    assert np.allclose(basis[:, 0], n, atol=1e-9)
    assert np.allclose(basis.T @ basis, np.eye(n.shape[0]), atol=1e-9)
    dirs = cardinal_directions(n)
    assert len(dirs) == 2 * (n.shape[0] - 1)
    assert all(abs(np.dot(d, n)) < 1e-9 and abs(np.linalg.norm(d) - 1) < 1e-9 for d in dirs)


def test_rotation_matrix_of_quarter_turn_in_the_xy_plane():
    r = rotation_matrix(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), math.pi / 2)
    assert np.allclose(r @ [0, 1, 0], [1, 0, 0])
    assert np.allclose(r @ [1, 0, 0], [0, -1, 0])


def half_space_classifier(p):
    return p[0] <= 0.5  # target below x = 0.5, surface vector +x


def test_bisection_stops_within_tolerance_with_the_target_side_kept():
    pair = BoundaryPair(WithinMode(np.array([0.1, 0.3])), OutOfMode(np.array([0.9, 0.3])))
    search = BisectionSurfaceSearch(pair, tolerance=0.07, max_samples=100)
    while isinstance(search.state, Searching):
        search.observe(half_space_classifier(search.sample_next()))
    hs = search.state.halfspace
    assert hs.b[0] <= 0.5 and 0.5 - hs.b[0] <= 0.07
    assert np.allclose(hs.n, [1, 0])
    assert search.samples == 4  # 0.8 -> 0.4 -> 0.2 -> 0.1 -> 0.05


def test_bisection_respects_its_sample_cap():
    pair = BoundaryPair(WithinMode(np.array([0.0, 0.0])), OutOfMode(np.array([1.0, 1.0])))
    search = BisectionSurfaceSearch(pair, tolerance=1e-9, max_samples=5)
    while isinstance(search.state, Searching):
        search.observe(half_space_classifier(search.sample_next()))
    assert search.samples == 5


def run_adherer(adherer, classify):
    while isinstance(adherer.state, Searching):
        adherer.observe(classify(adherer.sample_next()))
    return adherer


@pytest.mark.parametrize("samples,last_angle", [(3, math.pi / 4), (4, math.pi / 8)])
def test_binary_adherer_finds_the_plane_in_its_sample_count(samples, last_angle):
    """n_iter samples in all (the Rust count; 3 by default): the last rotation halves the
    angle samples - 1 times, which bounds the distance to the plane and the normal's
    error."""
    pivot = Halfspace(np.array([0.5, 0.5]), np.array([1.0, 0.0]))
    adherer = run_adherer(BinarySearchAdherer(pivot, np.array([0.0, 0.07]), samples=samples),
                          half_space_classifier)
    assert adherer.samples == samples
    assert isinstance(adherer.state, FoundBoundary)
    hs = adherer.state.halfspace
    assert 0.5 - hs.b[0] <= 0.07 * math.sin(last_angle) + 1e-12
    assert math.degrees(math.acos(hs.n[0])) < math.degrees(last_angle) + 0.5
    assert BinarySearchAdherer(pivot, np.array([0.0, 0.07])).samples == 0  # nothing taken yet


def test_binary_adherer_loses_a_boundary_it_cannot_see():
    pivot = Halfspace(np.array([0.5, 0.5]), np.array([1.0, 0.0]))
    with pytest.raises(BoundaryLost):
        run_adherer(BinarySearchAdherer(pivot, np.array([0.0, 0.07])), lambda p: True)


def test_adherer_raises_out_of_domain_instead_of_sampling_outside():
    pivot = Halfspace(np.array([0.5, 0.98]), np.array([1.0, 0.0]))
    with pytest.raises(OutOfDomain):
        BinarySearchAdherer(pivot, np.array([0.0, 0.07])).sample_next()


def test_constant_adherer_stops_at_the_first_class_flip():
    pivot = Halfspace(np.array([0.5, 0.5]), np.array([1.0, 0.0]))
    adherer = run_adherer(ConstantAdherer(pivot, np.array([0.0, 0.07]), math.radians(5)),
                          half_space_classifier)
    hs = adherer.state.halfspace
    assert half_space_classifier(hs.b)
    assert 0.5 - hs.b[0] <= 0.07 * math.sin(math.radians(5)) + 1e-12
    with pytest.raises(BoundaryLost):
        run_adherer(ConstantAdherer(pivot, np.array([0.0, 0.07]), 0.5), lambda p: False)


def test_mesh_skips_paths_that_land_near_known_boundary_points():
    mesh = MeshExplorer(2, 0.07, 0.056, BinarySearchAdhererFactory())
    mesh.add(Halfspace(np.array([0.5, 0.5]), np.array([1.0, 0.0])))
    assert mesh.queue_length == 2
    mesh.add(Halfspace(np.array([0.5, 0.57]), np.array([1.0, 0.0])))
    first = mesh.next_adherer()
    # halfspace 0's path up lands on halfspace 1 (one jump away): skipped; its path down
    # is the first to run
    assert first is not None and first[0].halfspace_id == 0 and first[0].direction[1] < 0
    assert mesh.skipped == 1


def test_global_search_pairs_the_first_target_and_non_target():
    gs = GlobalSearch(2, 10, initial=[(0.1, 0.1), (0.2, 0.2), (0.9, 0.9)])
    outcomes = [gs.observe(gs.next_point(), c) for c in (True, True, False)]
    assert outcomes[:2] == [None, None]
    assert np.allclose(outcomes[2].t.p, [0.1, 0.1]) and np.allclose(outcomes[2].x.p, [0.9, 0.9])


@pytest.mark.parametrize("sampler", ["uniform", "sobol", "halton"])
def test_global_samples_are_seeded_and_in_the_unit_box(sampler):
    a = global_sample_points(3, 100, sampler, 7)
    assert a.shape == (100, 3) and np.all((a >= 0) & (a <= 1))
    assert np.array_equal(a, global_sample_points(3, 100, sampler, 7))
    assert np.array_equal(global_sample_points(3, 5, "uniform", 42),
                          np.random.default_rng(42).random((5, 3)))


def box_envelope(lo, hi):
    """Six halfspaces of an axis-aligned box in 3-D (k=1 works for a convex box only
    near faces; good enough for points well inside or outside)."""
    bs, ns = [], []
    for axis in range(3):
        for side, value in ((-1, lo[axis]), (1, hi[axis])):
            b = np.array([(lo[i] + hi[i]) / 2 for i in range(3)])
            b[axis] = value
            n = np.zeros(3)
            n[axis] = side
            bs.append(b)
            ns.append(n)
    return Envelope(np.array(bs), np.array(ns))


def plane_envelope(x0, keep_below=True):
    """A wall of halfspaces on the plane x = x0: target where x < x0."""
    grid = np.linspace(0, 1, 11)
    pts = np.array([[x0, y, z] for y in grid for z in grid])
    normal = np.array([1.0, 0, 0]) if keep_below else np.array([-1.0, 0, 0])
    return Envelope(pts, np.tile(normal, (len(pts), 1)))


def test_volume_of_half_spaces_and_their_combinations():
    below_06 = plane_envelope(0.6)
    above_04 = plane_envelope(0.4, keep_below=False)
    m, seed = 20000, 1
    assert estimate_volume(below_06, m, seed) == pytest.approx(0.6, abs=0.02)
    cmp = compare_envelopes(below_06, above_04, m, seed)
    assert cmp.neither == 0.0  # together they cover the whole cube
    assert cmp.both == pytest.approx(0.2, abs=0.02)
    assert cmp.only_a == pytest.approx(0.4, abs=0.02)
    assert cmp.only_b == pytest.approx(0.4, abs=0.02)
    assert cmp.both + cmp.only_a + cmp.only_b + cmp.neither == pytest.approx(1.0)


def test_empty_envelopes_predict_their_default_class():
    assert estimate_volume(Envelope(np.empty((0, 3)), np.empty((0, 3)), True)) == 1.0
    assert estimate_volume(Envelope(np.empty((0, 3)), np.empty((0, 3)), False)) == 0.0


def test_k_nearest_prediction_needs_all_k_halfspaces_behind():
    env = Envelope(np.array([[0.5, 0.5], [0.6, 0.5]]), np.array([[-1.0, 0], [1.0, 0]]),
                   neighbours=2)
    assert env.predict(np.array([[0.55, 0.5], [0.4, 0.5], [0.7, 0.5]])).tolist() == \
        [True, False, False]
