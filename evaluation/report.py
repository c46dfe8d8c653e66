"""The benchmark's report: tables, figures, a JSON of every number, and the results document."""
from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from evaluation import figures, tables
from evaluation.evaluate import load_planner_eval
from evaluation.results_writer import write_results
from evaluation.tables import PLANNER_LABEL, PlannerEval
from scenes.atomic import atomic_write_bytes

QUALITATIVE_PLANNERS = ("constant-velocity", "ego-mlp", "mini-drivor")  # the non-privileged, learned or not


def load_evals(eval_dir, planners, n_boot: int, seed: int) -> list[PlannerEval]:
    return [PlannerEval(p, load_planner_eval(Path(eval_dir) / f"{p}.npz"), n_boot, seed) for p in planners]


def _last_metrics(run_dir: Path) -> dict:
    path = run_dir / "metrics.csv"
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    out = {}
    for k, v in rows[-1].items():
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            pass
    return out


def pick_qualitative(evals: list[PlannerEval], k: int, variant: str = "drivever-fp32"
                     ) -> list[tuple[PlannerEval, int, float]]:
    """Up to k (planner, scene, ΔPDMS) refined scenes: the largest gains, and the largest loss when there is one."""
    cands = []
    for pe in evals:
        if pe.name not in QUALITATIVE_PLANNERS:
            continue
        idx = np.flatnonzero(pe.valid)
        d = pe.values("pdms", variant) - pe.values("pdms", "original")
        moved = np.any(pe.ev["trajectories"][pe.valid, pe.col[variant]] != pe.ev["trajectories"][
            pe.valid, pe.col["original"]], axis=(1, 2))
        for j in np.flatnonzero(moved & np.isfinite(d)):
            cands.append((pe, int(idx[j]), float(d[j])))
    if not cands or k < 1:
        return []
    cands.sort(key=lambda c: (-c[2], c[0].name, c[1]))
    chosen, seen = [], set()
    loss = [c for c in reversed(cands) if c[2] < 0][:1] if k > 1 else []
    for c in cands[:max(k - len(loss), 1)] + loss:
        tok = c[0].ev["tokens"][c[1]]
        if tok not in seen:
            chosen.append(c)
            seen.add(tok)
    return chosen[:k]


def _findings(evals: list[PlannerEval], seeds: int = 1) -> str:
    """Per planner, which changes exclude zero (computed, not written by hand), for DriveVer's first seed (said so
    when there are more: their pooled Δ is in the per-seed table and the claim)."""
    lines = []
    for pe in evals:
        bits = []
        for v, label in (("drivever-fp32", "DriveVer"), ("no-confidence", "without the gate"),
                         ("residual-l1", "residual target"), ("no-images", "blank cameras")):
            if not pe.has(v):
                continue
            iv = pe.delta("pdms", v)
            verdict = ("raises PDMS" if iv.low > 0 else "lowers PDMS" if iv.high < 0 else "no significant change")
            bits.append(f"{label}: {verdict}, {iv.format()}")
        lines.append(f"- **{PLANNER_LABEL.get(pe.name, pe.name)}** ({pe.n} scenes"
                     + (f", {pe.failed} unscorable" if pe.failed else "") + "): " + "; ".join(bits) + ".")
    if seeds > 1:
        lines.append(f"\nDriveVer's first training seed only, 95% paired bootstrap over scenes; the mean of its "
                     f"{seeds} seeds, with an interval over scenes and seeds, is in the per-seed table above and in "
                     "The claim (computed) below.")
    return "\n".join(lines)


def _scene_counts(records, world: dict) -> tuple[str, dict, list[str]]:
    """(the run's scene filter, kept scenes per split, one line per split) from the world stage's record."""
    world_info = next((r.info for r in records if r.name == "world"), {})
    scene_filter = world_info.get("scene_filter", "all")
    kept = {s: world_info.get(s, {}).get("scenes", (world.get(s) or {}).get("num_scenes", 0)) for s in world}
    counts = []
    for s, wsum in world.items():
        if wsum:
            used = f", {kept[s]} kept by the {scene_filter} scene filter" if scene_filter != "all" else ""
            counts.append(f"{s}: {wsum.get('num_logs')} logs, {wsum.get('num_scenes')} scenes{used} "
                          f"(seed {wsum.get('seed')})")
    return scene_filter, kept, counts


