"""`drivever export`: a DriveVer checkpoint (or seeded random weights of a profile, to time a target machine before
training) -> onnx_dir: encoder/confidence/refinement.onnx + manifest.json, checked against torch and loaded by the
runtime (export/onnx_export.py; the profiles: export/profiles.py). `python export/to_onnx.py ...` runs the same."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from export.profiles import DEFAULT_REALTIME_BUDGET_MS, PROFILES
from runtime.contract import DEFAULT_ALPHA, DEFAULT_THRESHOLD
from stages.flags import flag
from stages.stage import Stage


@dataclass(frozen=True)
class ExportOptions:
    """Export a DriveVer checkpoint to encoder/confidence/refinement.onnx + manifest.json, checked against torch."""

    out: Path = flag(help="output onnx_dir")
    checkpoint: Path | None = flag(None, "a models.checkpoint file (V.pt); or --random-weights")
    random_weights: bool = flag(False, "no checkpoint: seeded random weights of --profile's architecture, so "
                                       "`drivever profile` can time the target machine before training (the manifest "
                                       "says trained: false and the runtime warns when loading it)")
    seed: int = flag(0, "seed of --random-weights")
    profile: str | None = flag(None, "check the checkpoint against this profile's preset (edge also resizes the "
                                     "encoder input); default: export the checkpoint as it is",
                               choices=tuple(sorted(PROFILES)))
    threshold: float | None = flag(None, f"p_th written to the manifest (default {DEFAULT_THRESHOLD})")
    alpha: float | None = flag(None, f"step written to the manifest (default {DEFAULT_ALPHA})")
    realtime_budget_ms: float | None = flag(None, "end-to-end latency budget written to the manifest (default "
                                                  f"{DEFAULT_REALTIME_BUDGET_MS:g})")
    check_encoder: bool = flag(True, "do not compare the encoder with torch (slow at 672x1148 on a CPU); the heads "
                                     "are checked", name="--skip-encoder-check")
    lora_fold: bool = flag(True, "keep the LoRA MatMuls as separate nodes (default: merged into qkv, the same "
                                 "function)")
    shared_kv: bool = flag(False, "add scene_kv.onnx, which makes both heads' cross-attention keys/values of the "
                                  "scene tokens once per scene; the heads take its output instead of the tokens "
                                  "(manifest scene_kv)")

    def __post_init__(self) -> None:
        if (self.checkpoint is None) == (not self.random_weights):
            raise ValueError("give exactly one of --checkpoint V.pt and --random-weights (the weights to export), "
                             f"got checkpoint={self.checkpoint} and random_weights={self.random_weights}")
        if self.random_weights and self.profile is None:
            raise ValueError("--random-weights needs --profile (paper, edge or tiny): the architecture to build")
        if self.profile is not None and self.profile not in PROFILES:
            raise ValueError(f"profile {self.profile!r} is not one of {sorted(PROFILES)}")


def run(options: ExportOptions) -> dict[str, Any]:
    """Write the graphs + manifest.json into `options.out`, self-checked; returns the manifest."""
    from export import onnx_export as ox

    o = options
    common = dict(threshold=o.threshold, alpha=o.alpha, check_encoder=o.check_encoder,
                  realtime_budget_ms=o.realtime_budget_ms, lora_fold=o.lora_fold, shared_kv=o.shared_kv)
    if o.random_weights:
        return ox.export_random(o.out, o.profile, o.seed, **common)
    return ox.export_onnx(o.checkpoint, o.out, o.profile, **common)


STAGE = Stage("export", ExportOptions, run)
