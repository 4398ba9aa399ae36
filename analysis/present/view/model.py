"""The viewer's data layer: samples grouped into explorations, and everything the pages
show, as plain data (no I/O; :mod:`.source` feeds it rows).

An exploration here is every row with the same exploration label, scenario, planner,
metric (the first of the row's metrics: the one the exploration classified) and rule set.
Rows arrive incrementally; per-exploration arrays and estimates are cached by row count,
so an update costs the new rows plus one exploration's view. Large explorations are
downsampled for drawing (a stable subset chosen by sample id); counts and estimates use
every sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
from scipy.spatial import cKDTree

from sembas_client.domain import Domain

from analysis.present import plotly as figures
from analysis.errors import BadRequest, UnknownExploration
from sim.case import recorded_rules

from analysis.present.view.source import RecordFile, Rows

#: Most samples drawn per exploration view (3D and 2D); the rest are counted, not drawn.
MAX_DRAWN = 6000
#: Most boundary points drawn with normals.
MAX_BOUNDARY = 1500
FILTERS = ("scenario", "planner", "metric", "rules")
PHASE_ORDER = ("GS", "SS", "BE")
NO_LABEL = "(no exploration label)"



def stated_volume(rec: Any) -> float | None:
    """The record's volume (a running exploration's checkpoint included), None for one
    that --max-samples cut short: a volume from part of a boundary is no estimate."""
    if rec is None or (rec.record.state is None and not rec.record.volume_estimated):
        return None
    return float(rec.record.volume)


def record_phases(record: Any) -> dict[str, int]:
    """The record's samples by phase label (GS, SS, BE), as the page counts the log's."""
    out: dict[str, int] = {}
    for sample in record.samples:
        label = sample.stage.phase.label
        out[label] = out.get(label, 0) + 1
    return out

class Key(NamedTuple):
    """What tells explorations apart: the exploration label and the FILTERS."""

    exploration: str
    scenario: str
    planner: str
    metric: str
    rules: str


@dataclass
class Group:
    """One exploration's rows (indices into the table) and caches keyed by row count."""

    key: Key
    rows: list[int] = field(default_factory=list)
    cache: dict[str, tuple[int, Any]] = field(default_factory=dict)

    def describe(self) -> dict[str, str]:
        """Its exploration label and the fields that tell explorations apart (FILTERS)."""
        return self.key._asdict()

    def cached(self, what: str, build: Any) -> Any:
        hit = self.cache.get(what)
        if hit is not None and hit[0] == len(self.rows):
            return hit[1]
        value = build()
        self.cache[what] = (len(self.rows), value)
        return value


class SampleTable:
    """Light columns of every row seen so far, appended by :meth:`add`."""

    def __init__(self) -> None:
        self.ids: list[str] = []
        self.index: dict[str, int] = {}
        self.weights: list[tuple[float, ...]] = []
        self.cls: list[bool] = []
        self.phase: list[str] = []
        self.created: list[float] = []
        self.group_of: list[Group] = []
        self.groups: dict[Key, Group] = {}
        self.version = 0

    def __len__(self) -> int:
        return len(self.ids)

    def add(self, batch: Rows) -> int:
        """Append rows (already-seen ids are skipped); returns how many were new."""
        cols = {name: i for i, name in enumerate(batch.columns)}
        c_id, c_metrics, c_exp, c_scen, c_plan = (cols["id"], cols["metrics"],
                                                  cols["exploration"], cols["scenario"],
                                                  cols["planner"])
        c_w, c_phase, c_created = cols["weights"], cols["phase"], cols["created_at"]
        c_rules = cols.get("rules")
        added = 0
        for row in batch.rows:
            sid = row[c_id]
            if sid in self.index:
                continue
            metrics = row[c_metrics]
            metric = str(metrics[0]) if metrics else "pass"
            rules = recorded_rules(row[c_rules] if c_rules is not None else None)
            key = Key(row[c_exp] or NO_LABEL, str(row[c_scen]), str(row[c_plan]), metric,
                      str(rules))
            group = self.groups.get(key)
            if group is None:
                group = self.groups[key] = Group(key)
            column = cols.get(f"cls_{metric}", cols["cls_pass"])
            self.index[sid] = len(self.ids)
            group.rows.append(len(self.ids))
            self.ids.append(sid)
            self.weights.append(row[c_w])
            self.cls.append(bool(row[column]))
            self.phase.append(str(row[c_phase] or "–"))
            self.created.append(float(row[c_created] or 0.0))
            self.group_of.append(group)
            added += 1
        if added:
            self.version += 1
        return added


