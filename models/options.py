"""Options of the training loops and the base planners' recipes (torch-free, so `drivever --help` stays fast).

`VerifierTrainOptions` (DriveVer's loop) and `PlannerTrainOptions` (a base planner's imitation loop) are the one
place those hyperparameters' defaults are written; the `drivever train` and `train-planner` stages
(stages/train.py, stages/train_planner.py) nest them as their flags. `PlannerRecipe` is how a planner trains
besides its epochs (the benchmark's scales and the recipe sweep, evaluation/recipe_sweep.py).
"""
from __future__ import annotations

from dataclasses import dataclass

from models.const import DEFAULT_LOSS_LAMBDA
from models.planners.config import IMITATION_LOSSES, PlannerConfig


def _check_loop(epochs: int, batch_size: int, lr: float, weight_decay: float) -> None:
    if epochs < 1 or batch_size < 1:
        raise ValueError(f"epochs and batch_size must be >= 1, got {epochs}, {batch_size}")
    if not lr > 0 or weight_decay < 0:
        raise ValueError(f"need lr > 0 and weight_decay >= 0, got {lr}, {weight_decay}")


def _check_stabilisers(warmup: float, grad_clip: float) -> None:
    if not 0.0 <= warmup < 1.0:
        raise ValueError(f"warmup must be a fraction of the steps in [0, 1), got {warmup}")
    if not grad_clip >= 0.0:
        raise ValueError(f"grad_clip must be a gradient norm >= 0 (0 = no clipping), got {grad_clip}")


def _check_loss(loss: str) -> None:
    if loss not in IMITATION_LOSSES:
        raise ValueError(f"loss {loss!r} is not one of {IMITATION_LOSSES}")


def check_fraction(name: str, v: float) -> None:
    """ValueError unless `v` (the option `name`) is a fraction in [0, 1), e.g. of the logs held out."""
    if not 0.0 <= v < 1.0:
        raise ValueError(f"{name} must be a fraction in [0, 1), got {v}")


@dataclass(frozen=True)
class VerifierTrainOptions:
    """DriveVer's training loop: AdamW peak `lr`, cosine to 0 over all steps; epoch e is shuffled with seed + e."""

    epochs: int = 30
    batch_size: int = 32  # scenes per step (each with its K candidates)
    lr: float = 1e-4
    weight_decay: float = 0.01
    lam: float = DEFAULT_LOSS_LAMBDA  # L = lam * L_dir + (1 - lam) * L_conf
    seed: int = 0
    warmup: float = 0.0  # fraction of the steps with a linear warm-up to `lr` (the paper's heads train without)
    grad_clip: float = 0.0  # max global gradient norm (0 = none)

    def __post_init__(self) -> None:
        _check_loop(self.epochs, self.batch_size, self.lr, self.weight_decay)
        _check_stabilisers(self.warmup, self.grad_clip)
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"need lam in [0, 1], got {self.lam}")


@dataclass(frozen=True)
class PlannerTrainOptions:
    """A base planner's imitation loop: AdamW peak `lr` after a linear warm-up over `warmup` of the steps, cosine to
    0; gradients clipped to norm `grad_clip`; epoch e is shuffled with seed + e."""

    epochs: int = 20
    batch_size: int = 16  # global batch (scenes per step, summed over ranks)
    lr: float = 1e-3
    weight_decay: float = 0.01
    seed: int = 0
    warmup: float = 0.0  # fraction of the steps with a linear warm-up (0: none, the recipe of docs/results.md)
    grad_clip: float = 0.0  # max global gradient norm (0 = none)
    loss: str = "l1"  # imitation loss, one of IMITATION_LOSSES

    def __post_init__(self) -> None:
        _check_loop(self.epochs, self.batch_size, self.lr, self.weight_decay)
        _check_stabilisers(self.warmup, self.grad_clip)
        _check_loss(self.loss)


@dataclass(frozen=True)
class PlannerRecipe:
    """How a base planner trains besides its epochs: the train-planner options of the same names (shared by the
    benchmark's scales and the recipe sweep, evaluation/recipe_sweep.py)."""

    warmup: float = PlannerTrainOptions.warmup
    grad_clip: float = PlannerTrainOptions.grad_clip
    head_init_std: float = PlannerConfig.head_init_std  # mini-drivor on an ego prior: std of its head's last layer
    loss: str = PlannerTrainOptions.loss

    def __post_init__(self) -> None:
        _check_stabilisers(self.warmup, self.grad_clip)
        _check_loss(self.loss)
        if not self.head_init_std >= 0:
            raise ValueError(f"head_init_std must be >= 0, got {self.head_init_std!r}")

    def loop(self, **options) -> PlannerTrainOptions:
        """The imitation loop of this recipe: its warm-up, gradient clip and loss, and `options` (epochs, seed...);
        `head_init_std` is the planner's (train-planner's --head-init-std)."""
        return PlannerTrainOptions(warmup=self.warmup, grad_clip=self.grad_clip, loss=self.loss, **options)


# mini-drivor on its frozen ego-mlp: with the L1 the decoder's correction of the prior is pulled to zero and the
# cameras go unused (docs/results.md at f53afd4: mini-drivor = ego-mlp, blank cameras -0.00); the squared error keeps
# it alive. Held-out navtrain (98 logs, `python -m evaluation.recipe_sweep ... --variants ego30,md30-ego30-l2`,
# README): 79.17 vs ego-mlp 77.94 and blank cameras 67.35, where the L1 recipe stayed on the prior (77.82)
MD_RECIPE = PlannerRecipe(warmup=0.05, grad_clip=1.0, head_init_std=0.002, loss="l2")
