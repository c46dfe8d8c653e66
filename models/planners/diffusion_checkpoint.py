"""mini-diffusion checkpoints: {"format", "config", "model", **extra}, atomic, weights-only, the planner
checkpoints' pattern (models.planners.checkpoint). The weights include the frozen encoder and the anchors, so a
checkpoint plans from camera images alone; `encoder_checksum` records which mini-drivor encoder it froze."""
from __future__ import annotations

import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from models.checkpoint import load_state_dict_checked
from models.planners.checkpoint import _atomic_save, _load, encoder_checksum
from models.planners.diffusion_config import DiffusionConfig
from models.planners.diffusion_net import MiniDiffusion

DIFFUSION_FORMAT = "drivever-diffusion-planner/1"
_RESERVED = ("format", "config", "model")


def save_diffusion(path: str | os.PathLike, model: MiniDiffusion, **extra: Any) -> Path:
    """Write the planner's config + weights (+ extra, e.g. the epoch loop's state); records the encoder checksum."""
    clash = sorted(set(extra) & set(_RESERVED))
    if clash:
        raise ValueError(f"extra keys {clash} are reserved")
    extra.setdefault("encoder_checksum", encoder_checksum(model.encoder))
    return _atomic_save({"format": DIFFUSION_FORMAT, "config": model.dc.to_dict(), "model": model.state_dict(),
                         **extra}, path)


@dataclass
class DiffusionCheckpoint:
    model: MiniDiffusion
    config: DiffusionConfig
    extra: dict[str, Any]


def load_diffusion(path: str | os.PathLike) -> DiffusionCheckpoint:
    """A mini-diffusion checkpoint, its model in eval mode with the encoder frozen; torch's global RNG is left as
    it was."""
    payload = _load(path, DIFFUSION_FORMAT)
    dc = DiffusionConfig.from_dict(payload["config"])
    with torch.random.fork_rng(devices=[]):  # the init the weights replace does not consume the caller's RNG
        model = MiniDiffusion(dc)
    load_state_dict_checked(model, payload["model"], str(path))
    model.eval().encoder.requires_grad_(False)
    extra = {k: v for k, v in payload.items() if k not in _RESERVED}
    if extra.get("encoder_checksum") not in (None, encoder_checksum(model.encoder)):
        raise ValueError(f"{path}: stored encoder checksum {extra['encoder_checksum']} does not match its weights")
    return DiffusionCheckpoint(model, dc, extra)


def is_diffusion_checkpoint(path: str | os.PathLike) -> bool:
    """Whether `path` is a mini-diffusion checkpoint (for callers that accept any planner file)."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError):  # not a (weights-only) torch file
        return False
    return isinstance(payload, dict) and payload.get("format") == DIFFUSION_FORMAT
