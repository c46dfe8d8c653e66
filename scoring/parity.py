"""Parity of our scorer with the official NAVSIM results in the golden sets (v1.1 and v2).

``run_parity`` scores every golden scene through ``score_candidates`` (the same path as any scene) and
compares every quantity the golden READMEs list, at their tolerances: discrete outcomes exactly, EP / scores
1e-6, progress 1e-6 (v2: 1e-5), states / corners / distances 1e-6, comfort extremes 1e-5, interpolated
simulator inputs 1e-9. ``use_golden_states=True`` scores the official simulated states instead, which checks
the metrics alone. The command is `drivever parity` (stages/parity.py).
"""
from __future__ import annotations

import platform
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy
import shapely

from scoring import metrics as M
from scoring.collisions import NO_STEP
from scoring.comfort import COMFORT_CHECKS
from scoring.config import METRIC_V1, METRIC_V2, config_for
from scoring.golden import GoldenScene, load_golden_dir
from scoring.pdm_score import ScoreResult, score_candidates, score_simulated
from scenes.vehicle import StateIndex

NAVSIM_VERSIONS = {
    METRIC_V1: "navsim v1.1 (branch v1.1, commit 3e8291b)",
    METRIC_V2: "navsim main (commit 0a380a9)",
}
EXACT = None  # tolerance marker: compare for equality


@dataclass
class QuantityStats:
    """Agreement of one quantity over all its cases."""

    cases: int = 0
    agreements: int = 0
    largest_diff: float = 0.0
    tolerance: float | None = None


@dataclass(frozen=True)
class Disagreement:
    metric: str
    scene: str
    candidate: str
    quantity: str
    ours: object
    official: object
    diff: float


@dataclass
class ParityReport:
    """Per golden set and quantity: cases, agreements, largest difference; plus every disagreement."""

    sets: dict[str, dict[str, QuantityStats]] = field(default_factory=dict)
    directories: dict[str, str] = field(default_factory=dict)
    scenes: dict[str, int] = field(default_factory=dict)
    candidates: dict[str, int] = field(default_factory=dict)
    disagreements: list[Disagreement] = field(default_factory=list)
    mode: str = "pipeline"
    metrics: dict[str, str] = field(default_factory=dict)  # set label -> metric (a label names its folder)

    @property
    def ok(self) -> bool:
        return (not self.disagreements and all(s.cases > 0 for q in self.sets.values() for s in q.values())
                and all(self.candidates.get(k, 0) > 0 for k in self.scenes))

    def _header(self) -> list[str]:
        return [
            f"versions used: python {platform.python_version()}, numpy {np.__version__}, "
            f"scipy {scipy.__version__}, shapely {shapely.__version__}",
            f"mode: {self.mode} ({'official simulated states' if self.mode == 'golden-states' else 'our simulator'})",
        ]

    def to_markdown(self, command: str | None = None, revision: str | None = None) -> str:
        """The report as Markdown; `command` (the command line that produced it) and the code `revision` are
        recorded at the top."""
        lines = ["# PDM score parity with the official NAVSIM results", ""]
        if command:
            lines += [f"Produced by `{command}` (run from the repository root)"
                      + (f" at code revision `{revision}`." if revision else "."), ""]
        lines += [f"- {h}" for h in self._header()]
        for metric, stats in self.sets.items():
            lines += ["", f"## {metric}: {NAVSIM_VERSIONS[self.metrics.get(metric, metric)]}", "",
                      f"{self.scenes[metric]} scenes, {self.candidates[metric]} candidates, "
                      f"`{self.directories[metric]}`", "",
                      "| quantity | tolerance | cases | agreements | largest diff |", "|---|---|---|---|---|"]
            for name, s in stats.items():
                tol = "exact" if s.tolerance is None else f"{s.tolerance:g}"
                lines.append(f"| {name} | {tol} | {s.cases} | {s.agreements} | {s.largest_diff:.3g} |")
        lines += ["", f"**{'ALL AGREE' if self.ok else f'{len(self.disagreements)} DISAGREEMENTS'}**"]
        if self.disagreements:
            lines += ["", "| set | scene | candidate | quantity | ours | official |", "|---|---|---|---|---|---|"]
            for d in self.disagreements:
                lines.append(f"| {d.metric} | {d.scene} | {d.candidate} | {d.quantity} | {_short(d.ours)} | "
                             f"{_short(d.official)} |")
        return "\n".join(lines) + "\n"

    def to_text(self) -> str:
        lines = ["PDM score parity with the official NAVSIM results"] + self._header()
        for metric, stats in self.sets.items():
            lines += ["", f"{metric}: {NAVSIM_VERSIONS[self.metrics.get(metric, metric)]} - {self.scenes[metric]} scenes, "
                      f"{self.candidates[metric]} candidates ({self.directories[metric]})"]
            lines.append(f"  {'quantity':<34}{'tol':>8}{'cases':>8}{'agree':>8}  largest diff")
            for name, s in stats.items():
                tol = "exact" if s.tolerance is None else f"{s.tolerance:g}"
                lines.append(f"  {name:<34}{tol:>8}{s.cases:>8}{s.agreements:>8}  {s.largest_diff:.3g}")
        lines.append("")
        lines.append("ALL AGREE" if self.ok else f"{len(self.disagreements)} DISAGREEMENTS:")
        for d in self.disagreements:
            lines.append(f"  {d.metric} {d.scene} / {d.candidate}: {d.quantity}: ours {_short(d.ours)} "
                         f"vs official {_short(d.official)}")
        return "\n".join(lines) + "\n"


