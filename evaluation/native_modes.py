"""Test-time scaling on a multi-mode planner's native modes: select among its K modes, refine one, or both.

The learned scorers of the literature (Hydra-MDP, GTRS, DriveSuprim, DrivoR's own) select among a planner's many
candidates; DriveVer refines one. On mini-diffusion's K modes (a plans file of `drivever plan --modes`, its
classification scores beside them) this compares, per scene and on the same scenes:

- `classifier`: the planner's own pick, its highest-scored mode (what it returns; the baseline of every interval);
- `classifier-refine`: that pick refined by DriveVer at its gate (the paper's use, Table 1's + DriveVer row);
- `drivever-select`: DriveVer's confidence as the selector: the mode with the lowest p ("needs no correcting"),
  one confidence-head call over the K modes on the scene tokens encoded once;
- `select-refine`: the DriveVer-selected mode, then refined at the gate;
- `refine-select`: every mode refined at the gate, then the lowest p among the refined modes (a second
  confidence call over the K);
- `oracle`: the mode with the best true score, per metric (an upper bound for any selector among the K, not a
  method).

Every strategy's trajectory is scored with PDMS (v1.1) and EPDMS (v2) as the evaluation scores every variant
(`evaluation.evaluate.score_variants`, scenes in log order so that EPDMS's extended comfort compares a strategy's
plan with the same strategy's plan of the previous scene); the oracle takes each scene's best mode column.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from evaluation.bootstrap import Interval, paired_bootstrap
from evaluation.evaluate import nan_mean, score_variants
from parallel import Parallel

NATIVE_FORMAT = "drivever-native-modes/1"
SELECTIONS = ("classifier", "classifier-refine", "drivever-select", "select-refine", "refine-select")
STRATEGIES = (*SELECTIONS, "oracle")
STRATEGY_LABEL = {
    "classifier": "its classifier's pick (top mode)",
    "classifier-refine": "top mode, refined by DriveVer",
    "drivever-select": "DriveVer's confidence selects",
    "select-refine": "select (DriveVer), then refine",
    "refine-select": "refine every mode, then select (DriveVer)",
    "oracle": "oracle of the K modes (upper bound, not a method)",
}
COVERAGE_RADIUS = 2.0  # [m]: a mode "covers" the human when its final position lies this close to the human's


def strategy_label(strategy: str, k: int) -> str:
    """A strategy's label for tables, K filled in."""
    return STRATEGY_LABEL[strategy].replace("the K modes", f"the {k} modes")


def mode_columns(k: int) -> list[str]:
    """The names of the K mode columns, in the plans file's candidate order."""
    return [f"mode-{i:02d}" for i in range(k)]


def _lowest(p: np.ndarray) -> int:
    """Index of the lowest confidence p (the candidate needing least correction); a non-finite p is never chosen."""
    p = np.asarray(p, dtype=np.float64)
    return int(np.argmin(np.where(np.isfinite(p), p, np.inf)))


