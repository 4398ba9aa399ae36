"""racebound view in a real browser (headless Chromium through selenium and Debian's
chromedriver): the page follows a running exploration without reloading, a click on a
sample shows its replay, every view is drawn (screenshots are not blank), and bad input
shows its message on the page.

Set RACEBOUND_VIEW_SHOTS=DIR to keep the screenshots."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pytest

from cli_support import serve_in_background
from racebound.analysis.present.view.app import Viewer
from synthetic import synthetic_samples
from racebound.analysis.present.view.transport import ViewServer
from racebound.server.store import SQLiteStore

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader", "--window-size=1400,1800")

pytestmark = pytest.mark.skipif(
    not (os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER)),
    reason="needs Debian's chromium and chromium-driver (apt-get install chromium "
           "chromium-driver; .ci/run installs them)")


@pytest.fixture
def browser() -> Iterator[Any]:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for flag in FLAGS:
        options.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="racebound-chromium-")
    options.add_argument(f"--user-data-dir={profile}")
    options.binary_location = CHROMIUM
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def wait_for(what: str, check: Callable[[], Any], timeout: float = 60.0) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            value = check()
        except Exception:  # noqa: BLE001 - the page may be mid-update
            value = None
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def text(driver: Any, element_id: str) -> str:
    return str(driver.execute_script(
        f"const e = document.getElementById('{element_id}'); return e ? e.textContent : ''"))


def painted(driver: Any, element_id: str) -> bool:
    return bool(driver.execute_script(
        f"return document.getElementById('{element_id}').dataset.painted"))


def check_not_blank(driver: Any, element_id: str, shots: Path, name: str) -> None:
    """The element's screenshot has real content: pixel variance, and a share of pixels
    that are neither the background nor near it."""
    from matplotlib.image import imread

    element = driver.find_element("id", element_id)
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", element)
    png = element.screenshot_as_png
    (shots / f"{name}.png").write_bytes(png)
    pixels = imread(io.BytesIO(png), format="png")[..., :3]
    grey = pixels.mean(axis=2)
    background = np.median(grey)
    drawn = np.mean(np.abs(grey - background) > 0.1)
    assert grey.std() > 0.03 and drawn > 0.005, (name, float(grey.std()), float(drawn))


@pytest.fixture
def shots(tmp_path: Path) -> Iterator[Path]:
    folder = tmp_path / "shots"
    folder.mkdir()
    yield folder
    keep = os.environ.get("RACEBOUND_VIEW_SHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        for png in folder.glob("*.png"):
            shutil.copy(png, Path(keep) / png.name)


def click_a_sample(driver: Any) -> str:
    """A real mouse click on the first drawn failure in the first 2D projection."""
    from selenium.webdriver.common.action_chains import ActionChains

    found = driver.execute_script("""
        const gd = document.getElementById('projections');
        const xa = gd._fullLayout.xaxis, ya = gd._fullLayout.yaxis;
        const t = gd.data.find(t => t.name === 'failure' && t.x.length);
        const r = gd.getBoundingClientRect();
        return [xa._offset + xa.l2p(t.x[0]) - r.width / 2,
                ya._offset + ya.l2p(t.y[0]) - r.height / 2, t.customdata[0]];""")
    element = driver.find_element("id", "projections")
    ActionChains(driver).move_to_element_with_offset(element, int(found[0]), int(found[1])
                                                     ).pause(0.3).click().perform()
    return str(found[2])


def test_page_follows_a_running_exploration_and_replays_a_clicked_sample(
        browser: Any, tmp_path: Path, shots: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    view = subprocess.Popen([sys.executable, "-m", "racebound", "view", str(run), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    explore = None
    try:
        assert view.stdout is not None
        url = view.stdout.readline().split(": ", 1)[1].strip()
        browser.get(url)
        # Before the exploration starts its store does not exist: the page says so.
        wait_for("the missing-store message", lambda: "no sample store at" in text(browser,
                                                                                  "error"))
        browser.execute_script("window.notReloaded = 42")
        explore = subprocess.Popen(
            [sys.executable, "-m", "racebound", "explore", "--planner", "vector",
             "--solver", "cvxpy", "--out", str(run), "--max-gs", "60",
             "--boundary-points", "60", "--workers", "1",
             # sequential, on one worker, and each race a convex program per round (tens
             # of ms): slow enough for the page (polling every 0.5 s) to see it grow
             # however fast the machine is; the compiled planner's races (1 ms) ran a
             # 1000-sample exploration past two of the page's looks on a quiet machine
             "--lookahead", "1", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        first = wait_for("the first samples", lambda: int(text(browser, "total-samples")),
                         timeout=120)
        seen = [first]
        while explore.poll() is None and len(set(seen)) < 3:
            seen.append(int(text(browser, "total-samples")))
            time.sleep(0.2)
        assert len(set(seen)) >= 3, f"the count did not grow while exploring: {seen}"
        assert text(browser, "error") == ""
        assert browser.execute_script("return window.notReloaded") == 42
        wait_for("the exploration's plots", lambda: all(painted(browser, p) for p in (
            "space3d", "projections", "phases", "volume")))
        assert int(text(browser, "exp-samples")) > 0
        _, err = explore.communicate(timeout=300)
        assert explore.returncode == 0, err
        total = len(list(_ids(run / "samples.sqlite")))
        wait_for("the final count", lambda: int(text(browser, "total-samples")) == total)
        wait_for("the record's boundary", lambda: "exploration record" in text(browser,
                                                                             "exp-facts"))
        wait_for("the redraw", lambda: browser.execute_script(
            "return document.getElementById('space3d').dataset.painted") == str(total))
        clicked = click_a_sample(browser)
        shown = wait_for("the clicked sample's replay", lambda: browser.execute_script(
            "return document.getElementById('sample-panel').dataset.sample"), timeout=90)
        assert shown in _ids(run / "samples.sqlite")
        assert shown == clicked or len(shown) == 32
        wait_for("both replays drawn", lambda: painted(browser, "replay-this")
                 and painted(browser, "replay-other"))
        assert "replay agrees with the log" in text(browser, "this-facts")
        assert "nearest of the other class" in text(browser, "other-facts")
        assert "round 1" in browser.execute_script(
            "return JSON.stringify(document.getElementById('replay-this').layout.sliders)")
        assert browser.find_elements("css selector", "#differences td")
        for element in ("space3d", "projections", "phases", "volume", "replay-this",
                        "replay-other"):
            check_not_blank(browser, element, shots, element)
        browser.save_screenshot(str(shots / "page.png"))
        browser.get(url.rstrip("/") + "/compare")
        wait_for("the comparison tables", lambda: "vector" in text(browser, "volumes"))
        wait_for("the rule-set chart", lambda: painted(browser, "rules-0"))
        check_not_blank(browser, "rules-0", shots, "compare-rules")
        browser.save_screenshot(str(shots / "compare.png"))
        # The static report's interactive 3D view, opened from the file (no server).
        from racebound.analysis.present.report import build_report

        html_path, _, _ = build_report(list(run.glob("*.exploration.json")), tmp_path / "rep",
                                       edge_cases=0, explain=False)
        browser.get(html_path.resolve().as_uri())
        wait_for("the report's 3D view", lambda: browser.execute_script(
            "const d = document.getElementById('iview1'); return !!(d && d._fullLayout && d.querySelector('canvas'))"))
        time.sleep(1.0)
        check_not_blank(browser, "iview1", shots, "report-3d")
    finally:
        if explore is not None and explore.poll() is None:
            explore.terminate()
            explore.wait(timeout=60)
        view.terminate()
        assert view.wait(timeout=30) == 0


def _ids(path: Path) -> set[str]:
    import sqlite3

    with sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True) as conn:
        return {r[0] for r in conn.execute("SELECT id FROM samples")}


def test_page_shows_bad_input_and_compares_planners(browser: Any, tmp_path: Path,
                                                    shots: Path) -> None:
    path = tmp_path / "samples.sqlite"
    with SQLiteStore(path) as store:
        store.record(list(synthetic_samples(3000, "s-scalar", planner="scalar", seed=1)))
        store.record(list(synthetic_samples(3000, "s-vector", planner="vector", seed=2)))
    before = path.read_bytes()
    server = serve_in_background(ViewServer(Viewer(str(path)), "127.0.0.1", 0))
    try:
        browser.get(server.url + "?exploration=nope")
        message = wait_for("the unknown-exploration message",
                           lambda: "no exploration 'nope'" in text(browser, "error"))
        assert message and "s-scalar" in text(browser, "error")
        browser.get(server.url + "?exploration=s-scalar&sample=feedface")
        wait_for("the unknown-sample message",
                 lambda: "no sample 'feedface'" in text(browser, "error"))
        wait_for("the exploration drawn anyway", lambda: painted(browser, "space3d"))
        browser.get(server.url + "compare")
        wait_for("the envelope comparison", lambda: painted(browser, "env-0"))
        assert "only vector" in text(browser, "envelopes")
        check_not_blank(browser, "env-0", shots, "compare-envelopes")
    finally:
        server.stop()
    assert path.read_bytes() == before