def _short(v: object) -> str:
    s = repr(v.tolist() if isinstance(v, np.ndarray) else v)
    return s if len(s) <= 80 else s[:77] + "..."


def _step(v) -> int:
    return NO_STEP if v is None else int(v)


class _Checker:
    """Accumulates comparisons of one golden set."""

    def __init__(self, report: ParityReport, metric: str):
        self.report, self.metric = report, metric
        self.stats = report.sets.setdefault(metric, {})
        self.scene = self.cand = ""

    def __call__(self, quantity: str, ours, official, tol: float | None) -> None:
        s = self.stats.setdefault(quantity, QuantityStats(tolerance=tol))
        s.cases += 1
        if tol is EXACT:
            a, b = ours, official
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                a, b = np.asarray(a), np.asarray(b)
                same = a.shape == b.shape and bool(np.all(a == b))
                diff = 0.0 if same else (float(np.max(np.abs(a.astype(float) - b.astype(float))))
                                         if a.shape == b.shape else float("inf"))
            else:
                same = a == b
                try:
                    diff = 0.0 if same else abs(float(a) - float(b))
                except (TypeError, ValueError):
                    diff = 0.0 if same else 1.0
        else:
            a, b = np.asarray(ours, dtype=np.float64), np.asarray(official, dtype=np.float64)
            if a.shape != b.shape:
                same, diff = False, float("inf")
            else:
                diff = float(np.max(np.abs(a - b))) if a.size else 0.0
                same = bool(diff <= tol)
        s.largest_diff = max(s.largest_diff, diff)
        if same:
            s.agreements += 1
        else:
            self.report.disagreements.append(
                Disagreement(self.metric, self.scene, self.cand, quantity, ours, official, diff))


def _score(g: GoldenScene, use_golden_states: bool) -> ScoreResult:
    if not use_golden_states:
        return score_candidates(g.cache, g.candidate_array(), g.metric, keep_states=True, keep_details=True)
    first = g.expected[g.names[0]]
    ref = np.asarray(first["reference_in_pair"]["simulated_states"])
    cand = np.stack([np.asarray(g.expected[n]["simulated_states"]) for n in g.names])
    human = None
    if g.metric == METRIC_V2 and first["human_filter"]["human"] is not None:
        human = np.asarray(first["human_filter"]["human"]["simulated_states"])
    return score_simulated(g.cache, ref, cand, g.metric, human_states=human, keep_states=True, keep_details=True)


