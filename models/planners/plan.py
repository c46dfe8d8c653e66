"""Plans of one planner on every (filtered) scene of a split -> the `.npz` that `drivever score --trajectories` reads.

A planner is a checkpoint (ego-mlp, mini-drivor or mini-diffusion, train-planner's P.pt), the built-in
constant-velocity, or one of the metric cache's reference agents (`REFERENCE_AGENTS`: the human's logged future and
the privileged PDM-Closed, as the built-in agents of `drivever score` read them). `plan_candidates` is what
`drivever plan` writes: one trajectory per scene, or a multi-mode planner's every mode with its score.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from models.const import N_POSES, POSE_DIM
from models.planners.checkpoint import is_builtin, load_planner
from models.planners.config import REFERENCE_AGENTS
from models.planners.data import preprocessing, scene_loader
from models.planners.nets import constant_velocity
from runtime.contract import BLANK_RGB


@dataclass(frozen=True)
class SplitPlans:
    """A plans file's arrays (scenes.plans): tokens (S,), trajectories (S, N, 8, 3) float32, and for a multi-mode
    planner's modes their names (S, N) and the planner's scores (S, N), else None."""

    tokens: np.ndarray
    trajectories: np.ndarray
    names: np.ndarray | None = None
    scores: np.ndarray | None = None


def plan_candidates(planner: str | os.PathLike, data_root: str | os.PathLike, split: str, *, batch_size: int,
                    frame_interval: int, device: str, scene_tokens: tuple[str, ...] | None, blank_cameras: bool,
                    seed: int, modes: bool, progress: bool) -> SplitPlans:
    """What `drivever plan` writes for any planner (see `plan_split`): a mini-diffusion checkpoint plans with its
    diffusion noise seeded by `seed` (models/planners/diffusion_plan.py) and gives its top mode, or with `modes`
    all K modes ranked by falling classification score (candidate 0 = the top mode; names "anchor-07" say which
    anchor each came from) with those scores. Other planners plan one trajectory: `modes` is refused for them."""
    from models.planners.diffusion_checkpoint import is_diffusion_checkpoint

    if is_diffusion_checkpoint(planner):
        from models.planners.diffusion_plan import plan_mini_diffusion

        if blank_cameras:
            raise ValueError(f"blank_cameras is for the single-trajectory camera planners; {planner} is mini-diffusion")
        p = plan_mini_diffusion(planner, data_root, split, seed=seed, batch_size=batch_size,
                                frame_interval=frame_interval, device=device, scene_tokens=scene_tokens,
                                progress=progress)
        if not modes:
            return SplitPlans(p.tokens, p.top[:, None])
        ranked, scores, names = p.ranked()
        return SplitPlans(p.tokens, ranked, names, scores)
    if modes:
        raise ValueError(f"modes writes a multi-mode planner's every mode; {planner} plans one trajectory per scene")
    tokens, traj = plan_split(planner, data_root, split, batch_size=batch_size, frame_interval=frame_interval,
                              device=device, scene_tokens=scene_tokens, blank_cameras=blank_cameras,
                              progress=progress)
    return SplitPlans(tokens, traj)


def plan_split(planner: str | os.PathLike, data_root: str | os.PathLike, split: str, *, batch_size: int,
               frame_interval: int, device: str, scene_tokens: tuple[str, ...] | None, blank_cameras: bool,
               progress: bool) -> tuple[np.ndarray, np.ndarray]:
    """(tokens (S,), trajectories (S, 1, 8, 3) float32) of a planner checkpoint, "constant-velocity" or a reference
    agent on the split's scenes (a window every `frame_interval` frames, only `scene_tokens` if given).

    blank_cameras: feed mean-grey images (`runtime.contract.BLANK_RGB`) of the cameras' sizes instead of the
    cameras, the same ego status and command (does the planner see?); only for a planner with cameras."""
    loader = scene_loader(data_root, split, frame_interval, scene_tokens)
    if str(planner) in REFERENCE_AGENTS:
        if blank_cameras:
            raise ValueError(f"blank_cameras feeds a camera planner blank images; {planner} has no cameras")
        return _agent_plans(str(planner), data_root, loader, split)
    return _model_plans(planner, loader, split, batch_size, device, blank_cameras, progress)


def _agent_plans(agent: str, data_root, loader, split: str) -> tuple[np.ndarray, np.ndarray]:
    from scenes.metric_cache import cache_path, load_metric_cache
    from scoring.split_scoring import agent_trajectory

    tokens = list(loader.tokens)
    if not tokens:
        raise ValueError(f"split {split!r} under {data_root} has no scenes")
    out = np.zeros((len(tokens), 1, N_POSES, POSE_DIM), np.float32)
    for i, t in enumerate(tokens):
        out[i] = agent_trajectory(load_metric_cache(cache_path(data_root, loader.log_name(t), t)), agent)
    return np.asarray(tokens), out


@torch.no_grad()
def _model_plans(planner, loader, split: str, batch_size: int, device: str, blank_cameras: bool,
                 progress: bool) -> tuple[np.ndarray, np.ndarray]:
    from tqdm import tqdm

    builtin = is_builtin(str(planner))
    if not builtin and not Path(planner).is_file():
        raise FileNotFoundError(f"planner checkpoint not found: {planner} (or a built-in: constant-velocity, "
                                f"{', '.join(REFERENCE_AGENTS)})")
    model = None if builtin else load_planner(planner).model.to(device)
    images_needed = model is not None and model.uses_images
    if blank_cameras and not images_needed:
        raise ValueError(f"blank_cameras feeds a camera planner blank images; {planner} has no cameras")
    tokens = loader.tokens
    if not tokens:
        raise ValueError(f"split {split!r} under {loader.data_root} has no scenes")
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
