"""The scene browser in a real browser: Debian's headless Chromium, driven by selenium through chromedriver.

Skipped only when Chromium / chromedriver / selenium are absent (`.ci/run` installs them)."""
import shutil
import tempfile

import numpy as np
import pytest

from evaluation.evaluate import load_planner_eval
from evaluation.run_layout import PLANNERS

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--window-size=1400,1000")

try:
    import selenium  # noqa: F401
    HAVE_SELENIUM = True
except ImportError:
    HAVE_SELENIUM = False

pytestmark = pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER and HAVE_SELENIUM),
                                reason="needs Debian's chromium + chromium-driver (apt-get install chromium "
                                       "chromium-driver) and selenium (the dev extra); .ci/run installs them")


@pytest.fixture(scope="module")
def driver():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="drivever-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for f in FLAGS + (f"--user-data-dir={profile}",):
        opts.add_argument(f)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    d.set_page_load_timeout(60)
    yield d
    d.quit()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def site(small_benchmark):
    return small_benchmark / "run" / "browser"


@pytest.fixture(scope="module")
def evals(small_benchmark):
    return {p: load_planner_eval(small_benchmark / "run" / "eval" / f"{p}.npz") for p in PLANNERS}


def console_errors(driver) -> list:
    return [e for e in driver.get_log("browser") if e.get("level") in ("SEVERE", "ERROR")]


def visible_rows(driver):
    return driver.execute_script(
        "return Array.from(document.querySelectorAll('#rows tbody tr')).filter(r => !r.hidden).length")


def choose(driver, select_id: str, value: str):
    from selenium.webdriver.support.ui import Select

    Select(driver.find_element("id", select_id)).select_by_value(value)


def test_index_table_filters_and_sorting(driver, site, evals):
    driver.get((site / "index.html").as_uri())
    n_scenes = len(evals["human"]["tokens"])
    rows = driver.find_elements("css selector", "#rows tbody tr")
    assert len(rows) == n_scenes * len(PLANNERS) == visible_rows(driver)
    assert driver.find_element("id", "count").text == str(len(rows))
    # planner filter: one row per scene
    choose(driver, "f-planner", "ego-mlp")
    assert visible_rows(driver) == n_scenes
    assert driver.find_element("id", "count").text == str(n_scenes)
    # Δ sign on top of it: as many as the evaluation says
    ev = evals["ego-mlp"]
    col = {n: i for i, n in enumerate(ev["names"])}
    d = ev["scores"]["pdms/score"][:, col["drivever-fp32"]] - ev["scores"]["pdms/score"][:, col["original"]]
    choose(driver, "f-dsign", "0")
    assert visible_rows(driver) == int(np.sum(np.abs(d) <= 1e-12))
    choose(driver, "f-dsign", "")
    # gate filter across planners: rows with p > threshold
    choose(driver, "f-planner", "")
    choose(driver, "f-gate", "0")
    threshold = driver.execute_script("return window.DRIVEVER.threshold")
    closed = sum(int(np.sum(~(e["p_fp32"] > threshold))) for e in evals.values())
    assert visible_rows(driver) == closed
    driver.find_element("id", "f-reset").click()
    assert visible_rows(driver) == len(rows)
    # scenario filter: the planners' rows of that scenario's scenes
    scenarios = driver.execute_script("return window.DRIVEVER.rows.map(r => r.sc)")
    choose(driver, "f-scenario", scenarios[-1])
    assert visible_rows(driver) == scenarios.count(scenarios[-1])
    driver.find_element("id", "f-reset").click()
    # sorting by p: ascending, then descending
    header = driver.find_element("xpath", "//table[@id='rows']/thead/tr[2]/th[normalize-space()='p']")
    header.click()
    ps = driver.execute_script("return Array.from(document.querySelectorAll('#rows tbody tr'))"
                               ".map(r => window.DRIVEVER.rows[Number(r.dataset.n)].p)")
    assert ps == sorted(ps)
    header.click()
    ps = driver.execute_script("return Array.from(document.querySelectorAll('#rows tbody tr'))"
                               ".map(r => window.DRIVEVER.rows[Number(r.dataset.n)].p)")
    assert ps == sorted(ps, reverse=True)
    # the aggregates are on the page, with their figures loaded
    for anchor in ("paper-tables", "gain-vs-threshold", "gate-confusion"):
        assert driver.find_element("id", anchor)
    assert len(driver.find_elements("css selector", "table.paper")) >= 3
    assert len(driver.find_elements("css selector", "table.confusion-table")) == len(PLANNERS)
    assert driver.execute_script(
        "return Array.from(document.querySelectorAll('img.figure')).every(i => i.complete && i.naturalWidth > 0)")
    assert console_errors(driver) == []


