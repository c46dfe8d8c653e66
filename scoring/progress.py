"""Ego progress along the route centerline and its pair-wise EP normalisation (navsim-reference.md 2.9, 3.1)."""
from __future__ import annotations

import numpy as np
import shapely

from scoring.geometry import CENTER


def centerline_string(centerline: np.ndarray):
    """The (C, 3) centerline's x, y as a shapely LineString (PDMPath's linestring)."""
    return shapely.linestrings(np.ascontiguousarray(centerline[:, :2]))


def raw_progress(coords: np.ndarray, line) -> np.ndarray:
    """(P, T, 5, 2) ego coords -> (P,) arc-length progress [m] of the box centre, end minus start, clipped at 0."""
    P = coords.shape[0]
    s = shapely.line_locate_point(line, shapely.points(np.concatenate([coords[:, 0, CENTER], coords[:, -1, CENTER]])))
    return np.clip(s[P:] - s[:P], 0.0, None)


def pair_ep(progress: np.ndarray, multiplier: np.ndarray, threshold: float,
            masked: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """EP of proposals scored together in one call (normally the pair [reference, candidate]).

    ``progress`` and ``multiplier`` have shape (..., n) for n proposals scored together; returns EP (..., n),
    the pair maximum of progress * multiplier (...,) and whether that maximum exceeded the threshold (...,).
    v1.1 (``masked``): EP = progress * multiplier / max if max > 5 m, else 1 (0 where the multiplier is 0).
    v2: EP = clip(progress / max, 0, 1) with the unmasked progress if max > 5 m, else 1 for all.
    """
    raw = progress * multiplier
    best = raw.max(axis=-1)
    normalised = best > threshold
    with np.errstate(invalid="ignore", divide="ignore"):
        if masked:
            ratio = raw / best[..., None]
            below = np.where(multiplier == 0.0, 0.0, 1.0)
        else:
            ratio = np.clip(progress / best[..., None], 0.0, 1.0)
            below = np.ones_like(progress)
    ep = np.where(normalised[..., None], ratio, below)
    return ep, best, normalised