def _qualitative(evals: list[PlannerEval], P, k: int, fig_dir: Path) -> tuple[list[Path], list[str]]:
    """Up to k BEV + camera figures of refined scenes (the refinement branch alone when the gate never opened)."""
    from evaluation.run_layout import TEST_SPLIT

    figs, lines = [], []
    shown, variant = pick_qualitative(evals, k), "drivever-fp32"
    if not shown:  # the gate stayed closed on every scene: show what the refinement branch would do
        shown, variant = pick_qualitative(evals, k, "no-confidence"), "no-confidence"
    for n, (pe, i, _) in enumerate(shown):
        col, tok = pe.col, pe.ev["tokens"][i]
        before = pe.ev["scores"]["pdms/score"][i, col["original"]]
        after = pe.ev["scores"]["pdms/score"][i, col[variant]]
        title = (f"{PLANNER_LABEL.get(pe.name, pe.name)} on {TEST_SPLIT} / {tok}: p = {pe.ev['p_fp32'][i]:.2f}, "
                 f"PDMS {100 * before:.1f} -> {100 * after:.1f}"
                 + (" (gate closed everywhere: refined without the gate)" if variant != "drivever-fp32" else ""))
        f = figures.qualitative_figure(fig_dir / f"qualitative_{n}.png", P.data, TEST_SPLIT, tok,
                                       pe.ev["trajectories"][i, col["original"]], pe.ev["trajectories"][i, col[variant]],
                                       title)
        figs.append(f)
        lines.append(f"![{title}](FIG:{f.name})\n\n_{title}_ (red: initial, blue: refined, green: human)")
    return figs, lines


def _setup_section(P, scale, counts: list[str], calib_info: dict, eval_info: dict, train_metrics: dict) -> str:
    ds_manifest = _read(P.dataset / "manifest.json")
    int8_note = ("INT8 rows: calibrated by `drivever calibrate` on navtrain "
                 f"({calib_info.get('configuration', '')})." if calib_info.get("int8") else
                 f"INT8 rows are left out: {calib_info.get('note', 'no INT8 graphs')}.")
    return "\n".join([
        "- splits (disjoint logs, different seeds): " + "; ".join(counts),
        f"- verification dataset (navtrain): {_dig(ds_manifest, 'counts')}, label threshold "
        f"{_dig(ds_manifest, 'thresholds', 'human_pdms', 'value')}",
        "- DriveVer validation (held-out navtrain logs, last epoch): " + "; ".join(
            f"{t}: " + ", ".join(f"{k[4:]} {v:.3f}" for k, v in m.items() if k.startswith("val_") and math.isfinite(v))
            for t, m in train_metrics.items() if m),
        f"- verifier: threshold {eval_info.get('threshold')}, alpha {eval_info.get('alpha')}, ONNX Runtime CPU, "
        f"{scale.evaluation.threads} thread(s) per graph; images read from the split's JPEGs (the product path)",
        f"- bootstrap: {scale.bootstrap} paired resamples of the scenes, percentile 95% interval, seed {scale.seed}",
        f"- {int8_note}",
    ])


def _filter_sections(P, evals: list[PlannerEval], scene_filter: str, kept: dict,
                     unfiltered: tuple[str, dict] | None, unfiltered_logs: int = 0) -> list[tuple[str, str]]:
    """A filtered run's keep table, per-scenario PDMS and Table 1 on the unfiltered navtest."""
    from evaluation.run_layout import TEST_SPLIT

    out = []
    filters = _filter_files(P, scene_filter)
    if filters:
        out.append(("Scenes the filter keeps, per scenario", tables.scene_filter_table(filters) + (
            f"\n\nFrom `DATA/scene_filters/SPLIT/{scene_filter}.json` (written by the world stage): a scene is "
            "kept when constant velocity's PDMS is below the rule's cv_max and the human's is at least its "
            "human_min; the PDMS columns are the means over the kept scenes.")))
        scenario_of = {tok: s["scenario"] for tok, s in filters.get(TEST_SPLIT, {}).get("scenes", {}).items()}
        if scenario_of:
            out.append(("PDMS per scenario", tables.scenario_table(evals, scenario_of) + (
                "\n\nEach planner's mean PDMS (%) on the kept navtest scenes of a scenario, and in brackets "
                "DriveVer's mean ΔPDMS (FP32, points) there; `scenes` counts the scenes scored. No intervals: "
                "several scenarios have few scenes.")))
    if unfiltered is not None:
        n_all = next(iter(unfiltered[1].values()))["scenes"]
        which = (f"every one of the {n_all} scenes of navtest's first {unfiltered_logs} logs (a fixed subset of "
                 f"logs, `drivever scene-filter --first-logs {unfiltered_logs}`)" if unfiltered_logs else
                 f"all {n_all} navtest scenes")
        title = (f"Table 1 on unfiltered navtest scenes (first {unfiltered_logs} logs)" if unfiltered_logs else
                 "Table 1 on the unfiltered navtest (every scene)")
        out.append((title, unfiltered[0] + f"\n\nThe same planners and verifier on {which}, where the tables above "
                    f"use the {kept['navtest']} navtest scenes the {scene_filter} filter keeps: how much easier "
                    "unfiltered scenes are. DriveVer at the manifest's threshold and alpha; scenes that cannot be "
                    "scored are excluded."))
    return out


