"""`drivever browse`: write the static scene browser of a benchmark run.

The site opens from disk (file://): no server, no network, no third-party assets. The index's table data are a
`data.js` file (a script, since browsers refuse fetch() of local files), the scripts and styles are the project's
own (browser/static/), every image is written here (BEV SVGs inside the scene pages, camera JPEGs, figure PNGs).
The site is built in a temporary folder beside the destination and swapped in at the end, so an interrupted build
leaves the previous site as it was.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import Callable

import numpy as np

from browser import aggregates as agg
from browser.bev import EVENT_LABEL, TRAJECTORY_STYLE, PlanLayer, bev_svg
from browser.camera_overlay import OVERLAY_TRAJECTORIES, camera_overlay_svg
from browser.rows import (REFINED_VARIANT, SCORE_KEYS, SUBSCORE_KEYS, VALUE_KEYS, event_steps, scene_page_name,
                          sim_path, table_rows, values)
from browser.run_data import PRODUCT_VARIANTS, RunData, load_run
from evaluation.tables import ROW_LABEL
from scenes.dataclasses import COMMAND_NAMES

MARKER = ".drivever-browser"  # marks a folder as a site this command wrote (and may replace)
STATIC = Path(__file__).parent / "static"
UNGATED_VARIANT = "no-confidence"  # the no-gate ablation: tau + alpha u whatever p is
MAX_CAMERA_WIDTH = 480  # wider camera JPEGs are downscaled for the site


def _page(title: str, body: str, css: str, scripts: list[str], body_attrs: str = "") -> str:
    js = "".join(f'<script src="{s}"></script>' for s in scripts)
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<link rel="stylesheet" href="{css}"></head><body{body_attrs}>{body}{js}</body></html>')


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


def _pct(x: float) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    v = 100 * x
    return f"{v:.0f}" if abs(v - round(v)) < 1e-6 else f"{v:.1f}"


def copy_camera(src: Path, dst: Path, max_width: int = MAX_CAMERA_WIDTH) -> tuple[int, int]:
    """Copy a camera JPEG, downscaled (INTER_AREA, quality 85) when it is wider than max_width; returns the source
    image's (width, height), the pixel grid its calibration refers to."""
    import cv2

    img = cv2.imread(str(src), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"camera image {src} could not be decoded as a JPEG")
    size = (int(img.shape[1]), int(img.shape[0]))
    dst.parent.mkdir(parents=True, exist_ok=True)
    if img.shape[1] <= max_width:
        shutil.copyfile(src, dst)
        return size
    h = max(1, round(img.shape[0] * max_width / img.shape[1]))
    small = cv2.resize(img, (max_width, h), interpolation=cv2.INTER_AREA)
    if not cv2.imwrite(str(dst), small, [cv2.IMWRITE_JPEG_QUALITY, 85]):
        raise OSError(f"could not write {dst}")
    return size


# ------------------------------------------------------------------------------------------------ scene pages


def _layers(data: RunData, i: int) -> dict[str, PlanLayer]:
    out = {}
    for planner in data.planners:
        ev = data.evals[planner]
        col = data.variant_columns(planner)
        initial = np.asarray(ev["trajectories"][i, col["original"]], np.float64)
        refined = np.asarray(ev["trajectories"][i, col[REFINED_VARIANT]], np.float64)
        moved = bool(np.any(refined != initial))
        ungated = (np.asarray(ev["trajectories"][i, col[UNGATED_VARIANT]], np.float64) if UNGATED_VARIANT in col
                   else None)
        out[planner] = PlanLayer(initial, refined if moved else None, sim_path(ev, i, "original"),
                                 sim_path(ev, i, REFINED_VARIANT) if moved else None,
                                 event_steps(ev, i, "original"), event_steps(ev, i, REFINED_VARIANT) if moved else {},
                                 ungated)
    return out


