"""Imitation training of ego-mlp and mini-drivor on the shared epoch loop (models.epoch_loop): AdamW + cosine,
atomic resumable checkpoints, data-parallel through models.ddp (the same loop runs alone or under torchrun)."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from models.ddp import DistContext, unwrap
from models.epoch_loop import EpochTask, run_epochs, to_device
from models.options import PlannerTrainOptions
from models.planners.checkpoint import load_planner, save_planner
from models.planners.data import PlannerData
from models.planners.nets import imitation_loss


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
