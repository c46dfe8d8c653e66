"""Markdown tables of the benchmark: Table 1 (PDMS), Table 2 (EPDMS), the ablations, test-time scaling, latency.

Every value is the mean of per-scene values in % (NAVSIM's aggregation); every change is the paired mean
difference to the planner's original trajectory with its 95% bootstrap interval over scenes, in points. Scenes
whose original could not be scored are left out of the planner's rows (and counted).
"""
from __future__ import annotations

import math

import numpy as np

from evaluation.bootstrap import Interval, paired_bootstrap
from evaluation.evaluate import EPDMS_SUBSCORES, PDMS_SUBSCORES, nan_mean
from evaluation.native_modes import COVERAGE_RADIUS, STRATEGIES, NativeModes, strategy_label

METRIC_LABEL = {"pdms": "PDMS", "epdms": "EPDMS"}
SUBSCORES = {"pdms": PDMS_SUBSCORES, "epdms": EPDMS_SUBSCORES}
ROW_LABEL = {"original": "original", "drivever-fp32": "+ DriveVer (FP32)", "drivever-int8": "+ DriveVer (INT8)"}
PLANNER_LABEL = {"constant-velocity": "constant velocity", "ego-mlp": "ego-mlp", "mini-drivor": "mini-drivor",
                 "mini-diffusion": "mini-diffusion", "pdm-closed": "PDM-Closed (privileged)", "human": "human",
                 "mini-drivor-blank": "mini-drivor, blank cameras"}


def pct(x: float, digits: int = 2) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.{digits}f}"


class PlannerEval:
    """One planner's evaluation arrays with the statistics the tables need."""

    def __init__(self, name: str, ev: dict, n_boot: int = 2000, seed: int = 0):
        self.name, self.ev, self.n_boot, self.seed = name, ev, n_boot, seed
        self.col = {n: i for i, n in enumerate(ev["names"])}
        self.valid = np.isfinite(ev["scores"]["pdms/score"][:, self.col["original"]])

    def has(self, variant: str) -> bool:
        return variant in self.col and bool(np.isfinite(self.values("pdms", variant)).any())

    def values(self, metric: str, variant: str, sub: str = "score") -> np.ndarray:
        """(S_valid,) per-scene values of a variant."""
        return self.ev["scores"][f"{metric}/{sub}"][self.valid, self.col[variant]]

    def oracle(self, metric: str) -> np.ndarray:
        """(S_valid,) best score among best-of-N's candidates (an upper bound for any selector)."""
        cols = [i for n, i in self.col.items() if n.startswith("cand-")]
        s = self.ev["scores"][f"{metric}/score"][self.valid][:, cols]
        return np.nanmax(s, axis=1) if cols else np.full(int(self.valid.sum()), np.nan)

    def mean(self, metric: str, variant: str, sub: str = "score") -> float:
        return nan_mean(self.values(metric, variant, sub))

    def delta(self, metric: str, variant: str | np.ndarray, base: str = "original") -> Interval:
        t = variant if isinstance(variant, np.ndarray) else self.values(metric, variant)
        return paired_bootstrap(t, self.values(metric, base), self.n_boot, self.seed)

    def rate(self, flag: str) -> float:
        return float(np.mean(self.ev[flag][self.valid])) if self.valid.any() else math.nan

    @property
    def n(self) -> int:
        return int(self.valid.sum())

    @property
    def failed(self) -> int:
        return int((~self.valid).sum())


def _md(header: list[str], rows: list[list[str]], align: list[str] | None = None) -> str:
    align = align or ["---"] + ["---:"] * (len(header) - 1)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines)


