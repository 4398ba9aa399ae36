"""racebound campaign end to end: tables, resume without duplicates, bad arguments."""

from __future__ import annotations

from pathlib import Path

import pytest

from analysis.campaigns.campaign import campaign_specs, run_campaign
from analysis.present.report.volumes import campaign_tables_text
from analysis.rundir import CAMPAIGN_DIR
from analysis.campaigns.explore import ExplorationSpec
from sembas_client.config import ExplorerConfig
from sembas_client.io import load_record
from server import open_store
from cli_support import racebound

pytestmark = pytest.mark.timeout(300)

TEMPLATE = ExplorationSpec.of(config=ExplorerConfig(boundary_points=6, max_global_samples=60),
                           features=False)
SPECS = campaign_specs(["close_tail", "inside_edge"], ["scalar", "vector"], ["pass"], TEMPLATE,
                       ["authors", "corrected"])


def logged(run_dir: Path) -> list:
    with open_store(run_dir / CAMPAIGN_DIR / "explorations" / "samples.sqlite") as store:
        return [s for s in store.samples() if not s.cached_from]


def test_reduced_campaign_tables_and_resume(tmp_path):
    # Interrupted after 40 samples: states are kept, nothing is published yet.
    first = run_campaign(tmp_path, SPECS, workers=2, quiet=True, samples_budget=40)
    assert len(first["ran"]) == 8
    assert not list((tmp_path / CAMPAIGN_DIR).glob("*.json"))
    # Resumed: completes; every (exploration, point) was raced exactly once.
    second = run_campaign(tmp_path, SPECS, workers=2, quiet=True)
    assert len(second["ran"]) == 8 and not second["failures"]
    published = sorted(p.name for p in (tmp_path / CAMPAIGN_DIR).glob("*.json"))
    assert published == sorted(f"{s.name}.json" for s in SPECS)  # the one name
    total = 0
    for spec in SPECS:
        record = load_record(tmp_path / CAMPAIGN_DIR / f"{spec.name}.json")
        assert record.state is None and 0.0 <= record.volume <= 1.0
        total += record.sample_count
    rows = logged(tmp_path)
    keys = [(s.exploration, s.case.weights) for s in rows]
    assert len(keys) == len(set(keys))  # nothing raced twice
    assert len(rows) <= total
    # A third run finds everything finished and runs nothing.
    third = run_campaign(tmp_path, SPECS, workers=1, quiet=True)
    assert third["ran"] == [] and third["skipped"] == 8
    text = campaign_tables_text(tmp_path)
    assert "Table II" in text and "Envelope comparison" in text
    table, envelope = text.split("Envelope comparison")
    rows = [line.split() for line in table.splitlines()]
    # one row per scenario x planner, with paper | authors | corrected volumes
    assert rows[1] == ["scenario", "outcome", "planner", "paper", "authors", "corrected"]
    assert sum(r[1:3] in (["pass", "scalar"], ["pass", "vector"]) for r in rows) == 4
    assert "corrected differs" in table
    assert sum(" authors " in line or " corrected " in line
               for line in envelope.splitlines()) == 4  # 2 scenarios x 2 rule sets


@pytest.mark.parametrize("args,message", [
    (["--scenarios", "moon"], "unknown scenario 'moon'"),
    (["--planners", "scalar,psychic"], "unknown planner 'psychic'"),
    (["--metrics", "speed"], "unknown metric 'speed'"),
    (["--rules", "mine"], "unknown rule set 'mine'; known: authors, corrected"),
    (["--boundary-points", "0"], "--boundary-points: expected at least 1"),
    (["--window", "0"], "expected at least 1"),
])
def test_campaign_bad_arguments_exit_2(tmp_path, args, message):
    out = racebound("campaign", str(tmp_path / "r"), *args, "--quiet")
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr


def test_campaign_into_a_file_is_a_clear_error(tmp_path):
    target = tmp_path / "not-a-dir"
    target.write_text("keep me")
    out = racebound("campaign", str(target), "--quiet")
    assert out.returncode == 2 and "is not a directory" in out.stderr
    assert "Traceback" not in out.stderr and target.read_text() == "keep me"
