"""racebound view without a browser: the data layer over real SQLite and PostgreSQL
stores, the read-only guarantee, replays of real explorations, bad input on the API and
the command line, and the HTTP transport's token rule (real sockets on loopback)."""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from analysis.present.view.app import Viewer
from analysis.errors import BadStore
from analysis.present.view.model import MAX_DRAWN
from analysis.present.view.source import open_source
from analysis.present.view.synthetic import synthetic_samples
from analysis.present.view.transport import ViewServer
from sembas_client.domain import Domain
from server import SQLiteStore, open_store
from server.access import is_loopback
from cli_support import racebound, serve_in_background

REPO = Path(__file__).resolve().parents[1]


def _get(viewer: Viewer, path: str, **query: str) -> tuple[int, dict]:
    r = viewer.handle(path, query, {})
    return r.status, json.loads(r.body)


@pytest.fixture(scope="module")
def explored(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (small) exploration of the scalar planner, raced by an embedded server."""
    out = tmp_path_factory.mktemp("view") / "run"
    done = racebound("explore", "--planner", "scalar", "--max-gs", "40", "--boundary-points",
                     "12", "--out", str(out), "--quiet", "--workers", "2", cwd=REPO)
    assert done.returncode == 0, done.stderr
    return out


# ------------------------------------------------------------------ data layer

def test_viewer_follows_a_store_being_written_on_both_backends(store_url: str) -> None:
    with open_store(store_url) as store:
        store.record(list(synthetic_samples(500, seed=1)))
        viewer = Viewer(store_url)
        status, ov = _get(viewer, "/api/overview")
        assert status == 200 and ov["samples"] == 500 and ov["store"]["ok"]
        [ex] = ov["explorations"]
        assert ex["samples"] == 500 and ex["rules"] == "authors"
        store.record(list(synthetic_samples(120, seed=2, start=2e9)))
        viewer.refresh(force=True)
        status, ov = _get(viewer, "/api/overview")
        assert ov["samples"] == 620 and ov["explorations"][0]["samples"] == 620
        status, view = _get(viewer, "/api/exploration", id=ex["id"])
        assert status == 200 and view["samples"] == 620
        assert sum(s + f for s, f in view["phases"].values()) == 620
        drawn = sum(len(t["x"]) for t in view["figures"]["space3d"]["data"][:2])
        assert drawn == 620 and not view["downsampled"]
        viewer.close()


def test_the_viewer_cannot_write_the_store(store_url: str, tmp_path: Path) -> None:
    with open_store(store_url) as store:
        store.record(list(synthetic_samples(50)))
    before = (hashlib.sha256(Path(store_url).read_bytes()).hexdigest()
              if "://" not in store_url else None)
    viewer = Viewer(store_url)
    _get(viewer, "/api/overview")
    source = viewer._source
    assert source is not None
    if source.backend == "sqlite":
        with pytest.raises(sqlite3.OperationalError, match="readonly"):
            source._conn.execute("DELETE FROM samples")  # type: ignore[attr-defined]
    else:
        import psycopg

        with pytest.raises(psycopg.errors.ReadOnlySqlTransaction):
            source._conn.execute("DELETE FROM samples")  # type: ignore[attr-defined]
        source._conn.rollback()  # type: ignore[attr-defined]
    viewer.close()
    with open_store(store_url) as store:
        assert store.count() == 50
    if before is not None:
        assert hashlib.sha256(Path(store_url).read_bytes()).hexdigest() == before


def test_large_explorations_are_downsampled_for_drawing_only(tmp_path: Path) -> None:
    path = tmp_path / "big.sqlite"
    with SQLiteStore(path) as store:
        store.record(list(synthetic_samples(3 * MAX_DRAWN)))
    viewer = Viewer(str(path))
    _, view = _get(viewer, "/api/exploration", id="synthetic-scalar-pass")
    drawn = sum(len(t["x"]) for t in view["figures"]["space3d"]["data"][:2])
    assert view["downsampled"] and view["samples"] == 3 * MAX_DRAWN
    assert drawn == view["drawn"] and 0.8 * MAX_DRAWN < drawn < 1.2 * MAX_DRAWN
    assert view["successes"] == sum(s for s, _ in view["phases"].values())
    # The estimate uses every sample: the synthetic boundary is a known plane.
    from sembas_client.volume import volume_points

    probe = np.array([0.001, 0, 0]) + volume_points(3, 20000, 1) * np.array([0.999, 1, 1])
    truth = float(np.mean(probe[:, 0] + 0.5 * probe[:, 1] - probe[:, 2] > 0.2))
    assert abs(view["volume"]["knn"] - truth) < 0.05


def test_bad_stores_are_refused_with_a_clear_reason(tmp_path: Path) -> None:
    junk = tmp_path / "junk.sqlite"
    junk.write_text("not a database " * 100)
    other = tmp_path / "other.sqlite"
    with sqlite3.connect(other) as conn:
        conn.execute("CREATE TABLE things (a)")
    partial = tmp_path / "partial.sqlite"
    with sqlite3.connect(partial) as conn:
        conn.execute("CREATE TABLE samples (id TEXT, weights TEXT)")
    cases = {tmp_path / "missing.sqlite": "no sample store at",
             junk: "is not a SQLite database", other: "not a racebound sample store",
             partial: "lacks created_at", tmp_path: "is not a file"}
    for target, message in cases.items():
        with pytest.raises(BadStore, match=message):
            Viewer(str(target))
    with pytest.raises(BadStore, match="unsupported store URL"):
        open_source("mysql://somewhere/db")
    assert not (tmp_path / "missing.sqlite").exists()
    assert junk.read_text() == "not a database " * 100


def test_a_run_directory_without_a_store_yet_is_waited_for(tmp_path: Path) -> None:
    viewer = Viewer(str(tmp_path / "samples.sqlite"), tmp_path, wait_for_store=True)
    _, ov = _get(viewer, "/api/overview")
    assert not ov["store"]["ok"] and "no sample store at" in ov["store"]["message"]
    status, err = _get(viewer, "/api/sample", id="abc")
    assert status == 503 and err["error"] == "bad_store"
    with SQLiteStore(tmp_path / "samples.sqlite") as store:
        store.record(list(synthetic_samples(30)))
    viewer.refresh(force=True)
    _, ov = _get(viewer, "/api/overview")
    assert ov["store"]["ok"] and ov["samples"] == 30
    viewer.close()


def test_rule_sets_are_read_when_the_store_has_them_and_compared(tmp_path: Path) -> None:
    path = tmp_path / "rules.sqlite"
    with SQLiteStore(path) as store:
        store.record(list(synthetic_samples(400, "a-scalar", planner="scalar", seed=1)))
        store.record(list(synthetic_samples(400, "a-vector", planner="vector", seed=2)))
        store.record(list(synthetic_samples(400, "b-scalar", planner="scalar", seed=3,
                                            rules="corrected")))
    viewer = Viewer(str(path))
    _, ov = _get(viewer, "/api/overview")
    assert ov["store"]["rules_column"] and ov["rules_note"] is None
    assert {e["id"]: e["rules"] for e in ov["explorations"]} == {
        "a-scalar": "authors", "a-vector": "authors", "b-scalar": "corrected"}
    _, ov = _get(viewer, "/api/overview", rules="authors")
    assert sorted(e["id"] for e in ov["explorations"]) == ["a-scalar", "a-vector"]
    _, cmp = _get(viewer, "/api/compare")
    [env] = cmp["envelopes"]
    assert env["rules"] == "authors" and env["method"] == "1-NN"
    assert abs(env["both"] + env["only_scalar"] + env["only_vector"] + env["neither"] - 1) < 1e-9
    assert env["both"] > 0.4 and env["only_scalar"] < 0.1  # the same plane, sampled twice
    [row] = [r for r in cmp["by_rules"] if r["planner"] == "scalar"]
    assert row["volumes"]["authors"] is not None and row["volumes"]["corrected"] is not None
    assert len(cmp["figures"]["envelopes"]) == 1 and cmp["figures"]["rules"]
    status, none = _get(viewer, "/api/compare", rules="nope")
    assert status == 200 and none["explorations"] == [] and none["envelopes"] == []
    viewer.close()


def test_a_sample_is_replayed_from_a_postgresql_store(pg_dsn: str) -> None:
    with open_store(pg_dsn) as store:
        store.record(list(synthetic_samples(200, seed=4)))
    viewer = Viewer(pg_dsn)
    sid = viewer.model.table.ids[150]
    status, s = _get(viewer, "/api/sample", id=sid)
    assert status == 200, s
    # Synthetic rows were never raced: the replay runs the real race at those weights
    # and says the model is not the one that logged them.
    assert s["this"]["id"] == sid and not s["this"]["same_model"]
    assert s["other"]["class"] != s["this"]["class"] and len(s["this"]["rounds"]) == 30
    status, err = _get(viewer, "/api/sample", id="nope")
    assert status == 404 and err["error"] == "unknown_sample"
    viewer.close()


def test_a_store_from_before_rule_sets_reads_as_corrected(tmp_path: Path) -> None:
    path = tmp_path / "old.sqlite"
    with SQLiteStore(path) as store:
        store.record(list(synthetic_samples(100)))
    with sqlite3.connect(path) as conn:  # the schema before the rules column
        conn.execute("ALTER TABLE samples DROP COLUMN rules")
    viewer = Viewer(str(path))
    _, ov = _get(viewer, "/api/overview")
    assert not ov["store"]["rules_column"] and "'corrected'" in ov["rules_note"]
    assert [e["rules"] for e in ov["explorations"]] == ["corrected"]
    viewer.close()


def _off_box_exploration(tmp_path: Path) -> tuple[Path, Path, Domain]:
    """An exploration of a 3-D weight domain that is not the paper's box (a sphere in
    normalised units, explored without races), its record in a run directory and its
    samples in a store, as ``racebound explore`` leaves them."""
    from sembas_client import ExplorerConfig, run
    from sembas_client.io import save_record
    from sembas_client.shapes import Sphere
    from server.store import Sample
    from sim.case import RaceCase
    from sim.wire import Outcome

    domain = Domain((0.0, 0.0, 0.0), (2.0, 4.0, 2.0), ("theta1", "theta2", "theta3"))
    sphere = Sphere(3, 0.3, (0.6, 0.55, 0.5))
    record = run(sphere.classify, ExplorerConfig(boundary_points=30, max_global_samples=80),
                 domain=domain)
    run_dir = tmp_path / "run"
    save_record(run_dir / "off-box.exploration.json", record)
    rows = []
    for s in record.samples:
        case = RaceCase(weights=tuple(float(w) for w in domain.to_weights(s.point)),
                        metrics=("pass",))
        rows.append(Sample(id=Sample.new_id(), created_at=1e9 + s.id, cache_key=case.key("x"),
                           fingerprint="x", client="test", request_id=str(s.id),
                           exploration="off-box", phase=s.stage.phase.label, case=case,
                           decided=("pass",), stopped_early=True,
                           outcome=Outcome(bool(s.cls), False, False, 1.0, 0.5,
                                           (0.0, 0.0, 0.0), 0), duration_ms=1.0))
    with SQLiteStore(run_dir / "samples.sqlite") as store:
        store.record(rows)
    return run_dir, run_dir / "samples.sqlite", domain


def test_a_3d_exploration_off_the_paper_box_is_shown_in_its_own_domain(tmp_path: Path) -> None:
    """The viewer reads the exploration's recorded domain, not the paper's box: the
    1-NN volume and the nearest-other distances are in that domain's units."""
    run_dir, store, domain = _off_box_exploration(tmp_path)
    viewer = Viewer(str(store), run_dir)
    model = viewer.model
    group = model.find("off-box")[1]
    lo, hi = model.domain_box(group, model.arrays(group))
    assert (tuple(lo), tuple(hi)) == (domain.lower, domain.upper)
    _, view = _get(viewer, "/api/exploration", id="off-box")
    table = model.table
    cls, pts = np.array(table.cls), np.array(table.weights)
    scale = np.subtract(domain.upper, domain.lower)

    def knn_volume(lower: np.ndarray, upper: np.ndarray) -> float:  # 1-NN over fixed probes
        from scipy.spatial import cKDTree
        from sembas_client.volume import volume_points

        _, j = cKDTree((pts - lower) / (upper - lower)).query(volume_points(3, 1000, 42))
        return float(cls[j].mean())

    expected = knn_volume(np.asarray(domain.lower), np.asarray(domain.upper))
    assert view["volume"]["knn"] == pytest.approx(expected, abs=1e-12)
    paper = Domain.paper()  # what the viewer used for every 3-D exploration
    assert abs(knn_volume(np.asarray(paper.lower), np.asarray(paper.upper)) - expected) > 0.1
    for i in (int(np.flatnonzero(cls)[0]), int(np.flatnonzero(~cls)[-1])):
        other, dist = model.nearest_other(table.ids[i])
        d = np.linalg.norm((pts[cls != cls[i]] - pts[i]) / scale, axis=1)
        assert dist == pytest.approx(d.min(), rel=1e-9)
        assert other == np.array(table.ids)[cls != cls[i]][int(np.argmin(d))]
    viewer.close()
    # Without the record, samples outside the paper's box are not squeezed into it.
    alone = Viewer(str(store))
    group = alone.model.find("off-box")[1]
    arr = alone.model.arrays(group)
    lo, hi = alone.model.domain_box(group, arr)
    assert (lo <= arr.points.min(axis=0)).all() and (hi >= arr.points.max(axis=0)).all()
    assert hi[1] > 1.0
    alone.close()


