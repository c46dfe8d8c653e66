"""python export/to_onnx.py --checkpoint V.pt --out ONNX_DIR [--profile paper|edge|tiny]
python export/to_onnx.py --random-weights --profile paper|edge|tiny --out ONNX_DIR [--seed S]   (profile first)"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from export.onnx_export import PROFILES, export_onnx, export_random  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Export a DriveVer checkpoint to encoder/confidence/refinement.onnx "
                                "+ manifest.json, checked against torch.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="a models.checkpoint file (V.pt)")
    src.add_argument("--random-weights", action="store_true",
                     help="no checkpoint: seeded random weights of --profile's architecture, so `drivever profile` "
                     "can time the target machine before training (the manifest says trained: false and the "
                     "runtime warns when loading it)")
    p.add_argument("--seed", type=int, default=0, help="seed of --random-weights (default 0)")
    p.add_argument("--out", required=True, type=Path, help="output onnx_dir")
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="check the checkpoint against this profile's preset (edge also resizes the encoder input); "
                   "default: export the checkpoint as it is")
    p.add_argument("--threshold", type=float, default=None, help="p_th written to the manifest (default 0.75)")
    p.add_argument("--alpha", type=float, default=None, help="step written to the manifest (default 0.5)")
    p.add_argument("--realtime-budget-ms", type=float, default=None,
                   help="end-to-end latency budget written to the manifest (default 80)")
    p.add_argument("--skip-encoder-check", action="store_true",
                   help="do not compare the encoder with torch (slow at 672x1148 on a CPU); the heads are checked")
    p.add_argument("--no-lora-fold", action="store_true",
                   help="keep the LoRA MatMuls as separate nodes (default: merged into qkv, the same function)")
    args = p.parse_args(argv)
    if args.random_weights and args.profile is None:
        p.error("--random-weights needs --profile (paper, edge or tiny): the architecture to build")
    common = dict(threshold=args.threshold, alpha=args.alpha, check_encoder=not args.skip_encoder_check,
                  realtime_budget_ms=args.realtime_budget_ms, lora_fold=not args.no_lora_fold)
    try:
        if args.random_weights:
            export_random(args.out, args.profile, args.seed, **common)
        else:
            export_onnx(args.checkpoint, args.out, args.profile, **common)
    except (ValueError, FileNotFoundError) as e:
        print(f"to_onnx: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
