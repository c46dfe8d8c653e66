"""Scenes of a split as calibration / evaluation samples: camera paths, ego status, command, candidates, cache.

Candidates are the human trajectory and the constant-velocity trajectory of the scene's metric cache (the
PDMS comparison scores them); `fixed_candidates` pads them to a fixed N with small deterministic jitter for the
histogram calibrators, which need one shape per tensor across calibration batches.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class SceneSample:
    token: str
    log_name: str
    images: dict  # camera -> JPEG path
    ego_status: np.ndarray  # (4,) float32
    command: int  # 0..3
    candidates: np.ndarray  # (K, 8, 3) float32: human (if known) and constant velocity
    cache_path: Path | None  # the scene's metric cache, None when missing


def split_scene_tokens(data_root: str | os.PathLike, split: str, frame_interval: int = 1,
                       scene_filter: str | None = None) -> list[str]:
    """The split's scene tokens that pass `scene_filter` (a `--scene-filter` spec, scenes.scene_filters)."""
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.scene_filters import resolve_scene_filter

    kept = resolve_scene_filter(data_root, split, scene_filter).tokens
    return SceneLoader(data_root, split, SceneFilter(frame_interval=frame_interval, tokens=kept)).tokens


def load_samples(data_root: str | os.PathLike, split: str, camera_order, tokens=None,
                 frame_interval: int = 1) -> list[SceneSample]:
    """Every scene of `split` (windows every `frame_interval` frames, as `drivever score`), or only `tokens`."""
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.metric_cache import cache_path, load_metric_cache
    from scenes.navsim_io import sensor_root
    from scoring.split_scoring import constant_velocity_trajectory

    loader = SceneLoader(data_root, split, SceneFilter(frame_interval=frame_interval))
    if not len(loader):
        raise ValueError(f"split {split!r} under {data_root} has no scenes")
    blobs = sensor_root(data_root, split)
    wanted = loader.tokens if tokens is None else list(tokens)
    out = []
    for token in wanted:
        scene = loader.get_scene(token)
        frame = scene.current_frame
        images = {}
        for c in camera_order:
            cam = frame.cameras[c]
            if cam.camera_path is None:
                raise FileNotFoundError(f"scene {token}: no {c} image in the log")
            images[c] = blobs / cam.camera_path
        log = loader.log_name(token)
        cpath = cache_path(data_root, log, token)
        cands = []
        if cpath.is_file():
            cache = load_metric_cache(cpath)
            if cache.human_trajectory is not None:
                cands.append(np.asarray(cache.human_trajectory, np.float32))
            cands.append(constant_velocity_trajectory(cache).astype(np.float32))
        else:
            cpath = None
            cands.append(np.asarray(scene.get_future_trajectory().poses, np.float32))
        ego = frame.ego_status
        out.append(SceneSample(token, log, images, np.asarray(ego.as_vector(), np.float32), int(ego.command),
                               np.stack(cands), cpath))
    return out


def split_tokens(tokens, n_calib: int, n_eval: int, seed: int = 0) -> tuple[list[str], list[str]]:
    """Disjoint calibration and evaluation tokens (a seeded shuffle of the split's scenes)."""
    tokens = list(tokens)
    order = np.random.default_rng(seed).permutation(len(tokens))
    calib = [tokens[i] for i in order[:n_calib]]
    rest = [tokens[i] for i in order[n_calib:]]
    return calib, rest[:n_eval]


def pick_tokens(tokens, n: int, seed: int = 0) -> list[str]:
    tokens = list(tokens)
    order = np.random.default_rng(seed).permutation(len(tokens))
    return [tokens[i] for i in order[:n]]


def fixed_candidates(base: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(K, 8, 3) -> (n, 8, 3): the base candidates first, then jittered copies (xy ~ 0.5 m, heading ~ 0.05 rad)."""
    base = np.asarray(base, np.float32)
    rng = np.random.default_rng(seed)
    idx = np.arange(n) % len(base)
    out = base[idx].copy()
    extra = np.arange(n) >= len(base)
    n_poses = base.shape[1]
    growth = np.linspace(0.2, 1.0, n_poses, dtype=np.float32)[None, :, None]  # jitter grows along the horizon
    scale = np.array([0.5, 0.5, 0.05], np.float32)  # x, y [m], heading [rad]
    noise = rng.normal(0.0, 1.0, (n, *base.shape[1:])).astype(np.float32) * scale * growth
    out[extra] += noise[extra]
    return out
