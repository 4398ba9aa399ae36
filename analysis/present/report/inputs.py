"""What a report reads: run directories and JSON files in any format we import, told
apart by their shape."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from sim.case import recorded_rules

from analysis.present.exploration import (ExplorationView, view_from_record, view_from_sample_log,
                                          view_from_sembas_result)
from analysis.errors import AnalysisError, ImportFormatError
from analysis.rundir import CAMPAIGN_DIR, RunDir


@dataclass
class Inputs:
    run_dirs: list[RunDir] = field(default_factory=list)
    views: list[ExplorationView] = field(default_factory=list)
    stores: list[str] = field(default_factory=list)
    """Sample logs found in the inputs (a campaign's, an ``explore --out``'s)."""
    skipped: list[str] = field(default_factory=list)
    """Why an input file was left out (one line each, for the log)."""


#: Suffixes of the files ``racebound explore`` writes beside its record.
META_SUFFIX = ".meta.json"
STATE_SUFFIX = ".state.json"
RECORD_SUFFIX = ".exploration.json"


def _name_of(meta: dict[str, object], stem: str) -> str:
    """The exploration's one name from what it explored (older campaign files were named
    ``scenario__planner__metric__rules``); the file's stem without that."""
    from analysis.campaigns.explore import exploration_name

    scenario, planner, metric, rules, solver = (meta.get(k) for k in (
        "scenario", "planner", "metric", "rules", "solver"))
    if all(isinstance(f, str) for f in (scenario, planner, metric, rules)):
        return exploration_name(str(scenario), str(planner), str(metric), str(rules),
                                str(solver) if solver else None)
    return stem.removesuffix(".exploration")


def load_json_views(path: Path, meta: dict[str, object] | None = None
                    ) -> list[ExplorationView]:
    """Views from one JSON file in any format we import (detected from its shape);
    ``meta``: what the exploration explored, for a record that does not say it (an
    ``explore --out`` record, whose ``.meta.json`` does)."""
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
            race = data.get("race") if isinstance(data.get("race"), dict) else meta
            race = race or {}
            # a record from before rule sets names none: sim.case.recorded_rules
            rules = recorded_rules(_text(race.get("rules"))) if race else None
            return [view_from_record(ExplorationRecord.from_json(data, str(path)),
                                     _name_of({**race, "rules": rules}, stem),
                                     scenario=_text(race.get("scenario")),
                                     planner=_text(race.get("planner")),
                                     metric=_text(race.get("metric")), rules=_text(rules))]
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


def _text(value: object) -> str | None:
    return value if isinstance(value, str) else None


def campaign_views(run: RunDir) -> list[ExplorationView]:
    folder = run.path / CAMPAIGN_DIR
    views: list[ExplorationView] = []
    if folder.is_dir():
        for file in sorted(folder.glob("*.json")):
            views.extend(load_json_views(file))
    return views


def explore_meta(record: Path) -> dict[str, object]:
    """The ``spec`` of the ``.meta.json`` beside an ``explore --out`` record ({} if
    there is none or it cannot be read)."""
    meta = record.with_name(record.name.removesuffix(RECORD_SUFFIX) + META_SUFFIX)
    try:
        spec = json.loads(meta.read_text()).get("spec")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        return {}
    return spec if isinstance(spec, dict) else {}


def explore_views(folder: Path) -> list[ExplorationView]:
    """The explorations an ``explore --out`` directory holds (its ``*.exploration.json``,
    told what they explored by their ``.meta.json``)."""
    return [view for record in sorted(folder.glob(f"*{RECORD_SUFFIX}"))
            for view in load_json_views(record, explore_meta(record))]


def gather(paths: Sequence[str | os.PathLike[str]]) -> Inputs:
    """What the paths hold: run directories (a grid, a campaign, an ``explore --out``)
    and JSON files; a directory with none of these is an error (AnalysisError)."""
    inputs = Inputs()
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            run = RunDir(path)
            inputs.run_dirs.append(run)
            found = campaign_views(run) + explore_views(path)
            inputs.views.extend(found)
            stores = [p for p in (path / CAMPAIGN_DIR / "explorations" / "samples.sqlite",
                                  path / "samples.sqlite") if p.is_file()]
            inputs.stores.extend(str(p) for p in stores)
            if not found and not run.has("races") and not stores:
                raise AnalysisError(
                    f"{path} holds nothing to report: no grid (races/), no campaign "
                    f"(campaign/), no exploration records (*{RECORD_SUFFIX}) and no "
                    "sample log (samples.sqlite)")
        elif path.is_file():
            if path.name.endswith((META_SUFFIX, STATE_SUFFIX)):
                what = ("parameters" if path.name.endswith(META_SUFFIX)
                        else "resumable state")
                inputs.skipped.append(f"skipping {path}: an exploration's {what}, read "
                                      f"with its record (*{RECORD_SUFFIX})")
                continue
            if path.suffix == ".feather":  # the authors' per-round table is no view
                raise ImportFormatError(f"{path} is a Feather table: give a per-round "
                                        f"table of the authors as --authors-table {path}")
            inputs.views.extend(load_json_views(
                path, explore_meta(path) if path.name.endswith(RECORD_SUFFIX) else None))
        else:
            raise AnalysisError(f"{path} does not exist")
    if inputs.skipped and not inputs.views and not inputs.run_dirs:
        raise AnalysisError("nothing to report: " + "; ".join(inputs.skipped))
    return inputs
