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


def check_state_dict(state: dict[str, torch.Tensor], expected: dict[str, torch.Tensor], what: str) -> None:
    """One ValueError that names every missing, unexpected and mis-shaped key of `state` against `expected`."""
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    mismatched = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(expected[k].shape)}"
                  for k in sorted(set(expected) & set(state)) if state[k].shape != expected[k].shape]
    if missing or unexpected or mismatched:
        raise ValueError(f"{what} does not match the model: missing keys {missing}, unexpected keys {unexpected}, "
                         f"shape mismatches {mismatched}")


def load_state_dict_checked(model: torch.nn.Module, state: dict[str, torch.Tensor], what: str) -> None:
    """load_state_dict(strict) after `check_state_dict`, so a bad file fails with every bad key named."""
    check_state_dict(state, model.state_dict(), what)
    model.load_state_dict(state, strict=True)


def resume_state(ck, ckpt_path: Path, model: torch.nn.Module, config, options) -> tuple[int, list, dict]:
    """Load a run's last checkpoint `ck` into `model` and restore torch's RNG; returns (next epoch, metric rows,
    optimizer state). A checkpoint of another config or other options is refused rather than silently mixed."""
    from dataclasses import asdict

    if ck.config != config:
        raise ValueError(f"{ckpt_path} holds a different config than the one requested")
    if ck.extra.get("options") != asdict(options):
        raise ValueError(f"{ckpt_path} was trained with options {ck.extra.get('options')}, not {asdict(options)}")
    model.load_state_dict(ck.model.state_dict())
    torch.set_rng_state(ck.extra["rng"])  # dropout continues exactly where it stopped
    return ck.extra["epoch"] + 1, list(ck.extra["metrics"]), ck.extra["optimizer"]