def _compare_common(chk: _Checker, r: ScoreResult, row: int, exp: dict, progress_tol: float) -> None:
    """Quantities both sets share; ``row`` indexes the proposals [reference, candidates..., human]."""
    d = r.details
    chk("progress_raw_m", d.progress_m[row], exp["progress_raw_m"], progress_tol)
    chk("at_fault_collision_step", int(d.collision_step[row]), _step(exp["at_fault_collision_step"]), EXACT)
    chk("ttc_violation_step", int(d.ttc_step[row]), _step(exp["ttc_violation_step"]), EXACT)
    chk("ddc_max_oncoming_window_m", d.ddc_window_m[row], exp["ddc_max_oncoming_window_m"], 1e-6)
    for a in ("multiple_lanes", "non_drivable_area", "oncoming_traffic"):
        chk(f"ego_areas.{a}", getattr(d.areas, a)[row].astype(int), np.asarray(exp["ego_areas"][a]), EXACT)
    chk("simulated_states", d.states[row], np.asarray(exp["simulated_states"]), 1e-6)
    chk("ego_corners", d.coords[row], np.asarray(exp["ego_corners"]), 1e-6)


def _compare_v1(chk: _Checker, g: GoldenScene, r: ScoreResult, inputs: np.ndarray | None) -> None:
    d = r.details
    ref_exp = g.reference
    chk.cand = "<reference>"
    _compare_common(chk, r, 0, ref_exp, 1e-6)
    for k in ("NC", "DAC", "DDC", "TTC", "C"):
        chk(k, r.reference_subscores[k], ref_exp["scores"][k], EXACT)
    _compare_comfort(chk, d.comfort, 0, ref_exp["comfort"])
    if inputs is not None:
        chk("input_states", inputs[0], np.asarray(ref_exp["input_states"]), 1e-9)
    for i, name in enumerate(g.names):
        exp = g.expected[name]
        chk.cand = name
        for k in ("NC", "DAC", "DDC", "TTC", "C"):
            chk(k, r.subscores[k][i], exp["scores"][k], EXACT)
        chk("EP", r.subscores["EP"][i], exp["scores"]["EP"], 1e-6)
        chk("PDMS", r.score[i], exp["scores"]["PDMS"], 1e-6)
        epn = exp["ep_normalisation"]
        chk("ep_normalisation.max_m", r.ep_max_progress_m[i], epn["max_progress_times_multipliers_m"], 1e-6)
        branch = "normalised" if r.ep_normalised[i] else "below_5m_threshold"
        chk("ep_normalisation.branch", branch, exp["ep_normalisation"]["branch"], EXACT)
        rip = exp["reference_in_pair"]
        chk("reference_in_pair.EP", r.reference_ep[i], rip["EP"], 1e-6)
        chk("reference_in_pair.PDMS", r.reference_score[i], rip["PDMS"], 1e-6)
        chk("reference_in_pair.progress_raw_m", r.reference_progress_m, rip["progress_raw_m"], 1e-6)
        chk("reference_in_pair.simulated_states", r.reference_states, np.asarray(rip["simulated_states"]), 1e-6)
        _compare_common(chk, r, i + 1, exp, 1e-6)
        _compare_comfort(chk, d.comfort, i + 1, exp["comfort"])
        if inputs is not None:
            chk("input_states", inputs[i + 1], np.asarray(exp["input_states"]), 1e-9)


def _compare_comfort(chk: _Checker, c, row: int, exp: dict) -> None:
    for check in COMFORT_CHECKS:
        chk("comfort.ok", bool(c.ok[check][row]), bool(exp[check]["ok"]), EXACT)
        chk("comfort.min_max", [c.minimum[check][row], c.maximum[check][row]], [exp[check]["min"], exp[check]["max"]],
            1e-5)


