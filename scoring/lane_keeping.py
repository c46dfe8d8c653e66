"""Driving-direction compliance (DDC) and lane keeping (LK) (navsim-reference.md 2.10, 3.2)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from scoring.collisions import NO_STEP
from scoring.geometry import CENTER


def ddc_window_max(coords: np.ndarray, oncoming: np.ndarray, window: int,
                   skip: np.ndarray | None = None) -> np.ndarray:
    """(P,) max over k of the centre path length over oncoming steps j in [k - window, k] (ref 2.10).

    The term of step j is |c_j - c_(j-1)| (0 for j = 0) if step j is oncoming, else 0; v2 also zeroes the steps
    in ``skip`` (box centre inside an intersection, ref 3.2).
    """
    c = coords[:, :, CENTER]
    step = np.zeros(c.shape[:2])
    step[:, 1:] = np.sum((c[:, 1:] - c[:, :-1]) ** 2.0, axis=-1) ** 0.5
    mask = oncoming if skip is None else oncoming & ~skip
    step[~mask] = 0.0
    padded = np.concatenate([np.zeros((step.shape[0], window)), step], axis=1)
    sums = np.lib.stride_tricks.sliding_window_view(padded, window + 1, axis=1).sum(axis=-1)  # (P, T)
    return sums.max(axis=1)


def ddc_score(window_max: np.ndarray, compliance: float, violation: float) -> np.ndarray:
    """1 below ``compliance`` m, 0.5 below ``violation`` m, else 0."""
    return np.where(window_max < compliance, 1.0, np.where(window_max < violation, 0.5, 0.0))


@dataclass(frozen=True)
class LaneKeeping:
    """LK per proposal and the quantities behind it."""

    score: np.ndarray  # (P,) 1 / 0
    deviation: np.ndarray  # (P, T) [m] box-centre distance to the centerline
    max_consecutive: np.ndarray  # (P,) longest counter value over the horizon
    first_fail_step: np.ndarray  # (P,) step at which the counter reaches the limit, NO_STEP if never


def distance_to_polyline(polyline: np.ndarray, points: np.ndarray, margin: float = 5.0) -> np.ndarray:
    """(K,) GEOS distance [m] from (K, 2) points to the (C, 2) polyline, computed on a local piece of it.

    GEOS takes the minimum of the same point-segment distance over all segments, so a contiguous piece that
    holds every segment passing within ``margin`` of the points' bounding box gives the identical value for
    any point whose distance to the piece is <= margin; the rest are measured against the whole line.
    """
    pts = shapely.points(points)
    lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
    a, b = polyline[:-1], polyline[1:]
    near = np.flatnonzero(np.all((np.maximum(a, b) >= lo) & (np.minimum(a, b) <= hi), axis=1))
    if len(near) == 0:
        return shapely.distance(shapely.linestrings(polyline), pts)
    piece = shapely.linestrings(np.ascontiguousarray(polyline[near[0]:near[-1] + 2]))
    d = shapely.distance(piece, pts)
    far = d > margin
    if far.any():
        d[far] = shapely.distance(shapely.linestrings(polyline), pts[far])
    return d


def lane_keeping(coords: np.ndarray, centerline: np.ndarray, in_intersection: np.ndarray, max_deviation: float,
                 max_steps: int) -> LaneKeeping:
    """LK (ref 3.2): count consecutive steps with the centre > ``max_deviation`` m from the centerline.

    A step with the centre inside an intersection is skipped: it neither increments nor resets the counter.
    LK = 0 once the counter reaches ``max_steps`` (20).
    """
    P, T = coords.shape[:2]
    line = np.ascontiguousarray(centerline[:, :2])
    dev = np.empty((P, T))
    for k in range(0, T, 8):  # all proposals at nearby times are close together: short local pieces
        c = coords[:, k:k + 8, CENTER]
        dev[:, k:k + 8] = distance_to_polyline(line, c.reshape(-1, 2)).reshape(c.shape[:2])
    over = dev > max_deviation
    counter = np.zeros(P, dtype=np.int64)
    best = np.zeros(P, dtype=np.int64)
    first = np.full(P, NO_STEP, dtype=np.int64)
    for k in range(T):  # T = 41 vector steps over all proposals
        active = ~in_intersection[:, k]
        counter = np.where(active, np.where(over[:, k], counter + 1, 0), counter)
        best = np.maximum(best, counter)
        first = np.where((first == NO_STEP) & (counter >= max_steps), k, first)
    return LaneKeeping(np.where(first == NO_STEP, 1.0, 0.0), dev, best, first)
