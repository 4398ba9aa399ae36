"""``racebound campaign``: the paper's 24 boundary explorations, several at a time.

Every (scenario, planner, outcome) exploration runs concurrently through one embedded
validation server (or the given ``--server`` URLs): their requests share one queue, so
all race workers stay busy. The run directory keeps, under ``campaign/``:

- ``{name}.json`` (the exploration's one name, e.g. ``inside_edge-vector-pass-authors``):
  the finished exploration record, with a ``race`` field naming what was explored (what
  ``racebound report`` reads; directories written before the name was one keep
  ``inside_edge__vector__pass__authors.json``, read as the same exploration);
- ``explorations/``: every exploration's files (our record, SEMBAS's result JSON, the
  authors' sample log, a resumable state while unfinished), the embedded server's
  SQLite sample log (features recomputed from it on demand, or kept with
  ``--feature-blobs``) and its JSON log.

Resuming: finished explorations are kept, unfinished ones continue from their saved
state (checkpointed during the run), and races the sample log already holds are
answered from it, so a re-run after an interruption adds nothing twice.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from sembas_client.io import load_record, write_json_atomic
from sembas_client.remote import ExplorationProgress

from analysis.errors import RunDirError
from analysis.campaigns.explore import (ExplorationSpec, existing_exploration, exploration_files,
                                        explore_many)
from analysis.progress import Progress, ticking
from analysis.rundir import CAMPAIGN_DIR

PLANNERS = ("scalar", "vector")


def campaign_specs(scenarios: Sequence[str], planners: Sequence[str], metrics: Sequence[str],
                   template: ExplorationSpec, rules: Sequence[str] = ("authors",)
                   ) -> list[ExplorationSpec]:
    """Every exploration, rule-set-major so a partial campaign holds whole tables; the
    template's solver goes to the planners that have solvers (not the scalar one)."""
    import planners as catalog

    return [template.with_case(scenario=s, planner=p, metric=m, rules=r,
                               solver=template.solver if catalog.SOLVERS.get(p) else None)
            for r, s, p, m in itertools.product(rules, scenarios, planners, metrics)]


def result_path(run_dir: Path, spec: ExplorationSpec) -> Path:
    """Where the finished record is published (an older directory's, if it has one)."""
    path = run_dir / CAMPAIGN_DIR / f"{spec.name}.json"
    legacy = _legacy_result_path(run_dir, spec)
    return legacy if not path.exists() and legacy.exists() else path


def _legacy_result_path(run_dir: Path, spec: ExplorationSpec) -> Path:
    """The name campaigns gave a published record before the one name (kept readable)."""
    return run_dir / CAMPAIGN_DIR / (f"{spec.scenario}__{spec.planner}__{spec.metric}"
                                     f"__{spec.rules}.json")


def finished(run_dir: Path, spec: ExplorationSpec) -> bool:
    """Whether the exploration is published finished, with the parameters of ``spec``;
    RunDirError if it is there with others (a re-run would silently keep the old
    record), as ``racebound explore`` refuses a finished ``--out``."""
    from analysis.campaigns.explore import parameter_differences

    path = result_path(run_dir, spec)
    if not path.exists():
        unfinished = exploration_files(run_dir / CAMPAIGN_DIR / "explorations", spec.name)
        existing_exploration(spec, unfinished["state"].parent, what="RUN_DIR")
        return False
    record = load_record(path)
    if record.config != spec.config:
        raise RunDirError(f"{run_dir} holds a finished exploration {spec.name} with other "
                          f"parameters ({parameter_differences(record.config, spec.config)}); "
                          "run with the same options, or choose another RUN_DIR")
    return record.state is None


def publish(run_dir: Path, spec: ExplorationSpec) -> Path | None:
    """Copy a finished exploration's record into campaign/ with its ``race`` labels."""
    files = exploration_files(run_dir / CAMPAIGN_DIR / "explorations", spec.name)
    if not files["record"].exists():
        return None
    record = load_record(files["record"])
    if record.state is not None:
        return None
    data = record.to_json()
    data["race"] = {"scenario": spec.scenario, "planner": spec.planner, "metric": spec.metric,
                    "solver": spec.solver, "cost_structure": spec.cost_structure,
                    "rules": spec.rules}
    path = write_json_atomic(run_dir / CAMPAIGN_DIR / f"{spec.name}.json", data)
    # One record per exploration: an older directory's copy under the old name goes.
    _legacy_result_path(run_dir, spec).unlink(missing_ok=True)
    return path


