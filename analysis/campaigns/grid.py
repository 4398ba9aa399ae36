"""The paper's grid search: every weight combination x scenario x planner, run in
parallel into a resumable run directory (docs/model.md §6.1).

Tables written (see :mod:`analysis.rundir`):

* ``races``: one row per race: ``key``, inputs (scenario, planner, solver,
  cost_structure, ``theta1..theta{g}``), classifications (``success_pass``,
  ``success_bounds``, ``success_collision``; True = success), outcomes (``passed``,
  ``out_of_bounds``, ``collision``, ``min_distance`` in m, ``lead_fraction``,
  ``realised_{Objective}`` (realised cost per objective), ``adjustments``), ``rounds``, the
  ``rules`` (rule set), the model ``fingerprint`` and ``elapsed_ms`` (wall time of the race
  in its worker).
* ``features``: one row per (race, round), long format: ``key``, ``scenario``,
  ``planner``, ``rules``, ``round`` (1-based), ``attacker_action`` and ``defender_action``
  (0-based), then one float32 column per per-round feature named as the paper names it
  without the round suffix (``Prog1_3_4``, ``State1_v``, ...). The paper's full name is
  column + ``_{round}``; :func:`analysis.explain.features.wide_features` builds the
  one-row-per-race matrix with those names.

Why long: 30 x 496 columns is what the action surrogate learns from directly, Parquet
and pandas handle 500 columns far better than 15,000 (schema and per-column overhead),
and the wide matrix is one reshape away for the race-level targets. float32 because the
tree ensembles threshold in float32 anyway and it halves memory.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import pyarrow as pa

import sim
from planners import SOLVERS, PlannerError, get_cost_structure, planner_names
from sembas_client.domain import Domain
from server.errors import RaceError
from server.runners.base import RaceAnswer, RaceRunner
from sim import DEFAULT_CONFIG
from sim.case import DEFAULT_CASE, LEGACY_RULES, RaceCase
from sim.errors import unknown_name

from analysis.errors import AnalysisError, RunDirError
from analysis.progress import Progress
from analysis.rundir import FEATURE_ID_COLUMNS, RunDir


def paper_axes(size: int = 5) -> tuple[tuple[float, ...], ...]:
    """The paper's weight axes (docs/model.md §6.1): ``size`` evenly spaced values over
    each side of its weight box (``Domain.paper``; 5: 125 combinations)."""
    box = Domain.paper()
    return tuple(tuple(float(v) for v in np.linspace(lo, hi, size))
                 for lo, hi in zip(box.lower, box.upper))


PAPER_SCENARIOS = ("close_tail", "far_tail", "outside_edge", "inside_edge")
PAPER_PLANNERS = ("scalar", "vector")

#: Rule sets a grid runs unless told otherwise: all of them, so tables show both.
ALL_RULES = tuple(sim.RULE_SETS)

#: Rule set -> model fingerprint of this code (task keys and run directories use them).
Fingerprints = Mapping[str, str]


def model_fingerprints() -> dict[str, str]:
    """The fingerprint of every rule set under the default configuration."""
    return {name: DEFAULT_CONFIG.fingerprint(name) for name in sim.RULE_SETS}


def race_key(case: RaceCase, fingerprints: Fingerprints) -> str:
    """The grid's key of a race: the case's one key (:meth:`RaceCase.key`) with its
    solver resolved, under the fingerprint of its rule set, of the race without features
    (whether a run directory records them does not change which race a row is): the
    sample store's cache key of the same race asked for without features."""
    return case.resolved(SOLVERS).with_(features=False).key(fingerprints[case.rules])


def completed_keys(run: RunDir) -> set[str]:
    """The keys of the races ``run`` holds, computed from each row's recorded case and
    fingerprint (:func:`race_key`): rows written by any version of this code, whatever
    key it wrote into them (before the one key, the grid hashed its races otherwise),
    count as done."""
    if not run.has("races"):
        return set()
    rows = run.read("races").to_dict("records")
    return {race_key(RaceCase.from_row(r), {r["rules"]: r["fingerprint"]}) for r in rows}


