"""Imitation data for the base planners: every scene of a split with its ego status, command, human future,
(optionally) its four camera images and a BEV target from its metric cache.

Images go through the runtime's preprocessing (`runtime.preprocess.Preprocessing`, cv2 INTER_AREA resize, /255,
ImageNet mean/std, CHW, `cfg.camera_order`), the code the ONNX runtime runs, so training and deployment see the
same pixels. To keep a split in memory the resized images are stored as uint8 (the resize is uint8 in, uint8
out) and normalised per batch with the same float32 arithmetic (`normalise`); the tests pin the equality.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, fields

import cv2
import numpy as np
import torch

from models.config import ModelConfig
from models.const import IMAGE_MEAN, IMAGE_STD, N_POSES, POSE_DIM, STATUS_DIM
from models.planners.config import BEV_CELL, BEV_CHANNELS, BEV_X_RANGE, BEV_Y_RANGE, bev_grid

_BEV_FINE = 0.5  # [m] rasterisation step of the BEV target before averaging to BEV_CELL (cv2 fills edge pixels: <= 0.5 m bias)


def preprocessing(cfg: ModelConfig):
    """The runtime's preprocessing for this model config (the one function train and deploy share)."""
    from runtime.preprocess import Preprocessing

    return Preprocessing(cfg.image_size, cfg.camera_order, IMAGE_MEAN, IMAGE_STD)


def _resizer(cfg: ModelConfig):
    """The runtime's preprocessing with mean 0 and std 1/255: its output is the resized uint8 image, exactly
    (x * (1/255) / (1/255) + 0 == x in float32)."""
    from runtime.preprocess import Preprocessing

    return Preprocessing(cfg.image_size, cfg.camera_order, (0.0, 0.0, 0.0), (1.0 / 255.0,) * 3)


def _norm_constants() -> tuple[np.ndarray, np.ndarray]:
    std = np.asarray(IMAGE_STD, dtype=np.float32)
    mul = (np.float32(1.0 / 255.0) / std).astype(np.float32)
    add = (-np.asarray(IMAGE_MEAN, dtype=np.float32) / std).astype(np.float32)
    return mul, add


def normalise(images_u8: torch.Tensor) -> torch.Tensor:
    """(B, 4, 3, H, W) uint8 resized images -> float32 normalised, the runtime preprocessing's arithmetic."""
    mul, add = (torch.from_numpy(a).to(images_u8.device)[:, None, None] for a in _norm_constants())
    return images_u8.float() * mul + add


@dataclass
class PlannerData:
    """Scenes of a split, in loader order (scene arrays are (S, ...))."""

    tokens: list[str]
    log_names: list[str]
    ego_status: torch.Tensor  # (S, 4) float32 (vx, vy, ax, ay)
    command: torch.Tensor  # (S,) int64 0..3
    target: torch.Tensor  # (S, 8, 3) float32 human future (NaN-free)
    images: torch.Tensor | None = None  # (S, 4, 3, H, W) uint8, resized, camera_order
    bev: torch.Tensor | None = None  # (S, C, X, Y) float32 soft occupancy in [0, 1]

    def __len__(self) -> int:
        return len(self.tokens)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor | None]:
        out = {"ego_status": self.ego_status[idx], "command": self.command[idx], "target": self.target[idx],
               "images": None if self.images is None else normalise(self.images[idx]),
               "bev": None if self.bev is None else self.bev[idx]}
        return out

    def subset(self, keep: np.ndarray) -> "PlannerData":
        keep = np.asarray(keep, dtype=bool)
        idx = torch.from_numpy(np.flatnonzero(keep))
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kw[f.name] = [x for x, k in zip(v, keep) if k] if isinstance(v, list) else (None if v is None else v[idx])
        return PlannerData(**kw)


def split_by_log(log_names: list[str], val_fraction: float, seed: int = 0) -> tuple[np.ndarray, list[str]]:
    """(is_val (S,) bool, val log names): a seeded choice of ceil(fraction * logs) whole logs (none when 0)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val fraction must lie in [0, 1), got {val_fraction}")
    logs = sorted(set(log_names))
    n_val = int(np.ceil(val_fraction * len(logs))) if val_fraction > 0 else 0
    if n_val >= len(logs) and n_val:
        raise ValueError(f"a val fraction of {val_fraction} leaves no training log out of {len(logs)}")
    val = sorted(np.random.default_rng(seed).permutation(logs)[:n_val].tolist())
    return np.array([lg in set(val) for lg in log_names], dtype=bool), val


def scene_loader(data_root: str | os.PathLike, split: str, frame_interval: int = 1,
                 scene_tokens: tuple[str, ...] | None = None):
    """The split's scenes, a window every `frame_interval` frames, only `scene_tokens` if given (a scene filter)."""
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader

    return SceneLoader(data_root, split, SceneFilter(frame_interval=frame_interval, tokens=scene_tokens))