# ------------------------------------------------------------------ real explorations

def test_replays_agree_with_the_log_and_pair_with_the_nearest_other_class(explored: Path
                                                                          ) -> None:
    viewer = Viewer(str(explored / "samples.sqlite"), explored)
    _, ov = _get(viewer, "/api/overview")
    [ex] = ov["explorations"]
    _, view = _get(viewer, "/api/exploration", id=ex["id"])
    assert view["boundary_source"].startswith("exploration record")
    record = json.loads((explored / f"{ex['id']}.exploration.json").read_text())
    assert view["boundary_points"] == len(record["boundary"])
    [cone] = [t for t in view["figures"]["space3d"]["data"] if t["type"] == "cone"]
    assert len(cone["u"]) == len(record["boundary"])
    lengths = np.linalg.norm(np.array([cone["u"], cone["v"], cone["w"]]), axis=0)
    assert np.allclose(lengths, 1.0, atol=1e-4)  # unit normals, in weight units
    assert view["volume"]["stated"] == pytest.approx(record["volume"])

    table = viewer.model.table
    ids = np.array(table.ids)
    cls = np.array(table.cls)
    pts = np.array(table.weights)
    for sid in (ids[cls][0], ids[~cls][-1]):
        status, s = _get(viewer, "/api/sample", id=str(sid))
        assert status == 200, s
        this, other = s["this"], s["other"]
        assert this["agrees"] and this["same_model"] and other["agrees"]
        assert this["class"] != other["class"] and s["exploration"] == ex["id"]
        assert len(this["rounds"]) == 30
        # The nearest sample of the other class, by brute force.
        mine = cls[table.index[str(sid)]]
        scale = np.array([0.999, 1.0, 1.0])
        d = np.linalg.norm((pts[cls != mine] - pts[table.index[str(sid)]]) / scale, axis=1)
        assert s["distance"] == pytest.approx(d.min(), rel=1e-6)
        assert other["id"] == ids[cls != mine][int(np.argmin(d))]
        labels = {e["label"] for e in this["events"]}
        assert ("passed" in labels) == this["outcome"]["passed"]
        assert ("left the track" in labels) == this["outcome"]["out_of_bounds"]
        assert s["differences"] and s["divergence"] is not None
        assert len(this["figure"]["frames"]) == 30
    status, err = _get(viewer, "/api/sample", id="0" * 32)
    assert status == 404 and err["error"] == "unknown_sample" and "0" * 32 in err["message"]
    status, err = _get(viewer, "/api/exploration", id="nope")
    assert status == 404 and err["error"] == "unknown_exploration"
    assert ex["id"] in err["message"]
    viewer.close()


