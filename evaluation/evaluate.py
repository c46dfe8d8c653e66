"""Planners x verifier variants on a test split: run the runtime `Verifier`, then score every variant.

`run_variants` produces, for one planner's plans, every trajectory the benchmark scores (the original, DriveVer
FP32 / INT8 on the product path, the ablations and the test-time-scaling variants) plus the confidences and
latencies; `score_variants` scores all of them in one vectorised call per scene and metric (PDMS v1.1 and
EPDMS v2, in log order so EPDMS's extended comfort sees the same variant's plan of the previous scene).
"""
from __future__ import annotations

import math
import os
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from evaluation.scaling import best_of_n, candidate_variants, iterative_refine
from parallel import Parallel, map_logs
from runtime.contract import BLANK_RGB, CAMERA_ORDER, wrap_heading
from runtime.verifier import STAGES as VERIFIER_STAGES
from scenes.loader import scene_inputs
from scenes.world.generate import DEFAULT_IMAGE_SIZE
from scoring.config import V2_SUBSCORES
from scoring.simulation import NUM_SIMULATION_STEPS

PDMS_SUBSCORES = ("NC", "DAC", "TTC", "C", "EP")  # the v1.1 table's columns (DDC has no weight in v1.1's PDMS)
EPDMS_SUBSCORES = V2_SUBSCORES
METRICS = {"pdms": ("pdms-v1.1", PDMS_SUBSCORES), "epdms": ("epdms-v2", EPDMS_SUBSCORES)}
LATENCY_STAGES = VERIFIER_STAGES  # the runtime's per-stage timings
EVENTS = ("collision_step", "offroad_step", "ttc_step")  # first PDMS (v1.1) event steps per variant, -1 if none
PATH_VARIANTS = ("original", "drivever-fp32", "drivever-int8")  # variants whose simulated path is stored
SIM_STEPS = NUM_SIMULATION_STEPS + 1  # simulated states per trajectory: t0 + 0.1 k s, k = 0..40


