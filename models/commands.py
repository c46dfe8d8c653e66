"""`drivever train-planner`, `plan`, `cache-tokens` and `train` (mounted by drivever/cli.py): one `Command` each.

The parsers only fill the stages' options (models.options, defaults read from there); the stages themselves
(models.stages) are imported when a command runs, so building the parser does not load torch.
"""
from __future__ import annotations

import argparse
import importlib
from pathlib import Path

from stages.argtypes import positive_int
from parallel import add_parallel_arguments
from drivever.stage import Command
from parallel.threads import add_threads_argument
from models.config import PRESETS
from models.const import REFINE_TARGETS
from models.options import CacheTokensOptions, PlanOptions, TrainOptions, TrainPlannerOptions
from models.planners.config import IMITATION_LOSSES, TRAINABLE_KINDS
from scenes.scene_filters import SPEC_HELP

DEVICES = ("cpu", "cuda")


def _fraction(text: str) -> float:
    v = float(text)
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text}")
    return v


def _stage(name: str):
    """run(options) of the stage `models.stages.<name>`, imported on first use; exit status 0."""
    def run(options) -> int:
        getattr(importlib.import_module("models.stages"), name)(options)
        return 0

    return run


def add_train_planner_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    d = TrainPlannerOptions
    p.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/, sensor_blobs/, metric_cache/")
    p.add_argument("--split", default=d.split, help=f"split to imitate (default {d.split})")
    p.add_argument("--planner", required=True, choices=TRAINABLE_KINDS, help="what to train")
    p.add_argument("--config", default=d.config, choices=sorted(PRESETS),
                   help=f"model size preset (default {d.config})")
    p.add_argument("--out", required=True, type=Path, help="the planner checkpoint to write (P.pt)")
    p.add_argument("--run-dir", type=Path, default=None, help="per-epoch checkpoint + metrics.csv (default OUT.run)")
    p.add_argument("--epochs", type=positive_int, default=d.epochs, help=f"default {d.epochs}")
    p.add_argument("--batch-size", type=positive_int, default=d.batch_size,
                   help=f"global batch, scenes (default {d.batch_size})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"AdamW peak learning rate, cosine to 0 (default {d.lr})")
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--warmup", type=_fraction, default=d.warmup,
                   help=f"fraction of the steps with a linear learning-rate warm-up (default {d.warmup})")
    p.add_argument("--grad-clip", type=float, default=d.grad_clip,
                   help=f"clip the global gradient norm to this (0 = no clipping; default {d.grad_clip})")
    p.add_argument("--bev-weight", type=float, default=d.bev_weight,
                   help=f"mini-drivor: weight of the auxiliary BEV loss (0 disables it; default {d.bev_weight})")
    p.add_argument("--loss", choices=IMITATION_LOSSES, default=d.loss,
                   help=f"imitation loss on the traj_scale-normalised poses: l1 (DrivoR's) or l2 (default {d.loss})")
    p.add_argument("--head-init-std", type=float, default=d.head_init_std,
                   help="mini-drivor with --ego-prior: std of the init of the decoder head's last layer (0: zeros, "
                        f"so the untrained planner is exactly the prior; default {d.head_init_std})")
    p.add_argument("--ego-prior", type=Path, default=None, metavar="EGO.pt",
                   help="mini-drivor: a trained ego-mlp checkpoint, frozen as the planner's ego-status path; the "
                        "image decoder starts at zero and learns the correction on top of it (default: a small "
                        "MLP trained with the rest)")
    p.add_argument("--val-fraction", type=_fraction, default=d.val_fraction,
                   help="hold out this fraction of the logs for per-epoch ADE/FDE (default 0: train on all)")
    p.add_argument("--frame-interval", type=positive_int, default=d.frame_interval,
                   help=f"a scene every K frames (default {d.frame_interval})")
    p.add_argument("--scene-filter", default=d.scene_filter, help=SPEC_HELP)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR/last.pt")
    p.add_argument("--stop-after", type=positive_int, default=None, help="run at most this many epochs now")
    p.add_argument("--device", choices=DEVICES, default=d.device, help="default: cuda when available")
    add_threads_argument(p, d.threads)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def add_plan_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--planner", required=True,
                   help="a planner checkpoint (train-planner's P.pt) or the built-in constant-velocity")
    p.add_argument("--data", required=True, type=Path, help="data root")
    p.add_argument("--split", required=True, help="split to plan, e.g. navtest")
    p.add_argument("--out", required=True, type=Path, help="PLANS.npz: tokens (S,), trajectories (S, 1, 8, 3)")
    p.add_argument("--batch-size", type=positive_int, default=PlanOptions.batch_size)
    p.add_argument("--frame-interval", type=positive_int, default=PlanOptions.frame_interval,
                   help=f"a scene every K frames (default {PlanOptions.frame_interval})")
    p.add_argument("--scene-filter", default=PlanOptions.scene_filter, help=SPEC_HELP)
    p.add_argument("--device", choices=DEVICES, default=PlanOptions.device)
    add_threads_argument(p, PlanOptions.threads, training=False)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def add_cache_tokens_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--data", required=True, type=Path, help="data root the dataset was built from")
    p.add_argument("--split", required=True, help="the dataset's split")
    p.add_argument("--encoder", required=True, type=Path,
                   help="a mini-drivor planner checkpoint (or an encoder file) whose frozen encoder makes the tokens")
    p.add_argument("--out", required=True, type=Path, help="the verification dataset folder (DS)")
    p.add_argument("--device", choices=DEVICES, default=CacheTokensOptions.device)
    add_threads_argument(p, CacheTokensOptions.threads, training=False)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_parallel_arguments(p)
    return p