@dataclass(frozen=True)
class GridSpec:
    """Which races a grid holds: the product of the weight axes, scenarios and planners.

    Attributes:
        thetas: one tuple of values per objective weight (theta^1, theta^2, ...).
        scenarios: spawn scenario names.
        planners: attacker planner names.
        cost_structure: cost structure name (its objective count must match ``thetas``).
        solver: vector planner solver (``None``: the planner's default).
        rules: rule sets (``sim.RULE_SETS``); every race runs under each.
    """

    thetas: tuple[tuple[float, ...], ...] = paper_axes()
    scenarios: tuple[str, ...] = PAPER_SCENARIOS
    planners: tuple[str, ...] = PAPER_PLANNERS
    cost_structure: str = DEFAULT_CASE.cost_structure
    solver: str | None = None
    rules: tuple[str, ...] = ALL_RULES

    def __post_init__(self) -> None:
        if not self.thetas or any(not axis for axis in self.thetas):
            raise AnalysisError("every weight axis needs at least one value")
        for axis in self.thetas:
            if any(not math.isfinite(v) or v < 0 for v in axis):
                raise AnalysisError(f"weights must be finite and >= 0, got {axis}")
        if not self.scenarios or not self.planners or not self.rules:
            raise AnalysisError("a grid needs at least one scenario, planner and rule set")
        for kind, names, known in (("rule set", self.rules, sim.RULE_SETS),
                                   ("scenario", self.scenarios, sim.SCENARIOS),
                                   ("planner", self.planners, planner_names())):
            for name in names:
                if name not in known:
                    raise AnalysisError(unknown_name(kind, name, known))
        try:
            g = get_cost_structure(self.cost_structure).g
        except PlannerError as exc:  # an unknown name: a grid spec error
            raise AnalysisError(str(exc)) from None
        if g != len(self.thetas):
            raise AnalysisError(f"cost structure {self.cost_structure!r} has {g} objectives "
                                f"but {len(self.thetas)} weight axes were given")

    @classmethod
    def paper(cls, size: int = 5, **changes: Any) -> "GridSpec":
        """The paper's grid with ``size`` values per weight axis (5: 125 combinations)."""
        return cls(thetas=paper_axes(size), **changes)

    def weights(self) -> list[tuple[float, ...]]:
        return [tuple(w) for w in itertools.product(*self.thetas)]

    def tasks(self, features: bool = False) -> list[RaceCase]:
        """Every race (a full one; with ``features``, recording them),
        rule-set-major then planner-major, so a partial run still holds whole tables of
        the first rule set."""
        return [RaceCase(s, p, w, self.cost_structure, self.solver if p != "scalar" else None,
                         r, (), features)
                for r in self.rules for p in self.planners for s in self.scenarios
                for w in self.weights()]

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["thetas"] = [list(a) for a in self.thetas]
        data["rules"] = list(self.rules)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "GridSpec":
        return cls(thetas=tuple(tuple(float(v) for v in a) for a in data["thetas"]),
                   scenarios=tuple(data["scenarios"]), planners=tuple(data["planners"]),
                   cost_structure=data.get("cost_structure", DEFAULT_CASE.cost_structure),
                   solver=data.get("solver"),
                   # run directories written before rule sets: see sim.case.LEGACY_RULES
                   rules=tuple(data.get("rules", (LEGACY_RULES,))))


@dataclass
class RaceRow:
    """A finished race as it travels from a worker: its races-table row and, when
    features were recorded, its (R, F) float32 per-round matrix and (R, 2) actions."""

    row: dict[str, Any]
    features: np.ndarray | None = None
    actions: np.ndarray | None = None