def verify_modes(verifier, loader, tokens, modes: np.ndarray, mode_scores: np.ndarray,
                 progress: bool = False) -> dict:
    """Every strategy's trajectory per scene: {"names" (K mode columns + SELECTIONS), "trajectories" (S, V, 8, 3),
    "human" (S, 8, 3), per-scene indices, confidences, gate flags and head times [ms]}.

    modes (S, K, 8, 3) and mode_scores (S, K) are the planner's (its classifier's pick is the highest score)."""
    from tqdm import tqdm

    from scenes.loader import scene_inputs

    s, k = modes.shape[:2]
    names = mode_columns(k) + list(SELECTIONS)
    col = {n: i for i, n in enumerate(names)}
    traj = np.zeros((s, len(names), 8, 3), np.float32)
    traj[:, :k] = modes
    out = {"human": np.zeros((s, 8, 3), np.float32), "p_modes": np.zeros((s, k), np.float32),
           "p_refined": np.zeros((s, k), np.float32), "gated_modes": np.zeros((s, k), bool)}
    for key in ("classifier", "drivever-select", "refine-select"):
        out[f"index/{key}"] = np.zeros(s, np.int64)
    for key in ("classifier-refine", "select-refine"):
        out[f"gated/{key}"] = np.zeros(s, bool)
    ms = {key: np.zeros(s) for key in ("encoder", *SELECTIONS)}
    for i, t in enumerate(tqdm(tokens, desc="verify modes", unit="scene", disable=not progress)):
        images, ego, cmd = scene_inputs(loader, t)
        out["human"][i] = loader.get_scene(str(t)).get_future_trajectory().poses
        t0 = time.perf_counter()
        tok = verifier.encode(images)  # once per scene: every head call below reuses the tokens
        ms["encoder"][i] = (time.perf_counter() - t0) * 1e3
        m = modes[i]
        top = int(np.argmax(mode_scores[i]))
        out["index/classifier"][i] = top
        traj[i, col["classifier"]] = m[top]

        r = verifier.refine(None, ego, cmd, m[top], scene_tokens=tok)
        traj[i, col["classifier-refine"]] = r.trajectory
        out["gated/classifier-refine"][i] = r.refined
        ms["classifier-refine"][i] = r.timings["confidence"] + r.timings["refinement"]

        t0 = time.perf_counter()
        p = np.asarray(verifier.confidence(tok, ego, cmd, m), np.float64)  # one call over the K modes
        ms["drivever-select"][i] = (time.perf_counter() - t0) * 1e3
        j = _lowest(p)
        out["p_modes"][i], out["index/drivever-select"][i] = p, j
        traj[i, col["drivever-select"]] = m[j]

        r = verifier.refine(None, ego, cmd, m[j], scene_tokens=tok)
        traj[i, col["select-refine"]] = r.trajectory
        out["gated/select-refine"][i] = r.refined
        ms["select-refine"][i] = ms["drivever-select"][i] + r.timings["confidence"] + r.timings["refinement"]

        ra = verifier.refine(None, ego, cmd, m, scene_tokens=tok)  # every mode at the gate
        t0 = time.perf_counter()
        p2 = np.asarray(verifier.confidence(tok, ego, cmd, ra.trajectory), np.float64)
        j2 = _lowest(p2)
        ms["refine-select"][i] = (ra.timings["confidence"] + ra.timings["refinement"]
                                  + (time.perf_counter() - t0) * 1e3)
        out["p_refined"][i], out["gated_modes"][i], out["index/refine-select"][i] = p2, ra.refined, j2
        traj[i, col["refine-select"]] = ra.trajectory[j2]
    out.update({f"ms/{key}": v for key, v in ms.items()})
    return {"names": names, "tokens": np.asarray(tokens), "trajectories": traj, "mode_scores": mode_scores, **out}


def save_native_modes(path, result: dict, scores: dict, meta: dict) -> Path:
    """One `.npz`: the strategies' trajectories, indices, confidences, gates, head times and scores (keys with
    / -> __), and `meta` (threshold, alpha...) in its header."""
    from scenes.atomic import str_array, write_npz

    arrays = {"tokens": str_array(result["tokens"]), "names": str_array(result["names"])}
    for key, v in result.items():
        if key not in arrays:
            arrays[key.replace("/", "__")] = np.asarray(v)
    for key, v in scores.items():
        arrays[f"scores__{key}".replace("/", "__")] = np.asarray(v).astype(str) if key == "error" else np.asarray(v)
    return write_npz(path, arrays, {"format": NATIVE_FORMAT, **meta})


