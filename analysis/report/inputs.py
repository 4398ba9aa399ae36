"""What a report reads: run directories and JSON files in any format we import, told
apart by their shape."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from sim.case import recorded_rules

from ..boundary import (ExplorationView, view_from_record, view_from_sample_log,
                        view_from_sembas_result)
from ..errors import AnalysisError, ImportFormatError
from ..rundir import CAMPAIGN_DIR, RunDir


@dataclass
class Inputs:
    run_dirs: list[RunDir] = field(default_factory=list)
    views: list[ExplorationView] = field(default_factory=list)


def load_json_views(path: Path) -> list[ExplorationView]:
    """Views from one JSON file in any format we import (detected from its shape)."""
    from sembas_client.errors import FormatError
    from sembas_client.formats import parse_sample_log, parse_sembas_result
    from sembas_client.record import RECORD_FORMAT, ExplorationRecord

    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ImportFormatError(f"{path}: not readable JSON ({exc})") from None
    stem = path.stem
    try:
        if isinstance(data, dict) and data.get("format") == RECORD_FORMAT:
            meta = data.get("race", {}) if isinstance(data.get("race"), dict) else {}
            # a record from before rule sets names none: sim.case.recorded_rules
            rules = recorded_rules(meta.get("rules")) if meta else None
            return [view_from_record(ExplorationRecord.from_json(data, str(path)), stem,
                                     scenario=meta.get("scenario"),
                                     planner=meta.get("planner"), metric=meta.get("metric"),
                                     rules=rules)]
        if isinstance(data, dict) and "boundary" in data and "requests" not in data:
            return [view_from_sembas_result(parse_sembas_result(data, str(path)), stem)]
        if isinstance(data, (list, dict)):
            blocks = parse_sample_log(data, str(path))
            views = []
            for i, b in enumerate(blocks):
                v = view_from_sample_log(b, f"{stem} #{i + 1}")
                label = " ".join(x for x in (v.scenario, v.planner, v.metric) if x)
                views.append(view_from_sample_log(b, f"{stem} #{i + 1}" + (
                    f" ({label})" if label else "")))
            return views
    except FormatError as exc:
        raise ImportFormatError(f"{path}: {exc}") from None
    raise ImportFormatError(f"{path}: neither a sample log, a SEMBAS result nor an "
                            "exploration record")


def campaign_views(run: RunDir) -> list[ExplorationView]:
    folder = run.path / CAMPAIGN_DIR
    views: list[ExplorationView] = []
    if folder.is_dir():
        for file in sorted(folder.glob("*.json")):
            views.extend(load_json_views(file))
    return views


def gather(paths: Sequence[str | os.PathLike[str]]) -> Inputs:
    inputs = Inputs()
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            run = RunDir(path)
            inputs.run_dirs.append(run)
            inputs.views.extend(campaign_views(run))
        elif path.is_file():
            inputs.views.extend(load_json_views(path))
        else:
            raise AnalysisError(f"{path} does not exist")
    return inputs
