"""Boundary explorations of the simulator: the one place that joins the explorer to servers.

``sembas_client`` knows the wire protocol and an abstract classifier; ``server`` runs races.
This module composes them: it starts an embedded validation server when no server URL
is given, runs explorations through :func:`sembas_client.remote.explore_remote` (on the
one driver of servers, :mod:`sembas_client.pipeline`), and writes each exploration's
files (``racebound explore``, ``campaign`` and ``bridge`` are its commands, in
:mod:`analysis.cli`).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sembas_client.config import DEFAULT_LOOKAHEAD, ExplorerConfig
from sembas_client.domain import Domain
from sembas_client.explorer import Explorer, check_state_arithmetic
from sembas_client.errors import DriverError, StateError
from sembas_client.io import (export_sample_log, export_sembas_result, load_state, save_record,
                              save_state)
from sembas_client.record import ExplorationRecord
from sembas_client.pipeline import Connector, describe
from sembas_client.remote import (ExplorationProgress, RemoteExploration, RemoteResult,
                                  explore_remote)
from sim.case import DEFAULT_EXPLORATION_CASE, RaceCase
from sim.wire import DescribeReply

if TYPE_CHECKING:
    from server.app import RunnerFactory

from analysis.errors import AnalysisError, RunDirError
from analysis.progress import Progress as ProgressLine
from analysis.progress import ticking

METRIC_LABELS = {"pass": "pass_test", "bounds": "bounds_test", "collision": "collision_test"}


def exploration_name(scenario: str, planner: str, metric: str, rules: str,
                     solver: str | None = None) -> str:
    """The one name of an exploration, ``inside_edge-vector-pass-authors`` (a solver
    other than the default after the planner): its files', the sample log's, the
    reports' and the viewer's."""
    return f"{scenario}-{planner}{f'-{solver}' if solver else ''}-{metric}-{rules}"


@dataclass(frozen=True)
class ExplorationSpec:
    """What to explore and how: the race case whose weights the explorer sets (its one
    metric is the outcome explored), the method's parameters and the weight domain.

    ``case.features``: ask the server to keep every sample's per-round features in its
    log (a cache of ~15-20 kB per sample). Without it the log keeps ~0.6 kB per sample
    and the features are recomputed from the logged sample when they are needed (the
    race is deterministic), see ``server.export.samples_frame``. ``case.weights`` is
    only a placeholder: each sample's race takes the weights of its point.
    """

    case: RaceCase = DEFAULT_EXPLORATION_CASE
    config: ExplorerConfig = field(
        default_factory=lambda: ExplorerConfig.with_lookahead(DEFAULT_LOOKAHEAD))
    domain: Domain = field(default_factory=Domain.paper)

    def __post_init__(self) -> None:
        if len(self.case.metrics) != 1:
            raise AnalysisError("an exploration explores exactly one metric, got "
                                f"{list(self.case.metrics) or 'none'}")

    @classmethod
    def of(cls, scenario: str = DEFAULT_EXPLORATION_CASE.scenario,
           planner: str = DEFAULT_EXPLORATION_CASE.planner,
           metric: str = DEFAULT_EXPLORATION_CASE.metrics[0], **changes: Any
           ) -> "ExplorationSpec":
        """A spec from the case's fields by name (``metric`` for its one metric) and
        ``config`` / ``domain``; the rest are :data:`sim.case.DEFAULT_EXPLORATION_CASE`'s.
        ConfigError (a ValueError) names a bad field."""
        own = {k: changes.pop(k) for k in ("config", "domain") if k in changes}
        case = DEFAULT_EXPLORATION_CASE.with_(scenario=scenario, planner=planner,
                                              metrics=(metric,), **changes)
        return cls(case, **own)

    def with_case(self, **changes: Any) -> "ExplorationSpec":
        """A copy whose case has some fields changed (``metric`` sets its one metric)."""
        if "metric" in changes:
            changes["metrics"] = (changes.pop("metric"),)
        return replace(self, case=self.case.with_(**changes))

    # The case's fields, read where an exploration is named, filed or tabled.
    @property
    def scenario(self) -> str:
        return self.case.scenario

    @property
    def planner(self) -> str:
        return self.case.planner

    @property
    def solver(self) -> str | None:
        return self.case.solver

    @property
    def cost_structure(self) -> str:
        return self.case.cost_structure

    @property
    def rules(self) -> str:
        return self.case.rules

    @property
    def features(self) -> bool:
        return self.case.features

    @property
    def metric(self) -> str:
        """The outcome whose success mode is explored."""
        return self.case.metrics[0]

    @property
    def name(self) -> str:
        """File and log name; the rule set is part of it, so explorations of one case
        under both rule sets live side by side and never resume each other."""
        return exploration_name(self.scenario, self.planner, self.metric, self.rules,
                                self.solver)

    def request_fields(self) -> dict[str, Any]:
        """The case's ``run`` fields but the weights (the driver sets them per sample)."""
        fields = self.case.to_wire()
        del fields["weights"]
        return fields

    def case_at(self, weights: Iterable[float]) -> RaceCase:
        """The race of the sample at ``weights`` (weight units)."""
        return self.case.with_(weights=tuple(float(w) for w in weights))

    def description(self) -> str:
        """The authors' sample-log description line for this exploration."""
        return (f"Is Vector Cost: {int(self.planner == 'vector')}, Metric: "
                f"<{METRIC_LABELS[self.metric]}>, Scenario: {self.scenario}")


