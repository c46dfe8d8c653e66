"""Synthetic inputs of the timed calls: four camera JPEGs, plausible candidates, one ego status and command.

Shared by `drivever profile`, perf/ and the tests that need camera images or candidates without a rendered world.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from runtime.contract import CAMERA_ORDER, N_POSES, STATUS_DIM


def synthetic_jpegs(out_dir: str | os.PathLike, size: tuple[int, int] = (640, 360), seed: int = 0,
                    source: dict | None = None, quality: int = 90) -> dict[str, Path]:
    """Four camera JPEGs of size (W, H): resized copies of `source` {cam: path} if given, else textured noise."""
    import cv2

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    w, h = size
    paths = {}
    for i, c in enumerate(CAMERA_ORDER):
        if source is not None:
            img = cv2.imread(str(source[c]), cv2.IMREAD_COLOR)
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC)
        else:  # smooth gradients + blocks + noise: compresses like a camera image, not like flat colour
            yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
            base = 128 + 60 * np.sin(xx / (23 + 5 * i)) * np.cos(yy / 31)
            img = np.stack([base, base * 0.8 + 20, 255 - base], -1) + rng.normal(0, 12, (h, w, 3))
            img = np.clip(img, 0, 255).astype(np.uint8)
        p = out_dir / f"{c}_{w}x{h}.jpg"
        cv2.imwrite(str(p), img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        paths[c] = p
    return paths


def candidates(n: int, seed: int = 0) -> np.ndarray:
    """n plausible (8, 3) candidates: straight-ish at 5-12 m/s with lateral spread."""
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(1, N_POSES + 1, dtype=np.float32)  # [s]
    v = rng.uniform(5, 12, (n, 1)).astype(np.float32)
    curv = rng.normal(0, 0.01, (n, 1)).astype(np.float32)
    x = v * t
    y = 0.5 * curv * x ** 2
    return np.stack([x, y, np.arctan(curv * x)], -1).astype(np.float32)


EGO = np.array([8.0, 0.0, 0.2, 0.0], np.float32)  # (vx, vy, ax, ay) of the timed calls
assert EGO.shape == (STATUS_DIM,)
COMMAND = 1  # straight
GATE_OPEN, GATE_CLOSED = 0.0, 1.0  # per-call thresholds: every finite p > 0 is refined / none is (p <= 1)
