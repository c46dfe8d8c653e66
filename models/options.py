"""Options of the model stages and of their training loops (torch-free, so `drivever --help` stays fast).

Stage options (one per command; field names are the commands' argument names, so the CLI fills them by name):
`TrainPlannerOptions` (train-planner), `PlanOptions` (plan), `CacheTokensOptions` (cache-tokens) and
`TrainOptions` (train, DriveVer). Their training hyperparameters default to the loop options'
(`PlannerTrainOptions`, `VerifierTrainOptions`), the one place those defaults are written.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import ClassVar

from parallel import Parallel
from parallel.threads import AUTO, check_threads
from models.const import DEFAULT_LOSS_LAMBDA, REFINE_TARGETS
from models.planners.config import IMITATION_LOSSES, TRAINABLE_KINDS, PlannerConfig
from scenes.scene_filters import DEFAULT_SPEC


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


def _check_fraction(name: str, v: float) -> None:
    if not 0.0 <= v < 1.0:
        raise ValueError(f"{name} must be a fraction in [0, 1), got {v}")


class _TrainingStage:
    """A training stage's options: its hyperparameter fields make up the loop options `LOOP`; `val_fraction` of
    the logs is held out; `KIND` names the field that must be one of `KINDS`. Checked on construction."""

    LOOP: ClassVar[type]
    KIND: ClassVar[str]
    KINDS: ClassVar[tuple[str, ...]]

    def __post_init__(self) -> None:
        if getattr(self, self.KIND) not in self.KINDS:
            raise ValueError(f"{self.KIND} {getattr(self, self.KIND)!r} is not one of {self.KINDS}")
        _check_fraction("val_fraction", self.val_fraction)
        check_threads(self.threads)
        self.loop()

    def loop(self):
        """The training loop's options: the same-named fields of these options."""
        return self.LOOP(**{f.name: getattr(self, f.name) for f in fields(self.LOOP)})

    def run_directory(self) -> Path:
        """The per-epoch folder: `run_dir`, or OUT.run beside the checkpoint."""
        return Path(self.run_dir) if self.run_dir else Path(str(self.out) + ".run")


# ------------------------------------------------------------------------------------------------ training loops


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
    benchmark's scales and the recipe sweep, models/planners/recipe_sweep.py)."""

    warmup: float = PlannerTrainOptions.warmup
    grad_clip: float = PlannerTrainOptions.grad_clip
    head_init_std: float = PlannerConfig.head_init_std  # mini-drivor on an ego prior: std of its head's last layer
    loss: str = PlannerTrainOptions.loss

    def __post_init__(self) -> None:
        _check_stabilisers(self.warmup, self.grad_clip)
        _check_loss(self.loss)
        if not self.head_init_std >= 0:
            raise ValueError(f"head_init_std must be >= 0, got {self.head_init_std!r}")

    def args(self) -> list[str]:
        """The recipe as `drivever train-planner` flags."""
        return ["--warmup", str(self.warmup), "--grad-clip", str(self.grad_clip), "--head-init-std",
                str(self.head_init_std), "--loss", self.loss]


# mini-drivor on its frozen ego-mlp: with the L1 the decoder's correction of the prior is pulled to zero and the
# cameras go unused (docs/results.md at f53afd4: mini-drivor = ego-mlp, blank cameras -0.00); the squared error keeps
# it alive. Held-out navtrain (98 logs, `python -m models.planners.recipe_sweep ... --variants ego30,md30-ego30-l2`,
# README): 79.17 vs ego-mlp 77.94 and blank cameras 67.35, where the L1 recipe stayed on the prior (77.82)
MD_RECIPE = PlannerRecipe(warmup=0.05, grad_clip=1.0, head_init_std=0.002, loss="l2")


# ------------------------------------------------------------------------------------------------ stages