def _subscore_table(data: RunData, i: int) -> str:
    """Per planner, the original and DriveVer rows with p, gate, every sub-score and the score (in %)."""
    from evaluation.tables import PLANNER_LABEL

    pd_keys = [k for k in SUBSCORE_KEYS if k.startswith("pdms.")] + ["pdms.score"]
    ep_keys = [k for k in SUBSCORE_KEYS if k.startswith("epdms.")] + ["epdms.score"]
    head = ("<tr><th rowspan=2>planner</th><th rowspan=2>trajectory</th><th rowspan=2>p</th><th rowspan=2>gate</th>"
            f"<th colspan={len(pd_keys)}>PDMS (v1.1)</th><th colspan={len(ep_keys)}>EPDMS (v2)</th>"
            "<th rowspan=2>first events (PDMS simulation)</th></tr><tr>"
            + "".join(f"<th>{'<b>PDMS</b>' if k.endswith('score') else k.split('.')[1]}</th>" for k in pd_keys)
            + "".join(f"<th>{'<b>EPDMS</b>' if k.endswith('score') else k.split('.')[1]}</th>" for k in ep_keys)
            + "</tr>")
    body = []
    for planner in data.planners:
        ev = data.evals[planner]
        base = values(ev, i, "original")
        variants = [v for v in PRODUCT_VARIANTS if v in ev["names"]]
        for n, v in enumerate(variants):
            vals = values(ev, i, v)
            cells = []
            for k in pd_keys + ep_keys:
                cls = ""
                both = math.isfinite(vals[k]) and math.isfinite(base[k])
                if v != "original" and both and abs(vals[k] - base[k]) > 1e-9:
                    cls = ' class="up"' if vals[k] > base[k] else ' class="down"'
                cells.append(f"<td{cls}>{_pct(vals[k])}</td>")
            if v == "original":
                p, gate = float(ev["p_fp32"][i]), ""
            else:
                key = "int8" if v.endswith("int8") else "fp32"
                p = float(ev[f"p_{key}"][i])
                gate = "open" if math.isfinite(p) and p > data.threshold else "closed"
                if ev[f"gated_{key}"][i]:
                    gate += ", refined"
                if ev.get(f"failed_{key}") is not None and ev[f"failed_{key}"][i]:
                    gate += " (model output rejected)"
            steps = event_steps(ev, i, v)
            events = ", ".join(f"{EVENT_LABEL[k].replace('first ', '')} {s / 10:.1f} s" for k, s in steps.items()
                               if s >= 0) or "none"
            lead = (f'<td rowspan={len(variants)} class="planner">{escape(PLANNER_LABEL.get(planner, planner))}</td>'
                    if n == 0 else "")
            ptxt = f"{p:.3f}" if math.isfinite(p) else "n/a"
            body.append(f'<tr data-planner="{escape(planner)}" class="{"first" if n == 0 else ""}">{lead}'
                        f"<td>{ROW_LABEL[v]}</td><td>{ptxt if v != 'original' else ''}</td><td>{gate}</td>"
                        f"{''.join(cells)}<td class='events'>{events}</td></tr>")
    return (f'<table class="subscores" id="subscores"><thead>{head}</thead><tbody>{"".join(body)}</tbody></table>'
            f'<p class="note">Values in %. Coloured: changed by DriveVer (green up, red down). Events are steps of '
            f"the scorer's 10 Hz simulation of that trajectory.</p>")


def _overlay_toggles() -> str:
    """One check box per trajectory drawn on the cameras (browser/static/scene.js shows or hides them)."""
    boxes = "".join(f'<label><input type="checkbox" class="overlay-toggle" data-traj="{t}" checked>'
                    f'<i style="background:{TRAJECTORY_STYLE[t]}"></i>{t}</label>' for t in OVERLAY_TRAJECTORIES)
    return (f'<div class="overlay-toggles" id="overlay-toggles" title="projected onto the ground plane with the '
            f'log\'s camera calibration; markers as in the bird\'s-eye view">on the cameras: {boxes}</div>')


