"""`drivever export`: a DriveVer checkpoint (or seeded random weights of a profile, to time a target machine before
training) -> onnx_dir: encoder/confidence/refinement.onnx + manifest.json, checked against torch and loaded by the
runtime (export/onnx_export.py; the profiles: export/profiles.py). `python export/to_onnx.py ...` runs the same."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from export.profiles import DEFAULT_REALTIME_BUDGET_MS, PROFILES
from runtime.contract import DEFAULT_ALPHA, DEFAULT_THRESHOLD
from stages.encoder_flags import WEIGHTS_KINDS, allow_partial_flag, partial_load_hint
from stages.argtypes import image_size_hw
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
    encoder: Path | None = flag(None, "with --random-weights: the encoder's weights from this file (the heads stay "
                                      "random), recorded in the manifest as encoder_weights: a mini-drivor planner "
                                      f"checkpoint or an encoder file, or {WEIGHTS_KINDS}")
    allow_partial_weights: bool = allow_partial_flag()
    profile: str | None = flag(None, "check the checkpoint against this profile's preset (edge also resizes the "
                                     "encoder input); default: export the checkpoint as it is",
                               choices=tuple(sorted(PROFILES)))
    image_size: tuple[int, int] | None = flag(None, "with --profile edge: the encoder's input HxW per camera "
                                                    "(multiples of 14), e.g. the size `drivever profile --edge-sizes` "
                                                    "named for the target machine (default: the edge preset's)",
                                              parse=image_size_hw, show=lambda v: f"{v[0]}x{v[1]}", metavar="HxW")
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
        if self.encoder is not None and not self.random_weights:
            raise ValueError(f"--encoder {self.encoder} goes with --random-weights: a checkpoint carries its own "
                             "encoder (and its encoder_weights record, from the token cache it was trained on)")
        if self.random_weights and self.profile is None:
            raise ValueError("--random-weights needs --profile (paper, edge or tiny): the architecture to build")
        if self.profile is not None and self.profile not in PROFILES:
            raise ValueError(f"profile {self.profile!r} is not one of {sorted(PROFILES)}")
        if self.image_size is not None:
            object.__setattr__(self, "image_size", tuple(self.image_size))
            if self.profile != "edge":
                raise ValueError(f"--image-size {self.image_size[0]}x{self.image_size[1]} goes with --profile edge "
                                 f"(the profile whose input size is chosen per machine), got --profile {self.profile}")


def run(options: ExportOptions) -> dict[str, Any]:
    """Write the graphs + manifest.json into `options.out`, self-checked; returns the manifest."""
    from export import onnx_export as ox

    o = options
    common = dict(threshold=o.threshold, alpha=o.alpha, check_encoder=o.check_encoder,
                  realtime_budget_ms=o.realtime_budget_ms, lora_fold=o.lora_fold, shared_kv=o.shared_kv,
                  image_size=o.image_size)
    if o.random_weights:
        with partial_load_hint():
            return ox.export_random(o.out, o.profile, o.seed, encoder=o.encoder,
                                    allow_partial=o.allow_partial_weights, **common)
    return ox.export_onnx(o.checkpoint, o.out, o.profile, **common)


STAGE = Stage("export", ExportOptions, run)