def test_scene_page(driver, site, evals):
    driver.get((site / "index.html").as_uri())
    link = driver.find_element("css selector", "#rows tbody tr a")
    href = link.get_attribute("href")
    link.click()
    assert driver.current_url == href and href.endswith("#" + PLANNERS[0])
    imgs = driver.find_elements("css selector", "figure.cam img")
    assert len(imgs) == 4
    assert driver.execute_script("return Array.from(document.querySelectorAll('figure.cam img'))"
                                 ".every(i => i.complete && i.naturalWidth > 0)")
    table = driver.find_element("id", "subscores")
    rows = table.find_elements("css selector", "tbody tr")
    n_variants = sum(len([v for v in ("original", "drivever-fp32", "drivever-int8") if v in e["names"]])
                     for e in evals.values())
    assert len(rows) == n_variants
    heads = [th.text for th in table.find_elements("css selector", "thead th")]
    for sub in ("NC", "DAC", "TTC", "C", "EP", "PDMS", "DDC", "TLC", "LK", "HC", "EC", "EPDMS"):
        assert sub in heads
    # one BEV layer shown: the planner of the URL; switching the tab switches it
    def shown():
        return driver.execute_script("return Array.from(document.querySelectorAll('svg.bev .layer'))"
                                     ".filter(g => g.style.display !== 'none').map(g => g.dataset.planner)")

    assert len(driver.find_elements("css selector", "svg.bev .layer")) == len(PLANNERS)
    assert shown() == [PLANNERS[0]]
    driver.find_element("css selector", f'.tab[data-planner="{PLANNERS[1]}"]').click()
    assert shown() == [PLANNERS[1]]
    active = table.find_elements("css selector", "tbody tr.active")
    assert active and all(r.get_attribute("data-planner") == PLANNERS[1] for r in active)
    assert console_errors(driver) == []


def _shown_overlay_lines(driver, traj: str) -> int:
    """How many of the trajectory's polylines on the camera overlays are rendered now: no ancestor has display: none
    (Chromium 150's checkVisibility() answered true for polylines inside a hidden SVG group)."""
    return driver.execute_script(
        "const shown = e => !e || (getComputedStyle(e).display !== 'none' && shown(e.parentElement));"
        "return Array.from(document.querySelectorAll(`svg.overlay .traj[data-traj='${arguments[0]}'] polyline`))"
        ".filter(shown).length", traj)


def test_camera_overlays_sit_on_the_images_and_toggle(driver, site):
    """Every camera image carries its overlay, exactly covering it; the human / initial check boxes hide and show
    those lines on every camera; the planner tabs switch the overlays' planner layer as they do the BEV's."""
    pages = sorted((site / "scenes").glob("*.html"))
    for page in pages:  # a scene whose front camera shows the human trajectory and the first planner's
        driver.get(page.as_uri() + "#pdm-closed")
        if _shown_overlay_lines(driver, "human") and _shown_overlay_lines(driver, "initial"):
            break
    else:
        pytest.fail("no scene page shows both the human and PDM-Closed's trajectory on a camera")
    boxes = driver.execute_script(
        "return Array.from(document.querySelectorAll('figure.cam .frame')).map(f => {"
        "  const i = f.querySelector('img').getBoundingClientRect(), s = f.querySelector('svg.overlay');"
        "  const o = s ? s.getBoundingClientRect() : null;"
        "  return o && [i.x - o.x, i.y - o.y, i.width - o.width, i.height - o.height, i.width]; })")
    assert len(boxes) == 4
    for box in boxes:
        assert box is not None and max(abs(v) for v in box[:4]) < 0.5 and box[4] > 100
    human, initial = _shown_overlay_lines(driver, "human"), _shown_overlay_lines(driver, "initial")
    toggle = driver.find_element("css selector", 'input.overlay-toggle[data-traj="human"]')
    toggle.click()
    assert not toggle.is_selected()
    assert _shown_overlay_lines(driver, "human") == 0 and _shown_overlay_lines(driver, "initial") == initial
    toggle.click()
    assert _shown_overlay_lines(driver, "human") == human
    driver.find_element("css selector", 'input.overlay-toggle[data-traj="initial"]').click()
    assert _shown_overlay_lines(driver, "initial") == 0 and _shown_overlay_lines(driver, "human") == human
    driver.find_element("css selector", 'input.overlay-toggle[data-traj="initial"]').click()
    assert _shown_overlay_lines(driver, "initial") == initial
    # the overlay layers follow the planner tab: only PDM-Closed's is shown
    shown = driver.execute_script("return Array.from(document.querySelectorAll('svg.overlay .layer'))"
                                  ".filter(g => g.style.display !== 'none').map(g => g.dataset.planner)")
    assert shown == ["pdm-closed"] * 4
    driver.find_element("css selector", '.tab[data-planner="constant-velocity"]').click()
    shown = driver.execute_script("return Array.from(document.querySelectorAll('svg.overlay .layer'))"
                                  ".filter(g => g.style.display !== 'none').map(g => g.dataset.planner)")
    assert shown == ["constant-velocity"] * 4
    assert console_errors(driver) == []
