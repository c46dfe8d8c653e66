"""Ego-frame ground points and polylines -> camera pixels, from a NAVSIM log's stored camera calibration.

Used to draw trajectories onto the camera images (the scene browser's overlays, `drivever show`). numpy only.

Conventions (the same as the synthetic renderer, scenes/render/cameras.py, and OpenCV):
- ego frame: rear axle, x forward, y left, z up [m]; the ground is the plane z = GROUND_Z;
- camera frame: x right, y down, z forward; p_ego = rotation @ p_cam + translation;
- pixels: u right, v down, pixel centres at integer coordinates; the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5].

A log's `cams[CAM_X]` holds `sensor2lidar_rotation` / `sensor2lidar_translation`. They are used as camera -> ego, as
NAVSIM's own camera overlay does with the ego-frame annotation boxes (navsim/visualization/camera.py): OpenScene copies
them from nuPlan's camera table, whose poses are relative to the ego; the synthetic logs have lidar = ego
(lidar2ego the identity), so either reading gives the same frame there. `distortion` is nuPlan's Caltech model
(k1, k2, p1, p2, k3), the model OpenCV uses; the synthetic cameras have none.

Polylines are clipped in 3-D at the near plane (so a segment passing behind the camera keeps only its visible part)
and against a widened view cone (so projected coordinates stay bounded and the distortion polynomial stays in its
monotonic range), then projected (densely where there is distortion, since straight lines bend) and clipped at the
image border in pixels.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

GROUND_Z = 0.0  # [m] the ground in the ego frame: the renderer's ground is global z = 0 and the ego pose has z = 0
NEAR_M = 0.1  # [m] points closer than this to the camera plane (or behind it) are dropped (the renderer's near plane)
VIEW_MARGIN = 1.5  # the 3-D clip cone is the pinhole image extent times this (the image border clip is in pixels)
DENSIFY_STEP = 0.01  # [normalised image units] sub-segment length when distortion bends straight lines


def _array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    if value is None:
        raise ValueError(f"camera calibration lacks {name} (expected an array of shape {shape})")
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"camera calibration {name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"camera calibration {name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _check_size(width: int, height: int) -> tuple[int, int]:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
            raise ValueError(f"image {name} must be a positive int, got {v!r}")
    return int(width), int(height)


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """One camera of a NAVSIM frame: pinhole matrix, camera -> ego pose and lens distortion."""

    intrinsic: np.ndarray  # (3, 3) K [px]
    rotation: np.ndarray  # (3, 3) camera -> ego (camera axes x right, y down, z forward)
    translation: np.ndarray  # (3,) camera centre in the ego frame [m]
    distortion: np.ndarray  # (5,) k1, k2, p1, p2, k3 (zeros: none)

    def __post_init__(self) -> None:
        k = _array(self.intrinsic, (3, 3), "intrinsic")
        if not (k[0, 0] > 0 and k[1, 1] > 0 and np.allclose(k[2], [0.0, 0.0, 1.0]) and k[1, 0] == 0.0):
            raise ValueError(f"camera intrinsic must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                             f"got {k.tolist()}")
        r = _array(self.rotation, (3, 3), "rotation")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
            raise ValueError(f"camera rotation must be a proper rotation matrix, got {r.tolist()}")
        object.__setattr__(self, "intrinsic", k)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", _array(self.translation, (3,), "translation"))
        d = np.zeros(5) if self.distortion is None else np.asarray(self.distortion, dtype=np.float64).reshape(-1)
        if d.shape[0] < 5:  # OpenCV accepts 4 coefficients (k3 = 0)
            d = np.concatenate([d, np.zeros(5 - d.shape[0])])
        object.__setattr__(self, "distortion", _array(d, (5,), "distortion"))
        object.__setattr__(self, "_distorted", bool(np.any(self.distortion != 0.0)))

    @classmethod
    def from_navsim(cls, cam: Mapping) -> CameraCalibration:
        """From a log frame's `cams[CAM_X]` dict (`cam_intrinsic`, `sensor2lidar_rotation`,
        `sensor2lidar_translation`, `distortion`)."""
        return cls(cam.get("cam_intrinsic"), cam.get("sensor2lidar_rotation"), cam.get("sensor2lidar_translation"),
                   cam.get("distortion"))

    @classmethod
    def from_camera(cls, camera) -> CameraCalibration:
        """From a loaded `Camera` (scenes.dataclasses, or NAVSIM's own): `intrinsics`, `sensor2lidar_rotation`,
        `sensor2lidar_translation`, `distortion`."""
        return cls(camera.intrinsics, camera.sensor2lidar_rotation, camera.sensor2lidar_translation,
                   camera.distortion)

    @property
    def distorted(self) -> bool:
        """Whether the lens has any distortion (straight lines then bend in the image)."""
        return self._distorted

    def ego_to_camera(self, points_ego) -> np.ndarray:
        """(..., 3) ego-frame points -> (..., 3) camera-frame points."""
        return (np.asarray(points_ego, dtype=np.float64) - self.translation) @ self.rotation

    def normalised_to_pixels(self, xn: np.ndarray, yn: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (x/z, y/z) -> (N, 2) pixels, through the lens distortion."""
        k1, k2, p1, p2, k3 = self.distortion
        if self.distorted:
            r2 = xn * xn + yn * yn
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
            yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
        else:
            xd, yd = xn, yn
        k = self.intrinsic
        return np.column_stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]])

    def project(self, points_ego) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) ego-frame points -> ((N, 2) pixels, (N,) camera depth z); pixels are NaN where z < NEAR_M."""
        p = np.asarray(points_ego, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        pc = self.ego_to_camera(p)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z >= NEAR_M, 1.0 / z, np.nan)
        return self.normalised_to_pixels(pc[:, 0] * inv, pc[:, 1] * inv), z

    def _view_box(self, width: int, height: int) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1): the widened normalised extent the 3-D clip keeps (see VIEW_MARGIN)."""
        k = self.intrinsic
        fx, fy, cx, cy, s = k[0, 0], k[1, 1], k[0, 2], k[1, 2], k[0, 1]
        y0, y1 = (-0.5 - cy) / fy, (height - 0.5 - cy) / fy
        xs = [(u - cx - s * y) / fx for u in (-0.5, width - 0.5) for y in (y0, y1)]
        x0, x1 = min(xs), max(xs)
        mx, my = 0.5 * (VIEW_MARGIN - 1.0) * (x1 - x0), 0.5 * (VIEW_MARGIN - 1.0) * (y1 - y0)
        x0, x1, y0, y1 = x0 - mx, x1 + mx, y0 - my, y1 + my
        r_max = self._monotonic_radius()
        corner = max(math.hypot(x, y) for x in (x0, x1) for y in (y0, y1))
        if corner > r_max:  # keep the cone where the radial distortion still grows with the radius
            f = r_max / corner
            x0, x1, y0, y1 = x0 * f, x1 * f, y0 * f, y1 * f
        return x0, x1, y0, y1

    def _monotonic_radius(self) -> float:
        """The undistorted radius up to which r (1 + k1 r^2 + k2 r^4 + k3 r^6) increases (inf: everywhere up to 4)."""
        k1, k2, _, _, k3 = self.distortion
        if not self.distorted:
            return math.inf
        r = np.linspace(0.0, 4.0, 4001)
        r2 = r * r
        slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
        bad = np.flatnonzero(slope <= 0.0)
        return math.inf if not len(bad) else 0.95 * float(r[bad[0]])