def race_row(key: str, case: RaceCase, outcome: sim.Outcome, rounds: int, fingerprint: str,
             elapsed_ms: float) -> dict[str, Any]:
    """The races-table row of one race, from its case (the solver it ran with) and what
    it answered (a local runner's answer or a server's ``result`` message: both paths
    build their rows here)."""
    objectives = get_cost_structure(case.cost_structure).objectives
    row: dict[str, Any] = {
        "key": key, "scenario": case.scenario, "planner": case.planner,
        "solver": case.solver or "", "cost_structure": case.cost_structure,
    }
    for i, w in enumerate(case.weights, start=1):
        row[f"theta{i}"] = float(w)
    row.update({f"success_{m}": c for m, c in outcome.classifications().items()})
    columns = outcome.to_wire()
    costs = columns.pop("realised_costs")
    adjustments = columns.pop("adjustments")
    row.update(columns)
    row.update({f"realised_{name}": c for name, c in zip(objectives, costs)})
    row.update({"adjustments": adjustments, "rounds": int(rounds), "rules": case.rules,
                "fingerprint": fingerprint, "elapsed_ms": float(elapsed_ms)})
    return row


def answer_row(key: str, case: RaceCase, answer: RaceAnswer) -> RaceRow:
    """The grid row (and features) of one race a runner answered."""
    out = RaceRow(race_row(key, case.with_(solver=answer.solver), answer.outcome,
                           answer.rounds, answer.fingerprint, answer.duration_ms))
    record = answer.feature_record()
    if record is not None:
        out.features, out.actions = race_features(record)
    return out


def race_features(record: "sim.FeatureRecord") -> tuple[np.ndarray, np.ndarray]:
    """A race's (R, F) float32 per-round feature matrix and (R, 2) int16 actions, as the
    features table stores them."""
    _, matrix = record.round_table()
    return matrix.astype(np.float32), record.actions.astype(np.int16)


def warm_up_cases(planners: Sequence[str], cost_structure: str) -> tuple[RaceCase, ...]:
    """Races each grid worker runs before it takes real ones: every planner under every
    rule set, with features, so every kernel and planner module is loaded and the first
    real races are not charged for it."""
    g = get_cost_structure(cost_structure).g
    return tuple(RaceCase("close_tail", planner, (1.0,) * g, cost_structure, rules=rules,
                          metrics=("pass",), features=True)
                 for planner in planners for rules in sim.RULE_SETS)


def feature_columns(objectives: Sequence[str], n: int = 9, m: int = 9) -> tuple[str, ...]:
    """Per-round feature columns (paper names without the round suffix), in
    :meth:`sim.FeatureRecord.round_table` order."""
    return tuple(name.rsplit("_", 1)[0] for name in sim.feature_names(tuple(objectives), 1, n, m))


def races_table(rows: Sequence[RaceRow]) -> pa.Table:
    return pa.Table.from_pylist([r.row for r in rows])


def features_table(rows: Sequence[RaceRow], columns: Sequence[str]) -> pa.Table | None:
    with_features = [r for r in rows if r.features is not None]
    if not with_features:
        return None
    matrix = np.concatenate([r.features for r in with_features])  # type: ignore[misc]
    actions = np.concatenate([r.actions for r in with_features])  # type: ignore[misc]
    if matrix.shape[1] != len(columns):
        raise AnalysisError(f"{matrix.shape[1]} features per round, expected {len(columns)}")
    counts = [len(r.features) for r in with_features]  # type: ignore[arg-type]
    rep = lambda field: pa.array(np.repeat([r.row[field] for r in with_features], counts))  # noqa: E731
    arrays = [rep("key"), rep("scenario").dictionary_encode(),
              rep("planner").dictionary_encode(), rep("rules").dictionary_encode(),
              pa.array(np.concatenate([np.arange(1, c + 1, dtype=np.int16) for c in counts])),
              pa.array(actions[:, 0]), pa.array(actions[:, 1])]
    arrays += [pa.array(matrix[:, j]) for j in range(matrix.shape[1])]
    return pa.Table.from_arrays(arrays, names=[*FEATURE_ID_COLUMNS, *columns])