def scene_page(data: RunData, k: int, svg: str, cam_files: dict[str, str | None],
               overlays: dict[str, str] | None = None) -> str:
    """The page of scene k: cameras (with `overlays`, camera name -> overlay SVG), BEV `svg`, sub-score table."""
    from evaluation.tables import PLANNER_LABEL

    overlays = overlays or {}

    sc = data.scenes[k]
    prev_link = (f'<a href="{scene_page_name(data.scenes[k - 1].index, data.scenes[k - 1].token)}">&larr; previous</a>'
                 if k > 0 else "<span></span>")
    next_link = (f'<a href="{scene_page_name(data.scenes[k + 1].index, data.scenes[k + 1].token)}">next &rarr;</a>'
                 if k + 1 < len(data.scenes) else "<span></span>")
    cams = "".join(
        f'<figure class="cam" data-camera="{c}"><div class="frame"><img src="../{escape(f)}" alt="{c}">'
        f'{overlays.get(c, "")}</div><figcaption>{c}</figcaption></figure>'
        if f else f'<figure class="cam missing"><div>no image</div><figcaption>{c}</figcaption></figure>'
        for c, f in cam_files.items())
    tabs = "".join(f'<a class="tab" data-planner="{escape(p)}" href="#{escape(p)}">'
                   f'{escape(PLANNER_LABEL.get(p, p))}</a>' for p in data.planners)
    legend = ('<ul class="legend"><li><i style="background:#d62728"></i>initial (planner)</li>'
              '<li><i style="background:#1f4fd6"></i>refined (DriveVer, only when the gate opened)</li>'
              '<li><i style="background:#2ca02c"></i>human</li><li>dashed blue: the step with the gate open '
              '(shown when it stayed closed)</li><li>dotted thin: the scorer\'s simulated path</li>'
              '<li>&times; collision, &#9632; off-road, &#9670; TTC (first step)</li>'
              '<li>objects (<span style="color:#5f6b7a">vehicle</span>, <span style="color:#e377c2">pedestrian</span>, '
              '<span style="color:#8c564b">bicycle</span>, <span style="color:#ff7f0e">static</span>): box at t0, '
              'track and dashed box at the last observed step</li></ul>')
    body = (f'<header class="top"><a href="../index.html">&larr; all scenes</a><nav>{prev_link} {next_link}</nav>'
            f'</header>'
            f'<h1>Scene {escape(sc.token)}</h1><p class="meta">{escape(data.split)} / {escape(sc.log_name)} &middot; '
            f'scenario <b>{escape(sc.scenario)}</b> &middot; command <b>{COMMAND_NAMES[sc.command]}</b> &middot; '
            f'speed <b>{sc.speed:.1f} m/s</b> &middot; gate p<sub>th</sub> {data.threshold:g}, '
            f'&alpha; {data.alpha:g}</p><nav class="tabs">{tabs}</nav>'
            f'<div class="scene"><div class="camsbox">{_overlay_toggles()}<div class="cams">{cams}</div></div>'
            f'<div class="bevbox">{svg}{legend}</div></div>'
            f'<h2>Sub-scores before / after</h2>{_subscore_table(data, sc.index)}')
    return _page(f"DriveVer scene {sc.token}", body, "../assets/style.css", ["../assets/scene.js"],
                 f' data-default="{escape(data.planners[0])}"')


# ------------------------------------------------------------------------------------------------ index


