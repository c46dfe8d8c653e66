"""A tiny NAVSIM-format split with metric caches, written directly (no world generator), for dataset tests.

Each log drives at its own speed, acceleration and yaw rate (so commands and kinematic states differ between
logs); each scene's drivable area is a corridor around that scene's own path, so another scene's human
trajectory that turns differently leaves the road and scores low.
"""
from __future__ import annotations

import numpy as np
import shapely

from scenes.dataclasses import wrap_angle
from scenes.loader import yaw_to_quaternion
from scenes.metric_cache import MapPolygon, MetricCache, Observation, cache_path, save_metric_cache
from scenes.navsim_io import write_jpeg, write_log

CAMS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
RENDERED = ("CAM_F0", "CAM_L0", "CAM_R0", "CAM_B0")
DT = 0.1
H, F = 4, 10  # history, future frames per scene


def _path(v0: float, accel: float, yaw_rate: float, steps: int, x0=0.0, y0=0.0, yaw0=0.0):
    """(steps, 6) x, y, heading, v, a, yaw rate at 10 Hz; speed clipped at 0."""
    out = np.zeros((steps, 6))
    x, y, yaw, v = x0, y0, yaw0, v0
    for k in range(steps):
        a = accel if (v > 0 or accel > 0) else 0.0
        out[k] = (x, y, yaw, v, a, yaw_rate)
        x += v * np.cos(yaw) * DT
        y += v * np.sin(yaw) * DT
        yaw = float(wrap_angle(yaw + yaw_rate * DT))
        v = max(0.0, v + a * DT)
    return out


def log_params(i: int, seed: int = 0) -> tuple[float, float, float]:
    rng = np.random.default_rng([seed, i])
    v0 = float(rng.uniform(2.0, 14.0))
    accel = float(rng.uniform(-0.8, 0.8))
    yaw_rate = float((-0.12, 0.0, 0.12)[i % 3] * rng.uniform(0.6, 1.4))
    return v0, accel, yaw_rate


def write_fake_split(root, split: str = "mini", num_logs: int = 6, scenes_per_log: int = 2, seed: int = 0,
                     image_size=(16, 16), images: bool = True) -> list[str]:
    """Write logs, current-frame JPEGs and metric caches; returns the log names."""
    names = []
    n_frames = (H + F) * scenes_per_log
    for i in range(num_logs):
        log = f"log_{i:03d}"
        names.append(log)
        v0, accel, yaw_rate = log_params(i, seed)
        path = _path(v0, accel, yaw_rate, 5 * n_frames + 120, x0=100.0 * i, yaw0=0.3 * i)
        cmd = 0 if yaw_rate > 0.05 else 2 if yaw_rate < -0.05 else 1
        frames = []
        for f in range(n_frames):
            x, y, yaw, v, a, _ = path[5 * f]
            token = f"{i:04x}{f:012x}"
            current = f % (H + F) == H - 1
            cams = {}
            for c in CAMS:
                data_path = f"{log}/{c}/{token}.jpg" if (current and images and c in RENDERED) else None
                if data_path:
                    rgb = np.full((image_size[1], image_size[0], 3), (17 * i + 3 * f + CAMS.index(c)) % 256, np.uint8)
                    write_jpeg(root / "sensor_blobs" / split / data_path, rgb)
                cams[c] = {"data_path": data_path, "sensor2lidar_rotation": np.eye(3),
                           "sensor2lidar_translation": np.zeros(3), "cam_intrinsic": np.eye(3),
                           "distortion": np.zeros(5)}
            frames.append({
                "token": token, "timestamp": 1_000_000 + 500_000 * f, "log_name": log, "log_token": log,
                "scene_name": log, "scene_token": f"scene_{i}_{f // (H + F)}", "frame_idx": f,
                "map_location": "synthetic", "roadblock_ids": ["rb"],
                "ego2global_translation": np.array([x, y, 0.0]), "ego2global_rotation": yaw_to_quaternion(yaw),
                "ego_dynamic_state": np.array([v, 0.0, a, 0.0]),
                "driving_command": np.eye(4, dtype=np.int64)[cmd], "traffic_lights": [], "cams": cams,
            })
            if current:
                _write_cache(root, log, token, path, 5 * f)
        write_log(root, split, log, frames)
    return names


def _write_cache(root, log: str, token: str, path: np.ndarray, k0: int) -> None:
    ahead = path[k0: k0 + 110]  # 11 s of the logged path
    corridor = shapely.LineString(path[max(0, k0 - 30): k0 + 110, :2]).buffer(4.5, quad_segs=4)
    ring = np.asarray(corridor.exterior.coords)[:-1]
    ego = path[k0]
    ego_state = np.array([ego[0], ego[1], ego[2], ego[3], 0.0, ego[4], 0.0, 0.0, 0.0, ego[5], 0.0])
    obs = Observation.empty()
    rel = ahead[5:41:5, :3] - ego[:3]
    c, s = np.cos(ego[2]), np.sin(ego[2])
    human = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], wrap_angle(rel[:, 2])], axis=1)
    cache = MetricCache(
        token=token, log_name=log, scene_type="original", t0_us=0, ego_state=ego_state,
        map_polygons=(MapPolygon("rb", "roadblock", ring), MapPolygon("ln", "lane", ring)),
        route_lane_ids=("ln",), centerline=ahead[::5, :3], observation=obs, red_lights=((),) * obs.num_steps,
        pdm_closed_trajectory=ahead[:51, :3], human_trajectory=human, metadata={"speed_limit_mps": 15.0},
    )
    save_metric_cache(cache, cache_path(root, log, token))
