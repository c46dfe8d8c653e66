"""Imitation training of ego-mlp and mini-drivor: AdamW + cosine, atomic resumable checkpoints, data-parallel
through models.ddp (the same loop runs alone or under torchrun)."""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from models.checkpoint import resume_state
from models.ddp import DistContext, epoch_indices, local_batch_size, unwrap
from models.planners.checkpoint import load_planner, save_planner
from models.planners.data import PlannerData
from models.planners.nets import imitation_loss
from models.train import _write_csv, cosine_lr

CHECKPOINT_NAME = "last.pt"
METRICS_NAME = "metrics.csv"


@dataclass(frozen=True)
class PlannerTrainOptions:
    epochs: int = 20
    batch_size: int = 16  # global batch (scenes per step, summed over ranks)
    lr: float = 1e-3  # AdamW peak; cosine to 0 over all steps
    weight_decay: float = 0.01
    seed: int = 0  # epoch e is shuffled with seed + e (DistributedSampler), so a resumed run sees the same order

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch_size must be >= 1, got {self.epochs}, {self.batch_size}")
        if not self.lr > 0 or self.weight_decay < 0:
            raise ValueError(f"need lr > 0 and weight_decay >= 0, got {self.lr}, {self.weight_decay}")


def _to(b: dict, device: torch.device) -> dict:
    return {k: None if v is None else v.to(device) for k, v in b.items()}


def planner_loss(model: torch.nn.Module, b: dict, ctx: DistContext | None = None) -> dict[str, torch.Tensor]:
    """{"total", "l1", "bev"}: L1 imitation (+ bev_weight x BCE of the BEV head), means over the batch; rescaled
    under DDP so the averaged gradient is the global batch's."""
    net = unwrap(model)
    pred, bev = model(b["ego_status"], b["command"], b["images"] if net.uses_images else None)
    l1 = imitation_loss(pred, b["target"], net.traj_scale)
    total = l1
    bev_loss = torch.zeros((), device=l1.device)
    if bev is not None:
        if b["bev"] is None:
            raise ValueError("the planner has a BEV head but the data has no BEV targets (load them with_bev)")
        bev_loss = F.binary_cross_entropy_with_logits(bev, b["bev"])
        total = l1 + net.pc.bev_weight * bev_loss
    if ctx is not None and ctx.distributed:
        w = ctx.mean_weight(b["target"].shape[0])
        total, l1, bev_loss = total * w, l1 * w, bev_loss * w
    return {"total": total, "l1": l1, "bev": bev_loss}


@torch.no_grad()
def evaluate_planner(model: torch.nn.Module, data: PlannerData, batch_size: int = 32) -> dict[str, float]:
    """Scene means of the L1 loss, ADE and FDE [m] (xy displacement to the human future)."""
    model.eval()
    device = next(model.parameters()).device
    sums = {"l1": 0.0, "ade": 0.0, "fde": 0.0}
    for start in range(0, len(data), batch_size):
        b = _to(data.batch(torch.arange(start, min(start + batch_size, len(data)))), device)
        pred, _ = model(b["ego_status"], b["command"], b["images"] if model.uses_images else None)
        n = pred.shape[0]
        d = torch.linalg.norm(pred[..., :2] - b["target"][..., :2], dim=-1)  # (B, 8)
        sums["l1"] += imitation_loss(pred, b["target"], model.traj_scale).item() * n
        sums["ade"] += d.mean(-1).sum().item()
        sums["fde"] += d[:, -1].sum().item()
    return {k: v / len(data) for k, v in sums.items()}


def train_planner(model: torch.nn.Module, data: PlannerData, out_dir, options: PlannerTrainOptions = PlannerTrainOptions(),
                  val_data: PlannerData | None = None, resume: bool = False, stop_after: int | None = None,
                  log=print, ctx: DistContext | None = None) -> list[dict]:
    """Train every parameter; out_dir/last.pt (a planner checkpoint + optimiser, RNG, epoch) and metrics.csv after
    each epoch, written by rank 0. resume: continue from out_dir/last.pt (same config and options required), with
    the cosine schedule continuing at the next step. stop_after: at most this many epochs in this call."""
    ctx = ctx or DistContext()
    out_dir = Path(out_dir)
    if ctx.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / CHECKPOINT_NAME
    start_epoch, rows, state = 0, [], None
    if resume:
        start_epoch, rows, state = resume_state(load_planner(ckpt_path), ckpt_path, model, model.pc, options)
    model.to(ctx.device)
    net = ctx.wrap(model)
    opt = torch.optim.AdamW(model.parameters(), lr=options.lr, weight_decay=options.weight_decay)
    if state is not None:
        opt.load_state_dict(state)
    local_bs = local_batch_size(options.batch_size, ctx)
    steps_per_epoch = math.ceil(len(epoch_indices(len(data), 0, options.seed, ctx)) / local_bs)
    total = options.epochs * steps_per_epoch
    end_epoch = options.epochs if stop_after is None else min(options.epochs, start_epoch + stop_after)
    lr = options.lr
    for epoch in range(start_epoch, end_epoch):
        net.train()
        t0 = time.time()
        order = epoch_indices(len(data), epoch, options.seed, ctx)
        sums, count = {"loss": 0.0, "l1": 0.0, "bev": 0.0}, 0
        for i in range(steps_per_epoch):
            lr = cosine_lr(epoch * steps_per_epoch + i, total, options.lr)
            for g in opt.param_groups:
                g["lr"] = lr
            b = _to(data.batch(order[i * local_bs:(i + 1) * local_bs]), ctx.device)
            terms = planner_loss(net, b, ctx)
            if not torch.isfinite(terms["total"]):
                raise FloatingPointError(f"non-finite loss at epoch {epoch} step {i}")
            opt.zero_grad(set_to_none=True)
            terms["total"].backward()
            opt.step()
            n = b["target"].shape[0]
            count += n
            for k, v in (("loss", terms["total"]), ("l1", terms["l1"]), ("bev", terms["bev"])):
                sums[k] += v.item() * n
        if ctx.distributed:
            *agg, count = ctx.all_sum([sums["loss"], sums["l1"], sums["bev"], count])
            sums = dict(zip(("loss", "l1", "bev"), agg))
        row = {"epoch": epoch, "lr": lr, **{f"train_{k}": v / count for k, v in sums.items()}}
        if ctx.is_main:
            if val_data is not None:
                row.update({f"val_{k}": v for k, v in evaluate_planner(model, val_data).items()})
            row["seconds"] = time.time() - t0
            rows.append(row)
            save_planner(ckpt_path, model, optimizer=opt.state_dict(), epoch=epoch, metrics=rows,
                         options=asdict(options), rng=torch.get_rng_state(), world_size=ctx.world_size)
            _write_csv(out_dir / METRICS_NAME, rows)
            log(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        ctx.barrier()
    return rows
