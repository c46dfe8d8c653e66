"""DriveVer's training options (torch-free, so the argument parser can show their defaults quickly)."""
from __future__ import annotations

from dataclasses import dataclass

from models.const import DEFAULT_LOSS_LAMBDA


@dataclass(frozen=True)
class TrainOptions:
    epochs: int = 30
    batch_size: int = 32  # scenes per step (each with its K candidates)
    lr: float = 1e-4  # AdamW peak learning rate; cosine to 0 over all steps
    weight_decay: float = 0.01
    lam: float = DEFAULT_LOSS_LAMBDA  # L = lam * L_dir + (1 - lam) * L_conf
    seed: int = 0  # shuffling; epoch e uses seed + e, so a resumed run sees the same order

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch_size must be >= 1, got {self.epochs}, {self.batch_size}")
        if not self.lr > 0 or self.weight_decay < 0 or not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"need lr > 0, weight_decay >= 0, lam in [0, 1]; got {self.lr}, {self.weight_decay}, "
                             f"{self.lam}")
