"""Numbers of a multi-mode planner's candidates (S, K, 8, 3) against the human futures (S, 8, 3): how spread its
modes are, how often one of them ends near the human, and how much a perfect selector would gain."""
from __future__ import annotations

import numpy as np


def _check(modes: np.ndarray, human: np.ndarray | None = None) -> None:
    if modes.ndim != 4 or modes.shape[2:] != (8, 3):
        raise ValueError(f"modes must be (S, K, 8, 3), got {modes.shape}")
    if human is not None and human.shape != (modes.shape[0], 8, 3):
        raise ValueError(f"human futures must be ({modes.shape[0]}, 8, 3), got {human.shape}")


def mode_diversity(modes: np.ndarray) -> float:
    """Mean over scenes of the mean distance [m] between the final positions of every pair of a scene's modes."""
    modes = np.asarray(modes, dtype=np.float64)
    _check(modes)
    k = modes.shape[1]
    if k < 2:
        raise ValueError("diversity needs at least 2 modes per scene")
    final = modes[:, :, -1, :2]  # (S, K, 2)
    d = np.linalg.norm(final[:, :, None] - final[:, None], axis=-1)  # (S, K, K)
    return float((d.sum(axis=(1, 2)) / (k * (k - 1))).mean())


def min_final_error(modes: np.ndarray, human: np.ndarray) -> np.ndarray:
    """(S,) distance [m] from the human's final position to the nearest mode's final position."""
    modes, human = np.asarray(modes, dtype=np.float64), np.asarray(human, dtype=np.float64)
    _check(modes, human)
    return np.linalg.norm(modes[:, :, -1, :2] - human[:, None, -1, :2], axis=-1).min(axis=1)


def final_pose_coverage(modes: np.ndarray, human: np.ndarray, radius: float) -> float:
    """Fraction of scenes where some mode's final position lies within `radius` [m] of the human's."""
    return float((min_final_error(modes, human) <= radius).mean())


def oracle_gap(candidate_scores: np.ndarray, chosen: np.ndarray) -> dict[str, float]:
    """{"chosen", "oracle", "gap"}: the mean score (S, K) of the chosen candidate (S,) of each scene, of its best
    candidate (the oracle of K), and their difference (what a perfect selector would add)."""
    s = np.asarray(candidate_scores, dtype=np.float64)
    chosen = np.asarray(chosen)
    if s.ndim != 2 or chosen.shape != (s.shape[0],):
        raise ValueError(f"scores must be (S, K) and chosen (S,), got {s.shape} and {chosen.shape}")
    top = float(s[np.arange(len(s)), chosen].mean())
    best = float(s.max(axis=1).mean())
    return {"chosen": top, "oracle": best, "gap": best - top}