def main_table(evals: list[PlannerEval], metric: str, seeds: dict | None = None) -> str:
    """Table 1 (metric "pdms") or Table 2 ("epdms"): original, + DriveVer FP32, + DriveVer INT8 per planner.

    seeds: {planner: evaluation.seeds.SeedRuns} of DriveVer trained with several seeds: the FP32 row is then their
    mean, its Δ interval over scenes and seeds; the INT8 row stays the first seed's (the calibrated one)."""
    subs = SUBSCORES[metric]
    label = METRIC_LABEL[metric]
    header = ["planner", "variant", *subs, f"**{label}**", f"Δ{label} [95% CI]", "refined"]
    rows = []
    for pe in evals:
        runs = (seeds or {}).get(pe.name)
        pooled = runs is not None and len(runs.seeds) > 1
        for v in ("original", "drivever-fp32", "drivever-int8"):
            if not pe.has(v):
                if v == "drivever-int8":
                    rows.append([PLANNER_LABEL.get(pe.name, pe.name), ROW_LABEL[v]] + ["—"] * len(subs) +
                                ["—", "INT8 not available (see the calibration note)", "—"])
                continue
            flag = {"drivever-fp32": "gated_fp32", "drivever-int8": "gated_int8"}.get(v)
            if pooled and v == "drivever-fp32":
                cells = [pct(float(np.mean([e.mean(metric, v, s) for e in runs.evals]))) for s in subs]
                score = f"**{pct(float(np.mean([e.mean(metric, v) for e in runs.evals])))}**"
                d = runs.pooled(v, metric=metric).format(scale=1.0)
                refined = f"{100 * float(np.mean([e.rate(flag) for e in runs.evals])):.1f}%"
                name = f"+ DriveVer (FP32, mean of {len(runs.seeds)} seeds)"
            else:
                cells = [pct(pe.mean(metric, v, s)) for s in subs]
                score = f"**{pct(pe.mean(metric, v))}**"
                d = "—" if v == "original" else pe.delta(metric, v).format()
                refined = f"{100 * pe.rate(flag):.1f}%" if flag else "—"
                name = ROW_LABEL[v] + (" (first seed)" if pooled and v == "drivever-int8" else "")
            rows.append([PLANNER_LABEL.get(pe.name, pe.name) if v == "original" else "", name, *cells, score,
                         d, refined])
    return _md(header, rows, ["---", "---"] + ["---:"] * (len(header) - 2))


def gate_table(evals: list[PlannerEval]) -> str:
    """Ablation: the confidence gate (p > threshold) against refining every trajectory (threshold 0)."""
    header = ["planner", "original PDMS", "gate: ΔPDMS", "gate: ΔEPDMS", "refined", "no gate: ΔPDMS",
              "no gate: ΔEPDMS"]
    rows = []
    for pe in evals:
        rows.append([PLANNER_LABEL.get(pe.name, pe.name), pct(pe.mean("pdms", "original")),
                     pe.delta("pdms", "drivever-fp32").format(), pe.delta("epdms", "drivever-fp32").format(),
                     f"{100 * pe.rate('gated_fp32'):.1f}%", pe.delta("pdms", "no-confidence").format(),
                     pe.delta("epdms", "no-confidence").format()])
    return _md(header, rows)


def target_table(evals: list[PlannerEval]) -> str:
    """Ablation: unit direction + cosine loss (the paper's) against an absolute residual + L1 loss."""
    header = ["planner", "direction (cosine): ΔPDMS", "refined", "residual (L1): ΔPDMS", "refined",
              "direction: ΔEPDMS", "residual: ΔEPDMS"]
    rows = []
    for pe in evals:
        if not pe.has("residual-l1"):
            rows.append([PLANNER_LABEL.get(pe.name, pe.name), pe.delta("pdms", "drivever-fp32").format(),
                         f"{100 * pe.rate('gated_fp32'):.1f}%", "n/a", "n/a",
                         pe.delta("epdms", "drivever-fp32").format(), "n/a"])
            continue
        rows.append([PLANNER_LABEL.get(pe.name, pe.name), pe.delta("pdms", "drivever-fp32").format(),
                     f"{100 * pe.rate('gated_fp32'):.1f}%", pe.delta("pdms", "residual-l1").format(),
                     f"{100 * pe.rate('gated_residual'):.1f}%", pe.delta("epdms", "drivever-fp32").format(),
                     pe.delta("epdms", "residual-l1").format()])
    return _md(header, rows)


def sweep_table(evals: list[PlannerEval], prefix: str, values, label: str) -> str:
    """ΔPDMS [95% CI] per planner for each threshold ("thr") or alpha ("alpha")."""
    header = ["planner"] + [f"{label} = {v:g}" for v in values]
    rows = [[PLANNER_LABEL.get(pe.name, pe.name)] + [pe.delta("pdms", f"{prefix}-{v:g}").format() for v in values]
            for pe in evals]
    return _md(header, rows)


def sweep_intervals(evals: list[PlannerEval], prefix: str, values) -> dict[str, list[Interval]]:
    return {pe.name: [pe.delta("pdms", f"{prefix}-{v:g}") for v in values] for pe in evals}


