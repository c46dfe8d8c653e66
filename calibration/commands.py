"""argparse handlers: `drivever calibrate` and `drivever profile` (mounted by drivever/cli.py)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP


def _ints(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive integers")
    return vals


def add_calibrate_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--onnx", required=True, type=Path, help="onnx_dir written by export/to_onnx.py (INT8 graphs go here)")
    p.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/, sensor_blobs/, metric_cache/")
    p.add_argument("--split", required=True, help="calibration split")
    p.add_argument("--method", choices=("minmax", "percentile", "entropy"), default="minmax",
                   help="activation range calibration (default minmax)")
    p.add_argument("--samples", type=int, default=32, help="calibration scenes (default 32)")
    p.add_argument("--per-channel", action="store_true", help="per-channel weight scales from the first try")
    p.add_argument("--eval-split", default=None,
                   help="held-out split for the accuracy report (default: other scenes of --split)")
    p.add_argument("--eval-samples", type=int, default=64, help="held-out scenes (default 64)")
    p.add_argument("--scene-filter", default=DEFAULT_SPEC, help=SPEC_HELP + " (calibration and held-out splits)")
    p.add_argument("--candidates", type=int, default=16,
                   help="fixed candidate count per scene for the heads' calibration and the report (default 16)")
    p.add_argument("--heads", choices=("auto", "int8", "fp32"), default="auto",
                   help="quantize the heads: auto = only if INT8 is faster there (default)")
    p.add_argument("--threads", type=int, default=2, help="intra-op threads for evaluation/timing (default 2)")
    p.add_argument("--report", type=Path, default=None,
                   help="report path (.json; a .md is written beside it); default ONNX_DIR/calibration_report.json")
    p.add_argument("--debug-layers", action="store_true", help="always run the QDQ layer debugger")
    p.add_argument("--seed", type=int, default=0)
    return p


def main_calibrate(args: argparse.Namespace) -> int:
    from calibration.calibrate import calibrate

    if args.samples < 1 or args.eval_samples < 1 or args.candidates < 1:
        raise ValueError("--samples, --eval-samples and --candidates must be >= 1")
    r = calibrate(args.onnx, args.data, args.split, method=args.method, samples=args.samples,
                  per_channel=args.per_channel, eval_split=args.eval_split, eval_samples=args.eval_samples,
                  n_candidates=args.candidates, heads=args.heads, threads=args.threads, seed=args.seed,
                  report=args.report, debug_layers=args.debug_layers, scene_filter=args.scene_filter)
    if not r["accepted"]:
        print("drivever calibrate: no INT8 configuration met gate agreement >= 99 % and direction cosine >= 0.99",
              file=sys.stderr)
        return 1
    x = r["accepted"]["metrics"]
    print(f"int8 accepted ({r['accepted']['configuration']}): gate agreement {100 * x['gate_agreement']:.2f} %, "
          f"direction cosine {x['direction_cosine_mean']:.5f}, confidence MAE {x['confidence_mae']:.4f}, "
          f"refined L2 {x['refined_l2_mean_m']:.4f} m")
    return 0


def add_profile_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--onnx", required=True, type=Path, help="onnx_dir (FP32, plus INT8 if calibrated)")
    p.add_argument("--out", required=True, type=Path, help="REPORT.md (a .png plot and a .json of raw timings beside it)")
    p.add_argument("--n", type=_ints, default=[1, 16, 64, 256], help="candidate counts (default 1,16,64,256)")
    p.add_argument("--threads", type=_ints, default=[2], help="intra-op thread counts (default 2)")
    p.add_argument("--rounds", type=int, default=30, help="timed calls per cell (default 30)")
    p.add_argument("--max-seconds", type=float, default=20.0, help="time cap per cell; at least 3 rounds (default 20)")
    p.add_argument("--stages", default=None,
                   help="comma-separated subset of preprocess,encoder,confidence,refinement,heads,e2e_closed,e2e_open "
                   "(default all; the paper profile's end-to-end rows take minutes on a CPU)")
    p.add_argument("--warmup", type=int, default=None, help="untimed calls per cell (default 2 for heavy stages, 5 else)")
    p.add_argument("--checkpoint", type=Path, default=None, help="the same weights as a checkpoint: adds torch eager")
    p.add_argument("--data", type=Path, default=None, help="take the camera JPEGs from this data root (with --split)")
    p.add_argument("--split", default=None)
    p.add_argument("--compare", type=Path, default=None, metavar="OLD_DIR",
                   help="time this onnx_dir (old) against --onnx (new) interleaved in one process and write the "
                   "ratio table (new / old p50 per stage, from four 1920x1080 JPEGs) to --out instead of the profile")
    return p


def main_profile(args: argparse.Namespace) -> int:
    from calibration.profile import profile

    if args.rounds < 1:
        raise ValueError("--rounds must be >= 1")
    from calibration.stages import STAGES

    stages = STAGES if args.stages is None else tuple(s.strip() for s in args.stages.split(",") if s.strip())
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise ValueError(f"unknown stages {bad}, expected some of {STAGES}")
    if args.compare is not None:
        from calibration.compare import compare, ratio_table

        r = compare(args.onnx, args.compare, args.out, threads=args.threads[0], rounds=args.rounds,
                    n_values=tuple(args.n), max_seconds=args.max_seconds * 2 * (3 + len(args.n)))
        print(ratio_table(r))
        return 0
    profile(args.onnx, args.out, n_values=tuple(args.n), threads=tuple(args.threads), rounds=args.rounds,
            checkpoint=args.checkpoint, data=args.data, split=args.split, max_seconds=args.max_seconds,
            stages=stages, warmup=args.warmup)
    return 0