def test_without_a_record_the_boundary_is_estimated_from_the_samples(explored: Path) -> None:
    viewer = Viewer(str(explored / "samples.sqlite"))
    _, ov = _get(viewer, "/api/overview")
    _, view = _get(viewer, "/api/exploration", id=ov["explorations"][0]["id"])
    assert view["boundary_source"] == "estimated from samples"
    assert view["boundary_points"] > 0 and view["volume"]["stated"] is None
    viewer.close()


# ------------------------------------------------------------------ command line

def test_view_command_reports_bad_input_in_one_line(explored: Path, tmp_path: Path) -> None:
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"\x00garbage" * 64)
    store = str(explored / "samples.sqlite")
    cases = [
        (["--store", str(tmp_path / "none.sqlite")], "no sample store at"),
        (["--store", str(junk)], "is not a SQLite database"),
        ([str(tmp_path / "no-such-dir")], "argument RUN_DIR: "),
        (["--store", store, "--exploration", "nope"], "no exploration 'nope'"),
        (["--store", store, "--sample", "feedface"], "no sample 'feedface'"),
        (["--store", store, "--host", "0.0.0.0"], "--token TOKEN or $RACEBOUND_TOKEN"),
        (["--store", store, "--port", "70000"], "argument --port: a port is 0 to 65535"),
    ]
    env = {k: v for k, v in os.environ.items()
           if k not in ("RACEBOUND_TOKEN", "RACEBOUND_INSECURE")}
    for args, message in cases:
        done = racebound("view", *args, cwd=REPO, env=env)
        assert done.returncode == 2, (args, done.stderr)
        assert message in done.stderr and "Traceback" not in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "none.sqlite").exists()