class CampaignProgress(Progress):
    """``campaign | explorations 3/24 done | samples 5123 (712/s) | elapsed 10s | eta``:
    the samples answered move from the first second; the eta is the samples still to
    come at this run's rate. An exploration's samples to come are projected from its
    boundary-exploration samples per boundary point so far (up to its target and any
    cap); one without a projection yet is taken to need what the others need on
    average."""

    def __init__(self, total: int, boundary_points: int = 250,
                 max_samples: int | None = None, **kwargs: Any) -> None:
        kwargs.setdefault("log_interval", 5.0)
        super().__init__(total, "campaign", **kwargs)
        self.samples = 0
        self.target, self.cap = boundary_points, max_samples
        #: exploration -> (samples in its record, boundary-exploration samples, boundary
        #: points, finished)
        self.explorations: dict[str, tuple[int, int, int, bool]] = {}

    def explored(self, name: str, samples: int, mesh_samples: int, boundary_points: int,
                 finished: bool) -> None:
        self.explorations[name] = (samples, mesh_samples, boundary_points, finished)

    def remaining_samples(self) -> float | None:
        """Samples still to come, projected; None while nothing can be projected."""
        projected: dict[str, float] = {}
        for name, (samples, mesh, points, finished) in self.explorations.items():
            if finished:
                projected[name] = samples
            elif points > 1:  # the root's samples are global and surface search
                need = samples + (self.target - points) * mesh / (points - 1)
                projected[name] = min(need, self.cap) if self.cap else need
        unfinished = [n for n, (*_, f) in self.explorations.items() if not f]
        if not projected:
            return None if unfinished or self.done < self.total else 0.0
        typical = sum(projected.values()) / len(projected)
        # not heard of in this run yet (those finished before it are not to come)
        waiting = self.total - self._initial - len(self.explorations)
        left = sum(projected.get(n, typical) - self.explorations[n][0] for n in unfinished)
        return max(left, 0.0) + max(waiting, 0) * typical

    def tick(self) -> None:
        self.update(0)

    def due(self) -> None:
        """Draw the line at the next update whatever the interval."""
        self._last = -float("inf")

    def line(self) -> str:
        elapsed = time.perf_counter() - self._start
        rate = self.samples / elapsed if elapsed > 0 else 0.0
        left = self.remaining_samples()
        eta = ("0s" if self.done >= self.total else "?" if left is None or rate <= 0
               else f"{max(left / rate, 1):.0f}s")
        return (f"{self.label} | explorations {self.done}/{self.total} done | samples "
                f"{self.samples} ({rate:.0f}/s) | elapsed {elapsed:.0f}s | eta {eta}")


def run_campaign(run_dir: Path, specs: Sequence[ExplorationSpec], *, urls: Sequence[str] = (),
                 workers: int | None = None, window: int = 16, quiet: bool = False,
                 samples_budget: int | None = None, token: str | None = None,
                 runner: Callable[[], Any] | None = None,
                 cluster: Callable[[], Any] | None = None) -> dict[str, Any]:
    """Run the explorations that are not finished yet; returns a summary dict. The
    embedded server races on ``runner`` (a function building a
    ``server.runners.base.RaceRunner``; default: its local processes). With ``cluster``
    (a function building a ``server.runners.cluster.DaskRunner``) each exploration runs
    as one task on the cluster instead (:mod:`analysis.campaigns.cluster_campaign`), unless a
    ``samples_budget`` shared by all needs them driven from here: then the embedded
    server races on the cluster."""
    if cluster is not None and samples_budget is not None:
        runner, cluster = cluster, None
    todo = [s for s in specs if not finished(run_dir, s)]
    out_dir = run_dir / CAMPAIGN_DIR / "explorations"
    config = specs[0].config if specs else None
    bar = CampaignProgress(len(specs), enabled=not quiet, initial=len(specs) - len(todo),
                           boundary_points=config.boundary_points if config else 250,
                           max_samples=config.max_samples if config else None)
    counted: set[str] = set()
    started = time.perf_counter()

    def on_progress(p: ExplorationProgress) -> None:
        if bar.samples == 0:
            bar.due()  # show at once that samples are coming in
        bar.samples = p.total_samples
        bar.explored(p.name, p.status.used,
                     p.status.samples_per_stage.get("boundary_exploration", 0),
                     p.status.boundary_points, p.status.phase.value == "done")
        if p.status.phase.value == "done" and p.name not in counted:
            counted.add(p.name)
            bar.update(1)
        else:
            bar.update(0)

    async def main() -> Any:
        return await ticking(explore_many(todo, out_dir, urls=urls, workers=workers,
                                          token=token, window=window,
                                          samples_budget=samples_budget,
                                          on_progress=on_progress, checkpoint_s=10.0,
                                          runner=runner),
                             bar.tick, 1.0)

    def on_task(done: Any, stored: int) -> None:
        status = done.explorer.status()
        bar.samples += status.used
        bar.explored(done.name, status.used,
                     status.samples_per_stage.get("boundary_exploration", 0),
                     status.boundary_points, True)
        bar.update(1)

    async def on_cluster() -> Any:
        from analysis.campaigns.cluster_campaign import explore_on_cluster

        assert cluster is not None
        bar.due()
        return await ticking(explore_on_cluster(todo, out_dir, cluster, on_task), bar.tick,
                             1.0)

    result = None
    failures: dict[str, list[str]] = {}
    try:
        if todo and cluster is not None:
            failures = asyncio.run(on_cluster())
        elif todo:
            result, _ = asyncio.run(main())
            failures = dict(result.failures)
    finally:
        bar.close()
    for s in specs:
        publish(run_dir, s)
    return {"ran": [s.name for s in todo], "skipped": len(specs) - len(todo),
            "elapsed_s": time.perf_counter() - started,
            "servers": [] if result is None else [
                (r.url, r.answered, r.retried) for r in result.servers],
            "failures": failures}


def checks_path(run_dir: Path) -> Path:
    return run_dir / CAMPAIGN_DIR / "checks" / "volume.json"


def run_checks(run_dir: Path, specs: Sequence[ExplorationSpec], samples: int,
               workers: int | None = None, runner: Callable[[], Any] | None = None) -> int:
    """Add uniform volume checks (:mod:`analysis.campaigns.volume_check`) for the specs that have
    none of this size yet, raced on ``runner`` (a function building a
    ``server.runners.base.RaceRunner``; default: ``workers`` local processes); returns
    how many were run."""
    from analysis.campaigns.volume_check import check_key, check_volumes, load_checks, save_checks

    known = load_checks(checks_path(run_dir))
    todo = [s for s in specs if check_key(s) not in known
            or known[check_key(s)].samples != samples]
    if todo:
        known.update(check_volumes(todo, samples, workers=workers, runner=runner))
        save_checks(checks_path(run_dir), known)
    return len(todo)
