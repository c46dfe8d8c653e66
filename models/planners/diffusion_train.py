"""Train mini-diffusion: DiffusionDrive's truncated-diffusion planner over k-means anchors, on the frozen encoder
of a trained mini-drivor.

Why the frozen encoder and cached tokens (rather than training a camera encoder with it): mini-drivor's encoder
already is the project's scene encoder (DriveVer's, frozen), so the diffusion planner sees exactly what DriveVer
sees, and training only the denoiser on each scene's tokens, computed once (or read from the verification
dataset's token cache of the same encoder), costs what training DriveVer's heads on cached tokens costs: no ViT in
the loop (on the quickstart-size world, 211 scenes x 100 epochs: 41 s on one CPU thread, 3.5 s of it encoding;
mini-drivor's 30 epochs there took 327 CPU seconds). The
comparison the issue asks for (selecting among a planner's candidates versus refining one) is about the
decoder, not about a better encoder. Training draws each sample's timestep t in [0, train_t_max) and its noise
from torch's global generator, on the CPU, seeded by the options' seed and checkpointed with the epoch loop's
state (so a resumed run continues the same draws); planning uses per-scene generators (diffusion_plan).
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.ddp import DistContext, unwrap
from models.epoch_loop import EpochTask, run_epochs, to_device
from models.planners.diffusion_loss import diffusion_loss
from models.planners.mode_metrics import final_pose_coverage, min_final_error


@dataclass(frozen=True)
class DiffusionTrainOptions:
    """mini-diffusion's loop: AdamW peak `lr` after a linear warm-up over `warmup` of the steps, cosine to 0;
    gradients clipped to norm `grad_clip` (0: none); epoch e is shuffled with seed + e. No defaults: the stage's
    loop flags are their home (`drivever train-planner`), the benchmark's recipe is
    models/planners/diffusion_recipe.DIFFUSION_RECIPE."""

    epochs: int
    batch_size: int  # scenes per step (global batch)
    lr: float
    weight_decay: float
    seed: int
    warmup: float
    grad_clip: float

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch_size must be >= 1, got {self.epochs}, {self.batch_size}")
        if not self.lr > 0 or not self.weight_decay >= 0:
            raise ValueError(f"need lr > 0 and weight_decay >= 0, got {self.lr}, {self.weight_decay}")
        if not 0.0 <= self.warmup < 1.0:
            raise ValueError(f"warmup must be a fraction of the steps in [0, 1), got {self.warmup}")
        if not self.grad_clip >= 0.0:
            raise ValueError(f"grad_clip must be a gradient norm >= 0 (0 = no clipping), got {self.grad_clip}")


def step_loss(model: torch.nn.Module, b: dict, ctx: DistContext | None = None) -> dict[str, torch.Tensor]:
    """{"loss", "cls", "reg"} of one batch: its anchors noised at random t in [0, train_t_max), denoised; rescaled
    under DDP so that the averaged gradient is the global batch's."""
    net = unwrap(model)
    dc = net.dc
    n = b["target"].shape[0]
    device = b["target"].device
    t = torch.randint(0, dc.train_t_max, (n,))
    noise = torch.randn((n, dc.n_anchors, 8, 2))
    regs, logits = model(b["scene"], b["ego_status"], b["command"], t.to(device), noise.to(device))
    terms = diffusion_loss(regs, logits, net.anchors[..., :2], b["target"], cls_weight=dc.cls_weight,
                           reg_weight=dc.reg_weight, alpha=dc.focal_alpha, gamma=dc.focal_gamma)
    if ctx is not None and ctx.distributed:
        w = ctx.mean_weight(n)
        terms = {k: v * w for k, v in terms.items()}
    return terms


@torch.no_grad()
def evaluate_diffusion(model, data, seed: int, batch_size: int = 64) -> dict[str, float]:
    """Scene means on held-out data, sampled as `plan` samples (seeded per scene): the top mode's ADE and FDE [m],
    the nearest mode's final error, and the fraction of scenes with a mode ending within 2 m of the human."""
    from models.planners.diffusion_plan import sample_batch

    model.eval()
    device = next(model.parameters()).device
    modes, scores = [], []
    for start in range(0, len(data), batch_size):
        idx = torch.arange(start, min(start + batch_size, len(data)))
        b = to_device(data.batch(idx), device)
        m, s = sample_batch(model, b["scene"], b["ego_status"], b["command"], data.tokens[start:start + len(idx)],
                            seed)
        modes.append(m.cpu().numpy())
        scores.append(s.cpu().numpy())
    modes, scores = np.concatenate(modes), np.concatenate(scores)
    human = data.target.numpy()
    top = modes[np.arange(len(modes)), scores.argmax(1)]
    d = np.linalg.norm(top[..., :2] - human[..., :2], axis=-1)
    return {"ade": float(d.mean()), "fde": float(d[:, -1].mean()), "min_fde": float(min_final_error(modes, human).mean()),
            "cover2m": final_pose_coverage(modes, human, 2.0)}


@dataclass(frozen=True)
class TrainResult:
    """The checkpoint written (None when the run stopped before its last epoch), every epoch's metrics, and the
    seconds spent getting the scene tokens and training."""

    checkpoint: Path | None
    rows: list[dict]
    encode_seconds: float
    train_seconds: float


