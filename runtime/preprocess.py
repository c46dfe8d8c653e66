"""Camera images -> the encoder's input, defined once (numpy + OpenCV); training calls this same code.

Steps per camera: decode the JPEG (OpenCV, BGR -> RGB) or take the RGB uint8 array; `cv2.resize` the uint8 image
to the model's (W, H) with INTER_AREA (the manifest names the flag; INTER_AREA is the default because it
averages like PIL's antialiased resize, which DrivoR used when shrinking 1920x1080 to 1148x672); then /255,
ImageNet mean/std, HWC -> CHW, cameras stacked in the manifest's order. A torch pipeline that needs these
tensors should call `Preprocessing.__call__` and wrap the result (`torch.from_numpy`), not re-implement it:
torch's resize kernels do not reproduce cv2's.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Union

import cv2
import numpy as np

from runtime.manifest import INTERPOLATIONS

DEFAULT_INTERPOLATION = "INTER_AREA"
MIN_SOURCE_SIDE = 16  # [px] smaller decoded images are rejected as broken input
_CV2_FLAGS = {"INTER_AREA": cv2.INTER_AREA, "INTER_LINEAR": cv2.INTER_LINEAR}
assert set(_CV2_FLAGS) == set(INTERPOLATIONS)

ImageLike = Union[np.ndarray, str, os.PathLike]


def read_rgb(path: str | os.PathLike, what: str = "image") -> np.ndarray:
    """Decode an image file (JPEG, PNG, ...) into (H, W, 3) uint8 RGB."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what}: image file not found: {path}")
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None  # IMREAD_COLOR: always 3 channels
    if img is None:
        raise ValueError(f"{what}: cannot decode {path} as an image (corrupt, empty or not an image file)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class Preprocessing:
    """The encoder's image preprocessing; build it from a manifest (`from_manifest`) or a model config."""

    image_size: tuple[int, int]  # (H, W) [px] at the model input
    camera_order: tuple[str, ...]
    mean: tuple[float, float, float]  # after /255
    std: tuple[float, float, float]
    interpolation: str = DEFAULT_INTERPOLATION  # a cv2.resize flag name, one of INTERPOLATIONS
    source_size: tuple[int, int] | None = None  # (W, H) [px] every decoded image must have; None: any size

    def __post_init__(self) -> None:
        if self.interpolation not in _CV2_FLAGS:
            raise ValueError(f"interpolation {self.interpolation!r} is not one of {INTERPOLATIONS}")
        if len(self.image_size) != 2 or min(self.image_size) < 1:
            raise ValueError(f"image_size must be (H, W) positive, got {self.image_size!r}")
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        object.__setattr__(self, "camera_order", tuple(self.camera_order))
        if self.source_size is not None:
            object.__setattr__(self, "source_size", tuple(int(v) for v in self.source_size))
        scale = np.float32(1.0 / 255.0)
        std = np.asarray(self.std, dtype=np.float32)
        # x / 255 - mean) / std  ==  x * (1 / (255 std)) - mean / std, one fused multiply-add per pixel
        object.__setattr__(self, "_mul", (scale / std).astype(np.float32))
        object.__setattr__(self, "_add", (-np.asarray(self.mean, dtype=np.float32) / std).astype(np.float32))

    @classmethod
    def from_manifest(cls, m, source_size: tuple[int, int] | None = None) -> "Preprocessing":
        return cls(m.image_size, m.camera_order, m.mean, m.std, m.interpolation, source_size)

    def load(self, image: ImageLike, camera: str) -> np.ndarray:
        """A path or an array -> checked (H, W, 3) uint8 RGB."""
        what = f"images[{camera!r}]"
        if isinstance(image, (str, os.PathLike)):
            image = read_rgb(image, what)
        elif not isinstance(image, np.ndarray):
            raise ValueError(f"{what} must be an RGB uint8 array (H, W, 3) or an image path, "
                             f"got {type(image).__name__}")
        if image.dtype != np.uint8:
            raise ValueError(f"{what} has dtype {image.dtype}, expected uint8 RGB")
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"{what} has shape {image.shape}, expected (H, W, 3) RGB")
        h, w = image.shape[:2]
        if min(h, w) < MIN_SOURCE_SIDE:
            raise ValueError(f"{what} is {w}x{h}, expected at least {MIN_SOURCE_SIDE}x{MIN_SOURCE_SIDE} px")
        if self.source_size is not None and (w, h) != self.source_size:
            raise ValueError(f"{what} is {w}x{h}, expected {self.source_size[0]}x{self.source_size[1]} (WxH)")
        return image

    def image(self, rgb: np.ndarray) -> np.ndarray:
        """(h, w, 3) uint8 RGB -> (3, H, W) float32 normalised."""
        hh, ww = self.image_size
        if rgb.shape[:2] != (hh, ww):
            rgb = cv2.resize(rgb, (ww, hh), interpolation=_CV2_FLAGS[self.interpolation])  # uint8 in, uint8 out
        x = rgb.astype(np.float32) * self._mul + self._add  # (H, W, 3)
        return np.ascontiguousarray(x.transpose(2, 0, 1))  # (3, H, W)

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
        loaded = [self.load(images[c], c) for c in self.camera_order]
        sizes = {c: img.shape[1::-1] for c, img in zip(self.camera_order, loaded)}
        if len(set(sizes.values())) != 1:
            raise ValueError(f"images: cameras differ in size (WxH) {sizes}; expected one size for the rig")
        return np.stack([self.image(img) for img in loaded])  # (4, 3, H, W)