@dataclass
class GridRun:
    """What one invocation did."""

    total: int
    skipped: int
    """Races of the grid already in the run directory."""
    ran: int = 0
    left: int = 0
    """Races of the grid neither there nor run this time (``limit``)."""
    elapsed_s: float = 0.0
    interrupted: bool = False
    workers: int = 1
    errors: list[str] = field(default_factory=list)


#: ``runner(tasks, fingerprints, features) -> iterator of finished RaceRow`` in any order.
Runner = Callable[[Sequence[RaceCase], Fingerprints, bool], Iterator[RaceRow]]


def runner_rows(make_runner: Callable[[], RaceRunner]) -> Runner:
    """A grid :data:`Runner` racing on any :class:`~server.runners.base.RaceRunner`
    (``make_runner`` builds it for each run: the local processes, a cluster's...). A race
    that fails stops the grid (the rows already committed stay; a re-run resumes)."""
    from server.runners.batch import run_cases

    def run(tasks: Sequence[RaceCase], fingerprints: Fingerprints, features: bool
            ) -> Iterator[RaceRow]:
        for index, answer in run_cases(make_runner, tasks, features="record"):
            case = tasks[index]
            if isinstance(answer, RaceError):
                raise AnalysisError(f"race {case.scenario}/{case.planner}/{case.rules} at "
                                    f"weights {list(case.weights)} failed: "
                                    f"{answer.public_message()}; run again to resume")
            yield answer_row(race_key(case, fingerprints), case, answer)

    return run


#: Races a grid worker takes in one message (see ``ProcessRunner``'s ``batch``).
GRID_BATCH = 8


def local_runner(workers: int | None = None, planners: Sequence[str] = PAPER_PLANNERS,
                 cost_structure: str = DEFAULT_CASE.cost_structure) -> tuple[Runner, int]:
    """A runner over ``workers`` local race processes (default: the CPU count; 1 races
    in this process), each warmed before it takes races (:func:`warm_up_cases`)."""
    from server.runners.inline import InlineRunner
    from server.runners.pool import ProcessRunner

    count = workers or os.cpu_count() or 1
    warm = warm_up_cases(planners, cost_structure)

    def make() -> RaceRunner:
        # Batches of 8: a grid wants throughput, not each answer at once (ProcessRunner).
        return (InlineRunner(warm_up=warm) if count <= 1
                else ProcessRunner(count, warm_up=warm, batch=GRID_BATCH))

    return runner_rows(make), count


def spec_differences(there: GridSpec, asked: GridSpec) -> str:
    """How two grids differ, by the options that set them."""
    said = []
    for name, option in (("thetas", "--size/--theta1-3"), ("scenarios", "--scenarios"),
                         ("planners", "--planners"), ("cost_structure", "--cost-structure"),
                         ("solver", "--solver"), ("rules", "--rules")):
        a, b = getattr(there, name), getattr(asked, name)
        if a == b:
            continue
        if name == "thetas":
            sizes = ["x".join(str(len(t)) for t in v) for v in (a, b)]
            said.append(f"{option}: {sizes[0]} values there, {sizes[1]} asked"
                        if sizes[0] != sizes[1] else f"{option}: other weight values")
        else:
            text = [",".join(v) if isinstance(v, tuple) else str(v) for v in (a, b)]
            said.append(f"{option} {text[0]} there, {text[1]} asked")
    return ", ".join(said)


