"""`drivever verify`: run the ONNX verifier over a split's plans and write the refined plans.

Input and output use the format `drivever score` reads: an .npz with `tokens` (S,) and `trajectories`
(S, N, 8, 3). The output adds `confidence` (S, N), `refined` (S, N) bool and `failed` (S, N) bool.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from stages.argtypes import positive_int
from stages.flags import flag
from stages.stage import Stage


@dataclass(frozen=True)
class VerifyOptions:
    """Run the ONNX verifier over a split's plans (gate, then refine)."""

    onnx: Path = flag(help="onnx_dir written by export/to_onnx.py")
    data: Path = flag(help="data root with navsim_logs/ and sensor_blobs/")
    split: str = flag(help="split name")
    plans: Path = flag(help="an .npz with `tokens` (S,) and `trajectories` (S, N, 8, 3), as `drivever score` reads")
    out: Path = flag(help="refined plans .npz (same format, plus confidence/refined)")
    scene_filter: str = flag(DEFAULT_SPEC, SPEC_HELP)
    precision: str = flag("fp32", "a precision listed in the manifest")
    threads: int | None = flag(None, "intra-op threads per graph (default: onnxruntime's)", parse=positive_int)
    threshold: float | None = flag(None, "p_th (default: the manifest's)")
    alpha: float | None = flag(None, "step along u (default: the manifest's)")
    providers: str | None = flag(None, "'auto' for TensorRT/CUDA when available (default: CPU)")
    quiet: bool = flag(False, "no progress bar", result=False)


def verify_plans(verifier, loader, tokens: np.ndarray, trajectories: np.ndarray, progress: bool) -> dict:
    """Run `verifier.refine` on every scene; returns the output arrays and the per-scene timings."""
    from tqdm import tqdm

    from scenes.loader import scene_inputs

    s, n = trajectories.shape[:2]
    out = {"trajectories": np.empty_like(trajectories), "confidence": np.zeros((s, n), np.float32),
           "refined": np.zeros((s, n), bool), "failed": np.zeros((s, n), bool)}
    timings = []
    for i, token in enumerate(tqdm(tokens, desc="verify", unit="scene", disable=not progress)):
        images, ego_status, command = scene_inputs(loader, token)
        r = verifier.refine(images, ego_status, command, trajectories[i])
        out["trajectories"][i], out["confidence"][i] = r.trajectory, r.confidence
        out["refined"][i], out["failed"][i] = r.refined, r.failed
        timings.append(r.timings)
    return {"arrays": out, "timings": timings}


def summarize(arrays: dict, timings: list[dict]) -> dict:
    """Scenes, candidates per scene, gated-in rate, non-finite outputs, mean confidence, median ms per stage."""
    stages = list(timings[0]) if timings else []
    ok = ~arrays["failed"]
    return {
        "scenes": int(arrays["refined"].shape[0]),
        "candidates_per_scene": int(arrays["refined"].shape[1]),
        "gated_in_rate": float(arrays["refined"].mean()) if arrays["refined"].size else 0.0,
        "failed": int(arrays["failed"].sum()),
        "mean_confidence": float(arrays["confidence"][ok].mean()) if ok.any() else float("nan"),
        "median_ms": {k: float(np.median([t[k] for t in timings])) for k in stages},
    }


def run(options: VerifyOptions) -> dict:
    """Verify the plans and write the refined plans file; returns the summary (rates, median ms, gate)."""
    from runtime import Verifier
    from scenes.atomic import str_array, write_npz
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.plans import read_plans
    from scenes.scene_filters import resolve_scene_filter

    o = options
    plans = read_plans(o.plans)
    tokens, trajectories = plans.tokens, plans.trajectories
    verifier = Verifier(o.onnx, precision=o.precision, threads=o.threads, threshold=o.threshold, alpha=o.alpha,
                        providers=o.providers)
    scenes = resolve_scene_filter(o.data, o.split, o.scene_filter)
    print(scenes.describe())
    if scenes.tokens is not None:  # plans of scenes the filter drops are not verified
        keep = np.isin(tokens, np.asarray(scenes.tokens))
        tokens, trajectories = tokens[keep], trajectories[keep]
    loader = SceneLoader(o.data, o.split, SceneFilter(frame_interval=1, tokens=scenes.tokens))
    known = set(loader.tokens)
    unknown = [t for t in tokens if t not in known]
    if unknown:
        raise ValueError(f"{len(unknown)} plan tokens are not scenes of split {o.split!r}, e.g. {unknown[:3]}")
    res = verify_plans(verifier, loader, tokens, trajectories, progress=not o.quiet)
    write_npz(o.out, {"tokens": str_array(tokens), **res["arrays"]})
    return {**summarize(res["arrays"], res["timings"]), "threshold": verifier.threshold, "alpha": verifier.alpha,
            "precision": verifier.precision}


def main(options: VerifyOptions) -> int:
    s = run(options)
    print(f"verified {s['scenes']} scenes x {s['candidates_per_scene']} candidates "
          f"(threshold {s['threshold']}, alpha {s['alpha']}, {s['precision']})")
    print(f"gated-in rate {s['gated_in_rate']:.3f}, mean confidence {s['mean_confidence']:.3f}, "
          f"non-finite outputs {s['failed']}")
    print("median ms per scene: " + ", ".join(f"{k} {v:.1f}" for k, v in s["median_ms"].items()))
    print(f"wrote {options.out}")
    return 0


STAGE = Stage("verify", VerifyOptions, run, main)
