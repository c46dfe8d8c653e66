"""Write one simulated episode as a NAVSIM/OpenScene log: per-frame dicts (navsim-reference.md 1.2) and JPEGs.

Conventions of the synthetic logs (where OpenScene leaves a choice):
- the lidar frame *is* the ego (rear-axle) frame: `lidar2ego` is the identity, so `sensor2lidar_*` of the
  cameras are camera -> ego, which is how NAVSIM uses them anyway;
- no point cloud is written; `lidar_path` names where it would be;
- CAM_F0, CAM_L0, CAM_R0 and CAM_B0 are rendered; CAM_L1, CAM_L2, CAM_R1 and CAM_R2 carry a plausible
  calibration (same mount height, yaw +-90 / +-135 deg) but `data_path` None: they have no image;
- `gt_velocity_3d` is the box velocity in the frame's ego frame (NAVSIM reads it that way), z = 0;
- `can_bus` acceleration has no gravity component (az = 0); the yaw rate is wz.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from scenes.dataclasses import CAMERA_NAMES, command_one_hot, wrap_angle
from scenes.navsim_io import sensor_root, write_jpeg
from scenes.render.cameras import make_camera
from scenes.render.renderer import prepare_world, render_rig
from scenes.world.actors import token_hex
from scenes.world.command import UNKNOWN, driving_command
from scenes.world.episode import EpisodeRecord
from scenes.world.render_world import render_world, static_scene
from scenes.world.traffic import STATIC_KINDS

VEHICLE_NAME = "synthetic-pacifica"
FRAME_INTERVAL_US = 500_000  # 2 Hz
# cameras without an image: (name, yaw [deg]) on the same roof mount as the rendered ones
IMAGELESS_CAMERAS = (("CAM_L1", 90.0), ("CAM_L2", 135.0), ("CAM_R1", -90.0), ("CAM_R2", -135.0))


def yaw_quaternion(yaw: float) -> np.ndarray:
    """(w, x, y, z) of a rotation about +z."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def _matrix(yaw: float, xyz) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = xyz
    return m


def frame_tokens(log_key, num_frames: int) -> list[str]:
    return [token_hex(log_key, "frame", f) for f in range(num_frames)]


def camera_entries(rig, log_name: str, token: str) -> dict:
    """`cams` dict with the 8 NAVSIM keys, in NAVSIM order."""
    rendered = {c.name: c for c in rig}
    ref = rig[0]
    out = {}
    imageless = dict(IMAGELESS_CAMERAS)
    for name in CAMERA_NAMES:
        if name in rendered:
            cal = rendered[name].navsim_calibration()
            path = f"{log_name}/{name}/{token}.jpg"
        else:
            cam = make_camera(name, ref.width, ref.height, 1.0, 0.0, float(ref.translation[2]), imageless[name],
                              3.0)
            cal = cam.navsim_calibration()
            path = None
        out[name] = {
            "data_path": path,
            "sensor2lidar_rotation": np.asarray(cal["sensor2lidar_rotation"], dtype=np.float64),
            "sensor2lidar_translation": np.asarray(cal["sensor2lidar_translation"], dtype=np.float64),
            "cam_intrinsic": np.asarray(cal["cam_intrinsic"], dtype=np.float64),
            "distortion": np.asarray(cal["distortion"], dtype=np.float64),
        }
    return out


def annotations(boxes, ego_pose, log_key, frame_idx: int) -> dict:
    """`anns` of one frame: boxes in the frame's ego frame (heading = box yaw - ego yaw, not wrapped)."""
    x0, y0, h0 = ego_pose
    c, s = np.cos(h0), np.sin(h0)
    n = len(boxes)
    gt = np.zeros((n, 7))
    vel = np.zeros((n, 3))
    for i, b in enumerate(boxes):
        dx, dy = b.x - x0, b.y - y0
        gt[i] = [c * dx + s * dy, -s * dx + c * dy, b.height / 2.0, b.length, b.width, b.height, b.heading - h0]
        if b.kind not in STATIC_KINDS:
            vel[i, :2] = [c * b.vx + s * b.vy, -s * b.vx + c * b.vy]
    names = [b.kind for b in boxes]
    tracks = [b.token for b in boxes]
    return {
        "gt_boxes": gt,
        "gt_names": np.array(names, dtype=f"<U{max([1] + [len(x) for x in names])}"),
        "gt_velocity_3d": vel,
        "instance_tokens": np.array([token_hex(log_key, "instance", frame_idx, t) for t in tracks], dtype="<U16"),
        "track_tokens": np.array(tracks, dtype="<U16"),
    }