def load_planner_data(data_root: str | os.PathLike, split: str, cfg: ModelConfig | None = None,
                      with_images: bool = False, with_bev: bool = False, frame_interval: int = 1,
                      max_scenes: int | None = None, progress: bool = True,
                      scene_tokens: tuple[str, ...] | None = None) -> PlannerData:
    """Every scene of the split (NAVSIM's filter, a scene every `frame_interval` frames) with its human future."""
    from tqdm import tqdm

    from scenes.metric_cache import cache_path, load_metric_cache

    if (with_images or with_bev) and cfg is None:
        raise ValueError("images and BEV targets need the model config")
    loader = scene_loader(data_root, split, frame_interval, scene_tokens)
    tokens = loader.tokens[:max_scenes] if max_scenes else loader.tokens
    if not tokens:
        raise ValueError(f"split {split!r} under {data_root} has no scenes")
    cams = tuple(cfg.camera_order) if with_images else ()
    resize = _resizer(cfg) if with_images else None
    n = len(tokens)
    ego = np.zeros((n, STATUS_DIM), np.float32)
    cmd = np.zeros(n, np.int64)
    target = np.zeros((n, N_POSES, POSE_DIM), np.float32)
    images = np.zeros((n, len(cams), 3, *cfg.image_size), np.uint8) if with_images else None
    bev = np.zeros((n, len(BEV_CHANNELS), *bev_grid()), np.float32) if with_bev else None
    logs = []
    for i, t in enumerate(tqdm(tokens, desc=f"load {split}", unit="scene", disable=not progress)):
        scene = loader.get_scene(t, camera_names=cams)
        status = scene.current_frame.ego_status
        ego[i], cmd[i] = status.as_vector(), status.command
        target[i] = scene.get_future_trajectory().poses
        logs.append(loader.log_name(t))
        if with_images:
            images[i] = resize(scene.current_frame.cameras.images(cams)).astype(np.uint8)
        if with_bev:
            bev[i] = bev_target(load_metric_cache(cache_path(data_root, logs[-1], t)))
    if not np.all(np.isfinite(target)):
        raise ValueError(f"split {split!r}: non-finite human futures")
    return PlannerData(tokens=list(tokens), log_names=logs, ego_status=torch.from_numpy(ego),
                       command=torch.from_numpy(cmd), target=torch.from_numpy(target),
                       images=None if images is None else torch.from_numpy(images),
                       bev=None if bev is None else torch.from_numpy(bev))


def _to_local(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = points - pose[:2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)


def _fill(grid: np.ndarray, local: np.ndarray) -> None:
    """Fill a local-frame polygon (K, 2) into the fine grid: row r holds x = x_min + (r + 0.5) * _BEV_FINE, col c y."""
    shift = 4
    px = np.stack([(local[:, 1] - BEV_Y_RANGE[0]) / _BEV_FINE - 0.5, (local[:, 0] - BEV_X_RANGE[0]) / _BEV_FINE - 0.5],
                  axis=-1)  # (col, row) in fine cells
    pts = np.round(np.clip(px, -1e4, 1e4) * (1 << shift)).astype(np.int32)
    cv2.fillPoly(grid, [pts], 1, lineType=cv2.LINE_8, shift=shift)


def bev_target(cache) -> np.ndarray:
    """(3, X, Y) soft occupancy ahead of the ego: drivable map area, on-route lanes, object boxes at t0.

    Rasterised at 0.5 m in the current rear-axle frame (x forward, y left), averaged to BEV_CELL cells. cv2.fillPoly
    also fills the pixels an edge runs through, so areas can grow by up to one 0.5 m pixel at their upper edges."""
    from scenes.vehicle import StateIndex

    pose = cache.ego_state[[StateIndex.X, StateIndex.Y, StateIndex.HEADING]]
    fx = round((BEV_X_RANGE[1] - BEV_X_RANGE[0]) / _BEV_FINE)
    fy = round((BEV_Y_RANGE[1] - BEV_Y_RANGE[0]) / _BEV_FINE)
    grids = np.zeros((len(BEV_CHANNELS), fx, fy), np.uint8)
    route = set(cache.route_lane_ids)
    for p in cache.map_polygons:
        local = _to_local(p.polygon, pose)
        _fill(grids[0], local)
        if p.id in route:
            _fill(grids[1], local)
    obs = cache.observation
    if obs.num_tracks:
        for m in np.flatnonzero(obs.present[0]):
            c, s = np.cos(obs.heading[0, m]), np.sin(obs.heading[0, m])
            hl, hw = obs.length[m] / 2, obs.width[m] / 2
            corners = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
            world = np.stack([obs.x[0, m] + c * corners[:, 0] - s * corners[:, 1],
                              obs.y[0, m] + s * corners[:, 0] + c * corners[:, 1]], axis=-1)
            _fill(grids[2], _to_local(world, pose))
    k = round(BEV_CELL / _BEV_FINE)
    gx, gy = bev_grid()
    return grids.reshape(len(BEV_CHANNELS), gx, k, gy, k).mean(axis=(2, 4)).astype(np.float32)