@dataclass(frozen=True)
class ExplorationFiles:
    record: Path
    sembas_result: Path
    sample_log: Path
    state: Path | None
    meta: Path | None = None

    def paths(self) -> list[Path]:
        """Every file of the exploration that exists, the state last."""
        found = [self.record, self.sembas_result, self.sample_log, self.meta, self.state]
        return [p for p in found if p is not None and p.exists()]


def exploration_files(out_dir: Path, name: str) -> dict[str, Path]:
    return {"record": out_dir / f"{name}.exploration.json",
            "sembas_result": out_dir / f"{name}.sembas.json",
            "sample_log": out_dir / f"{name}.samples.json",
            "meta": out_dir / f"{name}.meta.json",
            "state": out_dir / f"{name}.state.json"}


def files_of(out_dir: Path, name: str) -> ExplorationFiles:
    paths = exploration_files(out_dir, name)
    return ExplorationFiles(paths["record"], paths["sembas_result"], paths["sample_log"],
                            paths["state"] if paths["state"].exists() else None,
                            paths["meta"] if paths["meta"].exists() else None)


def write_exploration(out_dir: Path, spec: ExplorationSpec, record: ExplorationRecord,
                      extra: Mapping[str, Any] | None = None) -> ExplorationFiles:
    """Write the record (ours), SEMBAS's result JSON and the authors' sample log; keep a
    resumable state file only while the exploration is unfinished."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = exploration_files(out_dir, spec.name)
    save_record(paths["record"], record)
    export_sembas_result(paths["sembas_result"], record)
    export_sample_log(paths["sample_log"], [record], [spec.description()])
    meta = {"spec": {"scenario": spec.scenario, "planner": spec.planner, "metric": spec.metric,
                     "solver": spec.solver, "cost_structure": spec.cost_structure,
                     "rules": spec.rules, "name": spec.name,
                     "lookahead": record.config.lookahead}, **(extra or {})}
    from sembas_client.io import write_json_atomic

    write_json_atomic(paths["meta"], meta)
    state = None
    if record.state is not None:
        state = save_state(paths["state"], dict(record.state))
    elif paths["state"].exists():
        paths["state"].unlink()
    return ExplorationFiles(paths["record"], paths["sembas_result"], paths["sample_log"], state,
                            paths["meta"])


def saved_progress(out_dir: Path, name: str) -> tuple[int, int] | None:
    """(samples, boundary points) of the unfinished exploration saved in ``out_dir``, as
    its record counts them (what a resume starts from); None if there is none."""
    from sembas_client.io import load_record

    paths = exploration_files(out_dir, name)
    if not paths["state"].exists() or not paths["record"].exists():
        return None
    record = load_record(paths["record"])
    return record.sample_count, len(record.boundary)


def load_or_new_explorer(out_dir: Path, spec: ExplorationSpec) -> Explorer:
    """Resume from the saved state when there is one; otherwise a fresh explorer."""
    state_path = exploration_files(out_dir, spec.name)["state"]
    if state_path.exists():
        try:
            return Explorer.from_state(load_state(state_path))
        except StateError as exc:  # say which file: the user removes or keeps it
            raise StateError(f"{state_path}: {exc}") from None
    return Explorer(spec.config, spec.domain)


@dataclass(frozen=True)
class Servers:
    """Where explorations run: server URLs and how to reach them (``connect`` None:
    by websocket)."""

    urls: list[str]
    connect: Connector | None = None


@contextlib.asynccontextmanager
async def servers(urls: Sequence[str], store: Path, workers: int | None,
                  token: str | None = None, runner: RunnerFactory | None = None
                  ) -> AsyncIterator[Servers]:
    """The given server URLs, or one embedded server (racing on ``runner``, default its
    own local processes: see ``server.app.RaceServer``). The embedded server listens on
    loopback like any server, and its explorers reach it in-process
    (``RaceServer.connect_local``): the same frames, admission, store and log without
    the socket, whose TCP sends, framing and extra trips round the event loop cost
    about a seventh of the main process's CPU per sample (``bench/explore.py``)."""
    if urls:
        yield Servers(list(urls))
        return
    from server import logs
    from server.app import running_server
    from server.errors import ServerError

    # The embedded server's structured log goes beside its store, not onto the terminal.
    with open(store.with_name("server.log"), "a", encoding="utf-8") as log_file:
        handler = logs.configure(stream=log_file)
        try:
            async with running_server(store=str(store), workers=workers, host="127.0.0.1",
                                      port=0, token=token, runner=runner) as srv:
                async def connect(url: str) -> tuple[Any, DescribeReply]:
                    try:
                        end = srv.connect_local()
                    except ServerError as exc:
                        raise DriverError(f"server {url}: {exc}") from None
                    return end, await describe(end, url)

                yield Servers([srv.url], connect)
        finally:
            logs.logger.removeHandler(handler)


