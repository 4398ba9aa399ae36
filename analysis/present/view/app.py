"""The viewer application: requests in, responses out (plain values; no sockets here).

:class:`Viewer` owns the read-only store source, the run directory's records and the
:class:`~.model.ViewModel`; :meth:`Viewer.handle` maps a GET path and query to a
:class:`Response`. Every answer is a page, a static asset, or JSON; errors are JSON
``{"error": code, "message": ...}`` with a 4xx/5xx status, never a traceback.
"""

from __future__ import annotations

import hmac
import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from sim.case import LEGACY_RULES, recorded_rules
from sim.wire import METRICS

from analysis.present import plotly as figures
from analysis.errors import BadRequest, BadStore, Unauthorized, UnknownSample, ViewError
from analysis.present.view.model import FILTERS, ViewModel
from analysis.present.replay import (feature_differences, first_divergence, run_logged_race,
                                     trace_race)
from analysis.present.view.source import RunDirRecords, StoreSource, open_source

#: Shortest time between two reads of the store (s): several tabs share one read.
MIN_REFRESH_S = 0.2
TOKEN_COOKIE = "racebound_view_token"
STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
          "/compare": ("compare.html", "text/html; charset=utf-8"),
          "/static/view.js": ("view.js", "application/javascript; charset=utf-8"),
          "/static/view.css": ("view.css", "text/css; charset=utf-8")}


@dataclass
class Response:
    status: int
    content_type: str
    body: bytes
    headers: dict[str, str] = field(default_factory=dict)

    @classmethod
    def json(cls, payload: Any, status: int = 200) -> "Response":
        return cls(status, "application/json", json.dumps(payload, allow_nan=False,
                                                          default=_jsonable).encode())

    @classmethod
    def error(cls, exc: ViewError) -> "Response":
        return cls.json(exc.to_json(), exc.status)


