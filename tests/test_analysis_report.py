"""The report renders from a small run and from a small file in each imported format:
the HTML parses, every figure is an embedded PNG, the tables are there."""

from __future__ import annotations

import base64
import json
from html.parser import HTMLParser

import numpy as np
import pytest

import sim
from analysis.present.exploration import (edge_pairs, knn_volume, parse_description,
                                          view_from_sample_log)
from analysis.present.replay import executed_paths
from analysis.explain.explanations import SurrogateSettings
from analysis.campaigns.grid import GridSpec, run_grid
from analysis.present.report import build_report
from sembas_client.config import ExplorerConfig
from sembas_client.domain import Domain
from sembas_client.driver import run as explore
from sembas_client.formats import parse_sample_log, to_sample_log, to_sembas_result
from cli_support import racebound

FAST = SurrogateSettings(n_estimators=15, max_depth=5, max_explain_rows=150, n_jobs=1)
DESCRIPTION = "Is Vector Cost: 0, Metric: <function pass_test at 0x7f>, Scenario: inside_edge"


class Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: list[dict[str, str]] = []
        self.captions = 0
        self.tables = 0
        self.headings: list[str] = []
        self._in_h = False

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs))
        elif tag == "figcaption":
            self.captions += 1
        elif tag == "table":
            self.tables += 1
        elif tag in ("h2", "h3"):
            self._in_h = True

    def handle_endtag(self, tag):
        if tag in ("h2", "h3"):
            self._in_h = False

    def handle_data(self, data):
        if self._in_h:
            self.headings.append(data)


def parse(path) -> Page:
    page = Page()
    page.feed(path.read_text())
    page.close()
    return page


def assert_figures_embedded(page: Page, expected: int) -> None:
    assert len(page.images) == expected == page.captions
    for img in page.images:
        assert img["src"].startswith("data:image/png;base64,")
        data = base64.b64decode(img["src"].split(",", 1)[1], validate=True)
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
        assert img["alt"]


@pytest.fixture(scope="module")
def exploration(tmp_path_factory):
    """A real, small exploration of the scalar planner's pass boundary (inside_edge),
    written in all three formats."""
    folder = tmp_path_factory.mktemp("imports")
    domain = Domain.paper()

    def classify(p):
        w = tuple(domain.to_weights(p))
        return sim.run_race("inside_edge", "scalar", w,
                            stop_when_decided=("pass",)).classifications["pass"]

    record = explore(classify, ExplorerConfig(boundary_points=12, max_global_samples=60),
                     domain=domain)
    (folder / "sembas.json").write_text(json.dumps(to_sembas_result(record)))
    (folder / "log.json").write_text(json.dumps(to_sample_log([record], [DESCRIPTION])))
    data = record.to_json()
    data["race"] = {"scenario": "inside_edge", "planner": "scalar", "metric": "pass"}
    (folder / "record.json").write_text(json.dumps(data))
    return folder, record


def test_report_from_a_small_run(tmp_path):
    from analysis.explain.surrogates import SelectionProtocol

    small = SelectionProtocol("small", 2, 200, 150, ("dt", "xgb"))
    spec = GridSpec.paper(2, scenarios=("close_tail", "far_tail"), planners=("scalar",))
    run_grid(tmp_path, spec, workers=1, progress=False)
    html_path, md_path, rep = build_report([tmp_path], tmp_path, settings=FAST,
                                           protocol=small)
    page = parse(html_path)
    # action: one top-feature chart of as published and of racebound's surrogate per rule
    # set (experiment 2) and one by-round chart; race targets: top features and heatmap
    # per explanation, by round per target
    action = [c for c in rep.figures if "target action" in c or "experiment 2" in c
              and any(p in c for p in ("as published:", "racebound's surrogate:"))]
    assert len(action) == 2 * 2 + 1
    assert_figures_embedded(page, len(rep.figures))
    text = html_path.read_text()
    for needle in ("Table I", "318", "entropy", "1.233", "1.409", "State1_v", "transposed",
                   "without the leak", "SHAP on the training rows", "twins named once",
                   "R^2 on the rows SHAP explained", "Where each published SHAP entropy",
                   "(defender)", "(attacker)", "protocol &#x27;small&#x27;"):
        assert needle in text, needle
    md = md_path.read_text()
    assert "| passes |" in md and "Table I" in md and "Top features, as published:" in md
    entropy_rows = [line for line in md.splitlines()
                    if line.startswith("| racebound, authors rules | scalar |")
                    and "| as published |" in line and "| R^2 " in line]
    assert len(entropy_rows) == 2 and "1.233" in entropy_rows[0] + entropy_rows[1]
    readings = [line for line in md.splitlines() if line.startswith("| racebound, ")
                and "| R^2 " in line]
    assert len(readings) == 2 * 2 * 6  # rule sets x experiments x readings
    sources = [line for line in md.splitlines() if line.startswith("| scalar | ")]
    assert len(sources) == 2 and all("racebound's races" in r for r in sources)
    assert md.count("*Figure") == len(rep.figures)
    assert (tmp_path / "explain" / "explanations.json").exists()
    assert (tmp_path / "explain" / "surrogates.json").exists()
    # a second report reuses the stored explanations
    again = build_report([tmp_path], tmp_path / "again", explain=False, protocol=small)[2]
    assert len(again.figures) == len(rep.figures)


