"""Camera images -> the encoder's input, defined once (numpy + OpenCV); training calls this same code.

Every size in this module is (H, W) [px], as the model config and the manifest write it (`*_hw` names); only
the `cv2.resize` call takes (W, H). Steps per camera: decode the JPEG (OpenCV, BGR -> RGB) or take the RGB uint8
array; `cv2.resize` the uint8 image to the model's (H, W) with INTER_AREA (the manifest names the flag; INTER_AREA is the default because it
averages like PIL's antialiased resize, which DrivoR used when shrinking 1920x1080 to 1148x672); then /255,
ImageNet mean/std, HWC -> CHW, cameras stacked in the manifest's order. A torch pipeline that needs these
tensors should call `Preprocessing.__call__` and wrap the result (`torch.from_numpy`), not re-implement it:
torch's resize kernels do not reproduce cv2's.

JPEG decode (`jpeg_decode`, recorded in the manifest's preprocessing): "reduced" decodes a JPEG file in the DCT
domain at 1/2, 1/4 or 1/8 of its size (`cv2.IMREAD_REDUCED_COLOR_*`, libjpeg's scaled IDCT), taking the largest
reduction whose output still covers the model's (H, W), and then resizes as above; a 1920x1080 NAVSIM frame for a
126x224 model input is decoded at 240x135, so the pixels the encoder never sees are never made. "full" decodes
every pixel first (the behaviour of onnx_dirs exported before the key existed). Arrays and non-JPEG files are
always taken at full size.

Speed (`threads`): the four cameras are decoded, resized and normalised at once on a small shared thread pool
(OpenCV releases the GIL while it decodes and resizes), each camera writing straight into its slot of the one
preallocated (n_cameras, 3, H, W) output; the normalisation is the same two float32 operations in the same order
as one camera at a time, so the result does not depend on `threads` (bit for bit).
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Union

import cv2
import numpy as np

from runtime.manifest import INTERPOLATIONS, JPEG_DECODES

DEFAULT_INTERPOLATION = "INTER_AREA"
DEFAULT_JPEG_DECODE = "reduced"
MIN_SOURCE_SIDE = 16  # [px] smaller decoded images are rejected as broken input
_CV2_FLAGS = {"INTER_AREA": cv2.INTER_AREA, "INTER_LINEAR": cv2.INTER_LINEAR}
_REDUCED_FLAGS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                  8: cv2.IMREAD_REDUCED_COLOR_8}
# JPEG start-of-frame markers (C0..CF except DHT C4, JPG C8, DAC CC): they carry the image height and width
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
assert set(_CV2_FLAGS) == set(INTERPOLATIONS)

ImageLike = Union[np.ndarray, str, os.PathLike]
_POOLS: dict[int, ThreadPoolExecutor] = {}  # one pool per thread count, shared by every Preprocessing
_POOLS_LOCK = threading.Lock()


def _pool(threads: int) -> ThreadPoolExecutor:
    """The process-wide pool of `threads` workers (made on first use; its threads idle between calls)."""
    with _POOLS_LOCK:
        if threads not in _POOLS:
            _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix=f"drivever-preprocess-{threads}")
        return _POOLS[threads]


def jpeg_size(data: np.ndarray | bytes) -> tuple[int, int] | None:
    """(H, W) from a JPEG's start-of-frame header, or None when the bytes are not a JPEG with one."""
    b = memoryview(data).cast("B") if isinstance(data, np.ndarray) else memoryview(data)
    n = len(b)
    if n < 4 or b[0] != 0xFF or b[1] != 0xD8:
        return None
    i = 2
    while i + 4 <= n:
        if b[i] != 0xFF:
            return None  # not at a marker: corrupt header
        marker = b[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        length = (b[i + 2] << 8) | b[i + 3]
        if marker in _SOF_MARKERS:
            if i + 9 > n:
                return None
            h, w = (b[i + 5] << 8) | b[i + 6], (b[i + 7] << 8) | b[i + 8]
            return (h, w) if w and h else None
        if marker in (0xDA, 0xD9) or length < 2:  # scan data or end of image before any frame header
            return None
        i += 2 + length
    return None


def reduction_factor(source_hw: tuple[int, int], target_hw: tuple[int, int]) -> int:
    """Largest r in (8, 4, 2, 1) whose DCT-scaled decode (ceil(H / r), ceil(W / r)) still covers target (H, W)."""
    h, w = source_hw
    th, tw = target_hw
    for r in (8, 4, 2):
        if -(-w // r) >= tw and -(-h // r) >= th:
            return r
    return 1


def read_rgb(path: str | os.PathLike, what: str = "image") -> np.ndarray:
    """Decode an image file (JPEG, PNG, ...) into (H, W, 3) uint8 RGB, every pixel."""
    return decode_rgb(path, what)[0]


def decode_rgb(path: str | os.PathLike, what: str = "image", target_hw: tuple[int, int] | None = None
               ) -> tuple[np.ndarray, tuple[int, int]]:
    """Decode an image file -> ((h, w, 3) uint8 RGB, (H, W) of the full image).

    With `target_hw` (H, W) a JPEG is decoded at the largest DCT reduction that still covers it (module
    docstring); without it, and for other formats, at full size.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what}: image file not found: {path}")
    data = np.fromfile(path, dtype=np.uint8)
    size = jpeg_size(data) if target_hw is not None and data.size else None
    r = reduction_factor(size, target_hw) if size is not None else 1  # size: (H, W) from the header
    img = cv2.imdecode(data, _REDUCED_FLAGS[r]) if r > 1 else None
    if img is not None and (img.shape[0] < target_hw[0] or img.shape[1] < target_hw[1]):
        img = None  # EXIF orientation swapped the axes and the reduced image no longer covers: decode in full
    if img is None:
        img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None  # IMREAD_COLOR: always 3 channels
        if img is None:
            raise ValueError(f"{what}: cannot decode {path} as an image (corrupt, empty or not an image file)")
        size = img.shape[:2]
    elif (img.shape[0] >= img.shape[1]) != (size[0] >= size[1]):
        size = (size[1], size[0])  # rotated by its EXIF orientation, as cv2 decodes it
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB), size


@dataclass(frozen=True)
class Preprocessing:
    """The encoder's image preprocessing; build it from a manifest (`from_manifest`) or a model config."""

    image_hw: tuple[int, int]  # (H, W) [px] at the model input
    camera_order: tuple[str, ...]
    mean: tuple[float, float, float]  # after /255
    std: tuple[float, float, float]
    interpolation: str = DEFAULT_INTERPOLATION  # a cv2.resize flag name, one of INTERPOLATIONS
    source_hw: tuple[int, int] | None = None  # (H, W) [px] every camera image must have; None: any size
    jpeg_decode: str = DEFAULT_JPEG_DECODE  # one of JPEG_DECODES: "reduced" (DCT-domain downscale) or "full"
    threads: int = 1  # cameras prepared at once (a shared thread pool); 1: in turn. Never changes the result

    def __post_init__(self) -> None:
        if not isinstance(self.threads, int) or isinstance(self.threads, bool) or self.threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {self.threads!r}")
        if self.interpolation not in _CV2_FLAGS:
            raise ValueError(f"interpolation {self.interpolation!r} is not one of {INTERPOLATIONS}")
        if self.jpeg_decode not in JPEG_DECODES:
            raise ValueError(f"jpeg_decode {self.jpeg_decode!r} is not one of {JPEG_DECODES}")
        for name in ("image_hw", "source_hw"):
            v = getattr(self, name)
            if v is None and name == "source_hw":
                continue
            if len(v) != 2 or min(v) < 1:
                raise ValueError(f"{name} must be (H, W) positive, got {v!r}")
            object.__setattr__(self, name, tuple(int(x) for x in v))
        object.__setattr__(self, "camera_order", tuple(self.camera_order))
        scale = np.float32(1.0 / 255.0)
        std = np.asarray(self.std, dtype=np.float32)
        # x / 255 - mean) / std  ==  x * (1 / (255 std)) - mean / std, one fused multiply-add per pixel
        object.__setattr__(self, "_mul", (scale / std).astype(np.float32))
        object.__setattr__(self, "_add", (-np.asarray(self.mean, dtype=np.float32) / std).astype(np.float32))

    @classmethod
    def from_manifest(cls, m, source_hw: tuple[int, int] | None = None, threads: int = 1) -> "Preprocessing":
        return cls(m.image_size, m.camera_order, m.mean, m.std, m.interpolation, source_hw, m.jpeg_decode, threads)

    def load(self, image: ImageLike, camera: str) -> tuple[np.ndarray, tuple[int, int]]:
        """A path or an array -> (checked (h, w, 3) uint8 RGB, (H, W) of the camera image before any reduction)."""
        what = f"images[{camera!r}]"
        if isinstance(image, (str, os.PathLike)):
            target = self.image_hw if self.jpeg_decode == "reduced" else None
            image, (h, w) = decode_rgb(image, what, target)
        elif not isinstance(image, np.ndarray):
            raise ValueError(f"{what} must be an RGB uint8 array (H, W, 3) or an image path, "
                             f"got {type(image).__name__}")
        else:
            if image.dtype != np.uint8:
                raise ValueError(f"{what} has dtype {image.dtype}, expected uint8 RGB")
            if image.ndim != 3 or image.shape[2] != 3:
                raise ValueError(f"{what} has shape {image.shape}, expected (H, W, 3) RGB")
            h, w = image.shape[:2]
        if min(h, w) < MIN_SOURCE_SIDE:
            raise ValueError(f"{what} is {w}x{h}, expected at least {MIN_SOURCE_SIDE}x{MIN_SOURCE_SIDE} px")
        if self.source_hw is not None and (h, w) != self.source_hw:
            raise ValueError(f"{what} is {w}x{h} (WxH), expected {self.source_hw[1]}x{self.source_hw[0]}")
        return image, (h, w)

    def image(self, rgb: np.ndarray) -> np.ndarray:
        """(h, w, 3) uint8 RGB -> (3, H, W) float32 normalised."""
        out = np.empty((3, *self.image_hw), np.float32)
        self._into(rgb, out)
        return out

    def _into(self, rgb: np.ndarray, out: np.ndarray) -> None:
        """Resize (h, w, 3) uint8 RGB to the model's (H, W) and write it normalised, CHW, into `out` (3, H, W)."""
        hh, ww = self.image_hw
        if rgb.shape[:2] != (hh, ww):
            rgb = cv2.resize(rgb, (ww, hh), interpolation=_CV2_FLAGS[self.interpolation])  # uint8 in, uint8 out
        # x * mul + add as two float32 ufuncs (no temporaries), the uint8 -> float32 cast inside the multiply
        np.multiply(rgb.transpose(2, 0, 1), self._mul[:, None, None], out=out)
        np.add(out, self._add[:, None, None], out=out)

    def _camera(self, image: ImageLike, camera: str, out: np.ndarray) -> tuple[int, int]:
        """One camera: load, check, resize and normalise into `out`; -> (H, W) before any reduction."""
        rgb, hw = self.load(image, camera)
        self._into(rgb, out)
        return hw

    def __call__(self, images: Mapping[str, ImageLike]) -> np.ndarray:
        """{camera: RGB uint8 array or path} -> (n_cameras, 3, H, W) float32, in camera_order."""
        if not isinstance(images, Mapping):
            raise ValueError(f"images must be a dict camera name -> image, got {type(images).__name__}")
        names = set(images)
        unknown = sorted(str(n) for n in names - set(self.camera_order))
        missing = [c for c in self.camera_order if c not in names]
        if unknown or missing:
            raise ValueError(f"images: unknown cameras {unknown}, missing cameras {missing}; "
                             f"expected exactly {list(self.camera_order)}")
        out = np.empty((len(self.camera_order), 3, *self.image_hw), np.float32)
        jobs = [(images[c], c, out[i]) for i, c in enumerate(self.camera_order)]
        if self.threads > 1 and len(jobs) > 1:  # map re-raises the first camera's error, in camera order
            hws = list(_pool(self.threads).map(lambda job: self._camera(*job), jobs))
        else:
            hws = [self._camera(*job) for job in jobs]
        sizes = dict(zip(self.camera_order, hws))
        if len(set(sizes.values())) != 1:
            raise ValueError(f"images: cameras differ in size (H, W) {sizes}; expected one size for the rig")
        return out  # (n_cameras, 3, H, W)
