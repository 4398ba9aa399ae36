"""Explanations of the boundary samples an exploration logged in the server's store."""

from __future__ import annotations

import asyncio
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest

from analysis.explain.boundary_explain import (boundary_rows, common_feature_columns,
                                               explain_exploration, explain_store)
from analysis.campaigns.explore import ExplorationSpec, explore_many
from analysis.present.report import build_report
from sembas_client.config import ExplorerConfig

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("explore")
    # a case whose boundary the 80 global samples find under either rule set
    spec = ExplorationSpec.of("inside_edge", "scalar", "pass",
                           config=ExplorerConfig(boundary_points=20, max_global_samples=80))
    result, _ = asyncio.run(explore_many([spec], out, workers=2))
    return out / "samples.sqlite", spec, result.records[spec.name]


def test_boundary_samples_of_a_real_exploration_are_explained(store):
    path, spec, record = store
    [found] = explain_store(path)
    assert found.exploration == spec.name and found.metric == "pass"
    boundary = [s for s in record.samples if s.stage.value != "global_search"]
    assert found.samples == len({tuple(s.point) for s in boundary})
    assert found.successes == len({tuple(s.point) for s in boundary if s.cls})
    assert set(found.phases) == {"SS", "BE"}
    assert {n for n, _ in found.weights.top(3)} == {"theta1", "theta2", "theta3"}
    assert found.features is not None and found.rounds >= 1
    assert found.features.names[:3] == ("theta1", "theta2", "theta3")
    assert any(n.startswith(("Prog", "Bound", "Prox", "State")) for n in found.features.names)


def test_a_planted_weight_is_found():
    rng = np.random.default_rng(1)
    w = rng.uniform(size=(200, 3))
    frame = pd.DataFrame({"w1": w[:, 0], "w2": w[:, 1], "w3": w[:, 2],
                          "phase": ["BE"] * 200, "metrics": ["pass"] * 200,
                          "pass": w[:, 1] > 0.5, "State1_v_1": rng.normal(size=200)})
    found = explain_exploration("planted", frame)
    assert found.weights.top(1)[0][0] == "theta2" and found.weights.score > 0.9
    assert found.features is not None and found.features.top(1)[0][0] == "theta2"


def test_rows_and_columns_helpers():
    frame = pd.DataFrame({"w1": [0.1, 0.1, 0.2, 0.3], "phase": ["GS", "BE", "BE", "SS"],
                          "Prog1_1_1_1": [1.0, 1.0, 2.0, 3.0],
                          "Prog1_1_1_2": [1.0, np.nan, 2.0, 3.0]})
    rows = boundary_rows(frame, minimum=2)
    assert list(rows["phase"]) == ["BE", "BE", "SS"]
    assert common_feature_columns(frame) == ["Prog1_1_1_1"]


def test_report_has_the_boundary_sample_section(store, tmp_path):
    path, _, _ = store
    html_path, md_path, rep = build_report([], tmp_path, stores=[path], edge_cases=0)
    text = md_path.read_text()
    assert "What separates success from failure near each boundary" in text
    HTMLParser().feed(html_path.read_text())
    assert any("boundary samples of" in caption for caption in rep.figures)
