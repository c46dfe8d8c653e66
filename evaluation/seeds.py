"""DriveVer trained with several seeds: the seed-pooled ΔPDMS per planner, each seed's own Δ, the spread of the
ablations the README states, the power statement, and the claim (is the gain significant, and does it shrink as the
base planner gets stronger, as the literature reports).

Every seed's verifier refines the same plans on the same scenes, so per planner the changes form a (seeds, scenes)
matrix; `evaluation.bootstrap.seed_pooled_bootstrap` resamples both. Values are in PDMS points.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evaluation.bootstrap import Interval, bootstrap_mean, half_width_for, seed_pooled_bootstrap
from evaluation.tables import PLANNER_LABEL, PlannerEval, _md

TARGET_HALF_WIDTH = 0.3  # [points] the 95% half-width the benchmark is sized for (issue: navtest >= 6,000 scenes)
# the ablations whose conclusions the README states: (label, treatment, baseline)
SEED_ABLATIONS = (("DriveVer - original", "drivever-fp32", "original"),
                  ("no gate - original", "no-confidence", "original"),
                  ("gate - no gate", "drivever-fp32", "no-confidence"),
                  ("images - blank", "drivever-fp32", "no-images"))


@dataclass(frozen=True)
class SeedRuns:
    """One planner's evaluations, one per verifier seed (seeds[0] the product run), over the same scenes."""

    planner: str
    seeds: tuple[int, ...]
    evals: tuple[PlannerEval, ...]

    def __post_init__(self) -> None:
        if len(self.seeds) != len(self.evals) or not self.evals:
            raise ValueError(f"{self.planner}: {len(self.seeds)} seeds for {len(self.evals)} evaluations")
        tokens = [list(map(str, e.ev["tokens"])) for e in self.evals]
        if any(t != tokens[0] for t in tokens[1:]):
            raise ValueError(f"{self.planner}: the seeds' evaluations cover different scenes")

    def deltas(self, treatment: str, baseline: str = "original", metric: str = "pdms") -> np.ndarray:
        """(seeds, scenes) per-scene changes in points; NaN where a scene is unscorable for a seed."""
        rows = []
        for e in self.evals:
            col = e.col
            s = e.ev["scores"][f"{metric}/score"]
            if treatment not in col or baseline not in col:
                rows.append(np.full(len(s), np.nan))
            else:
                rows.append(100.0 * (s[:, col[treatment]] - s[:, col[baseline]]))
        return np.stack(rows)

    def base_pdms(self) -> float:
        """The planner's own PDMS (%), the same for every seed."""
        return 100.0 * float(np.nanmean(self.evals[0].ev["scores"]["pdms/score"][:, self.evals[0].col["original"]]))

    def pooled(self, treatment: str, baseline: str = "original", metric: str = "pdms") -> Interval:
        e = self.evals[0]
        return seed_pooled_bootstrap(self.deltas(treatment, baseline, metric), e.n_boot, e.seed)

    def per_seed(self, treatment: str, baseline: str = "original", metric: str = "pdms") -> list[Interval]:
        return [bootstrap_mean(row, e.n_boot, e.seed) for row, e in zip(self.deltas(treatment, baseline, metric),
                                                                         self.evals)]


def _iv(iv: Interval) -> str:
    return "n/a" if iv.n == 0 or not math.isfinite(iv.mean) else f"{iv.mean:+.2f} [{iv.low:+.2f}, {iv.high:+.2f}]"


def seed_table(runs: list[SeedRuns], metric: str = "pdms") -> str:
    """Per planner: the seed-mean Δ with its scene-and-seed interval, its half-width, and each seed's own Δ."""
    seeds = runs[0].seeds
    header = ["planner", "original", "seed-mean Δ [95% CI, scenes and seeds]", "half-width",
              *[f"seed {s}: Δ [95% CI]" for s in seeds]]
    rows = []
    for r in runs:
        iv = r.pooled("drivever-fp32", metric=metric)
        e = r.evals[0]
        base = 100.0 * float(np.nanmean(e.ev["scores"][f"{metric}/score"][:, e.col["original"]]))
        rows.append([PLANNER_LABEL.get(r.planner, r.planner), f"{base:.2f}", _iv(iv),
                     f"{(iv.high - iv.low) / 2:.2f}", *[_iv(p) for p in r.per_seed("drivever-fp32", metric=metric)]])
    return _md(header, rows)


def ablation_seed_table(runs: list[SeedRuns]) -> str:
    """The stated ablations (PDMS points): seed-pooled interval, and the seeds' own means (their spread)."""
    header = ["planner", *[f"{label}: pooled [95% CI]; per seed" for label, _, _ in SEED_ABLATIONS]]
    rows = []
    for r in runs:
        cells = []
        for _, t, b in SEED_ABLATIONS:
            own = ", ".join(f"{p.mean:+.2f}" if p.n else "n/a" for p in r.per_seed(t, b))
            cells.append(f"{_iv(r.pooled(t, b))}; {own}")
        rows.append([PLANNER_LABEL.get(r.planner, r.planner), *cells])
    return _md(header, rows)


