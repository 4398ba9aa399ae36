"""Look-ahead K: several boundary points' adherers in flight, the record a function of the
seed and K only (never of the workers, servers or answer timing); K = 1 is the
sequential record of before, sample for sample."""

from __future__ import annotations

import asyncio
import hashlib
import json
from dataclasses import replace
from pathlib import Path

import pytest

from analysis.campaigns.explore import ExplorationSpec, explore_many, in_process_classifier
from sembas_client import ExplorerConfig, run
from sembas_client.explorer import Explorer
from sembas_client.shapes import Sphere
from server_support import ServerThread

pytestmark = pytest.mark.timeout(300)

#: Digests of the sequential explorer's records (tests/data/make_sequential_records.py).
#: Made first on the code before the look-ahead existed, and regenerated once for the
#: fixed-order arithmetic of issue 23 (same sample counts and volumes, other last bits):
#: since then they are the same on any CPU and BLAS build (tests/test_fixed_arithmetic.py).
GOLDEN = json.loads((Path(__file__).parent / "data" / "sequential_records.json").read_text())

CASE = ExplorationSpec.of("inside_edge", "scalar", "pass",
                       config=ExplorerConfig(boundary_points=40), features=False)


def digest(record) -> str:
    h = hashlib.sha256()
    for s in record.samples:
        h.update(json.dumps([s.id, [float(c).hex() for c in s.point], bool(s.cls),
                             s.stage.value, bool(s.used)]).encode())
    return h.hexdigest()


def test_lookahead_changes_only_the_parallelism_not_the_method():
    base, k8 = ExplorerConfig().to_json(), ExplorerConfig.with_lookahead(8).to_json()
    changed = {k for k in base if base[k] != k8[k]}
    assert changed == {"parallel_paths", "global_batch"}
    assert ExplorerConfig.with_lookahead(1) == ExplorerConfig()
    assert ExplorerConfig.with_lookahead(8).lookahead == 8


def test_k1_is_the_sequential_record_of_before():
    record = run(Sphere(3, 0.25).classify, ExplorerConfig.with_lookahead(1))
    assert record.sample_count == GOLDEN["sphere3"]["samples"]
    assert digest(record) == GOLDEN["sphere3"]["digest"]


def test_k1_through_a_real_server_is_the_sequential_record_of_before(tmp_path):
    spec = replace(CASE, config=ExplorerConfig.with_lookahead(1, boundary_points=40))
    result, _ = asyncio.run(explore_many([spec], tmp_path, workers=2, window=8))
    record = result.records[spec.name]
    gold = GOLDEN["scalar_inside_edge_pass_40"]
    assert record.sample_count == gold["samples"]
    assert digest(record) == gold["digest"]
    assert record.volume == gold["volume"]


def test_k_requests_are_in_flight_at_once_across_boundary_points():
    explorer = Explorer(ExplorerConfig.with_lookahead(8))
    sphere = Sphere(3, 0.25)
    widest = 0
    while not explorer.done:
        asked = explorer.ask()
        if explorer.phase.label == "BE":
            widest = max(widest, len(explorer.outstanding()))
        for req in asked:
            explorer.tell(req.id, sphere.classify(req.point))
    assert widest == 8  # eight adherers, each of a different path, one request each


def _remote_record(tmp_path: Path, spec: ExplorationSpec, workers: int, servers: int,
                   window: int):
    threads = [ServerThread(tmp_path / f"{workers}-{servers}-{window}-{i}.sqlite",
                            workers=workers) for i in range(servers)]
    for t in threads:
        t.__enter__()
    try:
        out = tmp_path / f"out-{workers}-{servers}-{window}"
        result, _ = asyncio.run(explore_many([spec], out, urls=[t.url for t in threads],
                                             window=window))
    finally:
        for t in threads:
            t.__exit__(None, None, None)
    return result


def test_k8_record_is_deterministic_whatever_the_workers_servers_and_window(tmp_path):
    spec = replace(CASE, config=ExplorerConfig.with_lookahead(8, boundary_points=40))
    local = run(in_process_classifier(spec), spec.config, domain=spec.domain)
    one = _remote_record(tmp_path, spec, workers=1, servers=1, window=3)
    two = _remote_record(tmp_path, spec, workers=2, servers=2, window=16)
    digests = {digest(local), digest(one.records[spec.name]), digest(two.records[spec.name])}
    assert len(digests) == 1
    assert local.volume == one.records[spec.name].volume == two.records[spec.name].volume
    # and the work was spread over both servers
    assert all(s.answered > 0 for s in two.servers) and len(two.servers) == 2
    # K changes the record (it is part of the method's configuration)
    assert digest(local) != GOLDEN["scalar_inside_edge_pass_40"]["digest"]


def _shuffled_record(seed: int):
    """Answers told in a random order, some held back across asks, none after the end:
    what a driver over many servers may do."""
    import random

    from sembas_client.record import ExplorationRecord

    rng = random.Random(seed)
    explorer = Explorer(ExplorerConfig.with_lookahead(8))
    sphere = Sphere(3, 0.25)
    held: list = []
    while not explorer.done:
        held.extend(explorer.ask())
        rng.shuffle(held)
        keep = rng.randint(0, len(held) - 1) if len(held) > 1 else 0
        for req in held[keep:]:
            if explorer.done:
                break
            explorer.tell(req.id, sphere.classify(req.point))
        held = held[:keep]
    return ExplorationRecord.from_explorer(explorer)


def test_k8_record_does_not_depend_on_the_order_answers_arrive_in():
    reference = run(Sphere(3, 0.25).classify, ExplorerConfig.with_lookahead(8))
    for seed in range(5):
        record = _shuffled_record(seed)
        assert digest(record) == digest(reference)
        assert record.volume == reference.volume
