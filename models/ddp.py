"""Data-parallel training through `torchrun`: one process per device, gloo on CPU, nccl on GPU.

The same training code runs alone (no torchrun: world size 1, nothing is initialised) or under
`torchrun --nproc_per_node N [--nnodes M ...] -m drivever.cli train ...` (or `train-planner`).

How a data-parallel step stays equal to a single-process step on the same global batch:
- every rank draws the epoch's order from the same generator (seed + epoch), as `DistributedSampler` does, and
  takes every `world_size`-th entry, so the union of the ranks' step-i batches is the single-process step-i batch
  (the global `batch_size` must be a multiple of the world size; the sampler pads the last one by repeating
  the epoch's first samples, which only a non-divisible dataset size notices);
- a loss that is a mean over the batch (or over masked entries) is rescaled by `local_count * world / global_count`
  before DDP averages the gradients, so the average is the mean over the global batch even when the ranks hold
  different numbers of counted entries;
- only rank 0 writes checkpoints and metric files; every rank reads the checkpoint on resume.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import torch
import torch.distributed as dist
from torch.utils.data.distributed import DistributedSampler


@dataclass
class DistContext:
    """Where this process sits in the job; a single process is rank 0 of 1."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None  # None: not distributed
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        """DistributedDataParallel around model (already on self.device); the model itself when alone."""
        if not self.distributed:
            return model
        from torch.nn.parallel import DistributedDataParallel

        ids = [self.device.index] if self.device.type == "cuda" else None
        return DistributedDataParallel(model, device_ids=ids)

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    def all_sum(self, values: list[float]) -> list[float]:
        """Element-wise sum of a list of numbers over all ranks (float64)."""
        if not self.distributed:
            return [float(v) for v in values]
        t = torch.tensor(values, dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return t.cpu().tolist()

    def mean_weight(self, local_count: torch.Tensor | float) -> torch.Tensor | float:
        """Factor that turns a local mean over `local_count` entries into this rank's share of the global mean.

        DDP averages gradients over ranks; local_mean * local_count * world / global_count averaged over ranks is
        sum / global_count, the single-process mean. 1.0 when not distributed.
        """
        if not self.distributed:
            return 1.0
        c = torch.as_tensor(local_count, dtype=torch.float64, device=self.device).reshape(1).clone()
        total = c.clone()
        dist.all_reduce(total)
        return float(c.item() * self.world_size / max(total.item(), 1.0))


def init_distributed(device: str | None = None) -> DistContext:
    """Initialise the process group from torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_*).

    Without torchrun (WORLD_SIZE unset or 1) nothing is initialised. `device`: "cpu", "cuda" or None (cuda when
    available). The backend is nccl on cuda and gloo on cpu; each rank takes GPU LOCAL_RANK.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() if device is None else device.startswith("cuda")
    if use_cuda and not torch.cuda.is_available():
        raise ValueError("--device cuda was asked for but no GPU is available")
    dev = torch.device("cuda", local_rank % max(torch.cuda.device_count(), 1)) if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    if world <= 1:
        return DistContext(device=dev)
    backend = "nccl" if use_cuda else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=local_rank,
                       backend=backend, device=dev)


def context_from_group() -> DistContext:
    """The context of an already initialised process group (tests spawn processes themselves)."""
    if not dist.is_available() or not dist.is_initialized():
        return DistContext()
    return DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=dist.get_rank(),
                       backend=dist.get_backend())


def shutdown(ctx: DistContext) -> None:
    if ctx.distributed and dist.is_initialized():
        dist.destroy_process_group()


def epoch_indices(n: int, epoch: int, seed: int, ctx: DistContext) -> torch.Tensor:
    """This rank's sample indices for one epoch (DistributedSampler, shuffled by seed + epoch).

    With one process this is exactly torch.randperm(n, generator=Generator().manual_seed(seed + epoch)).
    """
    sampler = DistributedSampler(range(n), num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=seed,
                                 drop_last=False)
    sampler.set_epoch(epoch)
    return torch.tensor(list(iter(sampler)), dtype=torch.long)


def local_batch_size(global_batch: int, ctx: DistContext) -> int:
    """Per-rank batch of a global batch; the global batch must be a multiple of the world size."""
    if global_batch % ctx.world_size:
        raise ValueError(f"batch_size {global_batch} is not a multiple of the world size {ctx.world_size}")
    return global_batch // ctx.world_size


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") and isinstance(model.module, torch.nn.Module) else model