def _result_sections(evals: list[PlannerEval], opts, qual_lines: list[str], seeds: int) -> list[tuple[str, str]]:
    """The findings, the ablations, test-time scaling, latency and the qualitative figures."""
    thr = tables.sweep_table(evals, "thr", opts.thresholds, "p_th")
    alpha = tables.sweep_table(evals, "alpha", opts.alphas, "α")
    return [
        ("Findings (computed)", _findings(evals, seeds)),
        ("Planners compared: does the planner see?", tables.planner_table(evals) + "\n\nEach planner's own plans "
         "(no verifier) on the same scenes; `mini-drivor, blank cameras` is the same checkpoint fed mean-grey "
         "cameras with the same ego status and command. Δ in points, 95% paired bootstrap interval."),
        ("Ablation: the confidence gate", tables.gate_table(evals) + "\n\n`no gate` refines every trajectory "
         "(threshold 0)."),
        ("Ablation: direction (cosine) vs. residual (L1) target", tables.target_table(evals) + "\n\nThe residual "
         "model is a second DriveVer trained with `--target residual` on the same dataset and token cache; it is "
         "gated the same way."),
        ("Ablation: threshold and step sweeps (ΔPDMS)", thr + "\n\n" + alpha +
         "\n\n![PDMS gain versus threshold](FIG:gain_vs_threshold.png)"),
        ("Ablation: without images", tables.image_table(evals) + "\n\nBlank cameras are mean-grey images (zeros "
         "after normalisation); the same trajectories, ego status and command."),
        ("Test-time scaling", tables.scaling_table(evals, opts.max_steps) + f"\n\nIterative: re-verify the refined "
         f"trajectory up to K steps, stopping when the gate closes. Best-of-N (N = {opts.best_of}): the planner's "
         "trajectory plus N - 1 re-timed / bent variants of it (`evaluation.scaling.VARIANT_GRID`); the confidence "
         "head keeps the lowest p, which is then verified as usual. `oracle of N` picks the candidate with the best "
         "true PDMS (an upper bound for any selector). Heads ms: confidence + refinement calls per scene (mean), on "
         "top of one encoder run."),
        ("Latency (per scene, one candidate)", tables.latency_table(evals) + "\n\nMedian (p90) over every "
         "planner's scenes; the refinement column counts only scenes where the gate opened. Other jobs may have "
         "shared the CPU."),
        ("Qualitative examples", "\n\n".join(qual_lines) if qual_lines else "No scene was refined."),
    ]


def _scenarios(P, scene_filter: str) -> dict[str, str]:
    """navtest token -> scenario (from the run's filter file, else the logs)."""
    from evaluation.run_layout import TEST_SPLIT

    filters = _filter_files(P, scene_filter) if scene_filter != "all" else {}
    if TEST_SPLIT in filters:
        return {tok: s["scenario"] for tok, s in filters[TEST_SPLIT]["scenes"].items()}
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader

    loader = SceneLoader(P.data, TEST_SPLIT, SceneFilter(frame_interval=1))
    return {t: loader.scene_name(t) or "unknown" for t in loader.tokens}


def load_seed_runs(P, scale, evals: list[PlannerEval], seeds: int) -> dict:
    """{planner: SeedRuns} over DriveVer's training seeds (the product evaluation and eval-s1, ...)."""
    from evaluation.seeds import SeedRuns

    more = [load_evals(P.evaluation(k), [pe.name for pe in evals], scale.bootstrap, scale.seed)
            for k in range(1, seeds)]
    return {pe.name: SeedRuns(pe.name, tuple(scale.seed + k for k in range(seeds)),
                              (pe, *(m[i] for m in more))) for i, pe in enumerate(evals)}


