"""How the benchmark trains mini-diffusion besides its epochs (torch-free): the loop chosen on held-out navtrain.

`drivever train-planner` has one set of loop flags for every planner kind (`PlannerTrainOptions`, whose defaults
are ego-mlp's and mini-drivor's); mini-diffusion's tuned loop differs from them, so, as mini-drivor's MD_RECIPE
(models/options.py), it is a recipe the benchmark's scales carry (`Scale.diffusion_recipe`) and pass as flags.
"""
from __future__ import annotations

from dataclasses import dataclass

from models.options import PlannerTrainOptions


@dataclass(frozen=True)
class DiffusionRecipe:
    """mini-diffusion's loop besides its epochs and seed: the train-planner flags of the same names."""

    batch_size: int
    lr: float
    weight_decay: float
    warmup: float
    grad_clip: float

    def __post_init__(self) -> None:
        self.loop(epochs=1, seed=0)  # PlannerTrainOptions checks the values

    def loop(self, *, epochs: int, seed: int) -> PlannerTrainOptions:
        """train-planner's loop options of this recipe (the loss flag stays at its default: mini-diffusion's loss
        is DiffusionDrive's focal classification + L1 of the nearest mode, not a choice)."""
        return PlannerTrainOptions(epochs=epochs, seed=seed, batch_size=self.batch_size, lr=self.lr,
                                   weight_decay=self.weight_decay, warmup=self.warmup, grad_clip=self.grad_clip)

    def flags(self) -> str:
        """The recipe as train-planner flags, for help texts."""
        return (f"--batch-size {self.batch_size} --lr {self.lr:g} --weight-decay {self.weight_decay:g} "
                f"--warmup {self.warmup:g} --grad-clip {self.grad_clip:g}")


# Chosen on 8 held-out navtrain logs of the quickstart-size world (163 training, 48 held-out challenging scenes;
# seeds 0, 1, 2): 100 epochs gave top-mode PDMS 69.2 / 75.5 / 70.8 and ADE 3.6-5.0 m, 30 epochs 76.7 / 71.8 / 74.5
# but ADE 11-12.7 m (a tie in PDMS within the seeds' spread, a planner that imitates only with 100); lr 1e-3 was
# worse (58.7 at 100 epochs). The scales' epochs: Scale.planner_epochs["mini-diffusion"].
DIFFUSION_RECIPE = DiffusionRecipe(batch_size=32, lr=3e-4, weight_decay=0.01, warmup=0.05, grad_clip=1.0)
