"""python export/to_onnx.py --checkpoint V.pt --out ONNX_DIR [--profile paper|edge|tiny]"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from export.onnx_export import PROFILES, export_onnx  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Export a DriveVer checkpoint to encoder/confidence/refinement.onnx "
                                "+ manifest.json, checked against torch.")
    p.add_argument("--checkpoint", required=True, type=Path, help="a models.checkpoint file (V.pt)")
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
    args = p.parse_args(argv)
    try:
        export_onnx(args.checkpoint, args.out, args.profile, threshold=args.threshold, alpha=args.alpha,
                    check_encoder=not args.skip_encoder_check, realtime_budget_ms=args.realtime_budget_ms)
    except (ValueError, FileNotFoundError) as e:
        print(f"to_onnx: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