def index_page(data: RunData, sections: list[tuple[str, str]], n_rows: int) -> str:
    total = len(data.evals[data.planners[0]]["tokens"])
    subset = (f"(the first {len(data.scenes)} of {total} scenes, --max-scenes; the aggregates use all {total}) "
              if len(data.scenes) < total else "")
    filters = ('<div class="filters" id="filters">'
               '<label>planner <select id="f-planner"></select></label>'
               '<label>scenario <select id="f-scenario"></select></label>'
               '<label>command <select id="f-command"></select></label>'
               '<label>gate <select id="f-gate"><option value="">any</option><option value="1">open</option>'
               '<option value="0">closed</option></select></label>'
               '<label>refined <select id="f-refined"><option value="">any</option><option value="1">yes</option>'
               '<option value="0">no</option></select></label>'
               '<label>needed correcting <select id="f-needed"><option value="">any</option>'
               '<option value="1">yes</option><option value="0">no</option></select></label>'
               '<label>sub-score changed <select id="f-changed"></select></label>'
               '<label>Δ <select id="f-dmetric"><option value="pdms">PDMS</option><option value="epdms">EPDMS'
               '</option></select><select id="f-dsign"><option value="">any</option><option value="+">&gt; 0</option>'
               '<option value="0">= 0</option><option value="-">&lt; 0</option></select></label>'
               '<label>token <input id="f-search" type="search" placeholder="part of a token" size="14"></label>'
               '<button id="f-reset" type="button">reset</button>'
               f'<span class="count">showing <b id="count">{n_rows}</b> of {n_rows} rows</span></div>')
    nav = "".join(f'<a href="#{_anchor(t)}">{escape(t)}</a>' for t, _ in sections)
    agg_html = "".join(f'<section id="{_anchor(t)}"><h2>{escape(t)}</h2>{h}</section>' for t, h in sections)
    body = (f'<header class="top"><h1>DriveVer scene browser</h1><nav><a href="#scenes">scenes</a>{nav}</nav></header>'
            f'<p class="meta">run <code>{escape(str(data.root))}</code> &middot; {escape(data.scale.get("name", ""))} '
            f'scale &middot; {len(data.scenes)} {escape(data.split)} scenes &times; {len(data.planners)} planners '
            f'{subset}'
            f'&middot; gate p<sub>th</sub> {data.threshold:g}, step &alpha; {data.alpha:g}. Scores in %; '
            f'<i>before&rarr;after</i> is the planner\'s trajectory and DriveVer\'s (FP32, the product path). '
            f'Click a column to sort, a scene to open it.</p>'
            f'<section id="scenes">{filters}<div class="tablewrap"><table id="rows" class="rows"><thead></thead>'
            f'<tbody></tbody></table></div></section>{agg_html}'
            '<noscript>The table needs JavaScript; the aggregates below do not.</noscript>')
    return _page("DriveVer scene browser", body, "assets/style.css", ["data.js", "assets/index.js"])


def _anchor(title: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in title.lower()).strip("-")


def aggregate_sections(data: RunData, fig_dir: Path) -> list[tuple[str, str]]:
    evals = agg.planner_evals(data)
    sections = [("Paper tables", "".join(f"<h3>{escape(t)}</h3>{h}" for t, h in agg.paper_tables(evals, data))
                 + '<p class="note">Values in %; Δ in points with the 95% paired bootstrap interval over scenes '
                   '(the run\'s resamples and seed), as in the benchmark report.</p>')]
    gain = agg.gain_plot(evals, data, fig_dir / "gain_vs_threshold.png")
    if gain is not None:
        sections.append(("Gain vs threshold", f'<img class="figure" src="figures/{gain.name}" '
                                              'alt="PDMS gain versus gate threshold and step">'))
    thr, src = agg.label_threshold(data)
    conf = [agg.confusion(data, p, thr) for p in data.planners]
    plot = agg.confidence_plot(data, thr, fig_dir / "gate_confidence.png")
    sections.append(("Gate confusion", agg.confusion_html(conf, thr, src, data.threshold)
                     + f'<img class="figure" src="figures/{plot.name}" alt="confidence p by needed correcting">'))
    return sections


# ------------------------------------------------------------------------------------------------ the site