def add_train_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    d = TrainOptions
    p.add_argument("--dataset", required=True, type=Path, help="verification dataset folder with a token cache")
    p.add_argument("--config", default=d.config, choices=sorted(PRESETS), help=f"DriveVer preset (default {d.config})")
    p.add_argument("--out", required=True, type=Path, help="the DriveVer checkpoint to write (V.pt)")
    p.add_argument("--encoder", type=Path, default=d.encoder,
                   help="which token cache: the encoder (P.pt) that made it (default: the dataset's only cache)")
    p.add_argument("--target", choices=REFINE_TARGETS, default=d.target,
                   help=f"refinement target: unit direction (cosine loss) or residual (L1) (default {d.target})")
    p.add_argument("--epochs", type=positive_int, default=d.epochs, help=f"default {d.epochs}")
    p.add_argument("--batch-size", type=positive_int, default=d.batch_size,
                   help=f"global batch (default {d.batch_size})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"AdamW peak learning rate (default {d.lr})")
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--lam", type=float, default=d.lam, help=f"L = lam L_dir + (1 - lam) L_conf (default {d.lam})")
    p.add_argument("--warmup", type=_fraction, default=d.warmup,
                   help=f"fraction of the steps with a linear learning-rate warm-up (default {d.warmup})")
    p.add_argument("--grad-clip", type=float, default=d.grad_clip,
                   help=f"clip the global gradient norm to this (0 = no clipping; default {d.grad_clip})")
    p.add_argument("--val-fraction", type=_fraction, default=d.val_fraction,
                   help=f"fraction of the logs held out for per-epoch AUROC / accuracy / cosine (default "
                        f"{d.val_fraction})")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--run-dir", type=Path, default=None, help="per-epoch checkpoint + metrics.csv (default OUT.run)")
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR/last.pt")
    p.add_argument("--stop-after", type=positive_int, default=None, help="run at most this many epochs now")
    p.add_argument("--device", choices=DEVICES, default=d.device, help="default: cuda when available")
    add_threads_argument(p, d.threads)
    return p


COMMAND_TRAIN_PLANNER = Command("train-planner",
                                "train a base planner (ego-mlp or mini-drivor) by imitation on a split",
                                add_train_planner_arguments, TrainPlannerOptions, _stage("train_planner"))
COMMAND_PLAN = Command("plan", "run a base planner on every scene of a split -> PLANS.npz", add_plan_arguments,
                       PlanOptions, _stage("plan"))
COMMAND_CACHE_TOKENS = Command("cache-tokens",
                               "encode every dataset scene once with a frozen encoder (the token cache)",
                               add_cache_tokens_arguments, CacheTokensOptions, _stage("cache_tokens"))
COMMAND_TRAIN = Command("train", "train DriveVer on a verification dataset and its token cache", add_train_arguments,
                        TrainOptions, _stage("train_verifier"))
COMMANDS: tuple[Command, ...] = (COMMAND_TRAIN_PLANNER, COMMAND_PLAN, COMMAND_CACHE_TOKENS, COMMAND_TRAIN)

# `main_<cmd>(args) -> exit status`, as evaluation/pipeline.py calls them
main_train_planner, main_plan, main_cache_tokens, main_train = COMMANDS