@dataclass(frozen=True)
class EvalOptions:
    """What the evaluation runs besides the paper's defaults (which come from the ONNX manifest)."""

    thresholds: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 0.9, 0.95)  # gate sweep (at the manifest's alpha)
    alphas: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0, 2.0)  # step sweep (at the manifest's threshold)
    max_steps: int = 3  # iterative refinement: K
    best_of: int = 8  # best-of-N: N candidates (the planner's own + N - 1 variants)
    threads: int = 1  # ONNX Runtime intra-op threads per graph (latency is per scene on this many threads)
    ablations: bool = True  # False: only the original and + DriveVer FP32 / INT8, from scene tokens encoded once
    # per scene and precision and shared by every planner (the same numbers, no latency: a comparison table's cost)
    latency_scenes: int = 0  # with ablations: the product path (images in, timed) on the first N scenes of each
    # planner, the rest refined from the scene tokens encoded once per scene (the same numbers); 0: every scene

    def __post_init__(self) -> None:
        if not isinstance(self.latency_scenes, int) or self.latency_scenes < 0:
            raise ValueError(f"latency_scenes must be an integer >= 0 (0: every scene), got {self.latency_scenes!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def variant_names(options: EvalOptions, int8: bool) -> list[str]:
    """Column order of a planner's variant arrays."""
    names = ["original", "drivever-fp32"] + (["drivever-int8"] if int8 else [])
    if not options.ablations:
        return names
    names += ["no-confidence", "residual-l1", "no-images"]
    names += [f"thr-{t:g}" for t in options.thresholds] + [f"alpha-{a:g}" for a in options.alphas]
    names += [f"iter-{k}" for k in range(2, options.max_steps + 1)]
    names += ["bestofn-select", "bestofn-refine"] + [f"cand-{i}" for i in range(options.best_of)]
    return names



def blank_images(size_wh: tuple[int, int] = DEFAULT_IMAGE_SIZE) -> dict:
    """Mean-grey cameras (zeros after normalisation) at the world's image size: the no-images ablation."""
    img = np.empty((size_wh[1], size_wh[0], 3), np.uint8)
    img[:] = BLANK_RGB
    return {c: img for c in CAMERA_ORDER}


class VerifierSet:
    """The verifiers one evaluation needs, loaded once: direction FP32 (product + derived variants), INT8 if the
    onnx_dir lists it, and the residual (L1) model."""

    def __init__(self, direction_dir, residual_dir, options: EvalOptions):
        from runtime import Verifier

        th = options.threads
        self.main = Verifier(direction_dir, threads=th)
        self.threshold, self.alpha = self.main.threshold, self.main.alpha
        self.int8 = Verifier(direction_dir, precision="int8", threads=th) if "int8" in self.main.manifest.graphs else None
        self.residual = Verifier(residual_dir, threads=th) if residual_dir is not None else None
        self.residual_shares_encoder = (self.residual is not None and
                                        self.residual.manifest.graphs["fp32"]["encoder"].sha256 ==
                                        self.main.manifest.graphs["fp32"]["encoder"].sha256)


def encode_scenes(vs: VerifierSet, loader, tokens, progress: bool = False, ablations: bool = True,
                  int8: bool = False) -> dict:
    """Per scene: FP32 scene tokens (direction and residual encoders) and the blank-camera tokens (once); without
    ablations the direction encoder's FP32 and INT8 tokens only; `int8`: the INT8 tokens with the ablations too."""
    from tqdm import tqdm

    out = {"direction": [], "residual": [], "int8": []}
    for t in tqdm(tokens, desc="encode", unit="scene", disable=not progress):
        images, _, _ = scene_inputs(loader, t)
        tok = vs.main.encode(images)
        out["direction"].append(tok)
        if (int8 or not ablations) and vs.int8 is not None:
            out["int8"].append(vs.int8.encode(images))
        if not ablations:
            continue
        if vs.residual is not None:
            out["residual"].append(tok if vs.residual_shares_encoder else vs.residual.encode(images))
    out["blank"] = vs.main.encode(blank_images())
    out["blank_residual"] = vs.residual.encode(blank_images()) if vs.residual is not None else None
    return out


def run_variants(vs: VerifierSet, loader, tokens, plans: np.ndarray, options: EvalOptions, encoded: dict,
                 progress: bool = False, desc: str = "verify") -> dict:
    """Every scored trajectory of one planner: {"names", "trajectories" (S, V, 8, 3), per-scene extras}."""
    from tqdm import tqdm

    names = variant_names(options, vs.int8 is not None)
    col = {n: i for i, n in enumerate(names)}
    s = len(tokens)
    traj = np.zeros((s, len(names), 8, 3), np.float32)
    extras = {k: np.full(s, np.nan, np.float32) for k in
              ("p_fp32", "p_int8", "p_blank", "p_residual", "iter_steps", "bestofn_index")}
    extras["p_fp32_final"] = np.full((s, options.max_steps), np.nan, np.float32)
    flags = {k: np.zeros(s, bool) for k in ("gated_fp32", "gated_int8", "gated_blank", "gated_residual",
                                             "gated_bestofn", "failed_fp32", "failed_int8")}
    lat = defaultdict(lambda: np.full(s, np.nan))
    for i, t in enumerate(tqdm(tokens, desc=desc, unit="scene", disable=not progress)):
        images, ego, cmd = scene_inputs(loader, t)
        tau = plans[i]  # (8, 3)
        traj[i, col["original"]] = tau
        # the product path: images in, gate, refine (timed); without ablations, and after the first
        # options.latency_scenes scenes, from the shared scene tokens (the same numbers, no latency)
        timed = options.ablations and (not options.latency_scenes or i < options.latency_scenes)
        for prec, verifier in (("fp32", vs.main), ("int8", vs.int8)):
            if verifier is None:
                continue
            if timed:
                res = verifier.refine(images, ego, cmd, tau)
                for k in LATENCY_STAGES:
                    lat[f"{prec}/{k}"][i] = res.timings[k]
            else:
                res = verifier.refine(None, ego, cmd, tau, scene_tokens=encoded["direction" if prec == "fp32" else
                                                                                "int8"][i])
            traj[i, col[f"drivever-{prec}"]] = res.trajectory
            extras[f"p_{prec}"][i], flags[f"gated_{prec}"][i], flags[f"failed_{prec}"][i] = (res.confidence,
                                                                                          res.refined, res.failed)
        if not options.ablations:
            continue
        tok = encoded["direction"][i]
        # p and the unit direction u of the candidate (threshold 0, alpha 1): every gate / step variant from them
        ra = vs.main.refine(None, ego, cmd, tau, scene_tokens=tok, threshold=0.0, alpha=1.0)
        p = float(ra.confidence)
        u = (ra.trajectory - tau).astype(np.float64)
        u[:, 2] = wrap_heading(u[:, 2])

        def moved(alpha: float) -> np.ndarray:
            m = tau + alpha * u
            m[:, 2] = wrap_heading(m[:, 2])
            return m

        refined_default = moved(vs.alpha) if bool(ra.refined) else tau
        traj[i, col["no-confidence"]] = refined_default
        for th in options.thresholds:
            traj[i, col[f"thr-{th:g}"]] = refined_default if p > th else tau
        for a in options.alphas:
            traj[i, col[f"alpha-{a:g}"]] = moved(a) if (bool(ra.refined) and p > vs.threshold) else tau
        if vs.residual is not None:
            rr = vs.residual.refine(None, ego, cmd, tau, scene_tokens=encoded["residual"][i])
            traj[i, col["residual-l1"]] = rr.trajectory
            extras["p_residual"][i], flags["gated_residual"][i] = rr.confidence, rr.refined
        else:
            traj[i, col["residual-l1"]] = np.nan
        rb = vs.main.refine(None, ego, cmd, tau, scene_tokens=encoded["blank"])
        traj[i, col["no-images"]] = rb.trajectory
        extras["p_blank"][i], flags["gated_blank"][i] = rb.confidence, rb.refined
        # test-time scaling
        it = iterative_refine(vs.main, tok, ego, cmd, tau, options.max_steps)
        for k in range(2, options.max_steps + 1):
            traj[i, col[f"iter-{k}"]] = it["trajectories"][k - 1]
        extras["iter_steps"][i] = it["steps"]
        extras["p_fp32_final"][i] = it["confidence"]
        for k in range(options.max_steps):
            lat[f"iter-{k + 1}/heads"][i] = it["ms_cumulative"][k]
        cands = candidate_variants(tau, options.best_of)
        cands[0] = tau
        bo = best_of_n(vs.main, tok, ego, cmd, cands)
        traj[i, col["bestofn-select"]] = bo["selected"]
        traj[i, col["bestofn-refine"]] = bo["refined"]
        traj[i, col["cand-0"]:col["cand-0"] + options.best_of] = cands
        extras["bestofn_index"][i], flags["gated_bestofn"][i] = bo["index"], bo["gated"]
        lat["bestofn/heads"][i] = bo["ms"]
        lat["fp32/heads"][i] = lat["fp32/confidence"][i] + lat["fp32/refinement"][i]
    return {"names": names, "tokens": np.asarray(tokens), "trajectories": traj, **extras, **flags,
            "latency": dict(lat)}


# ------------------------------------------------------------------------------------------------ scoring


@dataclass(frozen=True)
class _ScoreJob:
    data_root: str
    log_name: str
    rows: tuple[int, ...]  # indices into the split's scene arrays
    tokens: tuple[str, ...]
    trajectories: np.ndarray  # (len(rows), V, 8, 3)
    path_columns: tuple[int, ...] = ()  # variants whose simulated path is kept (events/path_xy)


def _first_step(flags: np.ndarray) -> np.ndarray:
    """(P,) first True step of (P, T) flags, NO_STEP (-1) where there is none."""
    return np.where(flags.any(axis=1), flags.argmax(axis=1), -1)


def unique_rows(*arrays: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(first index of each distinct row, index into those for every row) of row-aligned arrays, rows compared by
    their bytes (None arrays ignored): which variants need scoring, and where each one's score comes from."""
    rows = len(next(a for a in arrays if a is not None))
    seen: dict[bytes, int] = {}
    first, inverse = [], np.empty(rows, np.int64)
    for i in range(rows):
        key = b"".join(np.ascontiguousarray(a[i]).tobytes() for a in arrays if a is not None)
        if key not in seen:
            seen[key] = len(first)
            first.append(i)
        inverse[i] = seen[key]
    return np.asarray(first, np.int64), inverse


def _score_log(job: _ScoreJob) -> dict:
    """Scores of every variant of every scene of one log, for both metrics; scenes in time order (EC).

    Besides the scores, the PDMS (v1.1) events: the first at-fault collision, off-road (DAC) and TTC-violation
    step of every variant (10 Hz simulation steps, -1 if none) and the simulated path of `path_columns`.
    Variants with the same trajectory (most of them where the gate stays closed) are scored once: a candidate's
    scores do not depend on the other candidates of the call (scoring.pdm_score, bit for bit), and for EPDMS two
    variants are the same only when their previous-scene plans (EC) are the same too."""
    from scenes.dataclasses import global_to_local
    from scoring.pdm_score import score_candidates
    from scoring.split_scoring import PlanChain, load_log_caches

    n, v = job.trajectories.shape[:2]
    out = {}
    for m, (metric, subs) in METRICS.items():
        out[f"{m}/score"] = np.full((n, v), np.nan)
        for k in subs:
            out[f"{m}/{k}"] = np.full((n, v), np.nan)
    for k in EVENTS:
        out[f"events/{k}"] = np.full((n, v), np.nan)
    if job.path_columns:
        out["events/path_xy"] = np.full((n, len(job.path_columns), SIM_STEPS, 2), np.nan)
    out["error"] = [""] * n
    caches, order = load_log_caches(job.data_root, job.log_name, job.tokens)
    chain = PlanChain()
    for j in order:
        cache = caches[j]
        if isinstance(cache, Exception):
            out["error"][j] = f"{type(cache).__name__}: {cache}"
            continue
        cand = job.trajectories[j].astype(np.float64)
        ok = np.all(np.isfinite(cand), axis=(1, 2))  # a variant that does not exist (no residual model) is NaN
        cand_ok = np.where(ok[:, None, None], cand, 0.0)
        previous = chain.previous(cache, len(cand_ok))
        u1, inv1 = unique_rows(cand_ok)
        u2, inv2 = unique_rows(cand_ok, previous.get("previous_states"))
        if previous:
            previous = {**previous, "previous_states": previous["previous_states"][u2]}
        try:
            r1 = score_candidates(cache, cand_ok[u1], "pdms-v1.1", keep_states=bool(job.path_columns),
                                  keep_details=True)
            r2 = score_candidates(cache, cand_ok[u2], "epdms-v2", **previous, keep_states=True)
        except ValueError as e:  # ScoringError is a ValueError
            out["error"][j] = f"{type(e).__name__}: {e}"
            continue
        chain.record(job.tokens[j], cache, r2.candidate_states[inv2])
        for m, r, inv in (("pdms", r1, inv1), ("epdms", r2, inv2)):
            out[f"{m}/score"][j] = np.where(ok, r.score[inv], np.nan)
            for k in METRICS[m][1]:
                out[f"{m}/{k}"][j] = np.where(ok, r.subscores[k][inv], np.nan) if k in r.subscores else np.nan
        steps = {"collision_step": r1.at_fault_collision_step[inv1], "ttc_step": r1.ttc_violation_step[inv1],
                 "offroad_step": _first_step(r1.details.areas.non_drivable_area[1:len(u1) + 1])[inv1]}
        for k in EVENTS:
            out[f"events/{k}"][j] = np.where(ok, steps[k], np.nan)
        if job.path_columns:
            cols = list(job.path_columns)
            xy = global_to_local(r1.candidate_states[inv1[cols], :, :3], cache.ego_state[:3])[..., :2]
            out["events/path_xy"][j] = np.where(ok[cols, None, None], xy, np.nan)
    return out


def score_variants(data_root, loader, tokens, trajectories: np.ndarray, workers: int = 1,
                   progress: bool = False, desc: str = "score", parallel: Parallel | None = None,
                   path_columns: tuple[int, ...] = ()) -> dict:
    """{"pdms/score": (S, V), "pdms/NC": (S, V), ..., "epdms/...": ..., "events/...": (S, V), "error": (S,) str}.

    "events/path_xy" (S, len(path_columns), 41, 2): the simulated rear-axle path of those variants (ego frame).

    parallel: the backend of the per-log scoring (default: local processes, `workers` of them).
    """
    by_log: dict[str, list[int]] = defaultdict(list)
    for i, t in enumerate(tokens):
        by_log[loader.log_name(str(t))].append(i)
    jobs = [_ScoreJob(os.path.abspath(data_root), lg, tuple(rows), tuple(str(tokens[r]) for r in rows),
                      trajectories[rows], tuple(path_columns)) for lg, rows in sorted(by_log.items())]
    s = len(trajectories)
    result: dict = {}
    parts = map_logs(_score_log, jobs, [job.log_name for job in jobs], parallel or Parallel(workers=workers),
                     desc=desc, unit="scene", weights=[len(job.rows) for job in jobs], progress=progress)
    for job, part in zip(jobs, parts):
        for k, val in part.items():
            if k == "error":
                result.setdefault(k, np.full(s, "", dtype=object))[list(job.rows)] = val
            else:
                result.setdefault(k, np.full((s, *np.shape(val)[1:]), np.nan))[list(job.rows)] = val
    result["error"] = np.asarray(result.get("error", np.full(s, "", dtype=object))).astype(str)
    return result


def latency_summary(latency: dict) -> dict:
    """{name: {"median", "p90", "mean"}} [ms] over scenes."""
    out = {}
    for k, v in latency.items():
        v = np.asarray(v, dtype=np.float64)
        v = v[np.isfinite(v)]
        if len(v):
            out[k] = {"median": float(np.median(v)), "p90": float(np.quantile(v, 0.9)), "mean": float(v.mean())}
    return out


def nan_mean(v) -> float:
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else math.nan


# ------------------------------------------------------------------------------------------------ a whole split


def _key(name: str) -> str:
    return name.replace("/", "__")


def save_planner_eval(path, variants: dict, scores: dict) -> None:
    """One `.npz` per planner: trajectories, confidences, flags, latencies and scores (keys with / -> __)."""
    from scenes.atomic import str_array, write_npz

    arrays = {"tokens": str_array(variants["tokens"]), "names": str_array(variants["names"]),
              "trajectories": variants["trajectories"]}
    for k, v in variants.items():
        if k in ("tokens", "names", "trajectories", "latency", "path_variants"):
            continue
        arrays[k] = np.asarray(v)
    for k, v in variants["latency"].items():
        arrays[_key(f"latency/{k}")] = np.asarray(v)
    for k, v in scores.items():
        if k.startswith("events/"):  # events/<name> is stored as events__<name>, beside the scores
            arrays[_key(k)] = np.asarray(v)
        else:
            arrays[_key(f"scores/{k}")] = np.asarray(v).astype(str) if k == "error" else np.asarray(v)
    if "path_variants" in variants:
        arrays["events__path_variants"] = str_array(variants["path_variants"])
    write_npz(path, arrays, {"format": "drivever-benchmark-eval/1"})


def load_planner_eval(path) -> dict:
    """The arrays of `save_planner_eval` as {"names": [...], "scores": {"pdms/score": ...}, "latency": {...},
    "events": {"collision_step": ..., "path_xy": ..., "path_variants": [...]} (empty if not recorded), ...}."""
    from scenes.atomic import read_npz

    a, _ = read_npz(path)
    out = {"scores": {}, "latency": {}, "events": {}}
    for k, v in a.items():
        name = k.replace("__", "/")
        if name.startswith("scores/"):
            out["scores"][name[len("scores/"):]] = v
        elif name.startswith("latency/"):
            out["latency"][name[len("latency/"):]] = v
        elif name.startswith("events/"):
            out["events"][name[len("events/"):]] = v
        else:
            out[name] = v
    out["names"] = [str(n) for n in out["names"]]
    out["tokens"] = [str(t) for t in out["tokens"]]
    return out


def read_planner_plans(plans_dir, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(tokens (S,), trajectories (S, 8, 3)) of one planner's plans file PLANS_DIR/<name>.npz (its first candidate)."""
    from scenes.plans import read_plans

    plans = read_plans(Path(plans_dir) / f"{name}.npz")
    return plans.tokens, plans.trajectories[:, 0]


def evaluate(*, data: Path, split: str, plans: Path, planners: tuple[str, ...], direction: Path,
             residual: Path | None, out: Path, evaluation: EvalOptions, scene_filter: str, parallel: Parallel,
             progress: bool) -> dict:
    """Every planner x every variant: writes out/<planner>.npz, returns a summary (the stage: stages/evaluate.py).

    The verifier runs in this process; the scoring runs on `parallel`.
    """
    import time

    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.scene_filters import resolve_scene_filter

    out_dir, opts = Path(out), evaluation
    out_dir.mkdir(parents=True, exist_ok=True)
    kept = resolve_scene_filter(data, split, scene_filter).tokens
    loader = SceneLoader(data, split, SceneFilter(frame_interval=1, tokens=kept))
    vs = VerifierSet(direction, residual if opts.ablations else None, opts)
    t0 = time.perf_counter()
    tokens = list(loader.tokens)
    encoded = encode_scenes(vs, loader, tokens, progress, opts.ablations, int8=opts.latency_scenes > 0)
    info = {"planners": list(planners), "scenes": len(tokens), "scene_filter": scene_filter, "int8": vs.int8 is not None,
            "seconds": {"encode": time.perf_counter() - t0}, "threshold": vs.threshold, "alpha": vs.alpha,
            "threads": opts.threads, "residual_shares_encoder": vs.residual_shares_encoder}
    for name in planners:
        ptok, planned = read_planner_plans(plans, name)
        if list(map(str, ptok)) != tokens:
            raise ValueError(f"plans of {name} do not cover the scenes of {split} in loader order")
        t1 = time.perf_counter()
        variants = run_variants(vs, loader, tokens, planned, opts, encoded, progress, desc=f"verify {name}")
        variants["path_variants"] = [n for n in PATH_VARIANTS if n in variants["names"]]
        t2 = time.perf_counter()
        scores = score_variants(data, loader, tokens, variants["trajectories"], parallel.workers,
                                progress, desc=f"score {name}", parallel=parallel,
                                path_columns=tuple(variants["names"].index(n) for n in variants["path_variants"]))
        t3 = time.perf_counter()
        save_planner_eval(out_dir / f"{name}.npz", variants, scores)
        info["seconds"][name] = {"verify": t2 - t1, "score": t3 - t2}
        info.setdefault("scoring_failures", {})[name] = int(np.sum(scores["error"] != ""))
    return info
