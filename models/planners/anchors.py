"""Trajectory anchors: k-means of a split's human futures (DiffusionDrive's 20 fixed modes), and their file.

DiffusionDrive clusters the (8, 2) positions of navtrain's human trajectories into 20 anchors with k-means and
keeps them fixed; its script is not public. Here: scikit-learn's KMeans on the 16 flattened positions, with a
fixed `random_state` and `n_init`, so a seed gives the same anchors; the anchors are then put in a canonical order
(by the bearing of the final pose, left to right, then by its distance), which does not depend on how KMeans
numbered its clusters. Headings come from the positions (central differences, `anchor_headings`).

The anchors file is a pickle-free `.npz` (scenes.atomic.write_npz): `anchors` (K, 8, 3) float32 (x, y, heading
in the rear-axle frame, as a plan), `counts` (K,) int64 (human trajectories per cluster), and a JSON header with
the format, the k-means parameters and where the trajectories came from.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.const import N_POSES, POSE_DIM
from scenes.atomic import read_npz, write_npz

ANCHORS_FORMAT = "drivever-anchors/1"
STILL = 0.1  # [m]: a central difference shorter than this keeps the previous heading (a standing anchor)


def anchor_headings(xy: np.ndarray) -> np.ndarray:
    """Headings (..., 8) of position sequences (..., 8, 2) that start after the origin (the current rear axle).

    Pose i's heading is the direction of p[i+1] - p[i-1] (p[-1] = the origin), the last pose's that of p[7] - p[6];
    where that difference is shorter than STILL the previous pose's heading is kept (0 before the first)."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.shape[-2:] != (N_POSES, 2):
        raise ValueError(f"positions must be (..., {N_POSES}, 2), got {xy.shape}")
    p = np.concatenate([np.zeros(xy.shape[:-2] + (1, 2)), xy], axis=-2)  # (..., 9, 2), p[0] = origin
    diff = np.concatenate([p[..., 2:, :] - p[..., :-2, :], p[..., -1:, :] - p[..., -2:-1, :]], axis=-2)  # (..., 8, 2)
    heading = np.arctan2(diff[..., 1], diff[..., 0])
    moving = np.hypot(diff[..., 0], diff[..., 1]) >= STILL
    out = np.zeros(xy.shape[:-1])
    prev = np.zeros(xy.shape[:-2])
    for i in range(N_POSES):
        prev = np.where(moving[..., i], heading[..., i], prev)
        out[..., i] = prev
    return out


def canonical_order(xy: np.ndarray) -> np.ndarray:
    """Indices sorting anchors (K, 8, 2) by the bearing of their final pose (left first), then its distance."""
    final = xy[:, -1]
    bearing = np.round(np.arctan2(final[:, 1], final[:, 0]), 9)
    return np.lexsort((np.round(np.hypot(final[:, 0], final[:, 1]), 9), -bearing))


@dataclass(frozen=True)
class Anchors:
    """K anchors (K, 8, 3) float32, the human trajectories per cluster (K,), and how they were made."""

    anchors: np.ndarray
    counts: np.ndarray
    meta: dict

    def __post_init__(self) -> None:
        a = self.anchors
        if a.ndim != 3 or a.shape[1:] != (N_POSES, POSE_DIM) or len(a) < 1:
            raise ValueError(f"anchors must be (K, {N_POSES}, {POSE_DIM}) with K >= 1, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("anchors must be finite")
        if self.counts.shape != (len(a),):
            raise ValueError(f"counts {self.counts.shape} for {len(a)} anchors")

    @property
    def k(self) -> int:
        return len(self.anchors)


def kmeans_anchors(trajectories: np.ndarray, k: int, *, seed: int, n_init: int) -> Anchors:
    """K anchors of human trajectories (S, 8, 2 or 3): k-means of their positions (KMeans(random_state=seed,
    n_init=n_init)), in canonical order, headings from the positions. Same inputs and seed -> same anchors."""
    from sklearn.cluster import KMeans

    t = np.asarray(trajectories, dtype=np.float64)
    if t.ndim != 3 or t.shape[1] != N_POSES or t.shape[2] not in (2, POSE_DIM):
        raise ValueError(f"trajectories must be (S, {N_POSES}, 2 or 3), got {t.shape}")
    if not np.all(np.isfinite(t[..., :2])):
        raise ValueError("trajectories must have finite positions")
    if not isinstance(k, (int, np.integer)) or k < 1 or k > len(t):
        raise ValueError(f"k must be an integer in [1, {len(t)}] (the trajectories), got {k!r}")
    if n_init < 1:
        raise ValueError(f"n_init must be >= 1, got {n_init}")
    flat = t[..., :2].reshape(len(t), -1)
    km = KMeans(n_clusters=int(k), random_state=seed, n_init=n_init).fit(flat)
    xy = km.cluster_centers_.reshape(int(k), N_POSES, 2)
    counts = np.bincount(km.labels_, minlength=int(k))
    order = canonical_order(xy)
    xy, counts = xy[order], counts[order]
    anchors = np.concatenate([xy, anchor_headings(xy)[..., None]], axis=-1).astype(np.float32)
    meta = {"format": ANCHORS_FORMAT, "k": int(k), "seed": int(seed), "n_init": int(n_init),
            "trajectories": len(t), "inertia": float(km.inertia_)}
    return Anchors(anchors, counts.astype(np.int64), meta)


def write_anchors(path: str | os.PathLike, anchors: Anchors, **meta) -> Path:
    """Write an anchors file atomically (reproducible bytes); `meta` joins the header (e.g. data, split)."""
    return write_npz(path, {"anchors": anchors.anchors.astype(np.float32), "counts": anchors.counts.astype(np.int64)},
                     {**anchors.meta, **meta, "format": ANCHORS_FORMAT})


def read_anchors(path: str | os.PathLike) -> Anchors:
    """Read and check an anchors file (`drivever anchors` writes them)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"anchors file not found: {path}; write one with `drivever anchors`")
    arrays, meta = read_npz(path)
    if meta.get("format") != ANCHORS_FORMAT or "anchors" not in arrays or "counts" not in arrays:
        raise ValueError(f"{path} is not an anchors file (format {meta.get('format')!r}, arrays {sorted(arrays)}); "
                         f"expected {ANCHORS_FORMAT!r} with `anchors` (K, {N_POSES}, {POSE_DIM}) and `counts` (K,)")
    try:
        return Anchors(arrays["anchors"].astype(np.float32), arrays["counts"].astype(np.int64), meta)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