def _seed_sections(runs: dict) -> list[tuple[str, str]]:
    """Each seed's own Δ, the stated ablations over the seeds, the power statement."""
    from evaluation.seeds import ablation_seed_table, power_statement, seed_table

    r = list(runs.values())
    n = len(r[0].seeds)
    if n == 1:
        return [("Power", power_statement(r))]
    return [
        (f"DriveVer's {n} training seeds (Table 1, per seed)", seed_table(r) + "\n\nΔPDMS in points. Each seed trains "
         "DriveVer (direction target) on the same dataset and token cache with its own seed and verifies the same "
         "plans; the seed-mean interval resamples the scenes (paired) and the seeds "
         "(`evaluation.bootstrap.seed_pooled_bootstrap`)."),
        ("The stated ablations over the seeds", ablation_seed_table(r) + "\n\nΔPDMS in points: the seed-pooled "
         "interval, then each seed's own mean difference. The threshold and step sweeps, test-time scaling, INT8 and "
         "the residual target use the first seed only."),
        ("Power", power_statement(r)),
    ]


def build_report(P, scale, records, calib_info: dict, eval_info: dict, *, results, command_line: list[str],
                 started: float, seeds: int = 1, log: Callable[[str], None] = print) -> dict:
    """Tables and figures into P.report/, every number into P.report/report.json, the document into `results`
    (default P.report/results.md); returns the printed summaries and the numbers. `seeds`: DriveVer's training
    seeds (eval/ for the first, eval-s1/ ... for the others)."""
    from evaluation.run_layout import PLANNERS
    from evaluation.seeds import claim_section

    opts = scale.evaluation
    evals = load_evals(P.eval, PLANNERS, scale.bootstrap, scale.seed)
    runs = load_seed_runs(P, scale, evals, seeds)
    fig_dir = P.report / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    thr_fig = figures.sweep_plot(fig_dir / "gain_vs_threshold.png", opts.thresholds,
                                 tables.sweep_intervals(evals, "thr", opts.thresholds), opts.alphas,
                                 tables.sweep_intervals(evals, "alpha", opts.alphas), eval_info.get("threshold", 0.75),
                                 eval_info.get("alpha", 0.5))
    qual_figs, qual_lines = _qualitative(evals, P, scale.figure_scenes, fig_dir)

    train_metrics = {t: _last_metrics(P.work / f"train-{t}") for t in ("direction", "residual")}
    world = {s: _read(P.data / f"world_summary_{s}.json") for s in ("navtrain", "navtest")}
    scene_filter, kept, counts = _scene_counts(records, world)
    sections = [
        ("Setup", _setup_section(P, scale, counts, calib_info, eval_info, train_metrics)),
        ("Table 1: PDMS (NAVSIM v1.1) on navtest", tables.main_table(evals, "pdms", runs) + "\n\nValues in %; Δ in "
         "points with the 95% paired bootstrap interval over scenes" + (
             f" and DriveVer's {seeds} training seeds (the FP32 row is their mean; per seed below)" if seeds > 1
             else "") + "; `refined` = share of scenes where the gate opened."),
        ("Table 2: EPDMS (NAVSIM v2) on navtest", tables.main_table(evals, "epdms", runs)),
    ]
    scenario_of = _scenarios(P, scene_filter)
    sections += _seed_sections(runs)
    unfiltered = _unfiltered(P, scale) if scene_filter != "all" else None
    if scene_filter != "all":
        sections += _filter_sections(P, evals, scene_filter, kept, unfiltered, scale.unfiltered_logs)
    sections += _result_sections(evals, opts, qual_lines, seeds)
    native_sections, native_numbers, native_figs = _native_modes(P, scale, evals, fig_dir)
    sections += native_sections
    sections.append(("The claim (computed)", claim_section(list(runs.values()), scenario_of)))
    notes = []
    if eval_info.get("scoring_failures") and any(eval_info["scoring_failures"].values()):
        notes.append(f"scenes that could not be scored (excluded): {eval_info['scoring_failures']}")
    if world.get("navtrain") and world.get("navtest") and (
            kept["navtrain"] < scale.min_train_scenes or kept["navtest"] < scale.min_test_scenes):
        notes.append(f"below the benchmark floor of {scale.min_train_scenes} / {scale.min_test_scenes} scenes "
                     f"(scene filter {scene_filter}: {kept['navtrain']} / {kept['navtest']})")
    params = dict(scale.to_dict(), scene_filter=scene_filter)  # the filter this run used, not the scale's default
    report = {
        "scale": params, "scene_filter": scene_filter, "scenes": kept, "evaluation_info": eval_info,
        "calibration": calib_info, "train_metrics": train_metrics,
        "stages": [{"name": r.name, "seconds": r.seconds, "skipped": r.skipped, "group": r.group,
                    "group_seconds": r.group_seconds} for r in records],
        "planners": {pe.name: _numbers(pe, opts) for pe in evals},
        "seeds": {name: {"seeds": list(r.seeds), "pdms": r.pooled("drivever-fp32").to_dict(),
                         "per_seed": [iv.to_dict() for iv in r.per_seed("drivever-fp32")]}
                  for name, r in runs.items()},
        "unfiltered": None if unfiltered is None else unfiltered[1],
        "native_modes": native_numbers,
    }
    atomic_write_bytes(P.report / "report.json", json.dumps(report, indent=1, sort_keys=True, default=str).encode())
    results = Path(results) if results is not None else P.report / "results.md"
    wall = time.perf_counter() - started
    write_results(results, title=f"DriveVer benchmark ({scale.name} scale)", command_line=command_line,
                  seeds={"navtrain world": scale.train_seed, "navtest world": scale.test_seed,
                         "dataset / training / bootstrap": scale.seed},
                  scale=params, records=records, sections=sections, figures=[thr_fig, *qual_figs, *native_figs],
                  wall_s=wall,
                  notes=notes, run_dir=P.root)
    log(f"wrote {results}")
    scenes_text = "; ".join(counts) + (f" — evaluated on the {eval_info.get('scenes')} navtest scenes the "
                                       f"{scene_filter} filter keeps" if scene_filter != "all" else "")
    return {"summary_text": tables.summary_text(evals, runs), "latency_text": _latency_lines(evals),
            "results": str(results), "numbers": report, "scenes_text": scenes_text, "wall_s": wall}


