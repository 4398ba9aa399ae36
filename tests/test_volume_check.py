"""The uniform volume check beside SEMBAS's estimate: interval maths, the races it counts,
and the column it adds to Table II."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

import sim
from analysis.errors import OutOfDomainError
from analysis.campaigns.explore import ExplorationSpec
from analysis.campaigns.volume_check import (binomial_check, check_key, check_volumes, load_checks,
                                             save_checks, uniform_points)


def test_wilson_interval_against_hand_computed_values():
    c = binomial_check(37, 40)  # p = 0.925
    z = 1.96
    centre = (0.925 + z * z / 80) / (1 + z * z / 40)
    half = z * math.sqrt(0.925 * 0.075 / 40 + z * z / 6400) / (1 + z * z / 40)
    assert (c.share, c.samples) == (0.925, 40)
    assert c.low == pytest.approx(centre - half) and c.high == pytest.approx(centre + half)
    assert c.low == pytest.approx(0.8014, abs=1e-4) and c.high == pytest.approx(0.9742, abs=1e-4)
    every = binomial_check(40, 40)  # a share of 1 still has an interval below it
    assert every.high == 1.0 and every.low == pytest.approx(0.9124, abs=1e-4)
    assert binomial_check(0, 10).low == 0.0 and binomial_check(0, 10).high > 0.2
    assert c.label() == "0.925 (0.80-0.97)"
    for bad in ((1, 0), (5, 4), (-1, 3)):
        with pytest.raises(OutOfDomainError):
            binomial_check(*bad)


def test_check_counts_the_races_it_claims(tmp_path):
    spec = ExplorationSpec.of("inside_edge", "scalar", "pass", rules="authors")
    [(key, check)] = check_volumes([spec], samples=12, seed=3, workers=1).items()
    assert key == check_key(spec) == ("inside_edge", "pass", "scalar", "authors")
    points = uniform_points(12, 3, 3)
    direct = sum(sim.run_race("inside_edge", "scalar",
                              tuple(float(w) for w in spec.domain.to_weights(p)),
                              rules="authors").classifications["pass"] for p in points)
    assert check.share == direct / 12 and check.samples == 12
    again = check_volumes([spec], samples=12, seed=3, workers=2)
    assert again[key] == check  # deterministic, whatever the process count
    path = save_checks(tmp_path / "checks" / "volume.json", {key: check})
    assert load_checks(path) == {key: check}
    assert load_checks(tmp_path / "none.json") == {}


def test_campaign_adds_a_uniform_check_column_to_table_two(tmp_path):
    args = [sys.executable, "-m", "analysis", "campaign", str(tmp_path), "--scenarios",
            "inside_edge", "--planners", "vector", "--metrics", "pass", "--rules", "authors",
            "--boundary-points", "8", "--max-gs", "60", "--check-volume", "10", "--quiet",
            "--workers", "2"]
    out = subprocess.run(args, capture_output=True, text=True, timeout=280)
    assert out.returncode == 0, out.stderr
    assert "uniform volume checks: 1 run (10 races each" in out.stdout
    header = next(line for line in out.stdout.splitlines() if line.startswith("scenario"))
    assert header.split() == ["scenario", "outcome", "planner", "paper", "authors", "authors",
                              "uniform", "check"]
    assert "Wilson interval" in out.stdout
    again = subprocess.run(args, capture_output=True, text=True, timeout=280)
    assert "uniform volume checks: 0 run" in again.stdout  # kept, not raced twice