def _compare_v2(chk: _Checker, g: GoldenScene, r: ScoreResult) -> None:
    cfg = config_for(METRIC_V2)
    d = r.details
    exact = ("NC", "DAC", "DDC", "TLC", "TTC", "LK", "HC")
    for i, name in enumerate(g.names):
        exp = g.expected[name]
        chk.cand = name
        row = i + 1
        before = exp["scores_before_human_filter"]
        for k in exact:
            chk(k, r.subscores[k][i], exp["scores"][k], EXACT)
            chk("scores_before_human_filter", r.subscores_before_filter[k][i], before[k], EXACT)
        chk("EP", r.subscores["EP"][i], exp["scores"]["EP"], 1e-6)
        chk("scores_before_human_filter.EP", r.subscores_before_filter["EP"][i], before["EP"], 1e-6)
        chk("multiplicative_metrics_prod", r.multiplicative_prod[i], exp["multiplicative_metrics_prod"], EXACT)
        chk("EPDMS_without_EC", r.score[i], exp["EPDMS_without_EC"], 1e-6)  # EC is NaN: divisor 14
        chk("EPDMS_without_EC", r.score_without_ec[i], exp["EPDMS_without_EC"], 1e-6)
        with_ec, _ = M.v2_score(r.multiplicative_prod[i:i + 1], r.subscores["EP"][i:i + 1], r.subscores["TTC"][i:i + 1],
                                r.subscores["LK"][i:i + 1], r.subscores["HC"][i:i + 1], np.ones(1), cfg)
        chk("EPDMS (EC = 1)", with_ec[0], exp["EPDMS"], 1e-6)
        wm = exp["weighted_metrics"]
        chk("weighted_metrics", [r.subscores[k][i] for k in ("EP", "TTC", "LK", "HC")],
            [wm["PROGRESS"], wm["TTC"], wm["LANE_KEEPING"], wm["HISTORY_COMFORT"]], 1e-6)
        hf = exp["human_filter"]
        chk("human_filter.applied", r.human_subscores is not None, bool(hf["applied"]), EXACT)
        chk("human_filter.overridden", list(r.overridden[i]), list(hf["overridden"]), EXACT)
        if hf["human"] is not None and r.human_subscores is not None:
            for k in exact + ("EP",):
                chk("human.scores", r.human_subscores[k], hf["human"]["scores"][k], EXACT if k != "EP" else 1e-6)
            h = len(d.nc) - 1
            chk("human.simulated_states", d.states[h], np.asarray(hf["human"]["simulated_states"]), 1e-6)
            hh = hf["human"]
            chk("human.at_fault_collision_step", int(d.collision_step[h]), _step(hh["at_fault_collision_step"]), EXACT)
            chk("human.ttc_violation_step", int(d.ttc_step[h]), _step(hh["ttc_violation_step"]), EXACT)
        epn = exp["ep_normalisation"]
        chk("ep_normalisation.max_m", r.ep_max_progress_m[i], epn["max_progress_times_multipliers_m"], 1e-5)
        branch = "normalised" if r.ep_normalised[i] else "below_5m_threshold"
        chk("ep_normalisation.branch", branch, exp["ep_normalisation"]["branch"], EXACT)
        rip = exp["reference_in_pair"]
        for k in ("NC", "DAC", "TLC", "DDC", "TTC", "LK", "HC"):
            chk("reference_in_pair.scores", r.reference_subscores[k], rip["scores"][k], EXACT)
        chk("reference_in_pair.EP", r.reference_ep[i], rip["scores"]["EP"], 1e-6)
        chk("reference_in_pair.progress_raw_m", r.reference_progress_m, rip["progress_raw_m"], 1e-5)
        chk("reference_in_pair.simulated_states", r.reference_states, np.asarray(rip["simulated_states"]), 1e-6)
        _compare_common(chk, r, row, exp, 1e-5)
        lk = exp["lane_keeping"]
        dl = d.lane_keeping
        chk("lane_keeping.centre_to_centerline_m", dl.deviation[row], np.asarray(lk["centre_to_centerline_m"]), 1e-6)
        chk("lane_keeping.in_intersection", d.areas.center_in_intersection[row].astype(int),
            np.asarray(lk["in_intersection"]), EXACT)
        chk("lane_keeping.max_consecutive", int(dl.max_consecutive[row]), lk["max_consecutive_steps_over_limit"], EXACT)
        chk("lane_keeping.first_fail_step", int(dl.first_fail_step[row]), _step(lk["first_fail_step"]), EXACT)
        chk("red_light_overlap_steps", d.red_light_steps[row], list(exp["red_light_overlap_steps"]), EXACT)
        hc = exp["history_comfort"]
        hist = M.history_states(g.cache.past_trajectory, cfg.dt_s)
        chk("history_comfort.padded_states_n", len(hist) + d.states.shape[1], hc["padded_states_n"], EXACT)
        chk("history_comfort.history_states", hist, np.asarray(hc["history_states"]), 1e-6)
        for check in COMFORT_CHECKS:
            chk("history_comfort.ok", bool(d.history_comfort.ok[check][row]), bool(hc["ok"][check]), EXACT)