# ------------------------------------------------------------------------------------------------ native modes
# (issue 37) the multi-mode planners' native-mode evaluation (evaluation/native_modes.py), when the run has one


def _native_modes(P, scale, evals: list[PlannerEval], fig_dir: Path
                  ) -> tuple[list[tuple[str, str]], dict, list[Path]]:
    """(sections, numbers, figures) of each MODE_PLANNERS planner evaluated on its native modes
    (eval_modes/<planner>.npz): the test-time-scaling table, the modes' quality against mini-drivor and the picture
    of the run's anchors; none when the run has no such file."""
    import shutil

    from evaluation.native_modes import COVERAGE_RADIUS, NativeModes, load_native_modes
    from evaluation.run_layout import MODE_PLANNERS

    by = {pe.name: pe for pe in evals}
    reference = by.get("mini-drivor")
    sections, numbers, figs = [], {}, []
    picture = P.anchors_file().with_suffix(".png")
    anchors_line = ""
    if picture.is_file():
        figs.append(Path(shutil.copyfile(picture, fig_dir / "anchors.png")))
        anchors_line = ("\n\n![The anchors](FIG:anchors.png)\n\n_The anchors the modes start from: k-means of "
                        "navtrain's human trajectories (grey), `drivever anchors`._")
    for name in MODE_PLANNERS:
        path = P.eval_modes / f"{name}.npz"
        if not path.is_file():
            continue
        nm = NativeModes(load_native_modes(path), scale.bootstrap, scale.seed)
        label = PLANNER_LABEL.get(name, name)
        meta = nm.ev["meta"]
        sections.append((f"Test-time scaling on {label}'s native modes", tables.native_mode_table(nm) + (
            f"\n\nPer navtest scene, {label}'s {nm.k} modes (`drivever plan --modes`) and DriveVer (FP32, threshold "
            f"{meta.get('threshold')}, alpha {meta.get('alpha')}) on the scene tokens encoded once. The classifier's "
            "pick is the planner's own output (its highest classification score) and the baseline of every Δ (in "
            "points, 95% paired bootstrap interval over scenes). DriveVer selects the mode with the lowest "
            f"confidence p (\"needs no correcting\"; one confidence-head call over the {nm.k}); refine then select "
            "refines every mode at the gate and selects by the refined modes' p. The oracle takes each scene's best "
            "mode per metric: an upper bound for any selector, not a method. `same pick`: scenes where the selector "
            "chose the classifier's mode; `refined`: scenes whose kept trajectory the gate refined (refine then "
            "select: the share of all modes); heads ms: mean per scene on top of one encoder run. Selecting "
            "(learned scorers such as Hydra-MDP, GTRS, DriveSuprim) against refining (DriveVer) one trajectory.")))
        sections.append((f"{label}'s modes", tables.mode_quality_table(nm, reference) + (
            f"\n\nThe top mode is what {label} returns (Table 1's row). Diversity: the mean distance between the "
            f"final positions of every pair of a scene's modes; coverage: scenes where some mode's final position "
            f"lies within {COVERAGE_RADIUS:g} m of the human's. Training time: the planner-{name} stage in the "
            "wall-time table (scene tokens from the dataset's token cache of mini-drivor's encoder)." + anchors_line)))
        numbers[name] = nm.numbers()
        if reference is not None:
            numbers[name]["versus"] = {"planner": reference.name, **{m: nm.versus(
                m, reference.ev["tokens"], reference.ev["scores"][f"{m}/score"][:, reference.col["original"]])[1]
                .to_dict() for m in ("pdms", "epdms")}}
    return sections, numbers, figs


