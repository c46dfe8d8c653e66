"""NAVSIM's scene data model (navsim/common/dataclasses.py), restated with validation.

Shapes follow navsim-reference.md 1.3: an `EgoStatus` has a pose (x, y, heading), velocity and acceleration
(ego body frame) and a one-hot driving command; a `Trajectory` is (T, 3) rear-axle poses at 0.5 s; a `Scene`
is a window of frames cut from one log (4 history + 10 future at 2 Hz), keyed by its current frame's token.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from runtime.contract import CAMERA_ORDER, wrap_heading

NAVSIM_INTERVAL_LENGTH = 0.5  # [s] frame spacing of the logs
CAMERA_NAMES = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
RENDERED_CAMERAS = CAMERA_ORDER  # what the synthetic world renders, in DriveVer's order
COMMAND_NAMES = ("left", "straight", "right", "unknown")  # one-hot order of `driving_command`


def _array(name: str, value, shape: tuple, dtype=np.float64, finite: bool = True) -> np.ndarray:
    a = np.asarray(value, dtype=dtype)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = tuple("*" if s is None else s for s in shape)
        raise ValueError(f"{name} has shape {a.shape}, expected {want}")
    if finite and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


wrap_angle = wrap_heading  # [-pi, pi): the one heading wrap (runtime.contract), under its scenes/ name


def command_index(command) -> int:
    """Accept an int 0..3 or a one-hot vector of length 4; return the index."""
    c = np.asarray(command)
    if c.ndim == 0:
        idx = int(c)
        if idx not in range(4) or c != idx:
            raise ValueError(f"driving command {command!r} is not an int in 0..3 ({COMMAND_NAMES})")
        return idx
    if c.shape != (4,) or not np.all((c == 0) | (c == 1)) or int(c.sum()) != 1:
        raise ValueError(f"driving command {c.tolist()} is not a one-hot vector of length 4 ({COMMAND_NAMES})")
    return int(np.argmax(c))


def command_one_hot(index: int) -> np.ndarray:
    out = np.zeros(4, dtype=np.int64)
    out[command_index(index)] = 1
    return out


@dataclass(frozen=True)
class TrajectorySampling:
    num_poses: int = 8
    interval_length: float = NAVSIM_INTERVAL_LENGTH  # [s]

    @property
    def time_horizon(self) -> float:
        return self.num_poses * self.interval_length


@dataclass(frozen=True)
class Trajectory:
    """(T, 3) rear-axle poses (x, y, heading) at (k+1) * interval in the current rear-axle frame."""

    poses: np.ndarray
    sampling: TrajectorySampling = field(default_factory=TrajectorySampling)

    def __post_init__(self) -> None:
        poses = _array("trajectory poses", self.poses, (self.sampling.num_poses, 3), np.float32)
        object.__setattr__(self, "poses", poses)


@dataclass(frozen=True)
class EgoStatus:
    ego_pose: np.ndarray  # (3,) x, y, heading; global or relative to the current frame
    ego_velocity: np.ndarray  # (2,) [m/s] body frame
    ego_acceleration: np.ndarray  # (2,) [m/s^2] body frame
    driving_command: np.ndarray  # (4,) one-hot
    in_global_frame: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "ego_pose", _array("ego_pose", self.ego_pose, (3,)))
        object.__setattr__(self, "ego_velocity", _array("ego_velocity", self.ego_velocity, (2,)))
        object.__setattr__(self, "ego_acceleration", _array("ego_acceleration", self.ego_acceleration, (2,)))
        cmd = np.asarray(self.driving_command)
        command_index(cmd)
        object.__setattr__(self, "driving_command", cmd.astype(np.int64))

    @property
    def command(self) -> int:
        return command_index(self.driving_command)

    def as_vector(self) -> np.ndarray:
        """(vx, vy, ax, ay): DriveVer's ego-status input."""
        return np.concatenate([self.ego_velocity, self.ego_acceleration]).astype(np.float32)


@dataclass(frozen=True)
class Camera:
    image: Optional[np.ndarray] = None  # (H, W, 3) uint8 RGB, when loaded
    sensor2lidar_rotation: Optional[np.ndarray] = None  # (3, 3)
    sensor2lidar_translation: Optional[np.ndarray] = None  # (3,)
    intrinsics: Optional[np.ndarray] = None  # (3, 3)
    distortion: Optional[np.ndarray] = None  # (5,)
    camera_path: Optional[str] = None  # path relative to sensor_blobs/<split>/

    def __post_init__(self) -> None:
        if self.image is not None:
            img = np.asarray(self.image)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(f"camera image must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
        for name, shape in (
            ("sensor2lidar_rotation", (3, 3)),
            ("sensor2lidar_translation", (3,)),
            ("intrinsics", (3, 3)),
            ("distortion", (5,)),
        ):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _array(name, v, shape))


@dataclass(frozen=True)
class Cameras:
    """The eight NAVSIM cameras; unrequested (or unrendered) ones are empty `Camera()`s."""

    cameras: dict  # name in CAMERA_NAMES -> Camera

    def __post_init__(self) -> None:
        unknown = set(self.cameras) - set(CAMERA_NAMES)
        if unknown:
            raise ValueError(f"unknown camera names {sorted(unknown)}, expected a subset of {CAMERA_NAMES}")

    def __getitem__(self, name: str) -> Camera:
        if name not in CAMERA_NAMES:
            raise ValueError(f"unknown camera {name!r}, expected one of {CAMERA_NAMES}")
        return self.cameras.get(name, Camera())

    def images(self, names=RENDERED_CAMERAS) -> dict:
        """name -> RGB image for the named cameras (they must be loaded)."""
        out = {}
        for n in names:
            img = self[n].image
            if img is None:
                raise ValueError(f"camera {n} has no loaded image")
            out[n] = img
        return out


