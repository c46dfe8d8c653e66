"""The one epoch loop of both trainers (DriveVer and the base planners): AdamW with a cosine schedule, data-parallel
through models.ddp, a non-finite check, an atomic resumable checkpoint and metrics.csv after every epoch.

What differs between the trainers is passed in as an `EpochTask`: the step loss, the validation metrics and how
a checkpoint is written and read back.
"""
from __future__ import annotations

import csv
import io
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import torch

from models.checkpoint import resume_state
from models.ddp import DistContext, epoch_indices, local_batch_size
from scenes.atomic import atomic_open

CHECKPOINT_NAME = "last.pt"
METRICS_NAME = "metrics.csv"


@dataclass(frozen=True)
class EpochTask:
    """One trainer's parts of the loop.

    loss(net, batch, ctx) -> ({"loss": total, other terms...}, scenes in the batch): the step loss (the first
    entry is minimised; every entry is logged as train_<name>); with a distributed ctx, already rescaled so that
    DDP's averaged gradient is the global batch's.
    evaluate(model) -> {name: value}: validation metrics, logged as val_<name> (None: no validation).
    save(path, model, **extra): write a checkpoint; load(path): read one back (with .config/.model/.extra).
    config: the model's config, which a resumed checkpoint must match.
    """

    loss: Callable[[torch.nn.Module, dict, DistContext], tuple[dict[str, torch.Tensor], int]]
    save: Callable[..., Any]
    load: Callable[[Path], Any]
    config: Any
    evaluate: Callable[[torch.nn.Module], dict[str, float]] | None = None


def cosine_lr(step: int, total: int, peak: float, warmup: int = 0) -> float:
    """Linear from peak / warmup at step 0 to peak at step warmup - 1, then peak * 0.5 * (1 + cos(pi * s / n)) with s
    the steps since the warm-up and n = total - warmup: from peak to 0 at step total."""
    if step < warmup:
        return peak * (step + 1) / warmup
    return peak * 0.5 * (1.0 + math.cos(math.pi * min(step - warmup, total - warmup) / (total - warmup)))


def to_device(b: dict, device: torch.device) -> dict:
    return {k: None if v is None else v.to(device, non_blocking=True) for k, v in b.items()}


def run_epochs(task: EpochTask, model: torch.nn.Module, params: list[torch.nn.Parameter], data, out_dir,
               options, *, resume: bool = False, stop_after: int | None = None, log=print,
               ctx: DistContext | None = None, extra: dict | None = None, threads=None) -> list[dict]:
    """Train `params` of `model` on `data` (len() and batch(indices) -> dict of tensors) for options.epochs.

    options: a loop options dataclass (epochs, batch_size, lr, weight_decay, seed; stored in the checkpoint).
    resume: continue from out_dir/last.pt (same config and options required), the schedule at the next step.
    stop_after: at most this many epochs in this call. ctx: every rank passes the full data and takes its share
    of each global batch; rank 0 alone writes files and logs. extra: more checkpoint entries. threads: a
    parallel.threads.ThreadGovernor, ticked every step (its count is logged per epoch as `threads`).
    Returns the metric rows of every epoch so far.
    """
    ctx = ctx or DistContext()
    out_dir = Path(out_dir)
    if ctx.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / CHECKPOINT_NAME
    start_epoch, rows, state = 0, [], None
    if resume:
        start_epoch, rows, state = resume_state(task.load(ckpt_path), ckpt_path, model, task.config, options)
    model.to(ctx.device)
    net = ctx.wrap(model)
    opt = torch.optim.AdamW(params, lr=options.lr, weight_decay=options.weight_decay)
    if state is not None:
        opt.load_state_dict(state)
    local_bs = local_batch_size(options.batch_size, ctx)
    steps_per_epoch = math.ceil(len(epoch_indices(len(data), 0, options.seed, ctx)) / local_bs)  # same on all ranks
    total = options.epochs * steps_per_epoch
    warmup = min(int(round(options.warmup * total)), total - 1)
    end_epoch = options.epochs if stop_after is None else min(options.epochs, start_epoch + stop_after)
    lr = options.lr
    for epoch in range(start_epoch, end_epoch):
        net.train()
        t0 = time.time()
        order = epoch_indices(len(data), epoch, options.seed, ctx)  # one process: randperm(seed + epoch)
        sums, count = None, 0
        for i in range(steps_per_epoch):
            if threads is not None:
                threads.tick()
            lr = cosine_lr(epoch * steps_per_epoch + i, total, options.lr, warmup)
            for g in opt.param_groups:
                g["lr"] = lr
            terms, n = task.loss(net, to_device(data.batch(order[i * local_bs:(i + 1) * local_bs]), ctx.device), ctx)
            if not torch.isfinite(terms["loss"]):
                raise FloatingPointError(f"non-finite loss at epoch {epoch} step {i}")
            opt.zero_grad(set_to_none=True)
            terms["loss"].backward()
            if options.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, options.grad_clip)
            opt.step()
            count += n
            sums = dict.fromkeys(terms, 0.0) if sums is None else sums
            for k, v in terms.items():
                sums[k] += v.item() * n
        if ctx.distributed:  # sum_r (rescaled local loss) * n_local = global step loss * global step size
            *agg, count = ctx.all_sum([*sums.values(), count])
            sums = dict(zip(sums, agg))
        row = {"epoch": epoch, "lr": lr, **{f"train_{k}": v / count for k, v in sums.items()}}
        if ctx.is_main:
            if task.evaluate is not None:
                row.update({f"val_{k}": v for k, v in task.evaluate(model).items()})
            row["seconds"] = time.time() - t0
            row["threads"] = torch.get_num_threads()
            rows.append(row)
            task.save(ckpt_path, model, optimizer=opt.state_dict(), epoch=epoch, metrics=rows,
                      options=asdict(options), rng=torch.get_rng_state(), world_size=ctx.world_size,
                      **(extra or {}))
            write_metrics_csv(out_dir / METRICS_NAME, rows)
            log(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        ctx.barrier()
    return rows


def write_metrics_csv(path: str | os.PathLike, rows: list[dict]) -> None:
    """One row per epoch, columns of the first row, written atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    with atomic_open(path, "w", newline="") as f:
        f.write(buf.getvalue())
