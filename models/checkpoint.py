"""Self-describing checkpoints: {"format", "config", "model", **extra}, written atomically, read weights-only."""
from __future__ import annotations

import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from scenes.atomic import atomic_open

from models.config import ModelConfig
from models.verifier import DriveVer

CHECKPOINT_FORMAT = "drivever-model/1"
_RESERVED = ("format", "config", "model")


@dataclass
class Checkpoint:
    model: DriveVer
    config: ModelConfig
    extra: dict[str, Any]  # whatever save_checkpoint got as **extra (optimiser state, epoch, metrics, ...)


def save_checkpoint(path: str | os.PathLike, model: DriveVer, config: ModelConfig | None = None,
                    **extra: Any) -> None:
    """Write model weights + config (+ extra) to path via a temp file and os.replace."""
    config = model.cfg if config is None else config
    if config != model.cfg:
        raise ValueError("config differs from the model's own config")
    clash = sorted(set(extra) & set(_RESERVED))
    if clash:
        raise ValueError(f"extra keys {clash} are reserved")
    payload = {"format": CHECKPOINT_FORMAT, "config": config.to_dict(), "model": model.state_dict(), **extra}
    path = Path(path)
    with atomic_open(path, "wb") as f:
        torch.save(payload, f)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> Checkpoint:
    """Rebuild the model from the stored config and load its weights; mismatched keys are a ValueError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        raise ValueError(f"{path}: not loadable with weights_only=True ({e})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint (format {got!r})")
    config = ModelConfig.from_dict(payload["config"])
    model = DriveVer(config)
    load_state_dict_checked(model, payload["model"], str(path))
    extra = {k: v for k, v in payload.items() if k not in _RESERVED}
    return Checkpoint(model=model, config=config, extra=extra)


def load_state_dict_checked(model: torch.nn.Module, state: dict[str, torch.Tensor], what: str) -> None:
    """load_state_dict(strict) with one error that names every missing, unexpected and mis-shaped key."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    mismatched = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
                  for k in sorted(set(own) & set(state)) if state[k].shape != own[k].shape]
    if missing or unexpected or mismatched:
        raise ValueError(f"{what} does not match the model: missing keys {missing}, unexpected keys {unexpected}, "
                         f"shape mismatches {mismatched}")
    model.load_state_dict(state, strict=True)