@pytest.mark.parametrize("name,figures,needles", [
    ("sembas.json", 1, ["sembas-result", "volume from boundary"]),
    ("log.json", 3, ["sample-log", "Table II", "0.472", "GS:", "edge case 1"]),
    ("record.json", 3, ["record", "Table II", "edge case 2"]),
])
def test_report_from_each_imported_format(exploration, tmp_path, name, figures, needles):
    folder, record = exploration
    html_path, md_path, rep = build_report([folder / name], tmp_path, edge_cases=2)
    page = parse(html_path)
    assert_figures_embedded(page, figures)
    assert "Boundary explorations" in page.headings
    text = html_path.read_text()
    for needle in needles:
        assert needle in text
    assert f"{record.volume:.3f}" in text or name == "log.json"


def test_sample_log_volume_is_re_estimated_from_its_samples(exploration):
    folder, record = exploration
    block = parse_sample_log(json.loads((folder / "log.json").read_text()))[0]
    view = view_from_sample_log(block, "log")
    assert (view.scenario, view.planner, view.metric) == ("inside_edge", "scalar", "pass")
    pts = np.array([s.point for s in record.samples])
    np.testing.assert_allclose(view.points, pts, atol=1e-12)
    assert view.volume_from_samples() == knn_volume(pts, np.array([s.cls for s in
                                                                   record.samples]))
    assert view.volume_from_boundary() is None  # no surface vectors in a sample log


def test_knn_volume_and_edge_pairs_on_a_planted_half_space():
    rng = np.random.default_rng(1)
    pts = rng.random((3000, 3))
    cls = pts[:, 0] < 0.3
    assert knn_volume(pts, cls, samples=2000) == pytest.approx(0.3, abs=0.03)
    assert knn_volume(pts[cls], cls[cls]) == 1.0
    pairs = edge_pairs(pts, cls, 5)
    assert len(pairs) == 5 and all(p.success[0] < 0.3 <= p.failure[0] for p in pairs)
    assert [p.distance for p in pairs] == sorted(p.distance for p in pairs)
    assert len({tuple(p.success) for p in pairs}) == 5
    assert edge_pairs(pts[cls], cls[cls]) == []


def test_description_parsing():
    assert parse_description(DESCRIPTION) == ("scalar", "pass", "inside_edge")
    assert parse_description("Is Vector Cost: 1, Metric: <bounds_test>, Scenario: far_tail") \
        == ("vector", "bounds", "far_tail")
    assert parse_description("something else") == (None, None, None)


def test_executed_paths_join_the_recorded_round_states():
    result = sim.run_race("close_tail", "scalar", (1.0, 0.5, 0.25))
    attacker, defender = executed_paths(result)
    per_round = sim.DEFAULT_CONFIG.steps_per_round + 1
    assert attacker.shape == (30 * per_round, 2) == defender.shape
    for r in range(1, 30):
        np.testing.assert_allclose(attacker[r * per_round], result.rounds[r].attacker_state[:2])
        np.testing.assert_allclose(attacker[r * per_round - 1],
                                   result.rounds[r].attacker_state[:2], atol=1e-9)
        np.testing.assert_allclose(defender[r * per_round - 1],
                                   result.rounds[r].defender_state[:2], atol=1e-9)
    radius = np.hypot(*attacker.T)
    assert bool(((radius < 25) | (radius > 40)).any()) == result.outcome.out_of_bounds


def test_report_command_and_bad_inputs(exploration, tmp_path):
    folder, _ = exploration
    out = racebound("report", str(folder / "sembas.json"), "--out", str(tmp_path), "--quiet")
    assert out.returncode == 0, out.stderr
    assert "1 figures" in out.stdout and (tmp_path / "report.md").exists()
    (tmp_path / "bad.json").write_text('{"boundary": {"boundary_points": [[0.1]]}}')
    for path, message in ((tmp_path / "bad.json", "boundary_surface"),
                          (tmp_path / "missing.json", "does not exist")):
        bad = racebound("report", str(path), "--out", str(tmp_path))
        assert bad.returncode == 2 and message in bad.stderr
        assert "Traceback" not in bad.stderr
