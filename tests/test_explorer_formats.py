"""SEMBAS result JSON and the authors' sample log: round-trips and malformed input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from sembas_client import (
    ExplorerConfig,
    FormatError,
    parse_sample_log,
    parse_sembas_result,
    run,
    to_sample_log,
    to_sembas_result,
)
from sembas_client.io import (
    export_sample_log,
    export_sembas_result,
    load_record,
    read_json,
    write_json_atomic,
)
from sembas_client.shapes import Sphere


@pytest.fixture(scope="module")
def record():
    return run(Sphere(3, 0.25), ExplorerConfig(boundary_points=30))


def test_sembas_result_round_trip(tmp_path, record):
    path = export_sembas_result(tmp_path / "result.json", record)
    data = json.loads(path.read_text())
    assert set(data) == {"volume", "boundary"}
    assert set(data["boundary"]) == {"boundary_points", "boundary_surface"}
    back = parse_sembas_result(read_json(path), str(path))
    assert back.volume == record.volume and back.dims == 3
    assert np.allclose([h.b for h in back.boundary], [h.b for h in record.boundary])
    assert np.allclose([h.n for h in back.boundary], [h.n for h in record.boundary])


def test_sample_log_round_trip_is_in_weight_units_with_phase_labels(tmp_path, record):
    path = export_sample_log(tmp_path / "log.json", [record], ["Is Vector Cost: 1"])
    blocks = parse_sample_log(read_json(path), str(path))
    assert len(blocks) == 1 and blocks[0].description == "Is Vector Cost: 1"
    block = blocks[0]
    assert set(block.phase) == {"GS", "SS", "BE"}
    assert block.results == tuple(s.cls for s in record.samples)
    assert np.allclose(block.requests, record.domain.to_weights(
        np.array([s.point for s in record.samples])))
    assert np.allclose(block.normalised(record.domain), [s.point for s in record.samples])
    assert block.requests[:, 0].min() >= 0.001  # theta1's lower bound


def test_sembas_result_importer_is_tolerant_of_real_world_variations():
    parsed = parse_sembas_result({"volume": 1, "boundary": {
        "boundary_points": [[0, 0.5]], "boundary_surface": [[0, 2]]}, "extra": "ignored"})
    assert parsed.volume == 1.0 and np.allclose(parsed.boundary[0].n, [0, 1])
    objects = parse_sembas_result({"boundary": [{"b": [0.1, 0.2], "n": [1, 0]}]})
    assert objects.volume is None and len(objects.boundary) == 1
    assert parse_sembas_result({"volume": 0.0, "boundary": {}}).boundary == ()


@pytest.mark.parametrize("data, where", [
    ([], "top level"),
    ({"volume": "big"}, "volume"),
    ({"volume": 0.5, "boundary": {"boundary_points": [[0.1, 0.2]]}}, "boundary"),
    ({"boundary": {"boundary_points": [[0.1, 0.2]], "boundary_surface": []}}, "boundary"),
    ({"boundary": {"boundary_points": [[0.1, "x"]], "boundary_surface": [[1, 0]]}},
     "boundary.boundary_points[0]"),
    ({"boundary": {"boundary_points": [[0.1, 0.2]], "boundary_surface": [[0, 0]]}},
     "boundary[0]"),
    ({"boundary": 3}, "boundary"),
])
def test_malformed_sembas_results_name_the_problem(data, where):
    with pytest.raises(FormatError) as info:
        parse_sembas_result(data, "r.json")
    assert info.value.where == where
    assert "r.json" in str(info.value)


def test_sample_log_importer_is_tolerant_of_real_world_variations():
    blocks = parse_sample_log({"requests": [[0.5, 0.1, 0.2]], "results": [1]})
    assert blocks[0].results == (True,) and blocks[0].phase == ("UNKNOWN",)
    blocks = parse_sample_log([{"description": None, "requests": [[1, 0, 0], [0.5, 0.5, 0.5]],
                                "results": ["true", False], "phase": ["gs", " be"]}])
    assert blocks[0].results == (True, False) and blocks[0].phase == ("GS", "BE")
    assert parse_sample_log([{"requests": [], "results": [], "phase": []}])[0].requests.size == 0


@pytest.mark.parametrize("data, match", [
    ("nope", "expected a list of blocks"),
    ([3], "expected an object"),
    ([{"requests": [[0.1]]}], "needs 'requests' and 'results'"),
    ([{"requests": [[0.1], [0.2]], "results": [True]}], "'results' has 1 entries"),
    ([{"requests": [[0.1]], "results": ["maybe"]}], "expected true/false"),
    ([{"requests": [[0.1]], "results": [True], "phase": ["GS", "SS"]}], "'phase' has 2"),
    ([{"requests": [[0.1, 0.2], [0.3]], "results": [True, False]}], "different lengths"),
    ([{"requests": [[float("nan")]], "results": [True]}], "finite numbers"),
])
def test_malformed_sample_logs_name_the_problem(data, match):
    with pytest.raises(FormatError, match=match):
        parse_sample_log(data)


def test_invalid_json_files_raise_format_errors_with_position(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"volume": 0.5,,}')
    with pytest.raises(FormatError, match="line 1"):
        read_json(bad)
    bad.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(FormatError, match="UTF-8"):
        read_json(bad)
    bad.write_text('{"format": "something"}')
    with pytest.raises(FormatError, match="not an exploration record"):
        load_record(bad)


def test_atomic_write_replaces_whole_files_and_leaves_no_temporaries(tmp_path):
    target = tmp_path / "sub" / "out.json"
    write_json_atomic(target, {"a": 1})
    write_json_atomic(target, {"a": 2})
    assert json.loads(target.read_text()) == {"a": 2}
    assert os.listdir(target.parent) == ["out.json"]
    with pytest.raises(ValueError):
        write_json_atomic(target, {"a": float("nan")})
    assert json.loads(target.read_text()) == {"a": 2}
    assert os.listdir(target.parent) == ["out.json"]


def test_in_memory_exporters_match_the_documented_shapes(record):
    result = to_sembas_result(record)
    assert len(result["boundary"]["boundary_points"]) == len(record.boundary)
    log = to_sample_log([record])
    assert set(log[0]) == {"description", "requests", "results", "phase"}