def train_mini_diffusion(data_root: str | os.PathLike, split: str, encoder: str | os.PathLike,
                         anchors: str | os.PathLike, out: str | os.PathLike, *, options: DiffusionTrainOptions,
                         scene_tokens: tuple[str, ...] | None, frame_interval: int, val_fraction: float,
                         run_dir: str | os.PathLike | None = None, token_cache: str | os.PathLike | None = None,
                         config: dict[str, Any] | None = None, resume: bool = False, stop_after: int | None = None,
                         progress: bool = True, log=print, ctx: DistContext | None = None,
                         threads=None) -> TrainResult:
    """Train mini-diffusion on `split` (its `scene_tokens` if given) of `data_root`; write checkpoint `out`.

    encoder: a mini-drivor planner checkpoint (or an encoder file), frozen; anchors: a `drivever anchors` file.
    token_cache: a verification dataset folder whose token cache of this encoder supplies the scenes it holds
    (the others are encoded here). config: DiffusionConfig fields to change. val_fraction of the logs are held
    out (per-epoch val_ade/val_fde/val_min_fde/val_cover2m). run_dir: per-epoch checkpoint + metrics.csv
    (default OUT.run). resume / stop_after: as the other trainers. ctx: the device and, under torchrun, the
    process group (models.ddp.init_distributed; default: this process on the CPU)."""
    from dataset.token_cache import TokenCache
    from models.planners.anchors import read_anchors
    from models.planners.checkpoint import load_encoder
    from models.planners.data import split_by_log
    from models.planners.diffusion_checkpoint import load_diffusion, save_diffusion
    from models.planners.diffusion_config import DIFFUSION_KIND, DiffusionConfig
    from models.planners.diffusion_data import load_diffusion_data
    from models.planners.diffusion_net import MiniDiffusion

    ctx = ctx or DistContext()
    anchor_set = read_anchors(anchors)  # checked before anything loads
    enc, checksum = load_encoder(encoder)
    dc = replace(DiffusionConfig(model=enc.cfg, n_anchors=anchor_set.k), **(config or {}))
    torch.manual_seed(options.seed)
    model = MiniDiffusion(dc)
    model.encoder.load_state_dict(enc.state_dict())
    model.set_anchors(torch.from_numpy(anchor_set.anchors))
    t0 = time.time()
    cached = TokenCache(token_cache, checksum) if token_cache is not None else None
    data = load_diffusion_data(model.to(ctx.device), data_root, split, scene_tokens=scene_tokens,
                               frame_interval=frame_interval, device=str(ctx.device),
                               progress=progress and ctx.is_main, cached=cached)
    encode_seconds = time.time() - t0
    is_val, val_logs = split_by_log(data.log_names, val_fraction, options.seed)
    train_data, val_data = data.subset(~is_val), (data.subset(is_val) if is_val.any() else None)
    log(f"{split}: {len(train_data)} training scenes, {0 if val_data is None else len(val_data)} held out "
        f"({len(val_logs)} logs); scene tokens in {encode_seconds:.1f} s"
        + (f" ({sum(t in cached for t in data.tokens)} from {token_cache})" if cached is not None else ""))
    task = EpochTask(loss=lambda net, b, c: (step_loss(net, b, c), b["target"].shape[0]), save=save_diffusion,
                     load=load_diffusion, config=dc,
                     evaluate=None if val_data is None else (lambda m: evaluate_diffusion(m, val_data, options.seed)))
    params = [p for n, p in model.named_parameters() if not n.startswith("encoder.")]
    run_dir = Path(run_dir) if run_dir is not None else Path(str(out) + ".run")
    t1 = time.time()
    rows = run_epochs(task, model, params, train_data, run_dir, options, resume=resume, stop_after=stop_after,
                      log=log, ctx=ctx, threads=threads)
    train_seconds = time.time() - t1
    written = None
    if ctx.is_main and rows and rows[-1]["epoch"] == options.epochs - 1:
        written = save_diffusion(out, model.cpu(), metrics=rows, options=asdict(options), val_logs=val_logs,
                                 data=str(data_root), split=split, anchors=str(anchors),
                                 anchors_meta=anchor_set.meta, encoder=str(encoder))
        log(f"wrote {out} ({DIFFUSION_KIND}, {anchor_set.k} anchors, "
            f"{sum(p.numel() for p in params)} trained parameters, {train_seconds:.1f} s training)")
    return TrainResult(written, rows, encode_seconds, train_seconds)


def train_diffusion_planner(*, data: str | os.PathLike, split: str, encoder: str | os.PathLike,
                            anchors: str | os.PathLike, token_cache: str | os.PathLike | None, out: str | os.PathLike,
                            run_dir: str | os.PathLike, loop: DiffusionTrainOptions, val_fraction: float,
                            frame_interval: int, scene_filter: str, resume: bool, stop_after: int | None,
                            device: str | None, threads: int, progress: bool) -> list[dict]:
    """`drivever train-planner --planner mini-diffusion`: `train_mini_diffusion` on the (filtered) scenes of `split`,
    alone or under torchrun (models.ddp; rank 0 alone writes and prints), with torch's threads following
    `threads` (parallel.threads: 0 = the machine's load). Returns the metric rows."""
    from models.ddp import init_distributed, shutdown
    from parallel.threads import ThreadGovernor
    from scenes.scene_filters import resolve_scene_filter

    ctx = init_distributed(device)
    log = print if ctx.is_main else (lambda *a, **k: None)
    try:
        scenes = resolve_scene_filter(data, split, scene_filter)
        log(scenes.describe())
        governor = ThreadGovernor(threads, log=log if ctx.is_main else None)
        res = train_mini_diffusion(data, split, encoder, anchors, out, options=loop, scene_tokens=scenes.tokens,
                                   frame_interval=frame_interval, val_fraction=val_fraction, run_dir=run_dir,
                                   token_cache=token_cache, resume=resume, stop_after=stop_after,
                                   progress=progress, log=log, ctx=ctx, threads=governor)
        if ctx.is_main and res.checkpoint is None:
            log(f"stopped after epoch {res.rows[-1]['epoch'] if res.rows else '-'}; continue with --resume")
        return res.rows
    finally:
        shutdown(ctx)