def load_native_modes(path) -> dict:
    """The arrays of `save_native_modes` ({"names": [...], "tokens": [...], "scores": {"pdms/score": ...}, "meta",
    the rest by their / names})."""
    from scenes.atomic import read_npz

    arrays, meta = read_npz(path)
    if meta.get("format") != NATIVE_FORMAT:
        raise ValueError(f"{path} is not a native-modes evaluation (format {meta.get('format')!r}, expected "
                         f"{NATIVE_FORMAT!r}); write one with `drivever evaluate-modes`")
    out = {"scores": {}, "meta": meta}
    for key, v in arrays.items():
        name = key.replace("__", "/")
        if name.startswith("scores/"):
            out["scores"][name[len("scores/"):]] = v
        else:
            out[name] = v
    out["names"] = [str(n) for n in out["names"]]
    out["tokens"] = [str(t) for t in out["tokens"]]
    return out


def evaluate_native_modes(*, data: Path, split: str, plans: Path, direction: Path, out: Path, threads: int,
                          scene_filter: str, parallel: Parallel, progress: bool) -> dict:
    """Verify and score every strategy on the modes of `plans` (a plans file with per-candidate scores, covering
    the split's filtered scenes in loader order); writes `out` and returns a summary (the stage:
    stages/evaluate_modes.py). The verifier is the FP32 DriveVer of onnx_dir `direction` at its manifest's gate."""
    from runtime import Verifier
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.plans import read_plans
    from scenes.scene_filters import resolve_scene_filter

    p = read_plans(plans)
    if p.scores is None or p.trajectories.shape[1] < 2:
        raise ValueError(f"{plans} holds {p.trajectories.shape[1]} candidate(s) per scene "
                         f"{'without' if p.scores is None else 'with'} scores; expected a multi-mode planner's "
                         "modes with their scores (`drivever plan --modes`)")
    kept = resolve_scene_filter(data, split, scene_filter).tokens
    loader = SceneLoader(data, split, SceneFilter(frame_interval=1, tokens=kept))
    tokens = list(loader.tokens)
    if list(map(str, p.tokens)) != tokens:
        raise ValueError(f"{plans} does not cover the {len(tokens)} scenes of {split} (scene filter {scene_filter}) "
                         "in loader order; plan them with the same --scene-filter")
    verifier = Verifier(direction, threads=threads)
    t0 = time.perf_counter()
    result = verify_modes(verifier, loader, tokens, p.trajectories, p.scores, progress)
    t1 = time.perf_counter()
    scores = score_variants(data, loader, tokens, result["trajectories"], parallel.workers, progress,
                            desc="score modes", parallel=parallel)
    t2 = time.perf_counter()
    meta = {"split": split, "scene_filter": scene_filter, "plans": str(plans), "threshold": verifier.threshold,
            "alpha": verifier.alpha, "threads": threads, "modes": int(p.trajectories.shape[1])}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    save_native_modes(out, result, scores, meta)
    return {**meta, "scenes": len(tokens), "scoring_failures": int(np.sum(scores["error"] != "")),
            "seconds": {"verify": t1 - t0, "score": t2 - t1}}


