"""Read and write the NAVSIM/OpenScene on-disk format (navsim-reference.md 1.1-1.2).

`navsim_logs/<split>/<log>.pkl` is a pickled list of per-frame dicts; `sensor_blobs/<split>/<log>/CAM_*/*.jpg`
are the images. Pickles can run code when loaded, so logs are read with an unpickler that admits only plain
containers, numbers, strings and numpy arrays. Writes go to a temp file that is renamed into place.
"""
from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from scenes.atomic import atomic_write_bytes

# Frame keys NAVSIM reads, plus the metadata keys the OpenScene script always writes.
REQUIRED_FRAME_KEYS = (
    "token",
    "timestamp",
    "log_name",
    "scene_token",
    "map_location",
    "roadblock_ids",
    "ego2global_translation",
    "ego2global_rotation",
    "ego_dynamic_state",
    "driving_command",
    "traffic_lights",
    "cams",
)
ANNOTATION_KEYS = ("gt_boxes", "gt_names", "gt_velocity_3d", "instance_tokens", "track_tokens")

# (module, name) pairs numpy needs to rebuild arrays and scalars, across numpy 1.x and 2.x module names.
_ALLOWED_GLOBALS = {
    (mod, name)
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray")
    for name in ("_reconstruct", "scalar")
} | {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
    ("collections", "OrderedDict"),
    ("builtins", "bytearray"),
}


class ForbiddenGlobalError(pickle.UnpicklingError):
    """A pickle asked for a class or function outside the allow-list."""


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise ForbiddenGlobalError(f"global '{module}.{name}' is not allowed in a NAVSIM log")


def safe_load_pickle(path: str | os.PathLike):
    """Unpickle a file admitting only containers, scalars, strings and numpy arrays."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"NAVSIM log not found: {path}")
    data = path.read_bytes()
    try:
        return _RestrictedUnpickler(io.BytesIO(data)).load()
    except ForbiddenGlobalError as e:
        raise ValueError(f"refusing to load {path}: {e}") from e
    except Exception as e:  # truncated or garbage bytes raise many different types
        raise ValueError(f"corrupt NAVSIM log {path}: {type(e).__name__}: {e}") from e


def validate_frame_dict(frame: dict, where: str = "frame") -> None:
    """Check that a per-frame dict has the keys and shapes NAVSIM reads."""
    if not isinstance(frame, dict):
        raise ValueError(f"{where} is a {type(frame).__name__}, expected a dict")
    missing = [k for k in REQUIRED_FRAME_KEYS if k not in frame]
    if missing:
        raise ValueError(f"{where} lacks keys {missing}")
    for key, n in (("ego2global_translation", 3), ("ego2global_rotation", 4), ("ego_dynamic_state", 4),
                   ("driving_command", 4)):
        a = np.asarray(frame[key])
        if a.shape != (n,) or not np.all(np.isfinite(a.astype(np.float64))):
            raise ValueError(f"{where} key {key!r} must be {n} finite numbers, got {a.tolist()}")
    if not isinstance(frame["cams"], dict):
        raise ValueError(f"{where} key 'cams' must be a dict of camera name -> dict")
    anns = frame.get("anns")
    if anns is not None:
        missing = [k for k in ANNOTATION_KEYS if k not in anns]
        if missing:
            raise ValueError(f"{where} annotations lack keys {missing}")


def read_log(path: str | os.PathLike) -> list[dict]:
    """Load one log pickle: a list of per-frame dicts in time order."""
    frames = safe_load_pickle(path)
    if not isinstance(frames, list):
        raise ValueError(f"NAVSIM log {path} holds a {type(frames).__name__}, expected a list of frame dicts")
    for i, f in enumerate(frames):
        validate_frame_dict(f, f"{path} frame {i}")
    return frames



def log_path(data_root: str | os.PathLike, split: str, log_name: str) -> Path:
    return Path(data_root) / "navsim_logs" / split / f"{log_name}.pkl"


def sensor_root(data_root: str | os.PathLike, split: str) -> Path:
    return Path(data_root) / "sensor_blobs" / split


def write_log(data_root: str | os.PathLike, split: str, log_name: str, frames: Iterable[dict]) -> Path:
    """Write `navsim_logs/<split>/<log_name>.pkl` atomically after validating every frame."""
    frames = list(frames)
    for i, f in enumerate(frames):
        validate_frame_dict(f, f"frame {i} of log {log_name}")
    path = log_path(data_root, split, log_name)
    atomic_write_bytes(path, pickle.dumps(frames, protocol=4))
    return path


def write_jpeg(path: str | os.PathLike, rgb: np.ndarray, quality: int = 90) -> Path:
    """Write an RGB uint8 image as JPEG atomically."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"could not encode JPEG for {path}")
    path = Path(path)
    atomic_write_bytes(path, buf.tobytes())
    return path


def read_jpeg(path: str | os.PathLike) -> np.ndarray:
    """Read a JPEG as (H, W, 3) uint8 RGB, as NAVSIM does with PIL."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image not found: {path}")
    img = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"corrupt or unreadable image: {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