def build_frames(record: EpisodeRecord, log_name: str, log_key, route_mask, t0_us: int, rig) -> list[dict]:
    """Per-frame dicts of the log; `route_mask[f]` False gives frame f an empty `roadblock_ids`."""
    setup = record.setup
    road_map = setup.layout.map
    poses = record.frame_poses
    n = len(poses)
    tokens = frame_tokens(log_key, n)
    log_token, scene_token = token_hex(log_key, "log"), token_hex(log_key, "scene")
    lidar2ego = np.eye(4)
    frames = []
    for f in range(n):
        x, y, h = (float(v) for v in poses[f])
        route = list(setup.route) if route_mask[f] else []
        cmd = driving_command(road_map, route, poses[f]) if route else UNKNOWN
        vx, vy, ax, ay = (float(v) for v in record.dynamics[f])
        q = yaw_quaternion(h)
        ego2global = _matrix(h, [x, y, 0.0])
        lights = record.frame_lights[f]
        frames.append({
            "token": tokens[f],
            "frame_idx": f,
            "timestamp": int(t0_us + f * FRAME_INTERVAL_US),
            "log_name": log_name,
            "log_token": log_token,
            "scene_name": setup.scenario,
            "scene_token": scene_token,
            "vehicle_name": VEHICLE_NAME,
            "map_location": road_map.name,
            "roadblock_ids": route,
            "ego2global_translation": np.array([x, y, 0.0]),
            "ego2global_rotation": q,
            "ego_dynamic_state": np.array([vx, vy, ax, ay]),
            "driving_command": command_one_hot(cmd),
            "traffic_lights": [(int(cid), state == "red") for cid, state in sorted(lights.items(),
                                                                                   key=lambda kv: int(kv[0]))],
            "lidar_path": f"{log_name}/MergedPointCloud/{tokens[f]}.pcd",
            "lidar2ego_translation": np.zeros(3),
            "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]),
            "ego2global": ego2global,
            "lidar2ego": lidar2ego.copy(),
            "lidar2global": ego2global @ lidar2ego,
            "can_bus": np.array([x, y, 0.0, *q, ax, ay, 0.0, vx, vy, 0.0, 0.0, 0.0,
                                 float(record.yaw_rate[f]), 0.0, 0.0]),
            "sample_prev": tokens[f - 1] if f > 0 else None,
            "sample_next": tokens[f + 1] if f + 1 < n else None,
            "cams": camera_entries(rig, log_name, tokens[f]),
            "anns": annotations(record.frame_boxes[f], (x, y, h), log_key, f),
        })
    return frames


def write_images(record: EpisodeRecord, frames: list[dict], data_root, split: str, rig) -> int:
    """Render the rig at every frame and write `sensor_blobs/<split>/<data_path>`; returns the image count."""
    road_map = record.setup.layout.map
    static = static_scene(road_map)
    blobs = sensor_root(data_root, split)
    count = 0
    for f, d in enumerate(frames):
        world = prepare_world(render_world(static, record.frame_boxes[f], record.frame_lights[f], road_map))
        pose = np.array([*d["ego2global_translation"][:2], wrap_angle(record.frame_poses[f][2])])
        images = render_rig(world, pose, rig)
        for name, rgb in images.items():
            write_jpeg(Path(blobs) / d["cams"][name]["data_path"], rgb)
            count += 1
    return count
