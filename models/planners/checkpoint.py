"""Planner checkpoints ({"format", "config", "model", **extra}, atomic, weights-only) and the frozen encoder
that mini-drivor hands to DriveVer (its checksum keys the token cache)."""
from __future__ import annotations

import hashlib
import json
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from scenes.atomic import atomic_open

from models.checkpoint import load_state_dict_checked
from models.config import ModelConfig
from models.encoder import SceneEncoder
from models.planners.config import PLANNER_KINDS, PlannerConfig
from models.planners.nets import build_planner

PLANNER_FORMAT = "drivever-planner/1"
ENCODER_FORMAT = "drivever-encoder/1"
_RESERVED = ("format", "config", "model")


def _atomic_save(payload: dict, path: str | os.PathLike) -> Path:
    path = Path(path)
    with atomic_open(path, "wb") as f:
        torch.save(payload, f)
    return path


def _load(path: str | os.PathLike, fmt: str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise ValueError(f"{path}: not loadable with weights_only=True ({e})") from None
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{path}: not a {fmt} checkpoint (format {got!r})")
    return payload


def save_planner(path: str | os.PathLike, model: torch.nn.Module, **extra: Any) -> Path:
    """Write the planner's config + weights (+ extra); a mini-drivor also records its encoder checksum."""
    clash = sorted(set(extra) & set(_RESERVED))
    if clash:
        raise ValueError(f"extra keys {clash} are reserved")
    if getattr(model, "encoder", None) is not None:
        extra.setdefault("encoder_checksum", encoder_checksum(model.encoder))
    return _atomic_save({"format": PLANNER_FORMAT, "config": model.pc.to_dict(), "model": model.state_dict(),
                         **extra}, path)


@dataclass
class PlannerCheckpoint:
    model: torch.nn.Module
    config: PlannerConfig
    extra: dict[str, Any]


def load_planner(path: str | os.PathLike) -> PlannerCheckpoint:
    payload = _load(path, PLANNER_FORMAT)
    pc = PlannerConfig.from_dict(payload["config"])
    model = build_planner(pc)
    load_state_dict_checked(model, payload["model"], str(path))
    model.eval()
    return PlannerCheckpoint(model, pc, {k: v for k, v in payload.items() if k not in _RESERVED})


def is_builtin(name: str) -> bool:
    return name in PLANNER_KINDS and name not in ("ego-mlp", "mini-drivor")


def encoder_checksum(encoder: SceneEncoder) -> str:
    """sha256 over the encoder's config and every tensor (name, dtype, shape, bytes), in name order."""
    h = hashlib.sha256(json.dumps(encoder.cfg.to_dict(), sort_keys=True).encode())
    for name, t in sorted(encoder.state_dict().items()):
        a = t.detach().cpu().contiguous().numpy()
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def save_encoder(path: str | os.PathLike, encoder: SceneEncoder, **extra: Any) -> Path:
    """The frozen encoder alone (what DriveVer's checkpoint and encoder.onnx must carry)."""
    return _atomic_save({"format": ENCODER_FORMAT, "config": encoder.cfg.to_dict(), "model": encoder.state_dict(),
                         "checksum": encoder_checksum(encoder), **extra}, path)


def load_encoder(path: str | os.PathLike) -> tuple[SceneEncoder, str]:
    """(encoder, checksum) from a save_encoder file or from a mini-drivor planner checkpoint."""
    payload = torch.load(path, map_location="cpu", weights_only=True) if Path(path).is_file() else None
    if isinstance(payload, dict) and payload.get("format") == PLANNER_FORMAT:
        ck = load_planner(path)
        if ck.config.kind != "mini-drivor":
            raise ValueError(f"{path} is a {ck.config.kind} planner: it has no image encoder")
        enc = ck.model.encoder
    else:
        payload = _load(path, ENCODER_FORMAT)
        enc = SceneEncoder(ModelConfig.from_dict(payload["config"]))
        load_state_dict_checked(enc, payload["model"], str(path))
    enc.eval().requires_grad_(False)
    checksum = encoder_checksum(enc)
    if isinstance(payload, dict) and payload.get("checksum") not in (None, checksum):
        raise ValueError(f"{path}: stored encoder checksum {payload['checksum']} does not match its weights")
    return enc, checksum
