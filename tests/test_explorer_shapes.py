"""The explorer recovers known synthetic boundaries (docs/sembas.md §3.2, the sanity anchor)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sembas_client import DoneReason, ExplorerConfig, Phase, run
from sembas_client.shapes import Box, Sphere, Union

D = 0.07

#: How close the method gets with each binary-search sample count. With the Rust count
#: (n_iter = 3, the default) the last rotation is pi/4, so a boundary point may sit up to
#: d sin(pi/4) (plus the surface's curvature) from the surface and its chord-normal is
#: coarser; one more sample (the count racebound first used) halves both.
#: (samples, max distance to the surface, mean normal error in degrees, volume rel. error)
ACCURACY = {3: (0.8 * D, 30.0, 0.25), 4: (D / 2, 15.0, 0.10)}
#: Distance bound for the other shapes at the default count.
NEAR = ACCURACY[ExplorerConfig().binary_samples][0]


@pytest.fixture(scope="module", params=sorted(ACCURACY))
def sphere_run(request):
    sphere = Sphere(3, 0.25)
    return request.param, sphere, run(sphere, ExplorerConfig(binary_samples=request.param))


def test_default_adherer_count_is_the_rust_crates():
    assert ExplorerConfig().binary_samples == 3


def test_sphere_boundary_points_lie_near_the_surface(sphere_run):
    samples, sphere, record = sphere_run
    assert len(record.boundary) >= 100
    errors = [sphere.distance_to_surface(h.b) for h in record.boundary]
    assert max(errors) <= ACCURACY[samples][0]


def test_sphere_surface_vectors_are_close_to_radial(sphere_run):
    samples, sphere, record = sphere_run
    angles = [math.degrees(math.acos(np.clip(np.dot(h.n, sphere.normal(h.b)), -1, 1)))
              for h in record.boundary]
    assert np.mean(angles) < ACCURACY[samples][1]
    assert all(abs(np.linalg.norm(h.n) - 1) < 1e-9 for h in record.boundary)


def test_sphere_volume_is_close_to_analytic(sphere_run):
    samples, sphere, record = sphere_run
    assert sphere.volume == pytest.approx(0.0654, abs=1e-4)
    assert record.volume == pytest.approx(sphere.volume, rel=ACCURACY[samples][2])


def test_sphere_spends_the_adherer_count_per_boundary_point(sphere_run):
    """Samples per boundary point in boundary exploration: the adherer count plus what
    lost paths cost (the authors' recorded runs: 3.0-3.3 with n_iter = 3)."""
    samples, _, record = sphere_run
    per_point = record.samples_per_stage["boundary_exploration"] / len(record.boundary)
    assert samples - 0.1 <= per_point < samples + 0.6  # the root comes from surface search


def test_sphere_record_counts_are_consistent(sphere_run):
    _, _, record = sphere_run
    assert sum(record.samples_per_stage.values()) == record.sample_count
    assert len(record.samples_per_boundary_point) == len(record.boundary)
    assert record.phase == Phase.DONE.value
    assert record.done_reason in (DoneReason.BOUNDARY_COMPLETE.value,
                                  DoneReason.BOUNDARY_SATURATED.value)
    assert all(np.all((s.point >= 0) & (s.point <= 1)) for s in record.samples)


def test_boundary_target_count_stops_exploration():
    record = run(Sphere(3, 0.25), ExplorerConfig(boundary_points=40))
    assert len(record.boundary) == 40
    assert record.done_reason == DoneReason.BOUNDARY_COMPLETE.value


def test_cube_boundary_points_lie_on_the_faces():
    cube = Box((0.3,) * 3, (0.7,) * 3)
    record = run(cube, ExplorerConfig())
    assert len(record.boundary) >= 100
    assert max(cube.distance_to_surface(h.b) for h in record.boundary) <= NEAR
    # Halfspaces overhang at the cube's edges and corners (1-NN planes), so the
    # estimate is high; it must still be the right order of magnitude.
    assert 0.5 * cube.volume < record.volume < 2.0 * cube.volume


def test_union_of_two_spheres_is_walked_across_both_lobes():
    s1 = Sphere(3, 0.2, (0.35, 0.5, 0.5))
    s2 = Sphere(3, 0.2, (0.65, 0.5, 0.5))
    shape = Union((s1, s2))
    record = run(shape, ExplorerConfig())
    points = np.array([h.b for h in record.boundary])
    assert max(shape.distance_to_surface(p) for p in points) <= NEAR
    assert (points[:, 0] < 0.4).any() and (points[:, 0] > 0.6).any()
    # Union volume by inclusion-exclusion of two spheres at centre distance 0.3.
    r, c = 0.2, 0.3
    lens = math.pi * (4 * r + c) * (2 * r - c) ** 2 / 12
    exact = 2 * s1.volume - lens
    assert record.volume == pytest.approx(exact, rel=0.25)


def test_ten_dimensional_sphere_terminates_with_points_on_the_surface():
    sphere = Sphere(10, 0.25)
    config = ExplorerConfig(dims=10, global_initial_points=((0.5,) * 10,))
    record = run(sphere, config)
    assert record.phase == Phase.DONE.value
    assert len(record.boundary) == config.boundary_points
    assert max(sphere.distance_to_surface(h.b) for h in record.boundary) <= NEAR


def test_whole_space_in_mode_gives_volume_one_and_no_boundary():
    record = run(lambda p: True, ExplorerConfig())
    assert record.volume == 1.0
    assert record.boundary == ()
    assert record.done_reason == DoneReason.ALL_TARGET.value
    assert record.samples_per_stage["global_search"] == 500


def test_nothing_in_mode_gives_volume_zero_and_no_boundary():
    record = run(lambda p: False, ExplorerConfig(max_global_samples=200))
    assert record.volume == 0.0
    assert record.boundary == ()
    assert record.done_reason == DoneReason.NO_TARGET.value
    assert record.sample_count == 200


def test_constant_adherer_also_recovers_the_sphere():
    sphere = Sphere(3, 0.25)
    record = run(sphere, ExplorerConfig(adherer="constant", boundary_points=60))
    assert len(record.boundary) == 60
    assert max(sphere.distance_to_surface(h.b) for h in record.boundary) <= D / 2


@pytest.mark.parametrize("sampler", ["sobol", "halton"])
def test_quasi_random_global_search_finds_the_sphere(sampler):
    record = run(Sphere(3, 0.25), ExplorerConfig(global_sampler=sampler, boundary_points=30))
    assert len(record.boundary) == 30
