"""Balanced high/low sampling of scored candidates, and the two supervision labels (pure functions)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.contract import wrap_heading

SIDE_HUMAN, SIDE_HIGH, SIDE_LOW = 0, 1, 2
FILL_NONE, FILL_HIGH_SHORT, FILL_LOW_SHORT = 0, 1, 2  # which side had fewer than n_half (and was filled)


class TooFewCandidates(ValueError):
    """A scene with fewer than 2 n_half scored candidates cannot give N_d rows."""


@dataclass(frozen=True)
class BalancedSample:
    indices: np.ndarray  # (2 n_half,) into the scored candidates: high picks first, then low picks
    side: np.ndarray  # (2 n_half,) SIDE_HIGH or SIDE_LOW
    n_high: int  # high candidates available
    n_low: int  # low candidates available
    fill: int  # FILL_NONE, FILL_HIGH_SHORT (took every high, rest from low) or FILL_LOW_SHORT


def balanced_sample(pdms: np.ndarray, n_half: int, split_threshold: float, rng: np.random.Generator
                    ) -> BalancedSample:
    """`n_half` candidates with PDMS >= `split_threshold` and `n_half` below, without replacement.

    When one side has fewer than `n_half`, all of it is taken and the other side fills up to 2 n_half.
    NaN scores (unscored candidates) are never sampled.
    """
    pdms = np.asarray(pdms, dtype=np.float64)
    ok = np.isfinite(pdms)
    high = np.flatnonzero(ok & (pdms >= split_threshold))
    low = np.flatnonzero(ok & (pdms < split_threshold))
    if len(high) + len(low) < 2 * n_half:
        raise TooFewCandidates(f"{len(high) + len(low)} scored candidates, need 2 * n_half = {2 * n_half}")
    take_high = min(n_half, len(high))
    take_low = min(n_half, len(low))
    fill = FILL_NONE
    if take_high < n_half:
        fill, take_low = FILL_HIGH_SHORT, 2 * n_half - take_high
    elif take_low < n_half:
        fill, take_high = FILL_LOW_SHORT, 2 * n_half - take_low
    h = rng.permutation(high)[:take_high]
    lo = rng.permutation(low)[:take_low]
    side = np.concatenate([np.full(take_high, SIDE_HIGH), np.full(take_low, SIDE_LOW)]).astype(np.int8)
    return BalancedSample(np.concatenate([h, lo]).astype(np.int64), side, len(high), len(low), fill)


def confidence_labels(pdms: np.ndarray, human_threshold: float, is_human: np.ndarray) -> np.ndarray:
    """p_gt: 0 (keep) where PDMS > `human_threshold` or the row is the human trajectory, else 1 (correct).

    A score exactly at the threshold does not exceed it, so it is labelled 1.
    """
    pdms = np.asarray(pdms, dtype=np.float64)
    if not np.isfinite(human_threshold):
        raise ValueError(f"human threshold must be finite, got {human_threshold}")
    keep = (pdms > human_threshold) | np.asarray(is_human, dtype=bool)
    return np.where(keep, 0, 1).astype(np.int8)


def direction_labels(human: np.ndarray, candidates: np.ndarray, eps: float = 1e-6
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(residual, u_gt, mask) for candidates (..., 8, 3) towards the human trajectory (8, 3).

    residual = tau_gt - tau with the heading difference wrapped to [-pi, pi); u_gt = residual / ||residual||
    over the flattened 24-vector. Where ||residual|| < eps, u_gt is undefined: it is set to 0 and mask False.
    """
    human = np.asarray(human, dtype=np.float64)
    cand = np.asarray(candidates, dtype=np.float64)
    residual = human - cand  # (..., 8, 3)
    residual[..., 2] = wrap_heading(residual[..., 2])
    norm = np.linalg.norm(residual.reshape(*residual.shape[:-2], -1), axis=-1)  # (...,)
    mask = norm >= eps
    safe = np.where(mask, norm, 1.0)[..., None, None]
    u = np.where(mask[..., None, None], residual / safe, 0.0)
    return residual.astype(np.float32), u.astype(np.float32), mask
