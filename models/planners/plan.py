"""Run a base planner on every scene of a split -> the `.npz` that `drivever score --trajectories` reads."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from models.const import N_POSES, POSE_DIM
from models.planners.checkpoint import is_builtin, load_planner
from models.planners.data import preprocessing, scene_loader
from models.planners.nets import constant_velocity
from runtime.contract import BLANK_RGB


@torch.no_grad()
def plan_split(planner: str | os.PathLike, data_root: str | os.PathLike, split: str, batch_size: int = 16,
               frame_interval: int = 1, device: str = "cpu", max_scenes: int | None = None,
               progress: bool = True, scene_tokens: tuple[str, ...] | None = None,
               blank_cameras: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(tokens (S,), trajectories (S, 1, 8, 3) float32) for a planner checkpoint or "constant-velocity".

    blank_cameras: feed mean-grey images (`runtime.contract.BLANK_RGB`) of the cameras' sizes instead of the
    cameras, the same ego status and command (does the planner see?)."""
    from tqdm import tqdm

    builtin = is_builtin(str(planner))
    model = None if builtin else load_planner(planner).model.to(device)
    if not builtin and not Path(planner).is_file():
        raise FileNotFoundError(f"planner checkpoint not found: {planner}")
    loader = scene_loader(data_root, split, frame_interval, scene_tokens)
    tokens = loader.tokens[:max_scenes] if max_scenes else loader.tokens
    if not tokens:
        raise ValueError(f"split {split!r} under {data_root} has no scenes")
    images_needed = model is not None and model.uses_images
    pre = preprocessing(model.pc.model) if images_needed else None
    cams = tuple(model.pc.model.camera_order) if images_needed else ()
    out = np.zeros((len(tokens), 1, N_POSES, POSE_DIM), np.float32)
    bar = tqdm(total=len(tokens), desc=f"plan {split}", unit="scene", disable=not progress)
    for start in range(0, len(tokens), batch_size):
        chunk = tokens[start:start + batch_size]
        ego, cmd, imgs = [], [], []
        for t in chunk:
            scene = loader.get_scene(t, camera_names=cams)
            status = scene.current_frame.ego_status
            ego.append(status.as_vector())
            cmd.append(status.command)
            if images_needed:
                images = scene.current_frame.cameras.images(cams)
                if blank_cameras:
                    images = {c: np.full_like(img, BLANK_RGB) for c, img in images.items()}
                imgs.append(pre(images))
        ego_t = torch.from_numpy(np.stack(ego)).to(device)
        if model is None:
            traj = constant_velocity(ego_t)
        else:
            images = torch.from_numpy(np.stack(imgs)).to(device) if images_needed else None
            traj, _ = model(ego_t, torch.tensor(cmd, dtype=torch.long, device=device), images)
        out[start:start + len(chunk), 0] = traj.cpu().numpy()
        bar.update(len(chunk))
    bar.close()
    if not np.all(np.isfinite(out)):
        raise ValueError("the planner produced non-finite trajectories")
    return np.asarray(tokens), out