@dataclass(frozen=True)
class TrainPlannerOptions(_TrainingStage):
    """`train_planner`: imitate the human on `split` of `data`; write the planner checkpoint `out`."""

    LOOP: ClassVar[type] = PlannerTrainOptions
    KIND: ClassVar[str] = "planner"
    KINDS: ClassVar[tuple[str, ...]] = TRAINABLE_KINDS

    data: Path  # data root with navsim_logs/, sensor_blobs/, metric_cache/
    planner: str  # one of TRAINABLE_KINDS
    out: Path  # P.pt
    split: str = "navtrain"
    config: str = "tiny"  # model size preset
    run_dir: Path | None = None  # per-epoch checkpoint + metrics.csv (default OUT.run)
    epochs: int = PlannerTrainOptions.epochs
    batch_size: int = PlannerTrainOptions.batch_size
    lr: float = PlannerTrainOptions.lr
    weight_decay: float = PlannerTrainOptions.weight_decay
    warmup: float = PlannerTrainOptions.warmup
    grad_clip: float = PlannerTrainOptions.grad_clip
    loss: str = PlannerTrainOptions.loss
    bev_weight: float = PlannerConfig.bev_weight  # mini-drivor only
    head_init_std: float = PlannerConfig.head_init_std  # mini-drivor on an ego prior: init of its head's last layer
    ego_prior: Path | None = None  # mini-drivor only: a trained ego-mlp P.pt, frozen as its ego-status path
    val_fraction: float = 0.0  # logs held out for per-epoch ADE/FDE
    frame_interval: int = 1
    scene_filter: str = DEFAULT_SPEC
    seed: int = PlannerTrainOptions.seed
    resume: bool = False
    stop_after: int | None = None  # run at most this many epochs now
    device: str | None = None  # default: cuda when available
    threads: int = AUTO  # torch intra-op threads (0 = auto: follow the machine's load, parallel.threads)
    quiet: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.ego_prior is not None and self.planner != "mini-drivor":
            raise ValueError(f"ego_prior is a mini-drivor option, not one of {self.planner}")


@dataclass(frozen=True)
class PlanOptions:
    """`plan`: run a base planner (a checkpoint or a built-in) on every scene of a split; write PLANS.npz `out`."""

    planner: str
    data: Path
    split: str
    out: Path
    batch_size: int = 16
    frame_interval: int = 1
    scene_filter: str = DEFAULT_SPEC
    device: str = "cpu"
    threads: int = 0  # torch intra-op threads (0 = one per core)
    quiet: bool = False

    def __post_init__(self) -> None:
        check_threads(self.threads)


@dataclass(frozen=True)
class CacheTokensOptions:
    """`cache_tokens`: encode every scene of the dataset `out` once with the frozen encoder of `encoder`."""

    data: Path  # the data root the dataset was built from
    split: str
    encoder: Path  # a mini-drivor planner checkpoint or an encoder file
    out: Path  # the verification dataset folder
    device: str = "cpu"
    threads: int = 0  # torch intra-op threads of each local worker (0 = one per core, shared among the workers)
    quiet: bool = False
    parallel: Parallel = field(default_factory=Parallel)

    def __post_init__(self) -> None:
        check_threads(self.threads)


@dataclass(frozen=True)
class TrainOptions(_TrainingStage):
    """`train_verifier`: train DriveVer on the dataset `dataset` and its token cache; write the checkpoint `out`."""

    LOOP: ClassVar[type] = VerifierTrainOptions
    KIND: ClassVar[str] = "target"
    KINDS: ClassVar[tuple[str, ...]] = REFINE_TARGETS

    dataset: Path
    out: Path  # V.pt
    config: str = "tiny"  # DriveVer preset
    encoder: Path | None = None  # which token cache (default: the dataset's only one)
    target: str = "direction"  # one of REFINE_TARGETS
    epochs: int = VerifierTrainOptions.epochs
    batch_size: int = VerifierTrainOptions.batch_size
    lr: float = VerifierTrainOptions.lr
    weight_decay: float = VerifierTrainOptions.weight_decay
    lam: float = VerifierTrainOptions.lam
    warmup: float = VerifierTrainOptions.warmup
    grad_clip: float = VerifierTrainOptions.grad_clip
    val_fraction: float = 0.1  # logs held out for per-epoch AUROC / accuracy / cosine
    seed: int = VerifierTrainOptions.seed
    run_dir: Path | None = None
    resume: bool = False
    stop_after: int | None = None
    device: str | None = None
    threads: int = AUTO  # torch intra-op threads (0 = auto: follow the machine's load, parallel.threads)
