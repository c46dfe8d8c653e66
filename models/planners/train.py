"""Imitation training of ego-mlp and mini-drivor on the shared epoch loop (models.epoch_loop): AdamW + cosine,
atomic resumable checkpoints, data-parallel through models.ddp (the same loop runs alone or under torchrun).

`train_planner` is the whole run on a split (what `drivever train-planner` does); `fit_planner` the loop itself."""
from __future__ import annotations

import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from models.ddp import DistContext, init_distributed, shutdown, unwrap
from models.encoder import SceneEncoder
from models.epoch_loop import EpochTask, run_epochs, to_device
from models.options import PlannerTrainOptions
from models.planners.checkpoint import load_planner, save_planner
from models.planners.config import planner_config
from models.planners.data import PlannerData, load_planner_data, split_by_log
from models.planners.nets import build_planner, imitation_loss
from models.pretrained import load_encoder_weights
from parallel.threads import ThreadGovernor
from scenes.scene_filters import resolve_scene_filter


def planner_loss(model: torch.nn.Module, b: dict, ctx: DistContext | None = None,
                 kind: str = "l1") -> dict[str, torch.Tensor]:
    """{"loss", "l1", "bev"}: the `kind` imitation loss (+ bev_weight x BCE of the BEV head), means over the batch,
    and the L1 (reported whichever loss trains); rescaled under DDP so the averaged gradient is the global batch's."""
    net = unwrap(model)
    pred, bev = model(b["ego_status"], b["command"], b["images"] if net.uses_images else None)
    l1 = imitation_loss(pred, b["target"], net.traj_scale)
    total = l1 if kind == "l1" else imitation_loss(pred, b["target"], net.traj_scale, kind)
    bev_loss = torch.zeros((), device=l1.device)
    if bev is not None:
        if b["bev"] is None:
            raise ValueError("the planner has a BEV head but the data has no BEV targets (load them with_bev)")
        bev_loss = F.binary_cross_entropy_with_logits(bev, b["bev"])
        total = total + net.pc.bev_weight * bev_loss
    if ctx is not None and ctx.distributed:
        w = ctx.mean_weight(b["target"].shape[0])
        total, l1, bev_loss = total * w, l1 * w, bev_loss * w
    return {"loss": total, "l1": l1, "bev": bev_loss}


@torch.no_grad()
def evaluate_planner(model: torch.nn.Module, data: PlannerData, batch_size: int = 32) -> dict[str, float]:
    """Scene means of the L1 loss, ADE and FDE [m] (xy displacement to the human future)."""
    model.eval()
    device = next(model.parameters()).device
    sums = {"l1": 0.0, "ade": 0.0, "fde": 0.0}
    for start in range(0, len(data), batch_size):
        b = to_device(data.batch(torch.arange(start, min(start + batch_size, len(data)))), device)
        pred, _ = model(b["ego_status"], b["command"], b["images"] if model.uses_images else None)
        n = pred.shape[0]
        d = torch.linalg.norm(pred[..., :2] - b["target"][..., :2], dim=-1)  # (B, 8)
        sums["l1"] += imitation_loss(pred, b["target"], model.traj_scale).item() * n
        sums["ade"] += d.mean(-1).sum().item()
        sums["fde"] += d[:, -1].sum().item()
    return {k: v / len(data) for k, v in sums.items()}


def fit_planner(model: torch.nn.Module, data: PlannerData, out_dir, options: PlannerTrainOptions = PlannerTrainOptions(),
                val_data: PlannerData | None = None, resume: bool = False, stop_after: int | None = None,
                log=print, ctx: DistContext | None = None, threads=None) -> list[dict]:
    """Train every parameter; out_dir/last.pt (a planner checkpoint + optimiser, RNG, epoch) and metrics.csv after
    each epoch, written by rank 0. resume: continue from out_dir/last.pt (same config and options required), with
    the cosine schedule continuing at the next step. stop_after: at most this many epochs in this call."""
    task = EpochTask(loss=lambda net, b, ctx: (planner_loss(net, b, ctx, options.loss), b["target"].shape[0]),
                     save=save_planner, load=load_planner, config=model.pc,
                     evaluate=None if val_data is None else (lambda m: evaluate_planner(m, val_data)))
    return run_epochs(task, model, list(model.parameters()), data, out_dir, options, resume=resume,
                      stop_after=stop_after, log=log, ctx=ctx, threads=threads)


