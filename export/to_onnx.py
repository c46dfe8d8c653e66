"""python export/to_onnx.py --checkpoint V.pt --out ONNX_DIR [--profile paper|edge|tiny]
python export/to_onnx.py --random-weights --profile paper|edge|tiny --out ONNX_DIR [--seed S]   (profile first)

The stage is `export_onnx(ExportOptions(...))`; the command line only parses its arguments into the options.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivever.stage import options_from_args  # noqa: E402
from export import onnx_export as ox  # noqa: E402


@dataclass(frozen=True)
class ExportOptions:
    """What to export and how; exactly one of `checkpoint` and `random_weights` names the weights."""

    out: Path  # the onnx_dir to write
    checkpoint: Path | None = None  # a models.checkpoint file (V.pt)
    random_weights: bool = False  # seeded random weights of `profile`'s architecture (manifest trained: false)
    seed: int = 0  # seed of the random weights
    profile: str | None = None  # paper | edge | tiny; None exports the checkpoint as it is
    threshold: float | None = None  # p_th written to the manifest (None: DEFAULT_THRESHOLD)
    alpha: float | None = None  # step written to the manifest (None: DEFAULT_ALPHA)
    realtime_budget_ms: float | None = None  # end-to-end budget written to the manifest (None: 80)
    check_encoder: bool = True  # compare the encoder with torch (slow at 672x1148 on a CPU); heads always are
    lora_fold: bool = True  # merge LoRA into qkv (and LayerScale into the projections): the same function
    shared_kv: bool = False  # add scene_kv.onnx: both heads' scene K/V once per scene, the heads read it

    def __post_init__(self) -> None:
        if (self.checkpoint is None) == (not self.random_weights):
            raise ValueError("give exactly one of checkpoint and random_weights (the weights to export)")
        if self.random_weights and self.profile is None:
            raise ValueError("random_weights needs a profile (paper, edge or tiny): the architecture to build")
        if self.profile is not None and self.profile not in ox.PROFILES:
            raise ValueError(f"profile {self.profile!r} is not one of {sorted(ox.PROFILES)}")


def export_onnx(options: ExportOptions) -> dict[str, Any]:
    """Write the three graphs + manifest.json into `options.out`, self-checked; returns the manifest."""
    o = options
    common = dict(threshold=o.threshold, alpha=o.alpha, check_encoder=o.check_encoder,
                  realtime_budget_ms=o.realtime_budget_ms, lora_fold=o.lora_fold, shared_kv=o.shared_kv)
    if o.random_weights:
        return ox.export_random(o.out, o.profile, o.seed, **common)
    return ox.export_onnx(o.checkpoint, o.out, o.profile, **common)


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="a models.checkpoint file (V.pt)")
    src.add_argument("--random-weights", action="store_true",
                     help="no checkpoint: seeded random weights of --profile's architecture, so `drivever profile` "
                     "can time the target machine before training (the manifest says trained: false and the "
                     "runtime warns when loading it)")
    p.add_argument("--seed", type=int, default=ExportOptions.seed,
                   help=f"seed of --random-weights (default {ExportOptions.seed})")
    p.add_argument("--out", required=True, type=Path, help="output onnx_dir")
    p.add_argument("--profile", choices=sorted(ox.PROFILES), default=ExportOptions.profile,
                   help="check the checkpoint against this profile's preset (edge also resizes the encoder input); "
                   "default: export the checkpoint as it is")
    p.add_argument("--threshold", type=float, default=ExportOptions.threshold,
                   help=f"p_th written to the manifest (default {ox.DEFAULT_THRESHOLD})")
    p.add_argument("--alpha", type=float, default=ExportOptions.alpha,
                   help=f"step written to the manifest (default {ox.DEFAULT_ALPHA})")
    p.add_argument("--realtime-budget-ms", type=float, default=ExportOptions.realtime_budget_ms,
                   help=f"end-to-end latency budget written to the manifest (default {ox.DEFAULT_REALTIME_BUDGET_MS:g})")
    p.add_argument("--skip-encoder-check", dest="check_encoder", action="store_false",
                   help="do not compare the encoder with torch (slow at 672x1148 on a CPU); the heads are checked")
    p.add_argument("--no-lora-fold", dest="lora_fold", action="store_false",
                   help="keep the LoRA MatMuls as separate nodes (default: merged into qkv, the same function)")
    p.add_argument("--shared-kv", action="store_true",
                   help="add scene_kv.onnx, which makes both heads' cross-attention keys/values of the scene tokens "
                   "once per scene; the heads take its output instead of the tokens (manifest scene_kv)")
    return p


def main(argv: list[str] | None = None) -> int:
    p = add_arguments(argparse.ArgumentParser(
        description="Export a DriveVer checkpoint to encoder/confidence/refinement.onnx + manifest.json, checked "
        "against torch."))
    args = p.parse_args(argv)
    if args.random_weights and args.profile is None:
        p.error("--random-weights needs --profile (paper, edge or tiny): the architecture to build")
    try:
        options = options_from_args(ExportOptions, args)
    except ValueError as e:
        p.error(str(e))
    try:
        export_onnx(options)
    except (ValueError, FileNotFoundError) as e:
        print(f"to_onnx: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
