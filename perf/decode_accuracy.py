"""Reduced vs full JPEG decode on a model: scene-token differences and gate agreement (runtime/preprocess.py).

    python perf/decode_accuracy.py --onnx ONNX_DIR --data DIR --split S [--scenes 32 --candidates 16] --out X.json

For each scene the four camera JPEGs go through the manifest's preprocessing twice, once with
`jpeg_decode="full"` (every pixel decoded, then cv2.resize) and once with `"reduced"` (DCT-domain 1/2, 1/4 or 1/8
decode, then the resize), into the same encoder; the report gives the scene tokens' max / mean abs difference and
cosine, and the gate decisions (p > threshold, the manifest's 0.75 unless --threshold) of the scene's candidates
(human, constant velocity, jittered copies up to --candidates) under both token sets. Not a test.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def decode_accuracy(onnx_dir, data, split, scenes: int = 32, candidates: int = 16, precision: str = "fp32",
                    threshold: float | None = None, seed: int = 0) -> dict:
    from calibration.data import fixed_candidates, load_samples, pick_tokens, split_scene_tokens
    from runtime import Verifier
    from runtime.preprocess import jpeg_size

    v = Verifier(onnx_dir, precision=precision, threads=2)
    th = v.threshold if threshold is None else float(threshold)
    pre = {mode: replace(v.preprocessing, jpeg_decode=mode) for mode in ("full", "reduced")}
    samples = load_samples(data, split, v.camera_order, pick_tokens(split_scene_tokens(data, split), scenes, seed))
    dmax, dmean, cos, px, scale, gate_eq, p_full, p_red = [], [], [], [], [], [], [], []
    for i, s in enumerate(samples):
        x = {k: p(s.images) for k, p in pre.items()}
        px.append(float(np.abs(x["reduced"] - x["full"]).mean()))
        tok = {k: v.encode(xx) for k, xx in x.items()}
        d = np.abs(tok["reduced"] - tok["full"])
        a, b = tok["full"].ravel(), tok["reduced"].ravel()
        scale.append(float(np.abs(tok["full"]).mean()))
        dmax.append(float(d.max()))
        dmean.append(float(d.mean()))
        cos.append(float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b))))
        cands = fixed_candidates(s.candidates, max(candidates, len(s.candidates)), seed=1000 + i)
        p = {k: v.confidence(t, s.ego_status, s.command, cands) for k, t in tok.items()}
        gate_eq.append((p["full"] > th) == (p["reduced"] > th))
        p_full.append(p["full"])
        p_red.append(p["reduced"])
    gate_eq, p_full, p_red = np.concatenate(gate_eq), np.concatenate(p_full), np.concatenate(p_red)
    med = float(np.median(p_full))
    dp = float(np.abs(p_full - p_red).max())
    first = samples[0].images[v.camera_order[0]]
    src = jpeg_size(np.fromfile(first, np.uint8))
    return {"onnx_dir": str(onnx_dir), "trained": v.trained, "precision": precision, "data": str(data),
            "split": split, "scenes": len(samples), "candidates": int(gate_eq.size), "source_hw": list(src) if src else None,
            "image_size": list(v.manifest.image_size), "threshold": th,
            "input_mean_abs_diff_normalised": float(np.mean(px)),
            "token_max_abs_diff": float(np.max(dmax)), "token_mean_abs_diff": float(np.mean(dmean)),
            "token_abs_mean": float(np.mean(scale)),
            "token_cosine_min": float(np.min(cos)), "token_cosine_mean": float(np.mean(cos)),
            "gate_agreement": float(gate_eq.mean()), "gated_in_rate_full": float((p_full > th).mean()),
            "gated_in_rate_reduced": float((p_red > th).mean()),
            "confidence_max_abs_diff": dp,
            # the decisions a confidence change of that size can flip: p within dp of the threshold (a flip
            # needs p_full and p_reduced on either side of it, so every disagreement is among them)
            "near_threshold_share": float((np.abs(p_full - th) <= dp).mean()),
            "confidence_std_full": float(np.std(p_full)),
            "gate_agreement_at_median_p": {"threshold": med,
                                           "agreement": float(((p_full > med) == (p_red > med)).mean())}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--onnx", required=True, type=Path)
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--split", required=True)
    p.add_argument("--scenes", type=int, default=32)
    p.add_argument("--candidates", type=int, default=16)
    p.add_argument("--precision", default="fp32")
    p.add_argument("--threshold", type=float, default=None)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    r = decode_accuracy(args.onnx, args.data, args.split, args.scenes, args.candidates, args.precision,
                        args.threshold)
    text = json.dumps(r, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
