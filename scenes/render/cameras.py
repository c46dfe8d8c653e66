"""Pinhole camera models and the default NAVSIM-like camera rig of the synthetic world.

Frames:
- ego frame: the ego rear axle, x forward, y left, z up [m] (NAVSIM treats the lidar frame as this frame).
- camera frame: OpenCV convention, x right, y down, z forward (optical axis).

`CameraModel.rotation` maps camera-frame vectors to the ego frame and `CameraModel.translation` is the camera
centre in the ego frame, so p_ego = rotation @ p_cam + translation. These are exactly NAVSIM's
`sensor2lidar_rotation` / `sensor2lidar_translation` when the lidar frame is taken to be the ego frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime.contract import CAMERA_ORDER

CAMERA_NAMES = CAMERA_ORDER  # the rendered cameras, in DriveVer's order

# nuPlan / NAVSIM cameras: 1920x1080 images with fx = fy ~ 1545 px, i.e. fx ~ 0.805 * width (HFOV ~ 64 deg).
FOCAL_OVER_WIDTH = 1545.0 / 1920.0


def _check_size(width, height) -> tuple[int, int]:
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"image {name} must be a positive int, got {value!r}")
        if value <= 0:
            raise ValueError(f"image {name} must be a positive int, got {value!r}")
    return int(width), int(height)


def _frozen_array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)  # always a copy
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    arr.setflags(write=False)
    return arr


def camera_to_ego_rotation(yaw: float, pitch_down: float = 0.0) -> np.ndarray:
    """Camera->ego rotation for a camera looking along ego yaw `yaw` [rad, CCW from x], tilted down by
    `pitch_down` [rad], with no roll. Columns are the camera x (right), y (down), z (forward) axes in the ego frame."""
    cp, sp = math.cos(pitch_down), math.sin(pitch_down)
    cy, sy = math.cos(yaw), math.sin(yaw)
    forward = np.array([cp * cy, cp * sy, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


@dataclass(frozen=True, eq=False)
class CameraModel:
    """An undistorted pinhole camera rigidly mounted on the ego."""

    name: str
    width: int  # [px]
    height: int  # [px]
    fx: float  # [px]
    fy: float  # [px]
    cx: float  # [px]
    cy: float  # [px]
    translation: np.ndarray  # (3,) camera centre in the ego rear-axle frame [m]
    rotation: np.ndarray  # (3, 3) camera -> ego rotation (camera axes: x right, y down, z forward)

    def __post_init__(self) -> None:
        width, height = _check_size(self.width, self.height)
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "height", height)
        for name in ("fx", "fy", "cx", "cy"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        object.__setattr__(self, "translation", _frozen_array(self.translation, (3,), "translation"))
        rot = _frozen_array(self.rotation, (3, 3), "rotation")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError("rotation must be a proper rotation matrix")
        object.__setattr__(self, "rotation", rot)

    @property
    def intrinsic(self) -> np.ndarray:
        """The 3x3 pinhole matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.fx))

    def ego_to_camera(self, points_ego) -> np.ndarray:
        """(..., 3) ego-frame points -> (..., 3) camera-frame points."""
        p = np.asarray(points_ego, dtype=np.float64)
        return (p - self.translation) @ self.rotation  # == R^T (p - t), row-wise

    def camera_to_ego(self, points_cam) -> np.ndarray:
        """(..., 3) camera-frame points -> (..., 3) ego-frame points."""
        p = np.asarray(points_cam, dtype=np.float64)
        return p @ self.rotation.T + self.translation

    def project(self, points_ego, return_depth: bool = False):
        """Project (N, 3) ego-frame points to (N, 2) pixel coordinates (u right, v down; pixel centres at integers).

        Points with camera depth <= 0 (behind the camera) get NaN pixels. With `return_depth`, also returns the (N,)
        camera-frame depths z."""
        p = np.atleast_2d(np.asarray(points_ego, dtype=np.float64))
        if p.shape[-1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        pc = self.ego_to_camera(p)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 0, 1.0 / z, np.nan)
        uv = np.stack([self.fx * pc[..., 0] * inv + self.cx, self.fy * pc[..., 1] * inv + self.cy], axis=-1)
        return (uv, z) if return_depth else uv

    def in_image(self, uv) -> np.ndarray:
        """Boolean mask of pixel coordinates that fall inside the image."""
        uv = np.asarray(uv, dtype=np.float64)
        u, v = uv[..., 0], uv[..., 1]
        with np.errstate(invalid="ignore"):
            return (u >= -0.5) & (u < self.width - 0.5) & (v >= -0.5) & (v < self.height - 0.5)

    def navsim_calibration(self) -> dict[str, np.ndarray]:
        """The calibration entries of a NAVSIM/OpenScene `cams[CAM_X]` dict (lidar frame = ego frame)."""
        return {
            "sensor2lidar_rotation": np.array(self.rotation),
            "sensor2lidar_translation": np.array(self.translation),
            "cam_intrinsic": self.intrinsic,
            "distortion": np.zeros(5),
        }

    def resized(self, width: int, height: int) -> "CameraModel":
        """The same camera with its intrinsics scaled to a new image size."""
        width, height = _check_size(width, height)
        sx, sy = width / self.width, height / self.height
        # pixel centres sit at integer coordinates, so scale about the image corner (-0.5, -0.5)
        return CameraModel(self.name, width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                           (self.cy + 0.5) * sy - 0.5, self.translation, self.rotation)


# Mounting of the default rig: (name, x, y, z [m] in the ego rear-axle frame, yaw [deg], downward pitch [deg]).
# The Pacifica's front bumper is 4.05 m ahead of the rear axle, its roof is ~1.75 m high.
_RIG_MOUNTS = (
    ("CAM_F0", 1.80, 0.00, 1.85, 0.0, 2.0),
    ("CAM_L0", 1.60, 0.45, 1.85, 55.0, 3.0),
    ("CAM_R0", 1.60, -0.45, 1.85, -55.0, 3.0),
    ("CAM_B0", -0.20, 0.00, 1.85, 180.0, 3.0),
)


def make_camera(name: str, width: int, height: int, x: float, y: float, z: float, yaw_deg: float,
                pitch_down_deg: float, focal_over_width: float = FOCAL_OVER_WIDTH) -> CameraModel:
    """A square-pixel camera with its principal point at the image centre."""
    width, height = _check_size(width, height)
    f = focal_over_width * width
    return CameraModel(
        name=name, width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0,
        translation=np.array([x, y, z]),
        rotation=camera_to_ego_rotation(math.radians(yaw_deg), math.radians(pitch_down_deg)),
    )


def default_rig(width: int = 640, height: int = 360) -> tuple[CameraModel, ...]:
    """CAM_F0, CAM_L0, CAM_R0, CAM_B0 on the roof: front, +-55 deg left/right, back; fx = fy ~ 0.805 * width."""
    width, height = _check_size(width, height)
    return tuple(make_camera(name, width, height, x, y, z, yaw, pitch) for name, x, y, z, yaw, pitch in _RIG_MOUNTS)
