"""Run a mini-diffusion checkpoint on every scene of a split: every mode with its classification score, and the
top mode (the highest score, what DiffusionDrive returns).

Noise is seeded per scene: scene `token` with seed s draws its (K, 8, 2) noise from its own torch.Generator
seeded with sha256(f"{s}:{token}"), on the CPU, never from the global RNG; so a scene's plans depend only on the
checkpoint, the scene and the seed (not on the batch size, the device's RNG or which other scenes are planned).
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from models.const import N_POSES, POSE_DIM
from models.planners.data import preprocessing, scene_loader


def scene_noise(tokens: list[str], seed: int, k: int) -> torch.Tensor:
    """(B, K, 8, 2) standard-normal noise, each scene's from its own generator (see the module docstring)."""
    out = torch.empty((len(tokens), k, N_POSES, 2))
    for i, t in enumerate(tokens):
        g = torch.Generator().manual_seed(int.from_bytes(hashlib.sha256(f"{seed}:{t}".encode()).digest()[:8], "little"))
        out[i] = torch.randn((k, N_POSES, 2), generator=g)
    return out


@dataclass(frozen=True)
class DiffusionPlans:
    """tokens (S,), the top mode (S, 8, 3), every mode (S, K, 8, 3) in anchor order and their scores (S, K)."""

    tokens: np.ndarray
    top: np.ndarray
    modes: np.ndarray
    scores: np.ndarray

    def ranked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(modes (S, K, 8, 3), scores (S, K), names (S, K) "anchor-07"), each scene's modes by falling score, so
        candidate 0 is the top mode (the plans file's `names` keep which anchor each came from)."""
        order = np.argsort(-self.scores, axis=1, kind="stable")
        rows = np.arange(len(self.tokens))[:, None]
        names = np.array([[f"anchor-{j:02d}" for j in row] for row in order], dtype=str).reshape(order.shape)
        return self.modes[rows, order], self.scores[rows, order], names


@torch.no_grad()
def sample_batch(model, scene: torch.Tensor, ego_status: torch.Tensor, command: torch.Tensor, tokens: list[str],
                 seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(modes (B, K, 8, 3), scores (B, K)) of scene tokens (B, T, d) with each scene's seeded noise."""
    noise = scene_noise(tokens, seed, model.dc.n_anchors).to(scene.device)
    return model.sample(scene, ego_status, command, noise)


@torch.no_grad()
def plan_mini_diffusion(checkpoint: str | os.PathLike, data_root: str | os.PathLike, split: str, *, seed: int,
                        batch_size: int, frame_interval: int, device: str, scene_tokens: tuple[str, ...] | None,
                        progress: bool, max_scenes: int | None = None) -> DiffusionPlans:
    """Plan every scene of the split (only `scene_tokens` if given): encode its cameras with the checkpoint's
    frozen encoder, noise the anchors with the scene's seeded noise, denoise; top mode = the highest score."""
    from tqdm import tqdm

    from models.planners.diffusion_checkpoint import load_diffusion

    if not Path(checkpoint).is_file():
        raise FileNotFoundError(f"mini-diffusion checkpoint not found: {checkpoint}")
    model = load_diffusion(checkpoint).model.to(device)
    cfg = model.dc.model
    cams = tuple(cfg.camera_order)
    pre = preprocessing(cfg)
    loader = scene_loader(data_root, split, frame_interval, scene_tokens)
    tokens = loader.tokens[:max_scenes] if max_scenes else loader.tokens
    if not tokens:
        raise ValueError(f"split {split!r} under {data_root} has no scenes")
    k = model.dc.n_anchors
    modes = np.zeros((len(tokens), k, N_POSES, POSE_DIM), np.float32)
    scores = np.zeros((len(tokens), k), np.float32)
    bar = tqdm(total=len(tokens), desc=f"plan {split}", unit="scene", disable=not progress)
    for start in range(0, len(tokens), batch_size):
        chunk = list(tokens[start:start + batch_size])
        ego, cmd, imgs = [], [], []
        for t in chunk:
            scene = loader.get_scene(t, camera_names=cams)
            status = scene.current_frame.ego_status
            ego.append(status.as_vector())
            cmd.append(status.command)
            imgs.append(pre(scene.current_frame.cameras.images(cams)))
        scene_tok = model.encode(torch.from_numpy(np.stack(imgs)).to(device))
        traj, score = sample_batch(model, scene_tok, torch.from_numpy(np.stack(ego)).float().to(device),
                                   torch.tensor(cmd, dtype=torch.long, device=device), chunk, seed)
        modes[start:start + len(chunk)] = traj.cpu().numpy()
        scores[start:start + len(chunk)] = score.cpu().numpy()
        bar.update(len(chunk))
    bar.close()
    if not (np.all(np.isfinite(modes)) and np.all(np.isfinite(scores))):
        raise ValueError("mini-diffusion produced non-finite trajectories or scores")
    top = modes[np.arange(len(tokens)), scores.argmax(axis=1)]
    return DiffusionPlans(np.asarray(tokens), top, modes, scores)