def golden_reference_knots(g: GoldenScene) -> np.ndarray:
    """(51, 11) reference knots as the official run that made a v1.1 golden file held them.

    Only the poses change the scores; the other columns reproduce the informational `input_states`. In
    ``pdms-v1.1`` knot 0 is the ego pose and the harness used the initial ego state there, with the file's
    informational ``vx`` / ``ax`` at the other knots (README `reference_trajectory`). Where knot 0 is off the
    ego pose (``pdms-v1.1-knot0``), the knots were a real cache's: poses with zero velocity and acceleration.
    """
    c = g.cache
    knots = np.zeros((len(c.pdm_closed_trajectory), c.ego_state.shape[0]))
    knots[:, :3] = c.pdm_closed_trajectory
    if np.array_equal(c.pdm_closed_trajectory[0], c.ego_state[:3]):
        rt = g.raw["inputs"]["reference_trajectory"]
        knots[:, StateIndex.VELOCITY_X] = rt["vx"]
        knots[:, StateIndex.ACCELERATION_X] = rt["ax"]
        knots[0] = c.ego_state
    return knots


def run_parity(*golden_dirs: str | Path, use_golden_states: bool = False) -> ParityReport:
    """Score every scene of one or more golden directories and compare with the official values."""
    if not golden_dirs:
        raise ValueError("run_parity needs at least one golden directory")
    report = ParityReport(mode="golden-states" if use_golden_states else "pipeline")
    for directory in golden_dirs:
        scenes = load_golden_dir(directory)
        for g in scenes:
            name = Path(directory).name
            label = g.metric if name == g.metric else f"{g.metric} ({name})"
            report.metrics[label] = g.metric
            chk = _Checker(report, label)
            chk.scene = g.scene_id
            report.directories.setdefault(label, str(directory))
            report.scenes[label] = report.scenes.get(label, 0) + 1
            report.candidates[label] = report.candidates.get(label, 0) + len(g.names)
            r = _score(g, use_golden_states)
            if g.metric == METRIC_V1:
                inputs = None
                if not use_golden_states:
                    from scoring.trajectory import candidate_input_states, reference_input_states

                    c = g.cache
                    ref_in = reference_input_states(c.t0_us, golden_reference_knots(g))
                    inputs = np.concatenate([ref_in[None],
                                             candidate_input_states(c.ego_state, c.t0_us, g.candidate_array())])
                _compare_v1(chk, g, r, inputs)
            else:
                _compare_v2(chk, g, r)
    return report


CACHE_SET = "pdms-v1.1 (NAVSIM cache)"
CSV_PREFIX = "scores_"