@dataclass(frozen=True)
class Annotations:
    """Boxes of one frame in that frame's ego (rear-axle) frame: (x, y, z, length, width, height, heading)."""

    boxes: np.ndarray  # (N, 7)
    names: tuple  # (N,) class names
    velocity_3d: np.ndarray  # (N, 3)
    instance_tokens: tuple
    track_tokens: tuple

    def __post_init__(self) -> None:
        n = len(self.names)
        object.__setattr__(self, "boxes", _array("gt_boxes", np.reshape(self.boxes, (-1, 7)), (n, 7)))
        object.__setattr__(self, "velocity_3d", _array("gt_velocity_3d", np.reshape(self.velocity_3d, (-1, 3)), (n, 3)))
        object.__setattr__(self, "names", tuple(str(x) for x in self.names))
        object.__setattr__(self, "instance_tokens", tuple(str(x) for x in self.instance_tokens))
        object.__setattr__(self, "track_tokens", tuple(str(x) for x in self.track_tokens))
        if not (len(self.instance_tokens) == len(self.track_tokens) == n):
            raise ValueError(
                f"annotation fields differ in length: {n} names, {len(self.instance_tokens)} instance tokens, "
                f"{len(self.track_tokens)} track tokens"
            )


@dataclass(frozen=True)
class Frame:
    token: str
    timestamp: int  # [us]
    roadblock_ids: tuple
    traffic_lights: tuple  # ((lane_connector_id, is_red), ...)
    annotations: Optional[Annotations]
    ego_status: EgoStatus  # global pose (in_global_frame=True)
    cameras: Cameras


@dataclass(frozen=True)
class SceneMetadata:
    log_name: str
    scene_token: str
    map_name: str
    initial_token: str
    num_history_frames: int
    num_future_frames: int


@dataclass(frozen=True)
class AgentInput:
    """What a planner sees: per history frame (oldest first, last = current) ego status and cameras."""

    ego_statuses: tuple  # of EgoStatus, poses relative to the current frame
    cameras: tuple  # of Cameras

    @property
    def current(self) -> EgoStatus:
        return self.ego_statuses[-1]


def global_to_local(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express global (x, y, heading) poses in the frame of `origin` (navsim-reference.md 1.5)."""
    poses = np.asarray(poses, dtype=np.float64)
    dx, dy = poses[..., 0] - origin[0], poses[..., 1] - origin[1]
    c, s = np.cos(origin[2]), np.sin(origin[2])
    out = np.empty_like(poses)
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    out[..., 2] = wrap_angle(poses[..., 2] - origin[2])
    return out


@dataclass(frozen=True)
class Scene:
    metadata: SceneMetadata
    map_name: str
    frames: tuple  # of Frame, history then future

    @property
    def current_frame(self) -> Frame:
        return self.frames[self.metadata.num_history_frames - 1]

    def _origin(self) -> np.ndarray:
        return self.current_frame.ego_status.ego_pose

    def get_future_trajectory(self, num_poses: int = 8) -> Trajectory:
        """The human future: frames h .. h+n-1 relative to the current frame (navsim-reference.md 1.3)."""
        h = self.metadata.num_history_frames
        if num_poses > len(self.frames) - h:
            raise ValueError(f"scene has {len(self.frames) - h} future frames, {num_poses} requested")
        poses = np.stack([f.ego_status.ego_pose for f in self.frames[h : h + num_poses]])
        return Trajectory(global_to_local(poses, self._origin()), TrajectorySampling(num_poses=num_poses))

    def get_history_trajectory(self) -> Trajectory:
        h = self.metadata.num_history_frames
        poses = np.stack([f.ego_status.ego_pose for f in self.frames[:h]])
        return Trajectory(global_to_local(poses, self._origin()), TrajectorySampling(num_poses=h))

    def get_agent_input(self) -> AgentInput:
        h = self.metadata.num_history_frames
        origin = self._origin()
        statuses = []
        for f in self.frames[:h]:
            s = f.ego_status
            statuses.append(
                EgoStatus(global_to_local(s.ego_pose, origin), s.ego_velocity, s.ego_acceleration, s.driving_command)
            )
        return AgentInput(tuple(statuses), tuple(f.cameras for f in self.frames[:h]))


@dataclass(frozen=True)
class SceneFilter:
    """Which windows of which logs become scenes (NAVSIM `SceneFilter`, navsim-reference.md 1.4)."""

    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: Optional[int] = None  # None: non-overlapping windows (= num_frames)
    has_route: bool = True
    max_scenes: Optional[int] = None
    log_names: Optional[tuple] = None
    tokens: Optional[tuple] = None

    def __post_init__(self) -> None:
        if self.num_history_frames < 1 or self.num_future_frames < 0:
            raise ValueError(
                f"need num_history_frames >= 1 and num_future_frames >= 0, got "
                f"{self.num_history_frames}, {self.num_future_frames}"
            )
        if self.frame_interval is not None and self.frame_interval < 1:
            raise ValueError(f"frame_interval must be >= 1 or None, got {self.frame_interval}")

    @property
    def num_frames(self) -> int:
        return self.num_history_frames + self.num_future_frames

    @property
    def interval(self) -> int:
        return self.num_frames if self.frame_interval is None else self.frame_interval
