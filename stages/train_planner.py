"""`drivever train-planner`: imitation-train a base planner (ego-mlp or mini-drivor) on a split (the run:
models/planners/train.py; the loop's hyperparameters: `PlannerTrainOptions`, models/options.py).

Runs alone or under torchrun (`torchrun --nproc_per_node N -m drivever.cli train-planner ...`; gloo on CPU, nccl
on GPU); rank 0 alone writes files and prints.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from models.config import PRESETS
from models.options import PlannerTrainOptions, check_fraction
from models.planners.config import IMITATION_LOSSES, TRAINABLE_KINDS, PlannerConfig
from parallel.threads import check_threads
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from stages.argtypes import fraction, positive_int
from stages.flags import Flag, flag, nested
from stages.stage import Stage
from stages.torch_flags import DEVICES, threads_flag


def planner_loop_flags():
    """A `loop: PlannerTrainOptions` field: the imitation loop's hyperparameters, each a flag of its own name."""
    return nested(
        PlannerTrainOptions,
        epochs=Flag("epochs over the training scenes", parse=positive_int),
        batch_size=Flag("global batch, scenes", parse=positive_int),
        lr=Flag("AdamW peak learning rate, cosine to 0"),
        weight_decay=Flag("AdamW weight decay"),
        seed=Flag("random seed (initialisation, shuffling, held-out logs)"),
        warmup=Flag("fraction of the steps with a linear learning-rate warm-up", parse=fraction),
        grad_clip=Flag("clip the global gradient norm to this (0 = no clipping)"),
        loss=Flag("imitation loss on the traj_scale-normalised poses: l1 (DrivoR's) or l2", choices=IMITATION_LOSSES),
    )


@dataclass(frozen=True)
class TrainPlannerOptions:
    """Train a base planner (ego-mlp or mini-drivor) by imitation on a split."""

    data: Path = flag(help="data root with navsim_logs/, sensor_blobs/, metric_cache/")
    planner: str = flag(help="what to train", choices=TRAINABLE_KINDS)
    out: Path = flag(help="the planner checkpoint to write (P.pt)")
    split: str = flag("navtrain", "split to imitate")
    config: str = flag("tiny", "model size preset", choices=tuple(sorted(PRESETS)))
    run_dir: Path | None = flag(None, "per-epoch checkpoint + metrics.csv (default OUT.run)")
    loop: PlannerTrainOptions = planner_loop_flags()
    bev_weight: float = flag(PlannerConfig.bev_weight,
                             "mini-drivor: weight of the auxiliary BEV loss (0 disables it)")
    head_init_std: float = flag(PlannerConfig.head_init_std,
                                "mini-drivor with --ego-prior: std of the init of the decoder head's last layer "
                                "(0: zeros, so the untrained planner is exactly the prior)")
    ego_prior: Path | None = flag(None, "mini-drivor: a trained ego-mlp checkpoint, frozen as the planner's "
                                        "ego-status path; the image decoder starts at zero and learns the correction "
                                        "on top of it (default: a small MLP trained with the rest)", metavar="EGO.pt")
    val_fraction: float = flag(0.0, "hold out this fraction of the logs for per-epoch ADE/FDE (0: train on all)",
                               parse=fraction)
    frame_interval: int = flag(1, "a scene every K frames", parse=positive_int)
    scene_filter: str = flag(DEFAULT_SPEC, SPEC_HELP)
    resume: bool = flag(False, "continue RUN_DIR/last.pt")
    stop_after: int | None = flag(None, "run at most this many epochs now", parse=positive_int)
    device: str | None = flag(None, "default: cuda when available", choices=DEVICES)
    threads: int = threads_flag(training=True)
    quiet: bool = flag(False, "no progress bars", result=False)

    def __post_init__(self) -> None:
        if self.planner not in TRAINABLE_KINDS:
            raise ValueError(f"planner {self.planner!r} is not one of {TRAINABLE_KINDS}")
        if self.config not in PRESETS:
            raise ValueError(f"config {self.config!r} is not one of {sorted(PRESETS)}")
        if self.ego_prior is not None and self.planner != "mini-drivor":
            raise ValueError(f"ego_prior is a mini-drivor option, not one of {self.planner}")
        check_fraction("val_fraction", self.val_fraction)
        check_threads(self.threads)

    def run_directory(self) -> Path:
        """The per-epoch folder: `run_dir`, or OUT.run beside the checkpoint."""
        return Path(self.run_dir) if self.run_dir else Path(str(self.out) + ".run")


def run(options: TrainPlannerOptions) -> list[dict]:
    """Train and write `options.out` once the last epoch is done; the metric rows of every epoch so far."""
    from models.planners.train import train_planner

    o = options
    return train_planner(data=o.data, split=o.split, planner=o.planner, config=o.config, out=o.out,
                         run_dir=o.run_directory(), loop=o.loop, bev_weight=o.bev_weight,
                         head_init_std=o.head_init_std, ego_prior=o.ego_prior, val_fraction=o.val_fraction,
                         frame_interval=o.frame_interval, scene_filter=o.scene_filter, resume=o.resume,
                         stop_after=o.stop_after, device=o.device, threads=o.threads, progress=not o.quiet)


STAGE = Stage("train-planner", TrainPlannerOptions, run)