@dataclass(frozen=True)
class Arrays:
    ids: list[str]
    points: np.ndarray  # (S, N) weights
    classes: np.ndarray  # (S,) bool
    phases: list[str]
    draw_key: np.ndarray  # (S,) uniform in [0, 1), stable per sample id


def _draw_key(sample_id: str) -> float:
    try:
        return int(sample_id[:8], 16) / 16 ** 8
    except ValueError:
        import zlib

        return zlib.crc32(sample_id.encode()) / 2 ** 32


class ViewModel:
    """Everything the pages show, computed from a :class:`SampleTable` and the records
    of a run directory."""

    def __init__(self) -> None:
        self.table = SampleTable()
        self.records: dict[str, RecordFile] = {}

    # ----------------------------------------------------------------- explorations

    def group_keys(self) -> dict[str, Group]:
        """Stable ids: the exploration label when it names one group, else the label with
        the rule set, scenario, planner and metric that tell them apart."""
        by_name: dict[str, list[Group]] = {}
        for g in self.table.groups.values():
            by_name.setdefault(g.key.exploration, []).append(g)
        out = {}
        for name, groups in by_name.items():
            for g in groups:
                out[name if len(groups) == 1 else
                    f"{name} [{g.key.rules}, {g.key.scenario}, {g.key.planner}, "
                    f"{g.key.metric}]"] = g
        return out

    def find(self, exploration: str) -> tuple[str, Group]:
        keys = self.group_keys()
        if exploration in keys:
            return exploration, keys[exploration]
        known = sorted(keys)
        shown = ", ".join(known[:8]) + (f" and {len(known) - 8} more" if len(known) > 8 else "")
        raise UnknownExploration(f"no exploration {exploration!r} in the store"
                                 + (f" (known: {shown})" if known else " (it has no samples)"))

    def arrays(self, group: Group) -> Arrays:
        """The group's samples as arrays, extended by the rows added since the last call
        (rows whose weights have another length than the group's first are left out)."""
        hit = group.cache.get("arrays")
        seen, old = hit if hit is not None else (0, None)
        if old is not None and seen == len(group.rows):
            return old  # type: ignore[no-any-return]
        t = self.table
        tail = group.rows[seen:]
        dims = old.points.shape[1] if old is not None else (
            len(t.weights[tail[0]]) if tail else 3)
        keep = [i for i in tail if len(t.weights[i]) == dims]
        ids = [t.ids[i] for i in keep]
        pts = np.array([t.weights[i] for i in keep], dtype=float).reshape(-1, dims)
        cls = np.array([t.cls[i] for i in keep], dtype=bool)
        keys = np.array([_draw_key(sid) for sid in ids], dtype=float)
        phases = [t.phase[i] for i in keep]
        if old is not None:
            ids, phases = old.ids + ids, old.phases + phases
            pts = np.concatenate([old.points, pts])
            cls = np.concatenate([old.classes, cls])
            keys = np.concatenate([old.draw_key, keys])
        arr = Arrays(ids, pts, cls, phases, keys)
        group.cache["arrays"] = (len(group.rows), arr)
        return arr

    def running_knn(self, group: Group) -> "RunningKnn":
        """The group's 1-NN volume, brought up to date with its new samples."""
        arr = self.arrays(group)
        lo, hi = self.domain_box(group, arr)
        hit = group.cache.get("running_knn")
        state: RunningKnn | None = hit[1] if hit is not None else None
        if state is None or not (np.array_equal(state.lo, lo)
                                 and np.array_equal(state.lo + state.scale, hi)):
            state = RunningKnn(lo, hi)  # first use, or the record's domain arrived
        state.extend(arr.points, arr.classes)
        group.cache["running_knn"] = (len(group.rows), state)
        return state

    def summaries(self, filters: Mapping[str, str] | None = None) -> list[dict[str, Any]]:
        wanted = _filters(filters)
        out = []
        for key, g in sorted(self.group_keys().items()):
            if any(getattr(g.key, f) != v for f, v in wanted.items()):
                continue
            succ = sum(self.table.cls[i] for i in g.rows)
            record = self.records.get(g.key.exploration)
            out.append({"id": key, **g.describe(), "samples": len(g.rows),
                        "successes": int(succ),
                        "phases": self.phase_counts(g),
                        "volume": stated_volume(record),
                        "done": (record.record.done_reason if record else None)})
        return out

    def filter_options(self) -> dict[str, list[str]]:
        return {f: sorted({getattr(g.key, f) for g in self.table.groups.values()})
                for f in FILTERS}

    def phase_counts(self, group: Group) -> dict[str, tuple[int, int]]:
        def build() -> dict[str, tuple[int, int]]:
            t = self.table
            counts: dict[str, list[int]] = {}
            for i in group.rows:
                c = counts.setdefault(t.phase[i], [0, 0])
                c[0 if t.cls[i] else 1] += 1
            order = [p for p in PHASE_ORDER if p in counts] + sorted(
                p for p in counts if p not in PHASE_ORDER)
            return {p: (counts[p][0], counts[p][1]) for p in order}
        return group.cached("phases", build)  # type: ignore[no-any-return]

    # ----------------------------------------------------------------- one exploration

    def boundary(self, group: Group, arr: Arrays) -> figures.BoundarySet | None:
        """Halfspaces from the exploration's record when the run directory has it; else
        estimated from the samples: boundary-exploration successes, each with the unit
        vector toward its nearest failure as the normal."""
        rec = self.records.get(group.key.exploration)
        if rec is not None and len(rec.record.boundary):
            dom = rec.record.domain
            b = np.array([h.b for h in rec.record.boundary], dtype=float)
            n = np.array([h.n for h in rec.record.boundary], dtype=float)
            scale = np.subtract(dom.upper, dom.lower)
            nw = n / scale  # a normal maps with the inverse scaling of points
            nw /= np.linalg.norm(nw, axis=1, keepdims=True).clip(1e-12)
            return figures.BoundarySet(dom.to_weights(b)[:MAX_BOUNDARY], nw[:MAX_BOUNDARY],
                                       False)
        if rec is not None and not len(arr.points):
            return None
        return group.cached("estimated_boundary", lambda: _estimated_boundary(arr))

    def volume(self, group: Group) -> dict[str, Any]:
        arr = self.arrays(group)
        rec = self.records.get(group.key.exploration)

        def build() -> dict[str, Any]:
            gs = np.array([p == "GS" for p in arr.phases], dtype=bool)
            gs_share = float(arr.classes[gs].mean()) if gs.any() else None
            return {"knn": self.running_knn(group).value, "gs_share": gs_share,
                    "gs_samples": int(gs.sum())}
        values = dict(group.cached("volume", build))
        values["stated"] = stated_volume(rec)
        values["stated_phase"] = rec.record.phase if rec is not None else None
        values["not_estimated"] = (None if rec is None or values["stated"] is not None else
                                   f"not estimated: --max-samples stopped it at "
                                   f"{len(rec.record.boundary)} of "
                                   f"{rec.record.config.boundary_points} boundary points")
        return values

    def running_volume(self, group: Group) -> dict[str, tuple[list[int], list[float]]]:
        """GS success share as global-search samples came in, and the 1-NN volume of the
        samples so far (kept up to date incrementally, at most ~60 points drawn)."""
        arr = self.arrays(group)
        counts, values = self.running_knn(group).series(60)
        gs = np.flatnonzero(np.array([p == "GS" for p in arr.phases], dtype=bool))
        series: dict[str, tuple[list[int], list[float]]] = {}
        if len(gs):
            share = np.cumsum(arr.classes[gs]) / np.arange(1, len(gs) + 1)
            pick = np.unique(np.linspace(0, len(gs) - 1, min(len(gs), 60)).astype(int))
            series["GS success share"] = ((gs[pick] + 1).tolist(), share[pick].round(4).tolist())
        if counts:
            series["1-NN volume of the samples so far"] = (counts, values)
        return series

    def domain_box(self, group: Group, arr: Arrays) -> tuple[np.ndarray, np.ndarray]:
        """The weight box (lower, upper corners) the exploration ran over: its record's
        domain when the run directory holds its record; else the paper's box
        (``Domain.paper``) for 3-D samples that all lie in it; else the samples'
        bounding box (the store keeps weights, not the domain they were drawn from)."""
        dims = arr.points.shape[1] if arr.points.ndim == 2 else 3
        rec = self.records.get(group.key.exploration)
        if rec is not None and rec.record.domain.dims == dims:
            dom = rec.record.domain
            return np.asarray(dom.lower, dtype=float), np.asarray(dom.upper, dtype=float)
        if dims == 3:
            paper = Domain.paper()
            lo, hi = np.asarray(paper.lower), np.asarray(paper.upper)
            if not len(arr.points) or ((arr.points >= lo) & (arr.points <= hi)).all():
                return lo, hi
        if len(arr.points):
            return arr.points.min(axis=0), np.maximum(arr.points.max(axis=0),
                                                      arr.points.min(axis=0) + 1e-9)
        return np.zeros(dims), np.ones(dims)

    def exploration(self, exploration: str, highlight: str | None = None) -> dict[str, Any]:
        """The page's view of one exploration: figures, counts and estimates."""
        key, group = self.find(exploration)
        arr = self.arrays(group)
        total = len(arr.ids)
        drawn = np.ones(total, dtype=bool)
        if total > MAX_DRAWN:
            # A stable subset: a sample once drawn stays drawn until the cap tightens.
            drawn = arr.draw_key < MAX_DRAWN / total
        if highlight and highlight in self.table.index:
            drawn[[i for i, s in enumerate(arr.ids) if s == highlight]] = True
        idx = np.flatnonzero(drawn)
        shown = figures.PointSet(arr.points[idx], arr.classes[idx],
                                 [arr.phases[i] for i in idx], [arr.ids[i] for i in idx])
        bnd = self.boundary(group, arr)
        k = group.key
        title = f"{k.exploration}: {k.scenario}, {k.planner}, {k.metric}, rules {k.rules}"
        figs: dict[str, Any] = {}
        dims = arr.points.shape[1] if arr.points.ndim == 2 and total else 3
        if dims >= 3:
            figs["space3d"] = figures.weight_space_3d(shown, bnd)
        figs["projections"] = figures.projections_2d(shown, bnd)
        figs["phases"] = figures.phase_counts(self.phase_counts(group))
        vol = self.volume(group)
        figs["volume"] = figures.running_volume(self.running_volume(group), vol["stated"])
        rec = self.records.get(group.key.exploration)
        return {
            "id": key, "title": title, **group.describe(), "samples": total,
            "drawn": int(len(idx)), "successes": int(arr.classes.sum()),
            "phases": self.phase_counts(group), "volume": vol,
            "boundary_points": 0 if bnd is None else int(len(bnd.points)),
            "boundary_source": ("none" if bnd is None else "estimated from samples"
                                if bnd.estimated else f"exploration record {rec.path.name}"
                                if rec else "record"),
            "record": None if rec is None else {
                "path": str(rec.path), "phase": rec.record.phase,
                "done_reason": rec.record.done_reason,
                "samples": rec.record.sample_count, "phases": record_phases(rec.record)},
            "downsampled": total > len(idx), "figures": figs}

    # ----------------------------------------------------------------- one sample

    def nearest_other(self, sample_id: str) -> tuple[str, float] | None:
        """The nearest sample of the other class in the same exploration (distance in
        the domain-normalised weight space), or None when there is none."""
        i = self.table.index[sample_id]
        group = self.table.group_of[i]
        arr = self.arrays(group)
        lo, hi = self.domain_box(group, arr)
        mine = self.table.cls[i]
        other = np.flatnonzero(arr.classes != mine)
        if not len(other) or len(self.table.weights[i]) != arr.points.shape[1]:
            return None
        tree = group.cached(f"tree_{not mine}_{tuple(lo)}_{tuple(hi)}",
                            lambda: cKDTree((arr.points[other] - lo) / (hi - lo)))
        dist, j = tree.query((np.asarray(self.table.weights[i]) - lo) / (hi - lo), k=1)
        return arr.ids[int(other[int(j)])], float(dist)

    def group_id_of(self, sample_id: str) -> str:
        group = self.table.group_of[self.table.index[sample_id]]
        return next(k for k, g in self.group_keys().items() if g is group)

    # ----------------------------------------------------------------- comparisons

    def compare(self, filters: Mapping[str, str] | None = None) -> dict[str, Any]:
        """Planners' envelopes (scalar vs vector per scenario, metric, rule set), rule
        sets side by side (per scenario, planner, metric), and every exploration's
        volume beside the paper's Table II."""
        from analysis import paper

        wanted = _filters(filters)
        groups = [g for g in self.table.groups.values()
                  if all(getattr(g.key, f) == v for f, v in wanted.items())]
        vols = {g.key: self._best_volume(g) for g in groups}
        table = [{**g.describe(), "samples": len(g.rows),
                  "volume": vols[g.key][0], "source": vols[g.key][1],
                  "paper": paper.TABLE_II.get((g.key.scenario, g.key.metric, g.key.planner))}
                 for g in sorted(groups, key=lambda g: g.key[1:] + g.key[:1])]
        envelopes, env_figs = [], []
        by_case: dict[tuple[str, str, str], dict[str, Group]] = {}
        for g in groups:
            k = g.key
            by_case.setdefault((k.scenario, k.metric, k.rules), {}).setdefault(k.planner, g)
        for (scen, metric, rules), planners in sorted(by_case.items()):
            if "scalar" not in planners or "vector" not in planners:
                continue
            probes, inside, how = self._envelope_membership(
                [planners["scalar"], planners["vector"]])
            a, b = inside
            cat = np.where(a & b, 0, np.where(a & ~b, 1, np.where(~a & b, 2, 3)))
            shares = [float(np.mean(cat == k)) for k in range(4)]
            envelopes.append({"scenario": scen, "metric": metric, "rules": rules,
                              "both": shares[0], "only_scalar": shares[1],
                              "only_vector": shares[2], "neither": shares[3], "method": how})
            env_figs.append(figures.envelope_categories(
                probes, cat, ("both succeed", "only scalar", "only vector", "neither"),
                (figures.SUCCESS, "#ff7f0e", "#1f77b4", "#cccccc"),
                f"{scen}, {metric}, rules {rules}: where each planner succeeds"))
        rules_rows: list[dict[str, Any]] = []
        by_rules: dict[tuple[str, str, str], dict[str, float | None]] = {}
        for k in vols:
            by_rules.setdefault((k.scenario, k.planner, k.metric), {})[k.rules] = vols[k][0]
        all_rules = sorted({k.rules for k in vols})
        for (scen, planner, metric), per in sorted(by_rules.items()):
            rules_rows.append({"scenario": scen, "planner": planner, "metric": metric,
                               "volumes": {r: per.get(r) for r in all_rules}})
        figs = {"envelopes": env_figs}
        if rules_rows:
            labels = [f"{r['scenario']} {r['planner']} {r['metric']}" for r in rules_rows]
            figs["rules"] = [figures.grouped_bars(
                labels, {r: [row["volumes"][r] for row in rules_rows] for r in all_rules},
                "success volume by rule set", "success volume")]
        return {"explorations": table, "envelopes": envelopes, "rules": all_rules,
                "by_rules": rules_rows, "figures": figs}

    def _best_volume(self, group: Group) -> tuple[float | None, str]:
        rec = self.records.get(group.key.exploration)
        if rec is not None and stated_volume(rec) is not None:
            return float(rec.record.volume), "SEMBAS estimate (record)"
        if rec is not None:
            return None, "not estimated (cut by --max-samples)"
        v = self.volume(group)
        if v["knn"] is not None:
            return float(v["knn"]), "1-NN over the samples"
        return None, "–"

    def _envelope_membership(self, groups: Sequence[Group], probes: int = 2000
                             ) -> tuple[np.ndarray, list[np.ndarray], str]:
        from sembas_client.structs import Halfspace
        from sembas_client.volume import Envelope, volume_points

        from analysis.present.exploration import knn_predict

        boxes = [self.domain_box(g, self.arrays(g)) for g in groups]
        box_lo = np.min([lo for lo, _ in boxes], axis=0)  # the box every group ran in
        box_hi = np.max([hi for _, hi in boxes], axis=0)
        unit = volume_points(3, probes, 42)
        pts = box_lo + unit * (box_hi - box_lo)
        inside, methods = [], []
        for g in groups:
            rec = self.records.get(g.key.exploration)
            if rec is not None and stated_volume(rec) is not None and (
                    len(rec.record.boundary) or rec.record.volume in (0.0, 1.0)):
                hs = [Halfspace(h.b, h.n) for h in rec.record.boundary]
                env = Envelope.from_halfspaces(hs, 3, empty_is_target=rec.record.volume == 1.0)
                inside.append(env.predict(rec.record.domain.from_weights(pts)))
                methods.append("halfspaces")
            else:
                arr = self.arrays(g)
                scale = box_hi - box_lo
                inside.append(knn_predict((arr.points - box_lo) / scale, arr.classes,
                                          (pts - box_lo) / scale))
                methods.append("1-NN")
        return pts, inside, " / ".join(dict.fromkeys(methods))