def image_table(evals: list[PlannerEval]) -> str:
    """Ablation: the same verifier fed blank (mean-grey) cameras; `images - blank` is the paired difference of the
    two refined PDMS (does the verifier use vision: does its interval exclude 0?)."""
    header = ["planner", "with images: ΔPDMS", "blank cameras: ΔPDMS", "images - blank: ΔPDMS",
              "refined (images / blank)", "same gate decision", "mean abs(p_images - p_blank)"]
    rows = []
    for pe in evals:
        gi, gb = pe.ev["gated_fp32"][pe.valid], pe.ev["gated_blank"][pe.valid]
        dp = np.abs(pe.ev["p_fp32"][pe.valid] - pe.ev["p_blank"][pe.valid])
        rows.append([PLANNER_LABEL.get(pe.name, pe.name), pe.delta("pdms", "drivever-fp32").format(),
                     pe.delta("pdms", "no-images").format(), pe.delta("pdms", "drivever-fp32", "no-images").format(),
                     f"{100 * gi.mean():.1f}% / {100 * gb.mean():.1f}%" if len(gi) else "n/a",
                     f"{100 * np.mean(gi == gb):.1f}%" if len(gi) else "n/a", f"{nan_mean(dp):.3f}"])
    return _md(header, rows)


PLANNER_PAIRS = (("mini-drivor", "ego-mlp"), ("mini-drivor", "mini-drivor-blank"), ("ego-mlp", "constant-velocity"),
                 ("mini-diffusion", "mini-drivor"))


def planner_table(evals: list[PlannerEval], pairs=PLANNER_PAIRS) -> str:
    """Planners against each other on the same scenes (their own plans, no verifier): PDMS and the paired
    difference with its bootstrap interval. mini-drivor against itself with blank cameras: does the planner see?"""
    by = {pe.name: pe for pe in evals}
    header = ["planner A", "planner B", "PDMS A", "PDMS B", "A - B: ΔPDMS", "scenes"]
    rows = []
    for a, b in pairs:
        if a not in by or b not in by:
            continue
        pa, pb = by[a], by[b]
        if list(pa.ev["tokens"]) != list(pb.ev["tokens"]):
            raise ValueError(f"planners {a} and {b} were evaluated on different scenes")
        ok = pa.valid & pb.valid
        sa = pa.ev["scores"]["pdms/score"][ok, pa.col["original"]]
        sb = pb.ev["scores"]["pdms/score"][ok, pb.col["original"]]
        iv = paired_bootstrap(sa, sb, pa.n_boot, pa.seed)
        rows.append([PLANNER_LABEL.get(a, a), PLANNER_LABEL.get(b, b), pct(nan_mean(sa)), pct(nan_mean(sb)),
                     iv.format(), str(iv.n)])
    return _md(header, rows, ["---", "---"] + ["---:"] * 4)


