"""A campaign's explorations on a Dask cluster, one task each (``campaign --cluster``).

An exploration is deterministic given its seed and look-ahead K (its record depends on
the classes told, never on their order or timing: ``sembas_client.remote``), so it need
not be driven race by race from here: :func:`explore_task` runs a whole exploration as
one Dask task, on a worker, with its races in that worker's race process
(``server.runners.dask_preload.race_slot``: each race under its time limit, as on the
gateway path), K at a time, exactly the requests the explorer asks for. The driver
(:func:`explore_on_cluster`) only stores the task's samples in the run's sample log, as
the embedded server would have stored them (one row per race run, the same case, key
and labels), and writes the exploration's files as a local run does.

Faults: a task lost with its worker is run again by Dask from the exploration's start
(or the state it was resumed from): its result is the same, and nothing of the lost run
was stored, so nothing is stored twice. A sample is stored when its exploration's task
is back; a driver stopped meanwhile loses only those unstored answers, and the run
resumes as a local one does (finished explorations kept, the others from their saved
state). A scheduler that goes away ends the run with :class:`ClusterLost`.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sembas_client.errors import DriverError
from sembas_client.explorer import Explorer
from sembas_client.record import ExplorationRecord
from sim.wire import RunRequest

from analysis.campaigns.explore import ExplorationSpec, load_or_new_explorer, write_exploration

#: A race process that died is raced on again this many times (a client of a server
#: retries a crashed worker's race once) before the sample counts as failed.
CRASH_RETRIES = 1


@dataclass(frozen=True)
class Raced:
    """One race an exploration task ran: the run request it stands for and the race
    process's reply (``("ok", RaceAnswer)``, ``("timeout", None)``...)."""

    request: RunRequest
    case: Any  # sim.case.RaceCase, as the server's checks resolve it
    reply: tuple[str, Any]
    #: answered by an earlier race of the same key in this task (not raced again)
    cached: bool = False


@dataclass(frozen=True)
class ExplorationDone:
    """What :func:`explore_task` returns: the explorer at its end (done, or stopped by
    its own ``max_samples``), every race run, and why failed samples failed."""

    name: str
    explorer: Explorer
    raced: tuple[Raced, ...]
    failures: tuple[str, ...]
    worker: str


def explore_task(spec: ExplorationSpec, explorer: Explorer, catalog: Any, limits: Any,
                 fingerprints: Mapping[str, str], where: str) -> ExplorationDone:
    """A Dask task: run ``explorer`` (``spec``'s, fresh or resumed) to its end with its
    races in this worker's race process, K (the look-ahead) at a time. ``catalog`` and
    ``limits`` are the driver's (``server.protocol.Catalog``, ``server.limits.Limits``):
    each request is checked and resolved as the embedded server would check it, and
    raced under ``limits.race_timeout_s``; a key raced before in this task (its
    ``fingerprints``: the driver's, per rule set) is answered by that race, as the
    server's log would answer it; ``where`` labels failures (the scheduler)."""
    from distributed import get_worker

    from server import protocol as P
    from server.errors import ProtocolError
    from server.runners.dask_preload import race_slot

    fields = spec.request_fields()
    answered: dict[str, tuple[str, Any]] = {}  # cache key -> its race's "ok" reply
    raced: list[Raced] = []
    failures: list[str] = []
    seq = 0
    with race_slot() as race:
        while not explorer.done:
            asked = explorer.ask()
            if not asked:
                raise RuntimeError(f"exploration {spec.name}: the explorer asks nothing "
                                   "and is not done")
            jobs: list[tuple[int, RunRequest, Any]] = []
            refused: list[tuple[int, str]] = []
            failed_now: dict[str, tuple[str, Any]] = {}
            for req in asked:
                seq += 1
                weights = [float(w) for w in explorer.domain.to_weights(req.point)]
                run = RunRequest(**{**fields, "weights": weights, "exploration": spec.name,
                                    "phase": req.phase.label}, id=f"0-{seq}")
                try:
                    jobs.append((req.id, run, P.check_run(run, catalog, limits)))
                except ProtocolError as exc:
                    refused.append((req.id, f"{where}: {exc.code}: {exc}"))
            # a race already run here answers its key again, as the server's log would
            # (the driver stores it as a cached answer): each case raced once
            keys = [c.key(fingerprints[c.rules]) for _, _, c in jobs]
            fresh = {k: c for k, (_, _, c) in zip(keys, jobs) if k not in answered}
            replies = race(tuple(fresh.values()), limits.race_timeout_s, "blob")
            for key, case, reply in zip(fresh, fresh.values(), replies):
                for _ in range(CRASH_RETRIES):
                    if reply[0] != "crashed":
                        break
                    reply = race((case,), limits.race_timeout_s, "blob")[0]
                if reply[0] == "ok":
                    answered[key] = reply
                else:
                    failed_now[key] = reply
            for (rid, run, case), key in zip(jobs, keys):
                if key in fresh:
                    reply = answered.get(key) or failed_now[key]
                    raced.append(Raced(run, case, reply, cached=False))
                    fresh.pop(key)  # a second request of the key in this batch: cached
                else:
                    reply = answered.get(key) or failed_now[key]
                    raced.append(Raced(run, case, reply, cached=True))
                outcome, value = reply
                if outcome == "ok":
                    explorer.tell(rid, value.outcome.classifications()[spec.metric])
                    continue
                why = {"timeout": f"timeout: the race exceeded {limits.race_timeout_s:g} s",
                       "crashed": f"race_failed: {value}", "rejected": f"rejected: {value}"
                       }.get(outcome, "internal_error: the race failed in its worker")
                failures.append(f"{where}: {why}")
                explorer.tell(rid, failed=True)
            for rid, why in refused:
                failures.append(why)
                explorer.tell(rid, failed=True)
    return ExplorationDone(spec.name, explorer, tuple(raced), tuple(failures),
                           str(get_worker().address))


