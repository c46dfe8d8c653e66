"""Cut NAVSIM logs into scenes exactly as NAVSIM's `filter_scenes` does, and load agent inputs.

Works the same on real OpenScene logs and on the synthetic world's logs (navsim-reference.md 1.3-1.5).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import numpy as np

from runtime.contract import CAMERA_ORDER
from scenes.dataclasses import (
    CAMERA_NAMES,
    AgentInput,
    Annotations,
    Camera,
    Cameras,
    EgoStatus,
    Frame,
    Scene,
    SceneFilter,
    SceneMetadata,
    Trajectory,
    wrap_angle,
)
from scenes.navsim_io import logs_dir, read_jpeg, read_log, sensor_root

# NAVSIM's scenario wrapper remaps this legacy map name.
_MAP_ALIASES = {"las_vegas": "us-nv-las-vegas-strip"}


def quaternion_yaw(q) -> float:
    """Yaw of a (w, x, y, z) quaternion, as pyquaternion's `yaw_pitch_roll[0]`."""
    w, x, y, z = (float(v) for v in q)
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def yaw_to_quaternion(yaw: float) -> np.ndarray:
    """(w, x, y, z) of a rotation about +z by `yaw`."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def frame_ego_status(d: dict) -> EgoStatus:
    """Global rear-axle pose and body-frame dynamics of one frame dict."""
    t = np.asarray(d["ego2global_translation"], dtype=np.float64)
    dyn = np.asarray(d["ego_dynamic_state"], dtype=np.float64)
    pose = np.array([t[0], t[1], wrap_angle(quaternion_yaw(d["ego2global_rotation"]))])
    return EgoStatus(pose, dyn[:2], dyn[2:4], np.asarray(d["driving_command"]), in_global_frame=True)


def frame_annotations(d: dict) -> Annotations | None:
    a = d.get("anns")
    if a is None:
        return None
    return Annotations(
        boxes=np.asarray(a["gt_boxes"], dtype=np.float64),
        names=tuple(a["gt_names"]),
        velocity_3d=np.asarray(a["gt_velocity_3d"], dtype=np.float64),
        instance_tokens=tuple(a["instance_tokens"]),
        track_tokens=tuple(a["track_tokens"]),
    )


def frame_cameras(d: dict, blobs: Path | None, names=()) -> Cameras:
    """Calibration of every camera in the dict; images loaded for `names` (paths relative to `blobs`)."""
    cams = {}
    for name, c in d["cams"].items():
        if name not in CAMERA_NAMES:
            raise ValueError(f"frame {d['token']} has unknown camera {name!r}, expected one of {CAMERA_NAMES}")
        path = c.get("data_path")
        image = None
        if name in names:
            if path is None or blobs is None:
                raise FileNotFoundError(f"frame {d['token']} has no image for {name}")
            image = read_jpeg(blobs / path)
        cams[name] = Camera(
            image=image,
            sensor2lidar_rotation=c.get("sensor2lidar_rotation"),
            sensor2lidar_translation=c.get("sensor2lidar_translation"),
            intrinsics=c.get("cam_intrinsic"),
            distortion=c.get("distortion"),
            camera_path=path,
        )
    return Cameras(cams)


def to_frame(d: dict, blobs: Path | None = None, camera_names=()) -> Frame:
    return Frame(
        token=str(d["token"]),
        timestamp=int(d["timestamp"]),
        roadblock_ids=tuple(str(r) for r in d["roadblock_ids"]),
        traffic_lights=tuple((int(i), bool(r)) for i, r in d["traffic_lights"]),
        annotations=frame_annotations(d),
        ego_status=frame_ego_status(d),
        cameras=frame_cameras(d, blobs, camera_names),
    )


def cut_scenes(frames: list[dict], scene_filter: SceneFilter) -> list[tuple[int, list[dict]]]:
    """Windows of one log that pass the filter, as (start index, frame dicts) (navsim-reference.md 1.4)."""
    n, h = scene_filter.num_frames, scene_filter.num_history_frames
    tokens = set(scene_filter.tokens) if scene_filter.tokens is not None else None
    out = []
    for i in range(0, len(frames), scene_filter.interval):
        window = frames[i : i + n]
        if len(window) < n:
            continue
        current = window[h - 1]
        if scene_filter.has_route and len(current["roadblock_ids"]) == 0:
            continue
        if tokens is not None and current["token"] not in tokens:
            continue
        out.append((i, window))
    return out


class SceneLoader:
    """All scenes of one split of a NAVSIM-format data root, keyed by their current frame's token."""

    def __init__(self, data_root: str | os.PathLike, split: str, scene_filter: SceneFilter = SceneFilter()):
        self.data_root = Path(data_root)
        self.split = split
        self.scene_filter = scene_filter
        log_dir = logs_dir(self.data_root, split)  # navtest: navsim_logs/navtest, else a NAVSIM install's test
        if not log_dir.is_dir():
            raise FileNotFoundError(f"no NAVSIM logs folder for split {split!r}: {log_dir}")
        paths = sorted(log_dir.glob("*.pkl"))
        if scene_filter.log_names is not None:
            wanted = set(scene_filter.log_names)
            paths = [p for p in paths if p.stem in wanted]
        self._windows: dict[str, tuple[str, list[dict]]] = {}
        for p in paths:
            for _, window in cut_scenes(read_log(p), scene_filter):
                token = str(window[scene_filter.num_history_frames - 1]["token"])
                self._windows[token] = (p.stem, window)
                if scene_filter.max_scenes is not None and len(self._windows) >= scene_filter.max_scenes:
                    break
            if scene_filter.max_scenes is not None and len(self._windows) >= scene_filter.max_scenes:
                break

    @property
    def tokens(self) -> list[str]:
        return list(self._windows)

    def __len__(self) -> int:
        return len(self._windows)

    def _window(self, token: str) -> tuple[str, list[dict]]:
        if token not in self._windows:
            raise ValueError(f"token {token!r} is not a scene of split {self.split!r} under {self.data_root}")
        return self._windows[token]

    def log_name(self, token: str) -> str:
        return self._window(token)[0]

    def scene_name(self, token: str) -> str:
        """The current frame's `scene_name` (our world writes its scenario label there)."""
        return str(self._window(token)[1][self.scene_filter.num_history_frames - 1].get("scene_name", ""))

    def get_scene(self, token: str, camera_names=()) -> Scene:
        """The scene's frames; images loaded only for `camera_names` of the current frame."""
        log_name, window = self._window(token)
        h = self.scene_filter.num_history_frames
        blobs = sensor_root(self.data_root, self.split)
        frames = tuple(
            to_frame(d, blobs, camera_names if i == h - 1 else ()) for i, d in enumerate(window)
        )
        current = window[h - 1]
        map_name = _MAP_ALIASES.get(current["map_location"], current["map_location"])
        meta = SceneMetadata(
            log_name=log_name,
            scene_token=str(current["scene_token"]),
            map_name=map_name,
            initial_token=token,
            num_history_frames=h,
            num_future_frames=self.scene_filter.num_future_frames,
        )
        return Scene(meta, map_name, frames)

    def scenes(self) -> Iterator[Scene]:
        for token in self._windows:
            yield self.get_scene(token)

    def get_agent_input(self, token: str, camera_names=("CAM_F0", "CAM_L0", "CAM_R0", "CAM_B0")) -> AgentInput:
        """Ego statuses of the history frames (relative to the current frame) and the current cameras."""
        return self.get_scene(token, camera_names).get_agent_input()

    def get_human_trajectory(self, token: str) -> Trajectory:
        return self.get_scene(token).get_future_trajectory()


def scene_inputs(loader, token: str) -> tuple[dict, np.ndarray, int]:
    """({camera: JPEG path}, ego status (4,), command) of one scene, as the product reads them."""
    frame = loader.get_scene(str(token)).current_frame
    root = sensor_root(loader.data_root, loader.split)  # a NAVSIM install keeps navtest's blobs under test/
    images = {}
    for c in CAMERA_ORDER:
        path = frame.cameras[c].camera_path
        if path is None:
            raise FileNotFoundError(f"scene {token}: no {c} image in the log")
        images[c] = root / path
    ego = frame.ego_status
    return images, np.asarray(ego.as_vector(), np.float32), int(ego.command)