def power_rows(runs: list[SeedRuns], target: float = TARGET_HALF_WIDTH) -> list[dict]:
    """Per planner: scenes, the per-scene SD of the seed-mean Δ, the half-width it implies (normal approximation)
    and the measured one, and the scenes a half-width of `target` points would need."""
    out = []
    for r in runs:
        d = r.deltas("drivever-fp32")
        d = d[:, np.all(np.isfinite(d), axis=0)]
        per_scene = d.mean(axis=0)
        n = per_scene.size
        sd = float(per_scene.std(ddof=1)) if n > 1 else math.nan
        iv = r.pooled("drivever-fp32")
        out.append({"planner": r.planner, "scenes": n, "sd": sd,
                    "implied_half_width": half_width_for(sd, n) if n > 1 else math.nan,
                    "bootstrap_half_width": (iv.high - iv.low) / 2,
                    "scenes_for_target": math.ceil((1.959964 * sd / target) ** 2) if n > 1 else None})
    return out


def power_statement(runs: list[SeedRuns], target: float = TARGET_HALF_WIDTH) -> str:
    rows = [[PLANNER_LABEL.get(p["planner"], p["planner"]), str(p["scenes"]), f"{p['sd']:.2f}",
             f"{p['implied_half_width']:.2f}", f"{p['bootstrap_half_width']:.2f}", str(p["scenes_for_target"])]
            for p in power_rows(runs, target)]
    worst = max((p["bootstrap_half_width"] for p in power_rows(runs, target)), default=math.nan)
    verdict = ("every planner's half-width is within" if worst <= target else "some half-width exceeds")
    return (_md(["planner", "scenes", "SD of the per-scene Δ (seed mean)", "implied 95% half-width (1.96 SD/√n)",
                 "bootstrap half-width (scenes and seeds)", f"scenes for ±{target}"], rows)
            + f"\n\nThe per-scene SD is that of the seed-mean ΔPDMS (points) in this run; {verdict} the ±{target} "
            f"the benchmark is sized for (largest: {worst:.2f}). The seed resampling widens the interval beyond "
            "1.96 SD/√n when the seeds disagree.")


def _spearman(x, y) -> float:
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:  # too few, or undefined for a constant input
        return math.nan
    return float(spearmanr(x[ok], y[ok]).statistic)


def claim_section(runs: list[SeedRuns], scenario_of: dict[str, str] | None = None,
                  exclude: tuple[str, ...] = ("human", "mini-drivor-blank")) -> str:
    """The paper's claim, computed: per planner the seed-mean Δ, its interval and whether it excludes 0; then the
    pattern the literature reports (gains shrink as the base planner gets stronger) as the rank correlation of Δ
    with the base PDMS, over planners and over (planner, scenario) cells. `exclude`: rows that are not planners to
    improve (the human is the label reference; blank cameras an ablation)."""
    lines, base, gain = [], [], []
    for r in runs:
        iv = r.pooled("drivever-fp32")
        sig = ("raises PDMS" if iv.n and iv.low > 0 else "lowers PDMS" if iv.n and iv.high < 0 else
               "no significant change")
        lines.append(f"- **{PLANNER_LABEL.get(r.planner, r.planner)}** (PDMS {r.base_pdms():.2f}): seed-mean ΔPDMS "
                     f"{_iv(iv)} over {len(r.seeds)} seeds and {iv.n} scenes: {sig}.")
        if r.planner not in exclude:
            base.append(r.base_pdms())
            gain.append(iv.mean)
    rho = _spearman(base, gain)
    text = "\n".join(lines) + "\n\n"
    names = ", ".join(PLANNER_LABEL.get(r.planner, r.planner) for r in runs if r.planner not in exclude)
    text += f"Across the {len(base)} planners to improve ({names}), the rank correlation of the seed-mean Δ with the " \
            f"base PDMS is " + (f"{rho:+.2f}" if math.isfinite(rho) else "undefined (too few planners, or no "
                                "variation in the gains)")
    if scenario_of:
        cells_base, cells_gain = [], []
        for r in runs:
            if r.planner in exclude:
                continue
            e = r.evals[0]
            tokens = [str(t) for t in e.ev["tokens"]]
            d = r.deltas("drivever-fp32").mean(axis=0)
            b = 100.0 * e.ev["scores"]["pdms/score"][:, e.col["original"]]
            for sc in sorted({scenario_of.get(t, "unknown") for t in tokens}):
                m = np.array([scenario_of.get(t, "unknown") == sc for t in tokens]) & np.isfinite(d)
                if m.sum() >= 10:
                    cells_base.append(float(np.mean(b[m])))
                    cells_gain.append(float(np.mean(d[m])))
        rho_cells = _spearman(cells_base, cells_gain)
        text += (f"; over the {len(cells_base)} (planner, scenario) cells with at least 10 scenes it is "
                 f"{rho_cells:+.2f}" if math.isfinite(rho_cells) else "")
    return text + (". A negative correlation is the reported pattern: smaller gains on stronger planners.")