def _replace_dir(tmp: Path, out: Path) -> None:
    """Swap the finished temp folder in for `out` (which must be absent or a site this command wrote)."""
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def build_site(run_dir: str | os.PathLike, out: str | os.PathLike | None = None, max_scenes: int | None = None,
               progress: bool = True, log: Callable[[str], None] = print, workers: int = 1) -> dict:
    """Write the browser of a run into `out` (default RUN_DIR/browser); returns {"out", "scenes", "rows",
    "seconds", "bytes", "files"} and the seconds per part. `workers`: processes making the scene images."""
    t0 = time.perf_counter()
    out = Path(out) if out is not None else Path(run_dir) / "browser"
    if out.exists() and not (out / MARKER).exists():
        raise ValueError(f"{out} exists and is not a site written by `drivever browse` (no {MARKER}); "
                         "choose another --out or remove it")
    data = load_run(run_dir, max_scenes)
    if not data.scenes:
        raise ValueError(f"{run_dir}: the evaluation has no scenes")
    t_load = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (tmp / MARKER).write_text("written by drivever browse\n")
        (tmp / "assets").mkdir()
        for name in ("style.css", "index.js", "scene.js"):
            shutil.copyfile(STATIC / name, tmp / "assets" / name)
        t1 = time.perf_counter()
        sections = aggregate_sections(data, tmp / "figures")
        t_agg = time.perf_counter() - t1
        label_thr, _ = agg.label_threshold(data)
        rows = table_rows(data, label_thr)
        from evaluation.tables import PLANNER_LABEL

        meta = {"planners": data.planners, "labels": {p: PLANNER_LABEL.get(p, p) for p in data.planners},
                "threshold": data.threshold, "value_keys": list(VALUE_KEYS),
                "score_keys": list(SCORE_KEYS), "subscore_keys": list(SUBSCORE_KEYS), "rows": rows}
        _write(tmp / "data.js", "window.DRIVEVER = " + json.dumps(meta, separators=(",", ":"), allow_nan=False)
               + ";\n")
        _write(tmp / "index.html", index_page(data, sections, len(rows)))
        t2 = time.perf_counter()
        _write_scenes(data, tmp, progress, workers)
        t_scenes = time.perf_counter() - t2
        _replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    files = [p for p in out.rglob("*") if p.is_file()]
    info = {"out": str(out), "scenes": len(data.scenes), "rows": len(rows), "seconds": time.perf_counter() - t0,
            "seconds_load": t_load, "seconds_aggregates": t_agg, "seconds_scenes": t_scenes,
            "bytes": sum(p.stat().st_size for p in files), "files": len(files)}
    log(f"[browse] {info['scenes']} scenes x {len(data.planners)} planners -> {out / 'index.html'} "
        f"({info['bytes'] / 1e6:.1f} MB, {info['files']} files) in {info['seconds']:.1f} s")
    return info


@dataclass(frozen=True)
class _SceneJob:
    """What one scene's images need (picklable, for a worker process)."""

    data_root: str
    log_name: str
    token: str
    human: np.ndarray  # (8, 3)
    layers: dict  # planner -> PlanLayer
    labels: dict
    cameras: tuple  # ((camera name, source JPEG, destination, CameraCalibration or None), ...)


def _render_scene(job: _SceneJob) -> tuple[str, dict[str, str]]:
    """The scene's BEV SVG and camera overlay SVGs (returned) and its camera copies (written): the per-scene work
    worth a process."""
    from scenes.metric_cache import cache_path, load_metric_cache

    cache = load_metric_cache(cache_path(job.data_root, job.log_name, job.token))
    overlays = {}
    for name, src, dst, calibration in job.cameras:
        width, height = copy_camera(Path(src), Path(dst))
        if calibration is not None:
            overlays[name] = camera_overlay_svg(calibration, width, height, job.human, job.layers, job.labels)
    return bev_svg(cache, job.human, job.layers, job.labels), overlays


def _write_scenes(data: RunData, site: Path, progress: bool, workers: int) -> None:
    """Every scene page; with workers > 1 the images are made in that many (spawned) processes."""
    from parallel import Parallel, map_logs
    from evaluation.tables import PLANNER_LABEL

    names = [scene_page_name(sc.index, sc.token)[:-len(".html")] for sc in data.scenes]
    cam_files = [{c: (f"cams/{n}/{c}.jpg" if src is not None else None) for c, src in sc.cameras.items()}
                 for n, sc in zip(names, data.scenes)]
    jobs = [_SceneJob(str(data.data_root), sc.log_name, sc.token, sc.human, _layers(data, sc.index), PLANNER_LABEL,
                      tuple((c, str(src), str(site / cams[c]), sc.calibrations.get(c))
                            for c, src in sc.cameras.items() if src is not None))
            for sc, cams in zip(data.scenes, cam_files)]

    def page(k: int, result: tuple[str, dict[str, str]]) -> None:
        svg, overlays = result
        _write(site / "scenes" / f"{names[k]}.html", scene_page(data, k, svg, cam_files[k], overlays))

    map_logs(_render_scene, jobs, names, Parallel(workers=workers), desc="browse", unit="scene", progress=progress,
             on_result=page)