def _ms(lat: dict, key: str, stat=np.median) -> float:
    v = np.asarray(lat.get(key, []), dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(stat(v)) if len(v) else math.nan


def scaling_table(evals: list[PlannerEval], max_steps: int) -> str:
    """Test-time scaling: iterative refinement (K steps, stop when the gate closes) and best-of-N."""
    header = ["planner"] + [f"K = {k}: ΔPDMS" for k in range(1, max_steps + 1)] + [
        "mean steps", "mean heads ms (K=1 / K=max)", "best-of-N select: ΔPDMS", "select + refine: ΔPDMS",
        "oracle of N: ΔPDMS", "mean best-of-N heads ms"]
    rows = []
    for pe in evals:
        ks = [pe.delta("pdms", "drivever-fp32").format()] + [pe.delta("pdms", f"iter-{k}").format()
                                                            for k in range(2, max_steps + 1)]
        lat = pe.ev["latency"]
        steps = nan_mean(pe.ev["iter_steps"][pe.valid])
        rows.append([PLANNER_LABEL.get(pe.name, pe.name), *ks, f"{steps:.2f}",
                     f"{_ms(lat, 'iter-1/heads', np.mean):.2f} / {_ms(lat, f'iter-{max_steps}/heads', np.mean):.2f}",
                     pe.delta("pdms", "bestofn-select").format(), pe.delta("pdms", "bestofn-refine").format(),
                     pe.delta("pdms", pe.oracle("pdms")).format(), f"{_ms(lat, 'bestofn/heads', np.mean):.2f}"])
    return _md(header, rows)


def latency_table(evals: list[PlannerEval]) -> str:
    """Median (p90) [ms] per scene and stage, over every planner's scenes (one candidate per scene)."""
    stages = ("preprocess", "encoder", "confidence", "refinement", "total")
    rows = []
    for prec in ("fp32", "int8"):
        cells = []
        for st in stages:
            parts = [(np.asarray(pe.ev["latency"][f"{prec}/{st}"], np.float64), pe.ev[f"gated_{prec}"])
                     for pe in evals if f"{prec}/{st}" in pe.ev["latency"]]
            v = np.concatenate([a for a, _ in parts]) if parts else np.zeros(0)
            keep = np.isfinite(v)
            if st == "refinement" and parts:  # the refinement graph runs only when the gate opens
                keep &= np.concatenate([g for _, g in parts]).astype(bool)
            v = v[keep]
            cells.append(f"{np.median(v):.2f} ({np.quantile(v, 0.9):.2f})" if len(v) else "n/a")
        if all(c == "n/a" for c in cells):
            continue
        rows.append([prec.upper()] + cells)
    return _md(["precision", *[f"{s} ms" for s in stages]], rows)


def scene_filter_table(filters: dict[str, dict]) -> str:
    """Per split and scenario: scenes, kept, keep rate, share of the kept scenes, and constant velocity's and the
    human's mean PDMS on the kept scenes, from the split's scene-filter file (`scenes.scene_filters`)."""
    header = ["split", "scenario", "scenes", "kept", "keep rate", "share of kept", "CV PDMS (kept)",
              "human PDMS (kept)"]
    rows = []
    for split, f in filters.items():
        by: dict[str, list[dict]] = {}
        for s in f["scenes"].values():
            by.setdefault(s["scenario"], []).append(s)
        total_kept = sum(s["kept"] for s in f["scenes"].values())
        for name, scenes in [*sorted(by.items()), ("**all**", list(f["scenes"].values()))]:
            kept = [s for s in scenes if s["kept"]]
            cv = [s["cv_pdms"] for s in kept]
            human = [s["human_pdms"] for s in kept]
            rows.append([split, name, str(len(scenes)), str(len(kept)), f"{100 * len(kept) / len(scenes):.1f}%",
                         f"{100 * len(kept) / total_kept:.1f}%" if total_kept else "—",
                         pct(float(np.mean(cv))) if cv else "—", pct(float(np.mean(human))) if human else "—"])
    return _md(header, rows, ["---", "---"] + ["---:"] * (len(header) - 2))


def scenario_table(evals: list[PlannerEval], scenario_of: dict[str, str]) -> str:
    """Per scenario of the evaluated scenes: each planner's mean PDMS and, in brackets, DriveVer's mean ΔPDMS
    (FP32) on that scenario's scenes; where a planner is weak and where the verifier helps. `scenario_of` maps scene
    tokens to scenario labels (the scene-filter file's). No intervals: some scenarios have few scenes."""
    if not evals:
        return ""
    tokens = list(evals[0].ev["tokens"])
    missing = [tok for tok in tokens if tok not in scenario_of]
    if missing:
        raise ValueError(f"{len(missing)} evaluated scenes have no scenario (first: {missing[0]!r}); expected every "
                         "token in the scene-filter file")
    other = next((pe.name for pe in evals if list(pe.ev["tokens"]) != tokens), None)
    if other is not None:
        raise ValueError(f"planner {other} was evaluated on different scenes")
    labels = np.array([scenario_of[tok] for tok in tokens])
    header = ["scenario", "scenes"] + [PLANNER_LABEL.get(pe.name, pe.name) for pe in evals]
    rows = []
    for name in [*sorted(set(labels)), None]:
        cells, n = [], 0
        for pe in evals:
            sel = pe.valid & ((labels == name) if name is not None else True)
            scores = pe.ev["scores"]["pdms/score"]
            orig, ref = scores[sel, pe.col["original"]], scores[sel, pe.col["drivever-fp32"]]
            n = max(n, int(sel.sum()))
            cells.append(f"{pct(nan_mean(orig), 1)} ({100 * nan_mean(ref - orig):+.1f})" if sel.any() else "—")
        rows.append(["**all**" if name is None else name, str(n)] + cells)
    return _md(header, rows, ["---"] + ["---:"] * (len(header) - 1))


def summary_text(evals: list[PlannerEval], seeds: dict | None = None) -> str:
    """The PDMS table as plain text for the terminal (quickstart); with `seeds` (see main_table) the FP32 line is
    the seed mean with its interval over scenes and seeds."""
    lines = [f"{'planner':<26}{'original':>10}{'+DriveVer':>11}{'  ΔPDMS [95% CI]':<30}{'refined':>8}"]
    for pe in evals:
        runs = (seeds or {}).get(pe.name)
        if runs is not None and len(runs.seeds) > 1:
            d = runs.pooled("drivever-fp32").format(scale=1.0)
            mean = pct(float(np.mean([e.mean("pdms", "drivever-fp32") for e in runs.evals])))
            rate = float(np.mean([e.rate("gated_fp32") for e in runs.evals]))
        else:
            d, mean, rate = pe.delta("pdms", "drivever-fp32").format(), pct(pe.mean("pdms", "drivever-fp32")), \
                pe.rate("gated_fp32")
        lines.append(f"{PLANNER_LABEL.get(pe.name, pe.name):<26}{pct(pe.mean('pdms', 'original')):>10}"
                     f"{mean:>11}  {d:<28}{100 * rate:>7.1f}%")
        if pe.has("drivever-int8"):
            d8 = pe.delta("pdms", "drivever-int8")
            lines.append(f"{'  (INT8)':<26}{'':>10}{pct(pe.mean('pdms', 'drivever-int8')):>11}  {d8.format():<28}"
                         f"{100 * pe.rate('gated_int8'):>7.1f}%")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ native modes
# (issue 37) a multi-mode planner's modes: select among them or refine one (evaluation/native_modes.py)


def native_mode_table(nm: NativeModes) -> str:
    """Test-time scaling on a planner's K native modes: each strategy's PDMS and EPDMS with its paired difference
    to the classifier's pick, how often a selector agrees with the classifier, the share of refined trajectories
    and the head time on top of one encoder run."""
    header = ["strategy", "**PDMS**", "ΔPDMS [95% CI]", "EPDMS", "ΔEPDMS [95% CI]", "same pick as classifier",
              "refined", "heads ms"]
    rows = []
    for st in STRATEGIES:
        base = st == "classifier"
        same, refined, ms = nm.same_pick(st), nm.refined(st), nm.head_ms(st)
        rows.append([strategy_label(st, nm.k),
                     f"**{pct(nm.mean('pdms', st))}**", "—" if base else nm.delta("pdms", st).format(),
                     pct(nm.mean("epdms", st)), "—" if base else nm.delta("epdms", st).format(),
                     "—" if math.isnan(same) else f"{100 * same:.1f}%",
                     "—" if math.isnan(refined) else f"{100 * refined:.1f}%",
                     "—" if math.isnan(ms) else f"{ms:.2f}"])
    return _md(header, rows)


def mode_quality_table(nm: NativeModes, reference: PlannerEval | None) -> str:
    """The modes themselves: the top mode's PDMS and EPDMS against a single-mode `reference` planner's on the same
    scenes (paired), the oracle of K and its gap to the top mode, the mean over the modes, their diversity and how
    often one ends near the human."""
    q = nm.quality()
    rows = [["scenes (modes each)", f"{nm.n} ({nm.k})"]]
    for m in ("pdms", "epdms"):
        label = METRIC_LABEL[m]
        rows.append([f"top mode {label}", pct(nm.mean(m, "classifier"))])
        if reference is not None:
            ref, iv = nm.versus(m, reference.ev["tokens"],
                                reference.ev["scores"][f"{m}/score"][:, reference.col["original"]])
            name = PLANNER_LABEL.get(reference.name, reference.name)
            rows.append([f"{name} {label}", pct(nan_mean(ref))])
            rows.append([f"top mode - {name}: Δ{label} [95% CI]", iv.format()])
        rows.append([f"oracle of {nm.k} {label} (upper bound)", pct(nm.mean(m, "oracle"))])
        rows.append([f"oracle - top mode: Δ{label} [95% CI]", nm.delta(m, "oracle").format()])
        rows.append([f"mean {label} over the modes", pct(nm.mean(m, "mean-mode"))])
    rows.append(["mode diversity: mean pairwise final-pose distance [m]", f"{q['diversity_m']:.2f}"])
    rows.append([f"human final pose within {COVERAGE_RADIUS:g} m of some mode's", f"{100 * q['coverage']:.1f}%"])
    rows.append(["nearest mode's final-pose error, mean [m]", f"{q['min_final_error_m']:.2f}"])
    return _md(["measure", "value"], rows)
