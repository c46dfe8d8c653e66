"""Read and write the NAVSIM/OpenScene on-disk format (navsim-reference.md 1.1-1.2).

`navsim_logs/<split>/<log>.pkl` is a pickled list of per-frame dicts; `sensor_blobs/<split>/<log>/CAM_*/*.jpg`
are the images. Pickles can run code when loaded, so logs are read with an unpickler that admits only plain
containers, numbers, strings and numpy arrays. Logs are written with numpy names that numpy 1.x resolves too
(NAVSIM pins numpy 1.23), never `numpy._core`. Writes go to a temp file that is renamed into place.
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


# numpy scalar types a log may hold, pickled by their public names (see _PortablePickler).
_ALLOWED_GLOBALS |= {("numpy", t) for t in ("float64", "float32", "int64", "int32", "uint8", "bool_", "bool", "str_")}
_NUMPY2 = hasattr(np, "_core")


class ForbiddenGlobalError(pickle.UnpicklingError):
    """A pickle asked for a class or function outside the allow-list."""


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED_GLOBALS:
            if _NUMPY2 and module.startswith("numpy.core."):  # numpy 1.x name: resolve without the shim's warning
                module = "numpy._core." + module[len("numpy.core."):]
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


class _PortablePickler(pickle.Pickler):
    """Pickles numpy data by names that numpy 1.x and 2.x both resolve, so NAVSIM (numpy 1.23) can read our logs.

    numpy 2 pickles arrays through ``numpy._core.multiarray._reconstruct``, which numpy < 1.26 lacks. Here an array
    becomes ``numpy.ndarray(shape, dtype, bytearray)`` (a writable array over its C-order bytes), a scalar
    ``numpy.<type>(value)`` (a numpy bool a Python bool); ``numpy.dtype`` pickles as itself in both versions.
    """

    def reducer_override(self, obj):
        if type(obj) is np.ndarray:
            if obj.dtype.hasobject:
                raise ValueError(f"NAVSIM logs hold no object arrays, got one of shape {obj.shape}")
            return np.ndarray, (obj.shape, obj.dtype, bytearray(np.ascontiguousarray(obj).tobytes()))
        if isinstance(obj, np.bool_):  # numpy 2 names it `numpy.bool`, which numpy 1.24-1.26 lack
            return bool, (bool(obj),)
        if isinstance(obj, np.generic):
            return type(obj), (obj.item(),)
        return NotImplemented


def portable_pickle_dumps(obj, protocol: int = 4) -> bytes:
    """``pickle.dumps`` whose numpy globals name no ``numpy._core`` (readable by numpy 1.x and 2.x)."""
    buf = io.BytesIO()
    _PortablePickler(buf, protocol=protocol).dump(obj)
    return buf.getvalue()


_STRING_OPS = {"SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE", "STRING", "BINSTRING",
               "SHORT_BINSTRING"}
_NON_PUSH_OPS = {"MEMOIZE", "FRAME", "PROTO", "PUT", "BINPUT", "LONG_BINPUT"}


def pickle_globals(data: bytes) -> set[str]:
    """'module.name' of every global a pickle references, read with pickletools (nothing is unpickled)."""
    import pickletools

    pushed: list[str | None] = []  # values pushed by the ops so far (strings, else None)
    memo: dict[int, str | None] = {}
    found: set[str] = set()
    for op, arg, _ in pickletools.genops(data):
        if op.name == "GLOBAL":
            found.add(arg.replace(" ", "."))
            pushed.append(None)
        elif op.name == "STACK_GLOBAL":
            found.add(f"{pushed[-2]}.{pushed[-1]}")
            pushed.append(None)
        elif op.name == "MEMOIZE":
            memo[len(memo)] = pushed[-1] if pushed else None
        elif op.name in ("PUT", "BINPUT", "LONG_BINPUT"):
            memo[int(arg)] = pushed[-1] if pushed else None
        elif op.name in ("GET", "BINGET", "LONG_BINGET"):
            pushed.append(memo.get(int(arg)))
        elif op.name in _STRING_OPS:
            pushed.append(arg if isinstance(arg, str) else None)
        elif op.name not in _NON_PUSH_OPS:
            pushed.append(None)
    return found


def read_log(path: str | os.PathLike) -> list[dict]:
    """Load one log pickle: a list of per-frame dicts in time order."""
    frames = safe_load_pickle(path)
    if not isinstance(frames, list):
        raise ValueError(f"NAVSIM log {path} holds a {type(frames).__name__}, expected a list of frame dicts")
    for i, f in enumerate(frames):
        validate_frame_dict(f, f"{path} frame {i}")
    return frames



# NAVSIM scene splits whose logs a NAVSIM install keeps under the data split's name (`train_test_split.data_split`,
# navsim-reference.md 1.6): navtrain's logs are OpenScene's trainval, navtest's test, navmini's mini
DATA_SPLIT_FOLDERS = {"navtrain": "trainval", "navtest": "test", "navmini": "mini"}


def split_folder(data_root: str | os.PathLike, split: str) -> str:
    """The folder name of a split under `navsim_logs/` and `sensor_blobs/`: the split's own name, or, where only
    that exists, NAVSIM's data split (real navtest logs live in `navsim_logs/test`)."""
    logs = Path(data_root) / "navsim_logs"
    alias = DATA_SPLIT_FOLDERS.get(split)
    if alias is not None and not (logs / split).is_dir() and (logs / alias).is_dir():
        return alias
    return split


def logs_dir(data_root: str | os.PathLike, split: str) -> Path:
    return Path(data_root) / "navsim_logs" / split_folder(data_root, split)


def log_path(data_root: str | os.PathLike, split: str, log_name: str) -> Path:
    return logs_dir(data_root, split) / f"{log_name}.pkl"


def sensor_root(data_root: str | os.PathLike, split: str) -> Path:
    return Path(data_root) / "sensor_blobs" / split_folder(data_root, split)


def write_log(data_root: str | os.PathLike, split: str, log_name: str, frames: Iterable[dict]) -> Path:
    """Write `navsim_logs/<split>/<log_name>.pkl` atomically after validating every frame."""
    frames = list(frames)
    for i, f in enumerate(frames):
        validate_frame_dict(f, f"frame {i} of log {log_name}")
    path = log_path(data_root, split, log_name)
    atomic_write_bytes(path, portable_pickle_dumps(frames))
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
