"""`drivever verify`: run the ONNX verifier over a split's plans and write the refined plans.

Input and output use the format `drivever score` reads: an .npz with `tokens` (S,) and `trajectories`
(S, N, 8, 3). The output adds `confidence` (S, N), `refined` (S, N) bool and `failed` (S, N) bool.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivever.stage import Command
from scenes.atomic import str_array, write_npz
from scenes.plans import read_plans
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP


@dataclass(frozen=True)
class VerifyOptions:
    """Run the ONNX verifier (gate, then refine) over every plan of a split's (filtered) scenes."""

    onnx: Path
    data: Path
    split: str
    plans: Path
    out: Path
    scene_filter: str = DEFAULT_SPEC
    precision: str = "fp32"
    threads: int | None = None  # intra-op threads per graph (None: onnxruntime's)
    threshold: float | None = None  # None: the manifest's
    alpha: float | None = None  # None: the manifest's
    providers: str | None = None  # "auto": TensorRT/CUDA when available
    quiet: bool = False


def verify_plans(verifier, loader, tokens: np.ndarray, trajectories: np.ndarray, progress: bool = True) -> dict:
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
    stages = list(timings[0]) if timings else []
    return {
        "scenes": int(arrays["refined"].shape[0]),
        "candidates_per_scene": int(arrays["refined"].shape[1]),
        "gated_in_rate": float(arrays["refined"].mean()) if arrays["refined"].size else 0.0,
        "failed": int(arrays["failed"].sum()),
        "mean_confidence": float(arrays["confidence"][~arrays["failed"]].mean()) if (~arrays["failed"]).any() else float("nan"),
        "median_ms": {k: float(np.median([t[k] for t in timings])) for k in stages},
    }


def verify(options: VerifyOptions) -> dict:
    """Verify the plans and write the refined plans file; returns the summary (rates, median ms, gate)."""
    from runtime import Verifier
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.scene_filters import resolve_scene_filter

    plans = read_plans(options.plans)
    tokens, trajectories = plans.tokens, plans.trajectories
    verifier = Verifier(options.onnx, precision=options.precision, threads=options.threads,
                        threshold=options.threshold, alpha=options.alpha, providers=options.providers)
    scenes = resolve_scene_filter(options.data, options.split, options.scene_filter)
    print(scenes.describe())
    if scenes.tokens is not None:  # plans of scenes the filter drops are not verified
        keep = np.isin(tokens, np.asarray(scenes.tokens))
        tokens, trajectories = tokens[keep], trajectories[keep]
    loader = SceneLoader(options.data, options.split, SceneFilter(frame_interval=1, tokens=scenes.tokens))
    unknown = [t for t in tokens if t not in set(loader.tokens)]
    if unknown:
        raise ValueError(f"{len(unknown)} plan tokens are not scenes of split {options.split!r}, e.g. {unknown[:3]}")
    res = verify_plans(verifier, loader, tokens, trajectories, progress=not options.quiet)
    write_npz(options.out, {"tokens": str_array(tokens), **res["arrays"]})
    return {**summarize(res["arrays"], res["timings"]), "threshold": verifier.threshold, "alpha": verifier.alpha,
            "precision": verifier.precision}


def _verify(options: VerifyOptions) -> int:
    s = verify(options)
    print(f"verified {s['scenes']} scenes x {s['candidates_per_scene']} candidates "
          f"(threshold {s['threshold']}, alpha {s['alpha']}, {s['precision']})")
    print(f"gated-in rate {s['gated_in_rate']:.3f}, mean confidence {s['mean_confidence']:.3f}, "
          f"non-finite outputs {s['failed']}")
    print("median ms per scene: " + ", ".join(f"{k} {v:.1f}" for k, v in s["median_ms"].items()))
    print(f"wrote {options.out}")
    return 0


def _verify_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--onnx", required=True, type=Path, help="onnx_dir written by export/to_onnx.py")
    p.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/ and sensor_blobs/")
    p.add_argument("--split", required=True, help="split name")
    p.add_argument("--scene-filter", default=VerifyOptions.scene_filter, help=SPEC_HELP)
    p.add_argument("--plans", required=True, type=Path,
                   help="an .npz with `tokens` (S,) and `trajectories` (S, N, 8, 3), as `drivever score` reads")
    p.add_argument("--out", required=True, type=Path, help="refined plans .npz (same format, plus confidence/refined)")
    p.add_argument("--precision", default=VerifyOptions.precision,
                   help=f"a precision listed in the manifest (default {VerifyOptions.precision})")
    p.add_argument("--threads", type=int, default=VerifyOptions.threads,
                   help="intra-op threads per graph (default: onnxruntime's)")
    p.add_argument("--threshold", type=float, default=VerifyOptions.threshold, help="p_th (default: the manifest's)")
    p.add_argument("--alpha", type=float, default=VerifyOptions.alpha, help="step along u (default: the manifest's)")
    p.add_argument("--providers", default=VerifyOptions.providers,
                   help="'auto' for TensorRT/CUDA when available (default: CPU)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


COMMAND = Command("verify", "run the ONNX verifier over a split's plans (gate, then refine)", _verify_arguments,
                  VerifyOptions, _verify)
