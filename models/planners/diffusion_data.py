"""mini-diffusion's training data: every scene of a split as its frozen encoder's scene tokens (computed once, or
read from a verification dataset's token cache of the same encoder), its ego status, command and human future.

The encoder is frozen, so as DriveVer's heads the denoiser trains on cached tokens and never runs the ViT in the
training loop; the tokens are float16, the token cache's precision (`MiniDiffusion.encode` rounds the same way).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, fields

import numpy as np
import torch

from models.planners.data import load_planner_data, preprocessing, scene_loader


@dataclass
class DiffusionData:
    """Scenes of a split in loader order: scene tokens (S, T, d) float16, ego status (S, 4), command (S,) int64,
    human future (S, 8, 3), tokens and log names."""

    tokens: list[str]
    log_names: list[str]
    scene_tokens: torch.Tensor
    ego_status: torch.Tensor
    command: torch.Tensor
    target: torch.Tensor

    def __len__(self) -> int:
        return len(self.tokens)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"scene": self.scene_tokens[idx].float(), "ego_status": self.ego_status[idx],
                "command": self.command[idx], "target": self.target[idx]}

    def subset(self, keep: np.ndarray) -> "DiffusionData":
        keep = np.asarray(keep, dtype=bool)
        idx = torch.from_numpy(np.flatnonzero(keep))
        kw = {f.name: ([x for x, k in zip(getattr(self, f.name), keep) if k] if f.name in ("tokens", "log_names")
                       else getattr(self, f.name)[idx]) for f in fields(self)}
        return DiffusionData(**kw)


@torch.no_grad()
def encode_scenes(model, data_root: str | os.PathLike, split: str, tokens: list[str], *, frame_interval: int,
                  batch_size: int, device: str, progress: bool, cached: dict | None = None) -> torch.Tensor:
    """(S, T, d) float16 scene tokens of `tokens` by the model's frozen encoder (`MiniDiffusion.encode`), through the
    runtime's preprocessing; scenes found in `cached` (token -> (T, d)) are taken from there."""
    from tqdm import tqdm

    cfg = model.dc.model
    cams = tuple(cfg.camera_order)
    pre = preprocessing(cfg)
    loader = scene_loader(data_root, split, frame_interval, tuple(tokens))
    out = torch.zeros((len(tokens), cfg.n_scene_tokens, cfg.d_model), dtype=torch.float16)
    todo = [i for i, t in enumerate(tokens) if cached is None or t not in cached]
    for i, t in enumerate(tokens):
        if cached is not None and t in cached:
            out[i] = torch.from_numpy(np.asarray(cached[t], dtype=np.float16))
    model.encoder.eval()
    bar = tqdm(total=len(todo), desc=f"encode {split}", unit="scene", disable=not progress)
    for start in range(0, len(todo), batch_size):
        rows = todo[start:start + batch_size]
        images = np.stack([pre(loader.get_scene(tokens[i], camera_names=cams).current_frame.cameras.images(cams))
                           for i in rows])
        out[rows] = model.encode(torch.from_numpy(images).to(device)).half().cpu()
        bar.update(len(rows))
    bar.close()
    if not bool(torch.isfinite(out).all()):
        raise ValueError(f"the encoder's scene tokens of split {split!r} are not finite in float16")
    return out


def load_diffusion_data(model, data_root: str | os.PathLike, split: str, *, scene_tokens: tuple[str, ...] | None,
                        frame_interval: int, device: str, progress: bool, cached: dict | None = None,
                        batch_size: int = 16) -> DiffusionData:
    """The split's scenes (only `scene_tokens` if given) with their scene tokens (`encode_scenes`)."""
    d = load_planner_data(data_root, split, frame_interval=frame_interval, progress=progress,
                          scene_tokens=scene_tokens)
    tokens = encode_scenes(model, data_root, split, d.tokens, frame_interval=frame_interval, batch_size=batch_size,
                           device=device, progress=progress, cached=cached)
    return DiffusionData(tokens=d.tokens, log_names=d.log_names, scene_tokens=tokens, ego_status=d.ego_status,
                         command=d.command, target=d.target)