def test_view_command_serves_the_page_until_terminated(explored: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "analysis", "view", str(explored),
                             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.startswith("racebound view: http://127.0.0.1:"), first
        url = first.split(": ", 1)[1].strip()
        with urllib.request.urlopen(url + "api/overview", timeout=30) as r:
            assert json.load(r)["records"] == 1
    finally:
        proc.terminate()
        assert proc.wait(timeout=30) == 0


# ------------------------------------------------------------------ transport

def test_http_transport_token_rule_and_offline_assets(explored: Path) -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    viewer = Viewer(str(explored / "samples.sqlite"), explored, token="s3cret")
    server = serve_in_background(ViewServer(viewer, "127.0.0.1", 0))
    base = server.url
    try:
        with pytest.raises(urllib.error.HTTPError) as denied:
            urllib.request.urlopen(base, timeout=10)
        assert denied.value.code == 401 and json.load(denied.value)["error"] == "unauthorized"
        with urllib.request.urlopen(base + "?token=s3cret", timeout=10) as r:
            page = r.read().decode()
            cookie = r.headers["Set-Cookie"].split(";")[0]
        assert "/static/plotly.min.js" in page and "https://" not in page
        req = urllib.request.Request(base + "api/overview", headers={"Cookie": cookie})
        with urllib.request.urlopen(req, timeout=10) as r:
            assert json.load(r)["samples"] > 0
        req = urllib.request.Request(base + "static/plotly.min.js",
                                     headers={"Authorization": "Bearer s3cret"})
        with urllib.request.urlopen(req, timeout=30) as r:
            js = r.read()
        assert len(js) > 1_000_000 and b"plotly.js" in js[:2000]
        req = urllib.request.Request(base + "api/overview", data=b"{}",
                                     headers={"Authorization": "Bearer s3cret"})
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(req, timeout=10)
        assert refused.value.code == 405
        req = urllib.request.Request(base + "nowhere", headers={"Authorization": "Bearer s3cret"})
        with pytest.raises(urllib.error.HTTPError) as missing:
            urllib.request.urlopen(req, timeout=10)
        assert missing.value.code == 404 and json.load(missing.value)["error"] == "not_found"
    finally:
        server.stop()


# ------------------------------------------------------------------ static report

def test_the_report_embeds_the_interactive_3d_view_self_contained(explored: Path,
                                                                   tmp_path: Path) -> None:
    from analysis.present.report import build_report

    record = next(explored.glob("*.exploration.json"))
    html_path, _, rep = build_report([record], tmp_path, edge_cases=0, explain=False)
    page = html_path.read_text()
    assert len(rep.interactive) == 1 and "Plotly.newPlot('iview1'" in page
    assert "<script src" not in page and "plotly.js" in page[:200_000]
    spec = page.split("<div id='iview1'", 1)[1].split("var f=", 1)[1].split(
        ";Plotly.newPlot", 1)[0]
    fig = json.loads(spec.replace("<\\/", "</"))
    kinds = [t["type"] for t in fig["data"]]
    assert kinds.count("scatter3d") == 4 and "cone" in kinds  # classes, boundary, normals
    boundary = json.loads(record.read_text())["boundary"]
    assert len(fig["data"][2]["x"]) == len(boundary)
