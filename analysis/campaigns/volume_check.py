"""An independent check of SEMBAS's success volumes: classify uniform samples directly.

SEMBAS estimates a success volume from its boundary halfspaces (a point is predicted in
the success mode when it lies behind its nearest halfspace). That estimate inherits
every gap of the explored boundary: a failure region whose boundary the mesh never
reached, or a boundary walked only in part, biases it with no warning. Racing ``n``
seeded uniform points of the same weight domain measures the share directly, with a
95 % Wilson interval, so a table can show both and a reader can see where the method
is not to be trusted.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from sembas_client.domain import Domain

from analysis.errors import AnalysisError, OutOfDomainError


@dataclass(frozen=True)
class VolumeCheck:
    """The success share of ``samples`` uniform points and its 95 % Wilson interval."""

    share: float
    low: float
    high: float
    samples: int

    def to_json(self) -> dict[str, Any]:
        return {"share": self.share, "low": self.low, "high": self.high,
                "samples": self.samples}

    def label(self) -> str:
        return f"{self.share:.3f} ({self.low:.2f}-{self.high:.2f})"


def binomial_check(successes: int, samples: int, z: float = 1.96) -> VolumeCheck:
    """Share and Wilson score interval (sound at shares of 0 or 1, unlike the normal
    approximation, which collapses to a point there)."""
    if samples < 1 or not 0 <= successes <= samples:
        raise OutOfDomainError(f"need 0 <= successes <= samples and samples >= 1, got "
                         f"{successes}/{samples}")
    p, n = successes / samples, samples
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return VolumeCheck(p, max(0.0, centre - half), min(1.0, centre + half), n)


def uniform_points(samples: int, dims: int, seed: int) -> np.ndarray:
    """The seeded uniform points every check of one campaign shares."""
    return np.random.default_rng(seed).uniform(size=(samples, dims))


#: (scenario, metric, planner, rules): the key a check is stored and tabled under.
CheckKey = tuple[str, str, str, str]


def check_key(spec: Any) -> CheckKey:
    return (spec.scenario, spec.metric, spec.planner, spec.rules)


def check_volumes(specs: Sequence[Any], samples: int, seed: int = 7, workers: int | None = None,
                  runner: Callable[[], Any] | None = None) -> dict[CheckKey, VolumeCheck]:
    """Direct success shares of ``specs`` (:class:`analysis.campaigns.explore.ExplorationSpec`),
    by :func:`check_key`: each spec's race at each of the shared uniform points, run on
    ``runner`` (a function building a :class:`~server.runners.base.RaceRunner`; default:
    ``workers`` local processes, the CPU count, or this process for 1). A race that
    cannot be run is an error (a check with a hole in it would be no check)."""
    from server.errors import RaceError
    from server.runners.batch import run_cases

    cases, owner = [], []
    for n, spec in enumerate(specs):
        domain: Domain = spec.domain
        for point in uniform_points(samples, domain.dims, seed):
            cases.append(spec.case_at(domain.to_weights(point)).with_(features=False))
            owner.append(n)
    successes = [0] * len(specs)
    for index, answer in run_cases(runner or _local_runner(workers), cases):
        if isinstance(answer, RaceError):
            case = cases[index]
            raise AnalysisError(f"volume check of {specs[owner[index]].name}: the race at "
                                f"weights {list(case.weights)} failed: "
                                f"{answer.public_message()}")
        spec = specs[owner[index]]
        successes[owner[index]] += answer.outcome.classifications()[spec.metric]
    return {check_key(spec): binomial_check(k, samples) for spec, k in zip(specs, successes)}


def _local_runner(workers: int | None) -> Callable[[], Any]:
    from server.runners.inline import InlineRunner
    from server.runners.pool import ProcessRunner

    count = workers or os.cpu_count() or 1
    return InlineRunner if count <= 1 else lambda: ProcessRunner(count)


def save_checks(path: Path, checks: Mapping[CheckKey, VolumeCheck]) -> Path:
    from sembas_client.io import write_json_atomic

    rows = [{"scenario": k[0], "metric": k[1], "planner": k[2], "rules": k[3], **c.to_json()}
            for k, c in sorted(checks.items())]
    return write_json_atomic(path, rows)


def load_checks(path: Path) -> dict[CheckKey, VolumeCheck]:
    """Checks saved by :func:`save_checks`; a missing file is no checks."""
    if not path.exists():
        return {}
    return {(r["scenario"], r["metric"], r["planner"], r["rules"]):
            VolumeCheck(float(r["share"]), float(r["low"]), float(r["high"]), int(r["samples"]))
            for r in json.loads(path.read_text())}