def _official_csv_names(csv_paths, names: list[str]) -> dict[str, Path]:
    """candidate name -> official CSV: `NAME=PATH`, a `scores_<NAME>.csv` file, or the only candidate."""
    out: dict[str, Path] = {}
    for item in csv_paths:
        text = str(item)
        if "=" in text and text.split("=", 1)[0] in names:
            name, path = text.split("=", 1)
        else:
            path = text
            stem = Path(path).stem
            name = stem[len(CSV_PREFIX):] if stem.startswith(CSV_PREFIX) else None
            if name not in names:
                if len(names) != 1:
                    raise ValueError(f"official CSV {path}: cannot tell which candidate it scores; name it "
                                     f"scores_<NAME>.csv or pass NAME={path}, with NAME one of {names}")
                name = names[0]
        if name in out:
            raise ValueError(f"two official CSVs for candidate {name!r}: {out[name]} and {path}")
        out[name] = Path(path)
    return out


def run_cache_parity(cache_dir: str | Path, plans: str | Path, official_csvs, report: ParityReport | None = None
                     ) -> ParityReport:
    """Score a NAVSIM v1.1 metric cache folder (read with the restricted importer, nothing written) with the
    plans file's candidates and compare with official `run_pdm_score` CSVs: sub-scores exactly, EP / PDMS 1e-6."""
    from navsim_import.convert import convert_metric_cache
    from navsim_import.importer import find_cache_files
    from navsim_import.unpickler import read_cache_file
    from scoring.official_csv import read_official_csv
    from scenes.plans import read_plans

    report = report if report is not None else ParityReport()
    read = read_plans(plans)
    table = read.by_token()
    if read.names is not None and read.names.ndim != 1:
        raise ValueError(f"{plans}: names must be one per candidate (N,), got shape {read.names.shape}")
    names = [str(n) for n in read.names] if read.names is not None else [str(i) for i in range(read.trajectories.shape[1])]
    csvs = {name: read_official_csv(path) for name, path in _official_csv_names(official_csvs, names).items()}
    for name, off in csvs.items():
        if off.metric != METRIC_V1:
            raise ValueError(f"official CSV for {name!r} is {off.metric}; NAVSIM cache parity is v1.1 only")
    files, _ = find_cache_files(cache_dir)
    by_token = {f.parts[-2]: f for f in files}
    report.metrics[CACHE_SET] = METRIC_V1
    report.directories[CACHE_SET] = str(cache_dir)
    chk = _Checker(report, CACHE_SET)
    tokens = sorted({t for off in csvs.values() for t in off.scores}, key=lambda t: (t not in table, t))
    for token in tokens:
        chk.scene = token
        try:
            if token not in table:
                raise ValueError(f"token is not in {plans}")
            if token not in by_token:
                raise FileNotFoundError(f"no metric cache file for this token under {cache_dir}")
            cache = convert_metric_cache(read_cache_file(by_token[token]))
            r = score_candidates(cache, table[token], METRIC_V1)
        except (ValueError, FileNotFoundError) as e:
            chk.cand = "<scene>"
            chk("scored", str(e), "scored", EXACT)
            continue
        chk.cand = "<scene>"
        chk("scored", "scored", "scored", EXACT)
        report.scenes[CACHE_SET] = report.scenes.get(CACHE_SET, 0) + 1
        for i, name in enumerate(names):
            if name not in csvs or token not in csvs[name].scores:
                continue
            report.candidates[CACHE_SET] = report.candidates.get(CACHE_SET, 0) + 1
            exp = csvs[name].scores[token]
            chk.cand = name
            for k in ("NC", "DAC", "DDC", "TTC", "C"):
                chk(k, float(r.subscores[k][i]), exp[k], EXACT)
            chk("EP", r.subscores["EP"][i], exp["EP"], 1e-6)
            chk("PDMS", r.score[i], exp["PDMS"], 1e-6)
    report.scenes.setdefault(CACHE_SET, 0)
    report.candidates.setdefault(CACHE_SET, 0)
    return report