class NativeModes:
    """One native-mode evaluation with the statistics the report needs: per strategy its per-scene scores and
    their paired differences to the classifier's pick (scenes whose modes could not be scored are left out)."""

    def __init__(self, ev: dict, n_boot: int = 2000, seed: int = 0):
        self.ev, self.n_boot, self.seed = ev, n_boot, seed
        self.col = {n: i for i, n in enumerate(ev["names"])}
        self.mode_cols = [i for n, i in self.col.items() if n.startswith("mode-")]
        self.valid = np.isfinite(ev["scores"]["pdms/score"][:, self.col["classifier"]])

    @property
    def k(self) -> int:
        return len(self.mode_cols)

    @property
    def n(self) -> int:
        return int(self.valid.sum())

    @property
    def tokens(self) -> list[str]:
        return [t for t, ok in zip(self.ev["tokens"], self.valid) if ok]

    def values(self, metric: str, strategy: str) -> np.ndarray:
        """(S_valid,) per-scene scores of a strategy; "oracle": each scene's best mode; "mean-mode": the mean
        over its modes."""
        s = self.ev["scores"][f"{metric}/score"][self.valid]
        if strategy == "oracle":
            return np.nanmax(s[:, self.mode_cols], axis=1)
        if strategy == "mean-mode":
            return np.nanmean(s[:, self.mode_cols], axis=1)
        return s[:, self.col[strategy]]

    def mean(self, metric: str, strategy: str) -> float:
        return nan_mean(self.values(metric, strategy))

    def delta(self, metric: str, strategy: str, base: str = "classifier") -> Interval:
        return paired_bootstrap(self.values(metric, strategy), self.values(metric, base), self.n_boot, self.seed)

    def versus(self, metric: str, tokens, scores: np.ndarray) -> tuple[np.ndarray, Interval]:
        """(another planner's scores on this evaluation's scenes, the paired interval of the top mode's minus
        them): `tokens` (S',) and per-scene `scores` (S',) of that planner's evaluation of the same split."""
        by = {str(t): i for i, t in enumerate(tokens)}
        missing = [t for t in self.tokens if t not in by]
        if missing:
            raise ValueError(f"{len(missing)} scenes of the native-mode evaluation have no score of the other "
                             f"planner (first: {missing[0]!r}); evaluate both on the same split and scene filter")
        other = np.asarray(scores, dtype=np.float64)[[by[t] for t in self.tokens]]
        return other, paired_bootstrap(self.values(metric, "classifier"), other, self.n_boot, self.seed)

    def same_pick(self, strategy: str) -> float:
        """Share of scenes where a selector picks the classifier's mode (NaN for a strategy that does not select)."""
        key = {"drivever-select": "drivever-select", "select-refine": "drivever-select",
               "refine-select": "refine-select"}.get(strategy)
        if key is None or not self.n:
            return math.nan
        return float(np.mean(self.ev[f"index/{key}"][self.valid] == self.ev["index/classifier"][self.valid]))

    def refined(self, strategy: str) -> float:
        """Share of scenes whose kept trajectory the gate refined (refine-select: of every mode), NaN without a
        refinement."""
        if not self.n:
            return math.nan
        if strategy in ("classifier-refine", "select-refine"):
            return float(np.mean(self.ev[f"gated/{strategy}"][self.valid]))
        if strategy == "refine-select":
            return float(np.mean(self.ev["gated_modes"][self.valid]))
        return math.nan

    def head_ms(self, strategy: str) -> float:
        """Mean head time [ms] per scene on top of the one encoder run (0 for the classifier's own pick)."""
        return nan_mean(self.ev[f"ms/{strategy}"][self.valid]) if f"ms/{strategy}" in self.ev else math.nan

    def quality(self) -> dict:
        """The modes themselves: their diversity [m], the human's coverage within COVERAGE_RADIUS, the nearest
        mode's final error [m]."""
        from models.planners.mode_metrics import final_pose_coverage, min_final_error, mode_diversity

        modes = self.ev["trajectories"][self.valid][:, self.mode_cols]
        human = self.ev["human"][self.valid]
        if not len(modes):
            return {"diversity_m": math.nan, "coverage": math.nan, "min_final_error_m": math.nan}
        return {"diversity_m": mode_diversity(modes), "coverage": final_pose_coverage(modes, human, COVERAGE_RADIUS),
                "min_final_error_m": float(min_final_error(modes, human).mean())}

    def numbers(self) -> dict:
        """Every number of the native-mode tables (report.json)."""
        out = {"scenes": self.n, "modes": self.k, "unscorable": int((~self.valid).sum()), **self.quality()}
        for m in ("pdms", "epdms"):
            out[m] = {"mean-mode": self.mean(m, "mean-mode")}
            for st in STRATEGIES:
                out[m][st] = {"mean": self.mean(m, st)}
                if st != "classifier":
                    out[m][st]["delta"] = self.delta(m, st).to_dict()
        for st in STRATEGIES:
            out.setdefault("selection", {})[st] = {"same_pick": self.same_pick(st), "refined": self.refined(st),
                                                   "head_ms": self.head_ms(st)}
        return out