def ground_points(xy, z: float = GROUND_Z) -> np.ndarray:
    """(N, 2+) ego-frame x, y (extra columns such as heading ignored) -> (N, 3) points on the ground plane."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] < 2:
        raise ValueError(f"expected (N, 2) or (N, 3) ego-frame points, got shape {xy.shape}")
    return np.column_stack([xy[:, 0], xy[:, 1], np.full(len(xy), float(z))])


def _clip_segments(a: np.ndarray, b: np.ndarray, normals: np.ndarray, offsets: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Liang-Barsky over (S, D) segments a -> b: (t0, t1, kept) with a + t (b - a), t in [t0, t1], the part inside
    every half-space normals . p + offsets >= 0."""
    da, db = a @ normals.T + offsets, b @ normals.T + offsets  # (S, planes)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = da / (da - db)
    t0 = np.max(np.where((da < 0.0) & (db >= 0.0), t, 0.0), axis=1, initial=0.0)
    t1 = np.min(np.where((da >= 0.0) & (db < 0.0), t, 1.0), axis=1, initial=1.0)
    kept = ~np.any((da < 0.0) & (db < 0.0), axis=1) & (t0 < t1)
    return t0, t1, kept


def visible_points(calibration: CameraCalibration, points_ego, width: int, height: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """((N, 2) pixels, (N,) bool): which points are in front of the camera and inside the W x H image."""
    width, height = _check_size(width, height)
    uv, z = calibration.project(points_ego)
    x0, x1, y0, y1 = calibration._view_box(width, height)
    with np.errstate(divide="ignore", invalid="ignore"):
        pc = calibration.ego_to_camera(np.asarray(points_ego, dtype=np.float64))
        xn, yn = pc[:, 0] / z, pc[:, 1] / z
        inside = ((z >= NEAR_M) & (xn >= x0) & (xn <= x1) & (yn >= y0) & (yn <= y1)
                  & (uv[:, 0] >= -0.5) & (uv[:, 0] <= width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= height - 0.5))
    return uv, inside


def project_polyline(calibration: CameraCalibration, points_ego, width: int, height: int) -> list[np.ndarray]:
    """An ego-frame polyline (N, 3) as the (K, 2) pixel polylines of its visible parts, clipped at the near plane
    and the W x H image border (parts behind the camera or outside the image are dropped)."""
    width, height = _check_size(width, height)
    p = np.asarray(points_ego, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"polyline points must have shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("polyline points must be finite")
    pc = calibration.ego_to_camera(p)
    x0, x1, y0, y1 = calibration._view_box(width, height)
    # camera-frame half-spaces n . p + d >= 0: near plane and the four sides of the widened view cone
    normals3 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, -x0], [-1.0, 0.0, x1], [0.0, 1.0, -y0], [0.0, -1.0, y1]])
    offsets3 = np.array([-NEAR_M, 0.0, 0.0, 0.0, 0.0])
    normals2 = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    offsets2 = np.array([0.5, width - 0.5, 0.5, height - 0.5])
    t0, t1, kept = _clip_segments(pc[:-1], pc[1:], normals3, offsets3)
    # the kept parts, each cut into n sub-segments (n > 1 only where distortion bends them)
    starts, ends, cut_start, cut_end = [], [], [], []
    for i in np.flatnonzero(kept):
        a, b = pc[i], pc[i + 1]
        ca, cb = a + t0[i] * (b - a), a + t1[i] * (b - a)
        n = 1
        if calibration.distorted:
            length = math.hypot(cb[0] / cb[2] - ca[0] / ca[2], cb[1] / cb[2] - ca[1] / ca[2])
            n = max(1, math.ceil(length / DENSIFY_STEP))
        sub = ca + np.linspace(0.0, 1.0, n + 1)[:, None] * (cb - ca)
        starts.append(sub[:-1])
        ends.append(sub[1:])
        first, last = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        first[0], last[-1] = t0[i] > 0.0, t1[i] < 1.0  # clipped ends do not join the neighbouring parts
        cut_start.append(first)
        cut_end.append(last)
    if not starts:
        return []
    a3, b3 = np.concatenate(starts), np.concatenate(ends)
    ua = calibration.normalised_to_pixels(a3[:, 0] / a3[:, 2], a3[:, 1] / a3[:, 2])
    ub = calibration.normalised_to_pixels(b3[:, 0] / b3[:, 2], b3[:, 1] / b3[:, 2])
    s0, s1, inside = _clip_segments(ua, ub, normals2, offsets2)
    pa, pb = ua + s0[:, None] * (ub - ua), ua + s1[:, None] * (ub - ua)
    cut_start = np.concatenate(cut_start) | (s0 > 0.0)
    cut_end = np.concatenate(cut_end) | (s1 < 1.0)
    pieces: list[list[np.ndarray]] = []
    joined = False  # the previous sub-segment was drawn up to its (uncut) end, so this one may continue its piece
    for j in range(len(pa)):
        if not inside[j]:
            joined = False
            continue
        if joined and not cut_start[j]:
            pieces[-1].append(pb[j])
        else:
            pieces.append([pa[j], pb[j]])
        joined = not cut_end[j]
    return [np.array(piece) for piece in pieces]