def run_grid(run_dir: str | os.PathLike[str], spec: GridSpec, *, features: bool = True,
             workers: int | None = None, runner: Runner | None = None,
             chunk_size: int = 100, limit: int | None = None, progress: bool = True,
             announce: Callable[[GridRun], None] | None = None) -> GridRun:
    """Run every race of ``spec`` not already in ``run_dir``; commit every
    ``chunk_size`` races, so an interruption (Ctrl-C, kill) loses at most one chunk.

    Args:
        run_dir: the run directory (created if missing).
        features: also write the per-round features table.
        workers: local processes (default: CPU count); ignored when ``runner`` is given.
        runner: how races are run (default: :func:`local_runner`).
        chunk_size: races per committed Parquet part.
        limit: run at most this many new races this time.
        progress: draw a progress line on stderr.
        announce: told what this run will do before any race starts (``ran`` is 0).

    Raises:
        RunDirError: the directory is locked, holds races of another model version, or
            another grid (other options: resuming it would mix two grids in one table).
    """
    run = RunDir.open(run_dir)
    fingerprints = model_fingerprints()
    objectives = get_cost_structure(spec.cost_structure).objectives
    columns = feature_columns(objectives)
    with run.lock():
        run.clean()
        manifest = run.manifest()
        if "fingerprint" in manifest and "fingerprints" not in manifest:
            raise RunDirError(f"{run.path} holds races of model {manifest['fingerprint']} "
                              "written before rule sets existed; use a new run directory")
        stale = {r: fp for r, fp in manifest.get("fingerprints", {}).items()
                 if fingerprints.get(r) != fp}
        if stale:
            raise RunDirError(f"{run.path} holds races of another model version (rule sets "
                              f"{', '.join(sorted(stale))}); use a new run directory")
        if run.has("races") and manifest.get("features", features) != features:
            raise RunDirError(f"{run.path} was run {'with' if manifest['features'] else 'without'}"
                              " features; keep the same choice when resuming")
        specs = [GridSpec.from_dict(s) for s in manifest.get("specs", [])]
        if specs and spec not in specs:
            raise RunDirError(f"{run.path} holds a grid with other options "
                              f"({spec_differences(specs[-1], spec)}): run with the same "
                              "options to resume it, or choose another RUN_DIR")
        if spec not in specs:
            specs.append(spec)
        run.write_manifest({"fingerprints": fingerprints, "features": features,
                            "specs": [s.to_dict() for s in specs],
                            "objectives": list(objectives),
                            "sim_version": sim.__version__})
        done = completed_keys(run)
        all_tasks = spec.tasks(features)
        todo = [t for t in all_tasks if race_key(t, fingerprints) not in done]
        report = GridRun(total=len(all_tasks), skipped=len(all_tasks) - len(todo))
        if limit is not None:
            report.left = max(len(todo) - max(limit, 0), 0)
            todo = todo[:max(limit, 0)]
        if announce is not None:
            announce(report)
        if runner is None:
            runner, report.workers = local_runner(workers, planners=spec.planners,
                                                  cost_structure=spec.cost_structure)
        bar = Progress(len(todo), "grid", enabled=progress)
        buffer: list[RaceRow] = []
        start = time.perf_counter()

        def commit() -> None:
            if buffer:
                rows = buffer[:]
                # emptied first: a Ctrl-C landing inside the write must not make the
                # ``finally`` below write these rows a second time
                buffer.clear()
                run.write_chunk(races_table(rows), features_table(rows, columns)
                                if features else None)
                report.ran += len(rows)

        try:
            for row in runner(todo, fingerprints, features):
                buffer.append(row)
                bar.update()
                if len(buffer) >= chunk_size:
                    commit()
        except KeyboardInterrupt:
            report.interrupted = True
        finally:
            commit()
            # counted from what landed: exact even if an interrupt split a commit
            report.ran = len(completed_keys(run) - done)
            report.elapsed_s = time.perf_counter() - start
            bar.close()
    return report


def load_races(run_dir: str | os.PathLike[str]) -> "Any":
    """The races table of a run directory as a pandas DataFrame."""
    return RunDir.open(run_dir, create=False).read("races")
