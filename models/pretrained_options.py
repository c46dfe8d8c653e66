"""How pretrained encoder weights (a DrivoR checkpoint, DINOv2; models/pretrained.py) become a frozen encoder
(models/token_encoder.py). Torch-free, so the stages can nest it as their flags without loading torch."""
from __future__ import annotations

from dataclasses import dataclass

from models.config import PRESETS


@dataclass(frozen=True)
class PretrainedLoad:
    """The encoder a pretrained weights file loads into, and whether a file that does not fully match it may load.

    A DriveVer file (mini-drivor checkpoint, encoder file) carries its own config and ignores all of this."""

    config: str = "paper"  # preset the weights load into (paper: DrivoR's ViT-S/14-reg4 at 672x1148, LoRA rank 32)
    seed: int = 0  # torch seed of that encoder's initial values: what the file lacks keeps them (DINOv2: registers)
    allow_partial: bool = False  # load the tensors that fit, keep the rest (default: refused, every bad key listed)

    def __post_init__(self) -> None:
        if self.config not in PRESETS:
            raise ValueError(f"encoder config {self.config!r} is not one of {sorted(PRESETS)}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"encoder seed must be an integer >= 0, got {self.seed!r}")
