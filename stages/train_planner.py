"""`drivever train-planner`: imitation-train a base planner (ego-mlp or mini-drivor) on a split (the run:
models/planners/train.py; the loop's hyperparameters: `PlannerTrainOptions`, models/options.py), or mini-diffusion,
truncated diffusion over k-means anchors on a trained mini-drivor's frozen encoder (models/planners/diffusion_train.py).

Runs alone or under torchrun (`torchrun --nproc_per_node N -m drivever.cli train-planner ...`; gloo on CPU, nccl
on GPU); rank 0 alone writes files and prints.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from models.config import PRESETS
from models.options import PlannerTrainOptions, check_fraction
from models.planners.config import IMITATION_LOSSES, TRAINABLE_KINDS, PlannerConfig
from models.planners.diffusion_config import DIFFUSION_KIND
from parallel.threads import check_threads
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from stages.argtypes import fraction, positive_int
from stages.encoder_flags import WEIGHTS_KINDS, allow_partial_flag, partial_load_hint
from stages.flags import Flag, flag, given_flags, nested
from stages.stage import Stage
from stages.torch_flags import DEVICES, threads_flag


PLANNER_KINDS = (*TRAINABLE_KINDS, DIFFUSION_KIND)  # what train-planner trains
DIFFUSION_ONLY = ("encoder", "anchors", "token_cache")  # the options of mini-diffusion alone
# ... and those it has no use for: its encoder's size is the mini-drivor's it freezes, its loss DiffusionDrive's
NOT_DIFFUSION = ("config", "bev_weight", "head_init_std", "ego_prior", "init_encoder", "allow_partial_weights", "loss")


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
    """Train a base planner (ego-mlp, mini-drivor or mini-diffusion) by imitation on a split.

    mini-diffusion (DiffusionDrive-style truncated diffusion over the --anchors of `drivever anchors`) trains its
    denoiser on the scene tokens of a trained mini-drivor's frozen --encoder (read from a verification dataset's
    --token-cache where it has them). The loop flags' defaults are the other planners'; the benchmark trains
    mini-diffusion with its own recipe instead (models/planners/diffusion_recipe.py: batch, learning rate, warm-up,
    clipping) and the scale's epochs."""

    data: Path = flag(help="data root with navsim_logs/, sensor_blobs/, metric_cache/")
    planner: str = flag(help="what to train", choices=PLANNER_KINDS)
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
    init_encoder: Path | None = flag(None, f"mini-drivor: start its image encoder from {WEIGHTS_KINDS}; they load "
                                           "into the --config encoder (DrivoR's and DINOv2's ViT-S need paper) and "
                                           "train with the rest (default: random initialisation)", metavar="WEIGHTS")
    allow_partial_weights: bool = allow_partial_flag()
    encoder: Path | None = flag(None, "mini-diffusion (required): a trained mini-drivor checkpoint (or an encoder "
                                      "file) whose encoder it freezes", metavar="MINI-DRIVOR.pt")
    anchors: Path | None = flag(None, "mini-diffusion (required): its trajectory anchors (`drivever anchors`)",
                                metavar="ANCHORS.npz")
    token_cache: Path | None = flag(None, "mini-diffusion: a verification dataset folder whose token cache of the "
                                          "same encoder supplies the scene tokens it holds (the others are encoded)",
                                    metavar="DS")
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
        if self.planner not in PLANNER_KINDS:
            raise ValueError(f"planner {self.planner!r} is not one of {PLANNER_KINDS}")
        if self.planner == DIFFUSION_KIND:
            if self.encoder is None or self.anchors is None:
                raise ValueError("mini-diffusion needs --encoder (a trained mini-drivor checkpoint) and --anchors "
                                 "(an anchors file of `drivever anchors`)")
            other = given_flags(self, NOT_DIFFUSION)
            if other:
                raise ValueError(f"{', '.join(other)} do not apply to mini-diffusion (its encoder is the frozen "
                                 "mini-drivor's, its loss DiffusionDrive's focal classification + L1)")
        elif given_flags(self, DIFFUSION_ONLY):
            raise ValueError(f"{', '.join(given_flags(self, DIFFUSION_ONLY))} apply to mini-diffusion only, not to "
                             f"{self.planner}")
        if self.config not in PRESETS:
            raise ValueError(f"config {self.config!r} is not one of {sorted(PRESETS)}")
        if self.ego_prior is not None and self.planner != "mini-drivor":
            raise ValueError(f"ego_prior is a mini-drivor option, not one of {self.planner}")
        if self.init_encoder is not None and self.planner != "mini-drivor":
            raise ValueError(f"init_encoder is a mini-drivor option ({self.planner} has no image encoder to start)")
        check_fraction("val_fraction", self.val_fraction)
        check_threads(self.threads)

    def run_directory(self) -> Path:
        """The per-epoch folder: `run_dir`, or OUT.run beside the checkpoint."""
        return Path(self.run_dir) if self.run_dir else Path(str(self.out) + ".run")


def run(options: TrainPlannerOptions) -> list[dict]:
    """Train and write `options.out` once the last epoch is done; the metric rows of every epoch so far."""
    from models.planners.train import train_planner

    o = options
    if o.planner == DIFFUSION_KIND:
        return _train_diffusion(o)
    with partial_load_hint():
        return train_planner(data=o.data, split=o.split, planner=o.planner, config=o.config, out=o.out,
                             run_dir=o.run_directory(), loop=o.loop, bev_weight=o.bev_weight,
                             head_init_std=o.head_init_std, ego_prior=o.ego_prior, init_encoder=o.init_encoder,
                             allow_partial=o.allow_partial_weights, val_fraction=o.val_fraction,
                             frame_interval=o.frame_interval, scene_filter=o.scene_filter, resume=o.resume,
                             stop_after=o.stop_after, device=o.device, threads=o.threads, progress=not o.quiet)


def _train_diffusion(o: TrainPlannerOptions) -> list[dict]:
    """mini-diffusion: the loop flags as its loop (every one but the loss), the rest as for the other planners."""
    from dataclasses import fields

    from models.planners.diffusion_train import DiffusionTrainOptions, train_diffusion_planner

    loop = DiffusionTrainOptions(**{f.name: getattr(o.loop, f.name) for f in fields(DiffusionTrainOptions)})
    return train_diffusion_planner(data=o.data, split=o.split, encoder=o.encoder, anchors=o.anchors,
                                   token_cache=o.token_cache, out=o.out, run_dir=o.run_directory(), loop=loop,
                                   val_fraction=o.val_fraction, frame_interval=o.frame_interval,
                                   scene_filter=o.scene_filter, resume=o.resume, stop_after=o.stop_after,
                                   device=o.device, threads=o.threads, progress=not o.quiet)


STAGE = Stage("train-planner", TrainPlannerOptions, run)
