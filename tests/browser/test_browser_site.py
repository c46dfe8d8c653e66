"""The scene browser's files, checked against the run's evaluation arrays (no browser needed)."""
import json
import math
import os
import re
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from browser.aggregates import auroc, label_threshold, markdown_table_html
from browser.rows import VALUE_KEYS, scene_page_name
from browser.run_data import load_run
from browser.site import MARKER, build_site
from evaluation.evaluate import load_planner_eval
from evaluation.run_layout import PLANNERS

SVG_NS = "http://www.w3.org/2000/svg"


def read_data_js(site):
    text = (site / "data.js").read_text()
    assert text.startswith("window.DRIVEVER = ") and text.rstrip().endswith(";")
    return json.loads(text[len("window.DRIVEVER = "):].rstrip().rstrip(";"))


@pytest.fixture(scope="module")
def run(small_benchmark):
    return small_benchmark / "run"


def test_markdown_table_to_html():
    html = markdown_table_html("| a | **b** |\n|---|---:|\n| x \\| y | 1.0 |\n| <i> | 2 |")
    assert "<th>a</th><th><b>b</b></th>" in html
    assert "<td>x | y</td><td>1.0</td>" in html and "<td>&lt;i&gt;</td>" in html
    with pytest.raises(ValueError, match="not a Markdown table"):
        markdown_table_html("no table here")


def test_auroc_on_known_orders():
    assert auroc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert auroc([0.9, 0.8, 0.2, 0.1], [0, 0, 1, 1]) == 0.0
    assert auroc([0.5, 0.5, 0.5, 0.5], [0, 1, 0, 1]) == 0.5
    assert auroc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == 0.75  # 3 of 4 (pos, neg) pairs ordered
    assert math.isnan(auroc([0.1, 0.2], [1, 1]))


def test_the_benchmark_wrote_the_browser(run):
    site = run / "browser"
    assert (site / MARKER).exists() and (site / "index.html").exists()
    data = read_data_js(site)
    n_scenes = len(load_planner_eval(run / "eval" / "human.npz")["tokens"])
    assert len(data["rows"]) == n_scenes * len(PLANNERS)


def test_rows_follow_the_evaluation_arrays(run, tmp_path):
    info = build_site(run, tmp_path / "site", max_scenes=2, progress=False, log=lambda m: None)
    site = tmp_path / "site"
    data = read_data_js(site)
    assert info["rows"] == len(data["rows"]) == 2 * len(PLANNERS) and info["scenes"] == 2
    thr_label, _ = label_threshold(load_run(run))
    human = load_planner_eval(run / "eval" / "human.npz")
    assert thr_label == pytest.approx(np.nanmean(human["scores"]["pdms/score"][:, human["names"].index("original")]))
    evs = {p: load_planner_eval(run / "eval" / f"{p}.npz") for p in PLANNERS}
    threshold = data["threshold"]
    for r in data["rows"]:
        ev = evs[r["pl"]]
        i = ev["tokens"].index(r["t"])
        assert i == r["i"]
        p = float(ev["p_fp32"][i])
        assert r["p"] == pytest.approx(p, abs=1e-4)
        assert r["g"] == int(p > threshold) and r["r"] == int(ev["gated_fp32"][i])
        for arr, variant in ((r["b"], "original"), (r["a"], "drivever-fp32")):
            col = ev["names"].index(variant)
            for k, v in zip(VALUE_KEYS, arr):
                m, s = k.split(".")
                want = ev["scores"][f"{m}/{s}"][i, col]
                assert (v is None and not np.isfinite(want)) or v == pytest.approx(want, abs=1e-4)
        before = r["b"][VALUE_KEYS.index("pdms.score")]
        assert r["nd"] == (None if before is None else int(before <= thr_label))
        col0, col1 = ev["names"].index("original"), ev["names"].index("drivever-fp32")
        changed = []
        for k in VALUE_KEYS:
            m, s = k.split(".")
            b, a = ev["scores"][f"{m}/{s}"][i, col0], ev["scores"][f"{m}/{s}"][i, col1]
            if s != "score" and not (np.isnan(a) and np.isnan(b)) and not abs(a - b) <= 1e-9:
                changed.append(k)
        assert r["ch"] == changed
        assert r["href"] == f"scenes/{scene_page_name(i, r['t'])}#{r['pl']}"
    pages = sorted((site / "scenes").glob("*.html"))
    assert len(pages) == 2
    for page in pages:
        html = page.read_text()
        assert len(re.findall(r'<figure class="cam" data-camera="CAM_\w+"><div class="frame"><img src="\.\./cams/',
                              html)) == 4
        assert html.count('<svg xmlns="http://www.w3.org/2000/svg" class="overlay"') == 4
        # one layer per planner in the BEV and in each camera overlay
        assert html.count('<g class="layer"') == 5 * len(PLANNERS) and 'id="subscores"' in html
        for src in re.findall(r'<img src="\.\./([^"]+)"', html):
            assert (site / src).stat().st_size > 0
    index = (site / "index.html").read_text()
    for heading in ("Paper tables", "Table 1: PDMS", "Table 2: EPDMS", "Gain vs threshold", "Gate confusion"):
        assert heading in index
    assert (site / "figures" / "gain_vs_threshold.png").stat().st_size > 1000
    assert (site / "figures" / "gate_confidence.png").stat().st_size > 1000
    # no third-party or network references anywhere in the site
    for f in site.rglob("*"):
        if f.suffix in (".html", ".js", ".css"):
            assert not re.search(r"(https?:)?//[a-z]", f.read_text().replace("http://www.w3.org/2000/svg", "")), f


