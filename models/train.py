"""Train DriveVer's heads on cached scene tokens: AdamW + cosine schedule, atomic resumable checkpoints, alone or
data-parallel (models.ddp). `TrainData` holds, per scene,
  scene_tokens (S, 64, d) float, candidates (S, K, 8, 3), ego_status (S, 4), command (S,) int 0..3,
  p_gt (S, K) in {0, 1}, target (S, K, 8, 3) (u_gt for "direction", tau_gt - tau for "residual"),
  target_mask (S, K) bool (false where the target is undefined); optional valid (S, K) bool (padding).
The encoder stays frozen; the tokens must come from the model's encoder weights (models/verifier_training.py reads
them from a verification dataset's token cache: `drivever train`).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields

import torch

from models.checkpoint import load_checkpoint, save_checkpoint
from models.const import DEFAULT_THRESHOLD, N_POSES, POSE_DIM, STATUS_DIM
from models.ddp import DistContext, unwrap
from models.epoch_loop import EpochTask, run_epochs, to_device
from models.losses import LossTerms, verifier_loss
from models.options import VerifierTrainOptions
from models.verifier import DriveVer


@dataclass
class TrainData:
    scene_tokens: torch.Tensor
    candidates: torch.Tensor
    ego_status: torch.Tensor
    command: torch.Tensor
    p_gt: torch.Tensor
    target: torch.Tensor
    target_mask: torch.Tensor
    valid: torch.Tensor | None = None

    def __post_init__(self) -> None:
        s, k = self.p_gt.shape
        pose = (N_POSES, POSE_DIM)
        want = {"scene_tokens": (s, None, None), "candidates": (s, k, *pose), "ego_status": (s, STATUS_DIM),
                "command": (s,), "target": (s, k, *pose), "target_mask": (s, k), "valid": (s, k)}
        for name, shape in want.items():
            t = getattr(self, name)
            if t is None:
                continue
            if t.dim() != len(shape) or any(w is not None and w != g for w, g in zip(shape, t.shape)):
                raise ValueError(f"{name} has shape {tuple(t.shape)}, expected {shape} (None = any)")

    def __len__(self) -> int:
        return self.p_gt.shape[0]

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: None if v is None else v[idx] for k, v in out.items()}


def _loss(model: torch.nn.Module, b: dict, lam: float, ctx: DistContext | None = None):
    """Forward + loss of one batch. With a distributed ctx, each term is rescaled (DistContext.mean_weight) so that
    DDP's gradient average equals the single-process gradient of the global batch."""
    net = unwrap(model)
    out = model(b["scene_tokens"], b["candidates"], b["ego_status"], b["command"])
    terms = verifier_loss(out.logit, out.u, b["p_gt"], b["target"], b["target_mask"].bool(), b["valid"], lam=lam,
                          refine_target=net.cfg.refine_target, scale=net.trajectory_encoder.traj_scale)
    if ctx is not None and ctx.distributed:
        valid = torch.ones_like(b["p_gt"], dtype=torch.bool) if b["valid"] is None else b["valid"].bool()
        w_refine = ctx.mean_weight((b["target_mask"].bool() & valid).sum())
        w_conf = ctx.mean_weight(valid.sum())
        refine, conf = terms.refine * w_refine, terms.conf * w_conf
        terms = LossTerms(total=lam * refine + (1.0 - lam) * conf, refine=refine, conf=conf)
    return out, terms


@torch.no_grad()
def evaluate(model: DriveVer, data: TrainData, batch_size: int, lam: float,
             threshold: float = DEFAULT_THRESHOLD) -> dict[str, float]:
    """Mean losses, confidence accuracy at 0.5 (`acc`) and at `threshold` (`acc75`), mean cosine to the target
    (weighted by scenes), and the confidence AUROC over all valid candidates (`auroc`, NaN with one class)."""
    from sklearn.metrics import roc_auc_score

    model.eval()
    device = next(model.parameters()).device
    sums = {"loss": 0.0, "refine": 0.0, "conf": 0.0, "acc": 0.0, "acc75": 0.0, "cos": 0.0}
    all_p, all_y = [], []
    for start in range(0, len(data), batch_size):
        b = to_device(data.batch(torch.arange(start, min(start + batch_size, len(data)))), device)
        out, terms = _loss(model, b, lam)
        n = b["p_gt"].shape[0]
        valid = torch.ones_like(b["p_gt"], dtype=torch.bool) if b["valid"] is None else b["valid"]
        mask = b["target_mask"].bool() & valid
        cos = torch.nn.functional.cosine_similarity(out.u.flatten(-2), b["target"].flatten(-2).nan_to_num(), dim=-1)
        sums["loss"] += terms.total.item() * n
        sums["refine"] += terms.refine.item() * n
        sums["conf"] += terms.conf.item() * n
        sums["acc"] += ((out.p > 0.5) == (b["p_gt"] > 0.5))[valid].float().mean().item() * n
        sums["acc75"] += ((out.p > threshold) == (b["p_gt"] > 0.5))[valid].float().mean().item() * n
        sums["cos"] += (cos[mask].mean().item() if mask.any() else 0.0) * n
        all_p.append(out.p[valid].cpu())
        all_y.append(b["p_gt"][valid].cpu() > 0.5)
    res = {k: v / len(data) for k, v in sums.items()}
    y, p = torch.cat(all_y).numpy(), torch.cat(all_p).double().numpy()
    res["auroc"] = float(roc_auc_score(y, p)) if 0 < y.sum() < len(y) else math.nan
    return res


def train(model: DriveVer, data: TrainData, out_dir: str | os.PathLike,
          options: VerifierTrainOptions = VerifierTrainOptions(), val_data: TrainData | None = None,
          resume: bool = False, stop_after: int | None = None, log=print, ctx: DistContext | None = None,
          extra: dict | None = None, threads=None) -> list[dict]:
    """Train the non-frozen parameters (models.epoch_loop); write out_dir/last.pt every epoch and metrics.csv.

    With resume=True, continue from out_dir/last.pt (its model, optimiser, RNG and epoch replace `model`'s).
    stop_after: run at most this many epochs in this call (a time-limited job), then return; resume later.
    ctx: the data-parallel context (models.ddp); every rank passes the full data and takes its share of each
    global batch of `options.batch_size`; rank 0 alone writes files and logs. extra: more checkpoint entries.
    threads: a parallel.threads.ThreadGovernor that re-picks torch's thread count during training.
    Returns the metric rows of every epoch so far.
    """
    def step(net, b, ctx):
        _, terms = _loss(net, b, options.lam, ctx)
        return {"loss": terms.total, "refine": terms.refine, "conf": terms.conf}, b["p_gt"].shape[0]

    task = EpochTask(loss=step, save=save_checkpoint, load=load_checkpoint, config=model.cfg,
                     evaluate=None if val_data is None else
                     (lambda m: evaluate(m, val_data, options.batch_size, options.lam)))
    params = [p for p in model.parameters() if p.requires_grad]
    return run_epochs(task, model, params, data, out_dir, options, resume=resume, stop_after=stop_after, log=log,
                      ctx=ctx, extra=extra, threads=threads)