def _jsonable(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON: {type(value).__name__}")


def plotly_js() -> bytes:
    """plotly.js as bundled with the plotly package (no network)."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs().encode()


class Viewer:
    """The application behind ``racebound view``.

    Args:
        store: a SQLite path, ``sqlite:///`` URL or ``postgresql://`` DSN.
        run_dir: where exploration records are (optional).
        token: when set, every request must carry it (``Authorization: Bearer``, the
            ``token`` query parameter once, or the cookie that sets).
        wait_for_store: a missing SQLite store is waited for (the page says so) instead
            of being an error at start.
    """

    def __init__(self, store: str, run_dir: Path | None = None, *, token: str | None = None,
                 wait_for_store: bool = False) -> None:
        self.store_target, self.run_dir, self.token = store, run_dir, token or None
        self.model = ViewModel()
        self.records = RunDirRecords(run_dir)
        self._lock = threading.RLock()
        self._source: StoreSource | None = None
        self.store_error: BadStore | None = None
        self._last_refresh = 0.0
        self._replays: OrderedDict[tuple[str, str | None], Any] = OrderedDict()
        self._replay_lock = threading.Lock()
        self._assets: dict[str, bytes] = {}
        try:
            self._source = open_source(store)
        except BadStore as exc:
            if not (wait_for_store and "no sample store at" in str(exc)):
                raise
            self.store_error = exc
        self.refresh(force=True)

    # ----------------------------------------------------------------- data

    @property
    def store_url(self) -> str:
        return self._source.url if self._source is not None else str(self.store_target)

    def refresh(self, force: bool = False) -> None:
        """Read new rows and changed records (at most every MIN_REFRESH_S)."""
        with self._lock:
            now = time.monotonic()
            if not force and now - self._last_refresh < MIN_REFRESH_S:
                return
            self._last_refresh = now
            try:
                if self._source is None:
                    self._source = open_source(self.store_target)
                self.model.table.add(self._source.fetch_new())
                self.store_error = None
            except BadStore as exc:
                self.store_error = exc
            self.model.records = self.records.scan()

    def _require_store(self) -> StoreSource:
        if self._source is None:
            raise self.store_error or BadStore(f"no sample store at {self.store_target}")
        return self._source

    def close(self) -> None:
        with self._lock:
            if self._source is not None:
                self._source.close()

    # ----------------------------------------------------------------- routes

    def handle(self, path: str, query: Mapping[str, str], headers: Mapping[str, str],
               method: str = "GET") -> Response:
        """One request -> one response; never raises."""
        try:
            cookie = None
            if self.token is not None:
                cookie = self._authorise(query, headers)
            if method not in ("GET", "HEAD"):
                return Response.json({"error": "method_not_allowed",
                                      "message": "the viewer only answers GET"}, 405)
            response = self._route(path, query)
            if cookie:
                response.headers["Set-Cookie"] = cookie
            return response
        except ViewError as exc:
            return Response.error(exc)
        except Exception as exc:  # noqa: BLE001 - every request gets an answer
            return Response.json({"error": "internal",
                                  "message": f"the viewer failed on {path}: "
                                             f"{type(exc).__name__}: {exc}"}, 500)

    def _authorise(self, query: Mapping[str, str], headers: Mapping[str, str]) -> str | None:
        assert self.token is not None
        given = None
        auth = headers.get("authorization", "")
        scheme, _, value = auth.partition(" ")
        if scheme.lower() == "bearer":
            given = value.strip()
        elif "token" in query:
            given = query["token"]
        else:
            for part in headers.get("cookie", "").split(";"):
                name, _, value = part.strip().partition("=")
                if name == TOKEN_COOKIE:
                    given = value
        if given is None or not hmac.compare_digest(given.encode(), self.token.encode()):
            raise Unauthorized("missing or wrong token: open the page as "
                               "http://HOST:PORT/?token=TOKEN (the token the viewer was "
                               "started with, --token or $RACEBOUND_TOKEN)")
        if "token" in query:
            return f"{TOKEN_COOKIE}={self.token}; HttpOnly; SameSite=Strict; Path=/"
        return None

    def _route(self, path: str, query: Mapping[str, str]) -> Response:
        if path in STATIC:
            name, ctype = STATIC[path]
            return Response(200, ctype, self._asset(name), {"Cache-Control": "no-cache"})
        if path == "/static/plotly.min.js":
            return Response(200, "application/javascript; charset=utf-8",
                            self._asset("plotly"), {"Cache-Control": "max-age=86400"})
        if path == "/favicon.ico":
            return Response(204, "image/x-icon", b"")
        if path == "/healthz":
            return Response.json({"status": "ok", "store": self.store_url,
                                  "samples": len(self.model.table)})
        if path == "/api/overview":
            return Response.json(self.overview(_filters_of(query)))
        if path == "/api/exploration":
            return Response.json(self.exploration(_need(query, "id"), query.get("highlight")))
        if path == "/api/sample":
            return Response.json(self.sample(_need(query, "id")))
        if path == "/api/compare":
            return Response.json(self.compare(_filters_of(query)))
        return Response.json({"error": "not_found", "message": f"no page {path}; pages: /, "
                              "/compare; data: /api/overview, /api/exploration?id=, "
                              "/api/sample?id=, /api/compare"}, 404)

    def _asset(self, name: str) -> bytes:
        if name not in self._assets:
            self._assets[name] = plotly_js() if name == "plotly" else (
                resources.files(__package__).joinpath("static", name).read_bytes())
        return self._assets[name]

    # ----------------------------------------------------------------- payloads

    def overview(self, filters: Mapping[str, str]) -> dict[str, Any]:
        self.refresh()
        with self._lock:
            store = {"url": self.store_url, "ok": self.store_error is None,
                     "message": str(self.store_error) if self.store_error else None,
                     "backend": getattr(self._source, "backend", None),
                     "rules_column": bool(self._source is not None and self._source.has_rules)}
            # a record written after the last sample (a fast exploration's final record)
            # changes what the page shows too, so it is part of the version
            records = sorted((r.name, r.mtime) for r in self.model.records.values())
            version = f"{self.model.table.version}:{hash(tuple(records)) & 0xffffffff:x}"
            return {"store": store, "samples": len(self.model.table),
                    "version": version,
                    "explorations": self.model.summaries(filters),
                    "options": self.model.filter_options(),
                    "records": len(self.model.records),
                    "record_problems": dict(self.records.problems),
                    "rules_note": None if store["rules_column"] else
                    f"this store has no rules column: its samples are shown as rule set "
                    f"{LEGACY_RULES!r}"}

    def exploration(self, exploration: str, highlight: str | None = None) -> dict[str, Any]:
        self.refresh()
        with self._lock:
            if not len(self.model.table):
                self._require_store()  # an unreadable store says so, not "unknown"
            return self.model.exploration(exploration, highlight)

    def compare(self, filters: Mapping[str, str]) -> dict[str, Any]:
        self.refresh()
        with self._lock:
            return self.model.compare(filters)

    def sample(self, sample_id: str) -> dict[str, Any]:
        """A sample's replay beside its nearest sample of the other class."""
        if not sample_id or len(sample_id) > 200:
            raise BadRequest("a sample id is 1 to 200 characters")
        with self._lock:
            source = self._require_store()
            row = _decoded(source.fetch_sample(sample_id))
            if row is None:
                raise UnknownSample(f"no sample {sample_id!r} in the store {self.store_url}")
            if sample_id not in self.model.table.index:
                self.refresh(force=True)
            group_id = self.model.group_id_of(sample_id) if (
                sample_id in self.model.table.index) else None
            near = self.model.nearest_other(sample_id) if group_id else None
            other_row = _decoded(source.fetch_sample(near[0])) if near else None
        this = self._replayed(row)
        out: dict[str, Any] = {"id": sample_id, "exploration": group_id, "this": this,
                               "other": None, "distance": None, "differences": [],
                               "divergence": None}
        if other_row is not None and near is not None:
            other = self._replayed(other_row)
            out.update(other=other, distance=near[1])
            a, b = self._race(row), self._race(other_row)
            if a.features is not None and b.features is not None:
                out["differences"] = [d.__dict__ for d in feature_differences(a.features,
                                                                               b.features)]
            out["divergence"] = first_divergence(a, b)
        return out

    def _rules_of(self, row: Mapping[str, Any]) -> str:
        return recorded_rules(row.get("rules"))

    def _race(self, row: Mapping[str, Any]) -> Any:
        key = (str(row["id"]), self._rules_of(row))
        with self._replay_lock:
            if key in self._replays:
                self._replays.move_to_end(key)
                return self._replays[key]
        race = run_logged_race(dict(row), self._rules_of(row))
        with self._replay_lock:
            self._replays[key] = race
            while len(self._replays) > 64:
                self._replays.popitem(last=False)
        return race

    def _replayed(self, row: Mapping[str, Any]) -> dict[str, Any]:
        weights, metrics = row["weights"], row["metrics"]
        metric = metrics[0] if metrics else "pass"
        logged = {m: bool(row[f"cls_{m}"]) for m in METRICS}
        race = self._race(row)
        trace = trace_race(race)
        replayed = {k: bool(v) for k, v in race.classifications.items()}
        o = race.outcome
        cls = "success" if logged[metric] else "failure"
        return {
            "id": row["id"], "weights": weights, "phase": row.get("phase"),
            "scenario": row["scenario"], "planner": row["planner"], "solver": row.get("solver"),
            "rules": self._rules_of(row), "metric": metric, "class": cls,
            "logged": logged, "replayed": replayed,
            "agrees": replayed[metric] == logged[metric],
            "same_model": race.fingerprint == row.get("fingerprint"),
            "cached_from": row.get("cached_from"),
            "outcome": {"passed": o.passed, "out_of_bounds": o.out_of_bounds,
                        "collision": o.collision, "min_distance_m": round(o.min_distance, 3),
                        "lead_fraction": round(o.lead_fraction, 3)},
            "rounds": [{"round": r.number, "attacker": r.attacker_action + 1,
                        "attacker_action": r.actions[r.attacker_action],
                        "defender": r.defender_action + 1,
                        "defender_action": r.actions[r.defender_action],
                        "attacker_ahead": r.attacker_ahead, "adjusted": r.adjusted}
                       for r in trace.rounds],
            "events": [{"label": e.label, "round": e.round} for e in trace.events],
            "figure": figures.race_track(trace, f"{cls} ({metric}) at θ = "
                                         + ", ".join(f"{w:.3f}" for w in weights))}


def _decoded(row: dict[str, Any] | None) -> dict[str, Any] | None:
    """A full store row with its JSON-encoded tuples decoded."""
    if row is None:
        return None
    out = dict(row)
    for name in ("weights", "metrics"):
        if isinstance(out.get(name), str):
            out[name] = list(json.loads(out[name]))
    return out


def _need(query: Mapping[str, str], name: str) -> str:
    value = query.get(name)
    if not value:
        raise BadRequest(f"missing query parameter {name!r}")
    return value


def _filters_of(query: Mapping[str, str]) -> dict[str, str]:
    return {k: query[k] for k in FILTERS if query.get(k)}