def _overlay_lines(svg: ET.Element, planner: str | None, traj: str) -> list[np.ndarray]:
    """The coloured polylines (not their halos) of one trajectory group of a camera overlay."""
    ns = {"s": SVG_NS}
    scope = svg if planner is None else svg.find(f"s:g[@class='layer'][@data-planner='{planner}']", ns)
    group = scope.find(f"s:g[@class='traj'][@data-traj='{traj}']", ns)
    return [np.array([[float(v) for v in pt.split(",")] for pt in line.get("points").split()])
            for line in group.findall("s:polyline", ns) if line.get("stroke") != "#000"]


def _same_lines(got: list[np.ndarray], want: list[np.ndarray]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, atol=0.006)  # written with 2 decimals


def test_camera_overlays_project_the_trajectories_with_the_logs_calibration(run, tmp_path):
    """Per scene page and camera: the overlay's user units are the source JPEG's pixels, and its human and initial
    lines are the trajectories (from the ego along the ground) projected with the calibration the log stores for
    that camera, which is the camera rig the world rendered the JPEG with."""
    import cv2

    from scenes.camera_projection import CameraCalibration, ground_points, project_polyline
    from scenes.navsim_io import log_path, read_log
    from scenes.render import default_rig

    site = tmp_path / "site"
    build_site(run, site, max_scenes=3, progress=False, log=lambda m: None)
    data = load_run(run, max_scenes=3)
    drawn = 0
    for sc in data.scenes:
        frame = next(f for f in read_log(log_path(run / "data", data.split, sc.log_name)) if f["token"] == sc.token)
        html = (site / "scenes" / scene_page_name(sc.index, sc.token)).read_text()
        for cam, src in sc.cameras.items():
            figure = re.search(rf'<figure class="cam" data-camera="{cam}">.*?</figure>', html).group(0)
            svg = ET.fromstring(re.search(r"<svg .*?</svg>", figure).group(0))
            h, w = cv2.imread(str(src)).shape[:2]
            assert svg.get("viewBox") == f"-0.5 -0.5 {w} {h}"
            cal = CameraCalibration.from_navsim(frame["cams"][cam])
            rendered = {c.name: c for c in default_rig(w, h)}[cam]
            np.testing.assert_allclose(cal.intrinsic, rendered.intrinsic, atol=1e-12)
            np.testing.assert_allclose(cal.rotation, rendered.rotation, atol=1e-12)
            np.testing.assert_allclose(cal.translation, rendered.translation, atol=1e-12)

            def projected(poses, cal=cal, w=w, h=h):
                return project_polyline(cal, ground_points(np.vstack([[0.0, 0.0], poses[:, :2]])), w, h)

            _same_lines(_overlay_lines(svg, None, "human"), projected(sc.human))
            drawn += len(_overlay_lines(svg, None, "human"))
            for planner in data.planners:
                ev = data.evals[planner]
                initial = ev["trajectories"][sc.index, data.variant_columns(planner)["original"]]
                _same_lines(_overlay_lines(svg, planner, "initial"), projected(np.asarray(initial, np.float64)))
    assert drawn > 0  # some human trajectory is in view