def samples_of(done: ExplorationDone, fingerprints: Mapping[str, str], client: str,
               lookup: Callable[[str], Any]) -> list[Any]:
    """The sample-log rows of ``done``'s answered races (``server.store.Sample``), as
    the embedded server writes them (``server.core.new_sample``, ``cached_sample``): a
    key the log already has (``lookup(key)``: its row whose race ran, or None) or that
    an earlier row here has is a cached answer pointing at that row; a race that failed
    is no row there either. ValueError if a race answered under another model."""
    from dataclasses import replace

    from server.store import Sample

    rows = []
    ran: dict[str, Any] = {}
    now = time.time()
    for r in done.raced:
        outcome, answer = r.reply
        if outcome != "ok":
            continue
        fingerprint = fingerprints[r.case.rules]
        if answer.fingerprint != fingerprint:
            raise ValueError(f"a worker answered with model {answer.fingerprint}, the "
                             f"driver runs {fingerprint} under rule set {r.case.rules!r}")
        key = r.case.key(fingerprint)
        req = r.request
        hit = ran.get(key) or lookup(key)
        if hit is not None:
            rows.append(replace(hit, id=Sample.new_id(), created_at=now, client=client,
                                request_id=req.id, exploration=req.exploration,
                                phase=req.phase, cached_from=hit.id, features=None))
            continue
        row = Sample(
            id=Sample.new_id(), created_at=now, cache_key=key, fingerprint=fingerprint,
            client=client, request_id=req.id, exploration=req.exploration, phase=req.phase,
            case=r.case, decided=answer.decided, stopped_early=answer.stopped_early,
            outcome=answer.outcome, duration_ms=answer.duration_ms, cached_from=None,
            features=answer.feature_blob())
        ran[key] = row
        rows.append(row)
    return rows


async def explore_on_cluster(specs: Sequence[ExplorationSpec], out_dir: Path,
                             make_runner: Callable[[], Any],
                             on_done: Callable[[ExplorationDone, int], None] | None = None,
                             ) -> dict[str, list[str]]:
    """Run ``specs`` (resumed from their saved states in ``out_dir`` where there are
    some) as one Dask task each on the runner ``make_runner()`` builds (a
    ``server.runners.cluster.DaskRunner``), storing each one's samples in
    ``out_dir/samples.sqlite`` and writing its files as each task comes back;
    ``on_done(result, rows stored)`` after each. Returns the failed samples' reasons
    by exploration (those with some). The first task error (or ClusterLost) is raised
    once every other task has ended and been written."""
    from server import protocol as P
    from server.errors import RaceError
    from server.limits import Limits
    from server.store_url import open_store

    out_dir.mkdir(parents=True, exist_ok=True)
    explorers = {s.name: load_or_new_explorer(out_dir, s) for s in specs}
    runner = make_runner()
    await runner.start()
    failures: dict[str, list[str]] = {}
    store = open_store(str(out_dir / "samples.sqlite"))
    try:
        catalog, limits = P.Catalog.from_registries(), Limits()
        client = f"cluster:{runner.scheduler}"
        fingerprints = runner._identity["fingerprints"]
        writing = asyncio.Lock()

        async def one(spec: ExplorationSpec) -> None:
            done: ExplorationDone = await runner.run_task(
                explore_task, spec, explorers[spec.name], catalog, limits, fingerprints,
                str(runner.scheduler))
            async with writing:  # one exploration's rows at a time: its lookups see
                # the rows stored before
                rows = await asyncio.to_thread(samples_of, done, fingerprints, client,
                                               store.lookup)
                # stored in the log before the files say the exploration went on
                await asyncio.to_thread(store.record, rows)
            if done.failures:
                failures[spec.name] = list(done.failures)
            write_exploration(out_dir, spec, ExplorationRecord.from_explorer(done.explorer),
                              {"per_server": {str(runner.scheduler): len(done.raced)},
                               "servers": [str(runner.scheduler)],
                               "error": done.failures and f"{len(done.failures)} failed "
                               f"race(s), counted as outside the success mode; first: "
                               f"{done.failures[0]}" or None})
            if on_done is not None:
                on_done(done, len(rows))

        results = await asyncio.gather(*(one(s) for s in specs), return_exceptions=True)
        for r in results:
            if isinstance(r, RaceError):  # the scheduler gone, a task lost too often
                raise DriverError(f"the cluster {runner.scheduler}: {r}") from None
            if isinstance(r, BaseException):
                raise r
    finally:
        store.close()
        await runner.close()
    return failures


__all__ = ["CRASH_RETRIES", "ExplorationDone", "Raced", "explore_on_cluster",
           "explore_task", "samples_of"]