class RunningKnn:
    """The 1-NN success volume of a growing sample set, updated incrementally: for fixed
    seeded probe points it keeps the nearest sample's distance and class, so adding k
    samples costs probes x k distances, and the value after every CHUNK samples is kept
    for the running chart. Equal to a 1-NN classifier fitted on the samples so far."""

    CHUNK = 64

    def __init__(self, lo: np.ndarray, hi: np.ndarray, probes: int = 1000) -> None:
        from sembas_client.volume import volume_points

        self.lo, self.scale = lo, hi - lo
        self.probes = volume_points(len(lo), probes, 42)  # normalised
        self.best = np.full(probes, np.inf)
        self.best_cls = np.zeros(probes, dtype=bool)
        self.seen = 0
        self.history: list[tuple[int, float]] = []

    @property
    def value(self) -> float | None:
        return float(self.best_cls.mean()) if self.seen else None

    def extend(self, points: np.ndarray, classes: np.ndarray) -> None:
        while self.seen < len(points):
            pending = len(points) - self.seen
            # Many pending samples (a first load): bigger chunks, still ~64 chart points.
            size = self.CHUNK * max(1, pending // (64 * self.CHUNK))
            end = min(len(points), (self.seen // size + 1) * size)
            chunk = (points[self.seen:end] - self.lo) / self.scale
            dist, j = cKDTree(chunk).query(self.probes, k=1)
            closer = dist < self.best
            self.best[closer] = dist[closer]
            self.best_cls[closer] = classes[self.seen:end][np.asarray(j)[closer]]
            self.seen = end
            if end % self.CHUNK == 0:
                self.history.append((end, float(self.best_cls.mean())))

    def series(self, points: int) -> tuple[list[int], list[float]]:
        pairs = list(self.history)
        if self.seen and (not pairs or pairs[-1][0] != self.seen):
            pairs.append((self.seen, float(self.best_cls.mean())))
        if len(pairs) > points:
            pick = np.unique(np.linspace(0, len(pairs) - 1, points).astype(int))
            pairs = [pairs[i] for i in pick]
        return [c for c, _ in pairs], [round(v, 4) for _, v in pairs]


def _filters(filters: Mapping[str, str] | None) -> dict[str, str]:
    wanted = {k: v for k, v in (filters or {}).items() if v}
    bad = [k for k in wanted if k not in FILTERS]
    if bad:
        raise BadRequest(f"unknown filter {bad[0]!r}; filters: {', '.join(FILTERS)}")
    return wanted


def _estimated_boundary(arr: Arrays) -> figures.BoundarySet | None:
    be = np.array([p == "BE" for p in arr.phases], dtype=bool)
    succ = np.flatnonzero(be & arr.classes)
    fail = np.flatnonzero(~arr.classes)
    if not len(succ) or not len(fail):
        return None
    if len(succ) > MAX_BOUNDARY:  # a stable subset, as for the samples drawn
        succ = succ[np.argsort(arr.draw_key[succ], kind="stable")[:MAX_BOUNDARY]]
    _, j = cKDTree(arr.points[fail]).query(arr.points[succ], k=1)
    normals = arr.points[fail[np.asarray(j)]] - arr.points[succ]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True).clip(1e-12)
    return figures.BoundarySet(arr.points[succ], normals, True)