def test_rebuild_replaces_only_a_site(run, tmp_path):
    out = tmp_path / "site"
    build_site(run, out, max_scenes=1, progress=False, log=lambda m: None)
    (out / "stale.txt").write_text("x")
    build_site(run, out, max_scenes=1, progress=False, log=lambda m: None)
    assert not (out / "stale.txt").exists() and (out / "index.html").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".site")]  # no temp folders left
    other = tmp_path / "mine"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(ValueError, match="not a site written by `drivever browse`"):
        build_site(run, other, progress=False, log=lambda m: None)
    assert (other / "keep.txt").exists()


def _linked_copy(run, dst):
    """A copy of the run folder whose files are hard links (cheap); the tests only delete files in it."""
    shutil.copytree(run, dst, copy_function=os.link, ignore=shutil.ignore_patterns("browser"))
    return dst


@pytest.mark.parametrize("remove, stage", [
    ("stages/world.json", "world"),
    ("data/metric_cache", "world"),
    ("stages/plan.json", "plan"),
    ("eval/human.npz", "evaluate"),
    ("stages/evaluate.json", "evaluate"),
    ("report/report.json", "report"),
])
def test_a_missing_stage_output_names_the_stage(run, tmp_path, remove, stage):
    from drivever.cli import main

    copy = _linked_copy(run, tmp_path / "run")
    target = copy / remove
    shutil.rmtree(target) if target.is_dir() else target.unlink()
    with pytest.raises(FileNotFoundError, match=f"`{stage}` stage"):
        load_run(copy)
    assert main(["browse", str(copy), "--quiet"]) == 2
    assert not (copy / "browser").exists()


def test_an_evaluation_without_events_asks_for_the_evaluate_stage(run, tmp_path):
    from scenes.atomic import read_npz, write_npz

    copy = _linked_copy(run, tmp_path / "run")
    path = copy / "eval" / "ego-mlp.npz"
    arrays, meta = read_npz(path)
    path.unlink()  # a hard link: the original stays
    write_npz(path, {k: v for k, v in arrays.items() if not k.startswith("events__")}, meta)
    with pytest.raises(ValueError, match="older `evaluate` stage.*`evaluate` stage"):
        load_run(copy)


def test_bad_arguments(run, tmp_path, capsys):
    from drivever.cli import main

    assert main(["browse", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["browse", str(run), "--max-scenes", "0"])


def test_worker_processes_write_the_same_site(run, tmp_path):
    a, b = tmp_path / "one", tmp_path / "two"
    build_site(run, a, max_scenes=3, progress=False, log=lambda m: None, workers=1)
    build_site(run, b, max_scenes=3, progress=False, log=lambda m: None, workers=2)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.suffix != ".png")
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.suffix != ".png")
    assert len([f for f in files if f.parts[0] == "scenes"]) == 3
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f


def test_without_the_human_planner_the_dataset_label_threshold_is_used(run, tmp_path):
    copy = _linked_copy(run, tmp_path / "run")
    manifest = copy / "stages" / "evaluate.json"
    m = json.loads(manifest.read_text())
    m["info"]["planners"] = [p for p in m["info"]["planners"] if p != "human"]
    manifest.unlink()
    manifest.write_text(json.dumps(m))
    data = load_run(copy, max_scenes=1)
    want = json.loads((copy / "dataset" / "manifest.json").read_text())["thresholds"]["human_pdms"]["value"]
    assert label_threshold(data)[0] == want
    (copy / "dataset" / "manifest.json").unlink()
    with pytest.raises(FileNotFoundError, match="`dataset` stage"):
        label_threshold(data)