def _filter_files(P, scene_filter: str) -> dict[str, dict]:
    """{split: its scene-filter file} for the splits that have one."""
    from scenes.scene_filters import read_scene_filter

    out = {}
    for split in ("navtrain", "navtest"):
        path = P.data / "scene_filters" / split / f"{scene_filter}.json"
        if path.is_file():
            out[split] = read_scene_filter(path)
    return out


def _unfiltered(P, scale) -> tuple[str, dict] | None:
    """(Table 1 on every navtest scene, its numbers) of a filtered run, or None when the run has no such evaluation."""
    from evaluation.run_layout import UNFILTERED_PLANNERS

    if not all((P.eval_all / f"{p}.npz").is_file() for p in UNFILTERED_PLANNERS):
        return None
    evals = load_evals(P.eval_all, UNFILTERED_PLANNERS, scale.bootstrap, scale.seed)
    numbers = {pe.name: {"scenes": pe.n, "pdms": {"original": pe.mean("pdms", "original"), **{
        v: {"mean": pe.mean("pdms", v), "delta": pe.delta("pdms", v).to_dict()}
        for v in ("drivever-fp32", "drivever-int8") if pe.has(v)}}} for pe in evals}
    return tables.main_table(evals, "pdms"), numbers


def _numbers(pe: PlannerEval, opts) -> dict:
    out = {"scenes": pe.n, "unscorable": pe.failed, "refined_rate": pe.rate("gated_fp32")}
    for m in ("pdms", "epdms"):
        out[m] = {"original": pe.mean(m, "original")}
        for v in pe.ev["names"]:
            if v != "original" and not v.startswith("cand-") and pe.has(v):
                out[m][v] = {"mean": pe.mean(m, v), "delta": pe.delta(m, v).to_dict()}
        out[m]["oracle-of-n"] = {"delta": pe.delta(m, pe.oracle(m)).to_dict()}
    return out


def _latency_lines(evals: list[PlannerEval]) -> str:
    lines = []
    for prec in ("fp32", "int8"):
        v = np.concatenate([np.asarray(pe.ev["latency"].get(f"{prec}/total", []), np.float64) for pe in evals])
        v = v[np.isfinite(v)]
        if len(v):
            enc = np.concatenate([np.asarray(pe.ev["latency"][f"{prec}/encoder"], np.float64) for pe in evals])
            lines.append(f"{prec.upper()}: median {np.median(v):.1f} ms per scene (p90 {np.quantile(v, 0.9):.1f}), "
                         f"encoder {np.nanmedian(enc):.1f} ms")
    heads = np.concatenate([np.asarray(pe.ev["latency"].get("bestofn/heads", []), np.float64) for pe in evals])
    if len(heads):
        lines.append(f"best-of-N heads: median {np.nanmedian(heads):.2f} ms on top of the encoder")
    return "\n".join(lines)


def _read(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def _dig(d: dict, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d