async def explore_many(specs: Sequence[ExplorationSpec], out_dir: Path, *,
                       urls: Sequence[str] = (), workers: int | None = None,
                       token: str | None = None, window: int = 8,
                       samples_budget: int | None = None,
                       on_progress: Callable[[ExplorationProgress], None] | None = None,
                       checkpoint_s: float | None = None,
                       runner: RunnerFactory | None = None,
                       ) -> tuple[RemoteResult, dict[str, ExplorationFiles]]:
    """Run several explorations concurrently and write their files (resumable: files are
    written at the end, whatever happened, and every ``checkpoint_s`` seconds). The
    embedded server races on ``runner`` (default: its local processes)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    remote = [RemoteExploration(s.name, load_or_new_explorer(out_dir, s), s.request_fields(),
                                s.metric) for s in specs]
    live: list[str] = []

    def save_all() -> None:
        for spec, ex in zip(specs, remote):
            write_exploration(out_dir, spec, ExplorationRecord.from_explorer(ex.explorer),
                              {"per_server": ex.per_server, "servers": list(live),
                               "error": ex.failures and f"{len(ex.failures)} failed "
                               f"race(s), counted as outside the success mode; first: "
                               f"{ex.failures[0]}" or None})

    last = time.monotonic()

    def progress(p: ExplorationProgress) -> None:
        nonlocal last
        if on_progress is not None:
            on_progress(p)
        if checkpoint_s is not None and time.monotonic() - last >= checkpoint_s:
            last = time.monotonic()
            save_all()

    async with servers(urls, out_dir / "samples.sqlite", workers, token, runner) as found:
        live.extend(found.urls)
        try:
            result = await explore_remote(remote, live, token=token, window=window,
                                          samples_budget=samples_budget,
                                          on_progress=progress, connect=found.connect)
        finally:  # whatever happened, keep what was learned
            save_all()
    return result, {s.name: files_of(out_dir, s.name) for s in specs}


#: What the phase labels of the progress line (SEMBAS's own) stand for.
PHASE_NAMES = {"GS": "global search", "SS": "surface search", "BE": "boundary exploration",
               "DONE": "done"}


class ExploreProgress(ProgressLine):
    """Progress line: phase, samples and their rate, boundary points toward the target.
    On a terminal it is redrawn in place; elsewhere a line is printed every 2 s."""

    def __init__(self, spec: ExplorationSpec, **kwargs: Any) -> None:
        kwargs.setdefault("log_interval", 2.0)
        super().__init__(spec.config.boundary_points, spec.name, **kwargs)
        self.phase, self.samples = "GS", 0
        self._first: float | None = None

    def __call__(self, p: ExplorationProgress) -> None:
        # The record's count (a resumed run counts on from what it resumed), not the
        # answers of this run.
        self.phase, self.samples = p.status.phase.label, p.status.used
        self.done = p.status.boundary_points
        if self._first is None:
            self._first = time.perf_counter()
        self.update(0)

    def tick(self) -> None:
        """Redraw (or log) the line if it is due, also while no answer arrives."""
        self.update(0)

    def line(self) -> str:
        elapsed = time.perf_counter() - self._start
        if self.samples == 0:
            return f"{self.label} | starting, waiting for the first sample | {elapsed:.1f} s"
        phase = f"{self.phase} ({PHASE_NAMES.get(self.phase, self.phase)})"
        return (f"{self.label} | phase {phase} | samples {self.samples} | boundary "
                f"points {self.done}/{self.total} | {elapsed:.1f} s")


def default_out_dir(spec: ExplorationSpec) -> Path:
    return Path("runs") / f"explore-{spec.name}-{time.strftime('%Y%m%d-%H%M%S')}"


#: What each way an exploration ends means, for the summary line.
DONE_REASONS = {
    "boundary_complete": "the target number of boundary points was found",
    "boundary_saturated": "the reachable boundary is covered (no path left to explore)",
    "all_target": "every global-search sample succeeded: no failure region found",
    "no_target": "no global-search sample succeeded: no success region found",
    "sample_budget": "stopped at the --max-samples budget (the boundary is incomplete)",
}


def volume_text(record: ExplorationRecord) -> str:
    """The volume as a figure when it is the method's estimate; else why there is none
    (a part of the boundary bounds a region of any size)."""
    if record.volume_estimated:
        return f"{record.volume:.3f}"
    target = record.config.boundary_points
    why = ("--max-samples stopped the exploration" if record.done_reason == "sample_budget"
           else "the exploration is unfinished")
    return (f"not estimated: {why} at {len(record.boundary)} of {target} boundary points, "
            "too few to bound the success region")


def summary(spec: ExplorationSpec, record: ExplorationRecord, files: ExplorationFiles,
            elapsed: float | None, result: RemoteResult | None) -> str:
    if record.state is not None:
        reason = "interrupted before the end (resumable)"
    else:
        reason = DONE_REASONS.get(record.done_reason or "",
                                  record.done_reason or record.phase)
    lines = [f"exploration {spec.name}: {reason}",
             f"  success volume  {volume_text(record)}",
             f"  boundary points {len(record.boundary)}",
             f"  samples         {record.sample_count} "
             f"({', '.join(f'{k} {v}' for k, v in record.samples_per_stage.items() if v)}"
             + (f"; and {record.unused} obsolete answers" if record.unused else "") + ")",
             f"  look-ahead      {record.config.lookahead}"]
    if record.failed:
        lines.append(f"  failed races    {record.failed} (their races could not be run; "
                     "counted as outside the success mode)")
    if elapsed is not None:
        lines.append(f"  elapsed         {elapsed:.1f} s")
    for s in result.servers if result is not None else ():
        lines.append(f"  server {s.url}: {s.answered} answered, {s.retried} retried")
    failures = result.failures.get(spec.name) if result is not None else None
    if failures:
        lines.append(f"  first failure   {failures[0]}")
    lines.append("  wrote:")
    folder = files.record.parent
    for path in [*files.paths(), folder / "samples.sqlite", folder / "server.log"]:
        if path.exists():
            lines.append(f"    {path}")
    return "\n".join(lines)


#: Seconds between record checkpoints of a running ``racebound explore``: a crash loses
#: at most this much, and ``racebound view`` shows the boundary halfspaces while it runs.
EXPLORE_CHECKPOINT_S = 5.0


def run_explore(spec: ExplorationSpec, out_dir: Path, urls: Sequence[str], workers: int | None,
                quiet: bool = False, samples_budget: int | None = None,
                window: int = 8, token: str | None = None,
                runner: RunnerFactory | None = None
                ) -> tuple[ExplorationRecord, ExplorationFiles, RemoteResult, float]:
    """Synchronous entry for the CLI and tests."""
    bar = ExploreProgress(spec, enabled=not quiet)
    start = time.perf_counter()

    async def main() -> tuple[RemoteResult, dict[str, ExplorationFiles]]:
        return await ticking(explore_many([spec], out_dir, urls=urls, workers=workers,
                                          token=token, on_progress=bar, window=window,
                                          samples_budget=samples_budget,
                                          checkpoint_s=EXPLORE_CHECKPOINT_S, runner=runner),
                             bar.tick, 0.5)

    try:
        result, files = asyncio.run(main())
    finally:
        bar.close()
    return result.records[spec.name], files[spec.name], result, time.perf_counter() - start


def probe_servers(urls: Sequence[str], token: str | None = None,
                  timeout_s: float = 10.0) -> None:
    """Connect to every server once and have it describe itself, so an unreachable or
    wrong ``--server`` is one line before any file is written (AnalysisError)."""
    from sembas_client.pipeline import check_urls, open_server

    async def one(url: str) -> None:
        ws, _ = await open_server(url, token=token, timeout_s=timeout_s)
        await ws.close()

    async def every() -> None:
        await asyncio.gather(*(one(u) for u in check_urls(urls)))

    try:
        asyncio.run(every())
    except DriverError as exc:
        raise AnalysisError(f"--server: {exc}") from None


def check_spec(spec: ExplorationSpec) -> None:
    """Reject unknown names before any server starts (one clear line)."""
    import planners
    import sim
    from sim.errors import unknown_name

    for kind, name, known in (
            ("scenario", spec.scenario, tuple(sim.SCENARIOS)),
            ("planner", spec.planner, planners.planner_names()),
            ("solver", spec.solver, planners.SOLVERS.get(spec.planner, ())),
            ("rule set", spec.rules, tuple(sim.RULE_SETS)),
            ("cost structure", spec.cost_structure, tuple(planners.COST_STRUCTURES))):
        if name not in known and not (kind == "solver" and name is None):
            option = {"solver": "--solver ", "cost structure": "--cost-structure "}.get(kind, "")
            raise AnalysisError(f"{option and f'argument {option.strip()}: '}"
                                + unknown_name(kind, name, known, of=f"planner {spec.planner!r}"
                                               if kind == "solver" else None))
    if planners.COST_STRUCTURES[spec.cost_structure].g != spec.domain.dims:
        raise AnalysisError(f"cost structure {spec.cost_structure!r} has "
                            f"{planners.COST_STRUCTURES[spec.cost_structure].g} objectives; the "
                            f"weight domain has {spec.domain.dims}")


#: The option that sets each method parameter (messages name what the user typed).
CONFIG_OPTIONS = {"max_global_samples": "--max-gs", "boundary_points": "--boundary-points",
                  "jump_distance": "--jump-distance", "max_samples": "--max-samples",
                  "seed": "--seed", "global_sampler": "--sampler", "global_batch": "--lookahead",
                  "parallel_paths": "--lookahead"}


def parameter_differences(there: ExplorerConfig, asked: ExplorerConfig) -> str:
    """``--max-samples 30 there, 40 asked, ...``: how two configurations differ, by the
    options that set them (``none`` for an unset cap)."""
    ja, jb = there.to_json(), asked.to_json()
    said: dict[str, str] = {}
    for key in ja:
        if ja[key] != jb.get(key):
            option = CONFIG_OPTIONS.get(key, key)
            said.setdefault(option, f"{option} {_shown(ja[key])} there, "
                                    f"{_shown(jb.get(key))} asked")
    return ", ".join(said.values())


def _shown(value: Any) -> str:
    return "none" if value is None else str(value)


def existing_exploration(spec: ExplorationSpec, out_dir: Path, what: str = "--out"
                         ) -> ExplorationRecord | None:
    """The finished record already in ``out_dir`` for this exploration (None if there is
    none or it is unfinished). Raises RunDirError when ``out_dir`` holds this exploration
    with other method parameters (resuming it would silently ignore the options);
    ``what`` is the option that named the directory."""
    from sembas_client.errors import SembasError
    from sembas_client.io import load_record

    paths = exploration_files(out_dir, spec.name)
    try:
        if paths["state"].exists():
            state = load_state(paths["state"])
            try:
                if isinstance(state, dict):  # (anything else is reported below)
                    check_state_arithmetic(state)
            except StateError as exc:  # before any server starts: say which file
                raise StateError(f"{paths['state']}: {exc}") from None
            saved = ExplorerConfig.from_json(state["config"])
            if saved != spec.config:
                raise RunDirError(f"{out_dir} holds an unfinished exploration {spec.name} with "
                                  f"other parameters ({parameter_differences(saved, spec.config)})"
                                  f": resume it with the same options, or choose another "
                                  f"{what}")
            return None
        if not paths["record"].exists():
            return None
        record = load_record(paths["record"])
    except (SembasError, OSError, ValueError, KeyError, TypeError) as exc:
        detail = f"a file lacks the field {exc}" if isinstance(exc, KeyError) else str(exc)
        raise RunDirError(f"cannot read the exploration in {out_dir}: {detail}") from None
    if record.state is not None:
        return None
    if record.config != spec.config:
        raise RunDirError(f"{out_dir} holds a finished exploration {spec.name} with other "
                          f"parameters ({parameter_differences(record.config, spec.config)});"
                          f" choose another {what}")
    return record


def in_process_classifier(spec: ExplorationSpec) -> Callable[[Any], bool]:
    """Classify normalised points by running races here (no server)."""
    import sim

    def classify(point: Any) -> bool:
        race = sim.run_case(spec.case_at(spec.domain.to_weights(point)).with_(features=False))
        return race.classifications[spec.metric]

    return classify
