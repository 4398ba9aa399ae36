"""Ask/tell contract, determinism, resume, config and domain."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from sembas_client import (
    ExplorerConfigError,
    Domain,
    DuplicateTellError,
    ExplorationRecord,
    Explorer,
    ExplorerConfig,
    InvalidClassError,
    Phase,
    StateError,
    UnknownRequestError,
    run,
)
from sembas_client.io import load_record, load_state, save_record, save_state
from sembas_client.shapes import Sphere

SPHERE = Sphere(3, 0.25)
SMALL = ExplorerConfig(boundary_points=60)


def boundary_of(explorer_or_record):
    return np.array([np.concatenate([h.b, h.n]) for h in explorer_or_record.boundary])


def drive(explorer, classify, shuffle_seed=None, max_batch=None):
    rng = random.Random(shuffle_seed)
    while not explorer.done:
        requests = explorer.ask(max_batch)
        if not requests:
            break
        if shuffle_seed is not None:
            rng.shuffle(requests)
        for req in requests:
            explorer.tell(req.id, classify(req.point))
    return explorer


def test_ask_tell_and_sync_driver_give_identical_results():
    record = run(SPHERE, SMALL)
    explorer = drive(Explorer(SMALL), SPHERE.classify)
    assert np.array_equal(boundary_of(record), boundary_of(explorer))
    assert [s.point.tolist() for s in record.samples] == \
        [s.point.tolist() for s in explorer.samples]
    assert record.volume == explorer.volume()


def test_tell_order_does_not_change_the_result():
    config = ExplorerConfig(boundary_points=60, global_batch=16, parallel_paths=4)
    in_order = drive(Explorer(config), SPHERE.classify)
    shuffled = drive(Explorer(config), SPHERE.classify, shuffle_seed=3)
    assert np.array_equal(boundary_of(in_order), boundary_of(shuffled))


def test_global_search_hands_out_a_batch_and_ask_never_repeats():
    explorer = Explorer(ExplorerConfig(global_batch=8))
    first = explorer.ask()
    assert len(first) == 8 and {r.phase for r in first} == {Phase.GLOBAL_SEARCH}
    assert explorer.ask() == []
    assert len({r.id for r in first}) == 8
    assert explorer.status().outstanding == 8


def test_parallel_paths_keep_several_requests_outstanding_in_exploration():
    explorer = Explorer(ExplorerConfig(parallel_paths=4, boundary_points=80))
    while explorer.phase is not Phase.BOUNDARY_EXPLORATION:
        for r in explorer.ask():
            explorer.tell(r.id, SPHERE.classify(r.point))
    # The root's 2(N-1) = 4 cardinal paths are all in flight at once.
    assert len(explorer.ask()) == 4
    assert explorer.status().outstanding == 4 and explorer.status().queue_length == 0


def test_tell_errors_are_clear():
    explorer = Explorer(ExplorerConfig(global_batch=2))
    a, b = explorer.ask()
    with pytest.raises(UnknownRequestError, match="no such request"):
        explorer.tell(12345, True)
    with pytest.raises(InvalidClassError):
        explorer.tell(a.id, "yes")  # type: ignore[arg-type]
    explorer.tell(a.id, 1)
    with pytest.raises(DuplicateTellError):
        explorer.tell(a.id, True)
    explorer.tell(b.id, np.bool_(False))
    # one sample of each class: global search is over
    assert explorer.phase is Phase.SURFACE_SEARCH


def test_late_answers_to_an_obsolete_batch_are_recorded_as_unused():
    explorer = Explorer(ExplorerConfig(global_batch=4, global_initial_points=(
        (0.5, 0.5, 0.5), (0.0, 0.0, 0.0))))
    reqs = explorer.ask()
    explorer.tell(reqs[0].id, True)
    explorer.tell(reqs[1].id, False)
    assert explorer.phase is Phase.SURFACE_SEARCH
    explorer.tell(reqs[3].id, False)
    explorer.tell(reqs[2].id, True)
    unused = [s for s in explorer.samples if not s.used]
    assert [s.id for s in unused] == [reqs[2].id, reqs[3].id]
    assert explorer.samples_per_stage["global_search"] == 4


def test_resume_from_saved_state_gives_the_same_final_boundary(tmp_path):
    config = ExplorerConfig(boundary_points=80, global_batch=4, parallel_paths=2)
    uninterrupted = drive(Explorer(config), SPHERE.classify)

    partial = Explorer(config)
    told = 0
    while told < 150:
        for req in partial.ask():
            if told < 150:
                partial.tell(req.id, SPHERE.classify(req.point))
                told += 1
    assert partial.outstanding()  # some requests were out when we saved
    path = save_state(tmp_path / "state.json", partial.to_state())
    resumed = Explorer.from_state(load_state(path))
    assert resumed.status().samples == 150
    record = run(SPHERE, explorer=resumed)
    assert np.array_equal(boundary_of(record), boundary_of(uninterrupted))
    assert record.volume == uninterrupted.volume()


def test_budget_stops_the_sync_driver_and_a_second_call_finishes():
    first = run(SPHERE, SMALL, budget=100)
    assert first.sample_count == 100 and first.state is not None
    explorer = Explorer.from_state(first.state)
    final = run(SPHERE, explorer=explorer)
    assert np.array_equal(boundary_of(final), boundary_of(run(SPHERE, SMALL)))


def test_max_samples_ends_the_exploration():
    explorer = drive(Explorer(ExplorerConfig(max_samples=50)), SPHERE.classify)
    assert explorer.done and explorer.status().samples == 50
    assert explorer.done_reason.value == "sample_budget"


def test_resume_rejects_a_diverging_state():
    state = Explorer(SMALL).to_state()
    state["samples"] = [[0, [0.1, 0.1, 0.1], True]]
    with pytest.raises(StateError, match="diverged"):
        Explorer.from_state(state)
    with pytest.raises(StateError):
        Explorer.from_state({"format": "something else"})


def test_a_state_of_the_older_arithmetic_is_refused_in_one_line():
    """A state saved before the fixed-order arithmetic (no tag) or by another one: its
    points' last bits are another arithmetic's, so it is refused, not resumed."""
    state = run(SPHERE, SMALL, budget=40).state
    assert state is not None and state["arithmetic"] == "fixed-order-1"
    assert Explorer.from_state(json.loads(json.dumps(state))).status().samples == 40
    old = {k: v for k, v in state.items() if k != "arithmetic"}
    with pytest.raises(StateError) as caught:
        Explorer.from_state(old)
    message = str(caught.value)
    assert "\n" not in message and "the arithmetic before fixed-order sums" in message
    assert "cannot be resumed exactly: remove it" in message
    with pytest.raises(StateError, match="saved with arithmetic 'blas-1', not this "
                                         "racebound's 'fixed-order-1'"):
        Explorer.from_state({**state, "arithmetic": "blas-1"})


def test_status_reports_phase_counts_and_queue():
    explorer = Explorer(SMALL)
    drive(explorer, SPHERE.classify)
    status = explorer.status()
    assert status.phase is Phase.DONE
    assert status.boundary_points == len(explorer.boundary)
    assert status.samples == sum(status.samples_per_stage.values())
    assert explorer.ask() == []


def test_record_round_trips_through_json(tmp_path):
    record = run(SPHERE, SMALL)
    path = save_record(tmp_path / "rec.json", record)
    loaded = load_record(path)
    assert np.array_equal(boundary_of(loaded), boundary_of(record))
    assert loaded.config == record.config and loaded.domain == record.domain
    assert [s.stage for s in loaded.samples] == [s.stage for s in record.samples]
    assert json.loads(path.read_text())["config"]["jump_distance"] == 0.07
    assert ExplorationRecord.from_json(record.to_json()).volume == record.volume


def test_config_defaults_are_the_papers():
    c = ExplorerConfig()
    assert (c.dims, c.jump_distance, c.adherer, c.binary_samples, c.boundary_points,
            c.max_global_samples, c.volume_samples, c.volume_neighbours, c.seed) == \
        (3, 0.07, "binary", 3, 250, 500, 1000, 1, 42)
    assert c.margin == pytest.approx(0.056)
    assert c.binary_initial_angle == pytest.approx(math.pi / 2)
    assert ExplorerConfig.from_json(c.to_json()) == c


def test_binary_adherer_takes_n_iter_samples_in_all_and_reads_old_records():
    """The Rust crate's n_iter = 3 counts the first sample; records written with the
    earlier count (rotations after the first sample) resume with their own count."""
    from sembas_client.adherers import BinarySearchAdherer
    from sembas_client.structs import Halfspace

    pivot = Halfspace(np.array([0.5, 0.5, 0.5]), np.array([1.0, 0.0, 0.0]))
    for samples in (2, 3, 5):
        adherer = BinarySearchAdherer(pivot, np.array([0.0, 0.07, 0.0]), samples=samples)
        taken = 0
        while not hasattr(adherer.state, "halfspace"):
            point = adherer.sample_next()
            taken += 1
            adherer.observe(bool(point[0] < 0.5 + 0.01))
        assert taken == samples
    legacy = {k: v for k, v in ExplorerConfig().to_json().items() if k != "binary_samples"}
    assert ExplorerConfig.from_json({**legacy, "binary_iterations": 3}).binary_samples == 4
    with pytest.raises(ExplorerConfigError, match="binary_samples"):
        ExplorerConfig(binary_samples=1)


@pytest.mark.parametrize("kwargs, field", [
    ({"dims": 1}, "dims"), ({"jump_distance": 0.0}, "jump_distance"),
    ({"adherer": "spiral"}, "adherer"), ({"boundary_points": 0}, "boundary_points"),
    ({"global_batch": 0}, "global_batch"), ({"dims": 2.5}, "dims"),
    ({"global_initial_points": ((2.0, 0.0, 0.0),)}, "global_initial_points"),
    ({"max_samples": -1}, "max_samples"), ({"global_sampler": "grid"}, "global_sampler"),
])
def test_config_validation_names_the_field(kwargs, field):
    with pytest.raises(ExplorerConfigError, match=field) as info:
        ExplorerConfig(**kwargs)
    assert info.value.field == field


def test_config_from_json_rejects_unknown_keys():
    with pytest.raises(ExplorerConfigError, match="unknown"):
        ExplorerConfig.from_json({"jump_distanse": 0.1})


def test_domain_maps_to_the_papers_weight_bounds():
    domain = Domain.paper()
    assert domain.to_weights([0, 0, 0]).tolist() == [0.001, 0.0, 0.0]
    assert domain.to_weights([1, 1, 1]).tolist() == [1.0, 1.0, 1.0]
    p = np.array([[0.2, 0.4, 0.9]])
    assert np.allclose(domain.from_weights(domain.to_weights(p)), p)
    assert Explorer().domain == domain
    assert Domain.from_json(domain.to_json()) == domain
    with pytest.raises(ExplorerConfigError):
        Domain((0.0, 1.0), (1.0, 0.5))
    with pytest.raises(StateError):
        Explorer(ExplorerConfig(dims=4), Domain.paper())


def _drive_in_any_order(explorer, seed, stop_after=None):
    """Ask in random amounts, tell a random part of what is out, in random order:
    the timing of a driver with many servers. ``stop_after``: leave after that many
    tells with requests still out (an interruption)."""
    rng = random.Random(seed)
    out, told = [], 0
    while not explorer.done:
        out += explorer.ask(rng.randint(1, 5))
        if not out:
            break
        rng.shuffle(out)
        k = rng.randint(1, len(out))
        for req in out[:k]:
            if stop_after is not None and told >= stop_after:
                return explorer
            explorer.tell(req.id, SPHERE.classify(req.point))
            told += 1
        out = out[k:]
    return explorer


def _used(explorer_or_record):
    return [(s.id, s.point.tolist(), s.cls) for s in explorer_or_record.samples if s.used]


@pytest.mark.parametrize("cap", [20, 57, 150])
def test_a_capped_record_is_a_function_of_the_seed_k_and_the_cap(cap):
    # Issue 24: requests made obsolete while asked (the rest of a global-search batch)
    # kept their place under the cap, so how many were asked when they became obsolete
    # (the driver's timing) decided where the cap fell.
    config = ExplorerConfig.with_lookahead(8, max_samples=cap, boundary_points=60)
    first = ExplorationRecord.from_explorer(_drive_in_any_order(Explorer(config), 0))
    assert first.done_reason == "sample_budget" and first.sample_count == cap
    assert not first.volume_estimated
    for seed in (1, 2, 3):
        again = ExplorationRecord.from_explorer(_drive_in_any_order(Explorer(config), seed))
        assert _used(again) == _used(first)
        assert np.array_equal(boundary_of(again), boundary_of(first))
        # interrupted with requests out, then resumed from its saved state
        cut = _drive_in_any_order(Explorer(config), seed, stop_after=cap // 2)
        resumed = _drive_in_any_order(Explorer.from_state(
            json.loads(json.dumps(cut.to_state()))), seed + 10)
        assert _used(ExplorationRecord.from_explorer(resumed)) == _used(first)
        assert np.array_equal(boundary_of(resumed), boundary_of(first))


def test_an_uncapped_record_says_its_volume_is_estimated():
    record = run(SPHERE, SMALL)
    assert record.done_reason == "boundary_complete" and record.volume_estimated