def train_planner(*, data: str | os.PathLike, split: str, planner: str, config: str, out: str | os.PathLike,
                  run_dir: str | os.PathLike, loop: PlannerTrainOptions, bev_weight: float, head_init_std: float,
                  ego_prior: str | os.PathLike | None, init_encoder: str | os.PathLike | None, allow_partial: bool,
                  val_fraction: float, frame_interval: int, scene_filter: str, resume: bool, stop_after: int | None,
                  device: str | None, threads: int, progress: bool) -> list[dict]:
    """Imitate the human on the (filtered) scenes of `split`: hold out `val_fraction` of the logs, train `planner`
    of size `config` with `loop` (per-epoch checkpoint and metrics.csv in `run_dir`), and write the planner
    checkpoint `out` once the last epoch is done. Returns the metric rows.

    mini-drivor only: `bev_weight` (its BEV loss), `ego_prior` (a trained ego-mlp checkpoint, frozen as its
    ego-status path, its head's last layer starting at std `head_init_std`), `init_encoder` (pretrained weights its
    encoder starts from: a DrivoR checkpoint or DINOv2, models.pretrained; a partial load refused unless
    `allow_partial`; recorded in the checkpoint as `encoder_weights`). Runs alone or under torchrun
    (models.ddp); rank 0 alone writes and prints. `threads`: parallel.threads (0 = follow the machine's load)."""
    ctx = init_distributed(device)
    log = print if ctx.is_main else (lambda *a, **k: None)
    try:
        pc = planner_config(planner, config)
        if pc.kind == "mini-drivor":
            pc = replace(pc, bev_weight=bev_weight, head_init_std=head_init_std,
                         prior="mlp" if ego_prior is None else "ego-mlp")
        prior = None if ego_prior is None else load_planner(ego_prior)  # checked before the data loads
        if prior is not None and prior.config.kind != "ego-mlp":
            raise ValueError(f"--ego-prior {ego_prior} is a {prior.config.kind} planner; it must be an ego-mlp")
        if init_encoder is not None:  # checked before the data loads, on an encoder of the planner's config
            if pc.kind != "mini-drivor":
                raise ValueError(f"--init-encoder is for mini-drivor; {pc.kind} has no image encoder")
            load_encoder_weights(SceneEncoder(pc.model), init_encoder, allow_partial=allow_partial)
        images = pc.kind == "mini-drivor"
        t0 = time.time()
        scenes = resolve_scene_filter(data, split, scene_filter)
        log(scenes.describe())
        arrays = load_planner_data(data, split, pc.model, with_images=images, with_bev=images and pc.bev_weight > 0,
                                   frame_interval=frame_interval, progress=ctx.is_main and progress,
                                   scene_tokens=scenes.tokens)
        is_val, val_logs = split_by_log(arrays.log_names, val_fraction, loop.seed)
        train_data, val_data = arrays.subset(~is_val), (arrays.subset(is_val) if is_val.any() else None)
        log(f"{split}: {len(train_data)} training scenes, {0 if val_data is None else len(val_data)} held out "
            f"({len(val_logs)} logs); loaded in {time.time() - t0:.1f} s")
        torch.manual_seed(loop.seed)
        model = build_planner(pc)
        if prior is not None:
            model.load_ego_prior(prior.model)
            log(f"prior: the ego-mlp {ego_prior}, frozen")
        extra = {}
        if init_encoder is not None:
            weights = load_encoder_weights(model.encoder, init_encoder, allow_partial=allow_partial)
            log(f"encoder starts from {weights.describe()}")
            extra["encoder_weights"] = weights.to_dict()
        governor = ThreadGovernor(threads, log=log if ctx.is_main else None)
        rows = fit_planner(model, train_data, Path(run_dir), loop, val_data, resume=resume, stop_after=stop_after,
                           log=log, ctx=ctx, threads=governor)
        if ctx.is_main and rows and rows[-1]["epoch"] == loop.epochs - 1:
            save_planner(out, model.cpu(), metrics=rows, options=asdict(loop), val_logs=val_logs, data=str(data),
                         split=split, **extra)
            per_epoch = float(np.mean([r["seconds"] for r in rows]))
            log(f"wrote {out} ({pc.kind}, {sum(p.numel() for p in model.parameters())} parameters, "
                f"{per_epoch:.1f} s per epoch)")
        elif ctx.is_main:
            log(f"stopped after epoch {rows[-1]['epoch'] if rows else '-'}; continue with --resume")
        return rows
    finally:
        shutdown(ctx)
