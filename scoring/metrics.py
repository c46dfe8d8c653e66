"""The PDM sub-metrics as pure array functions, in one namespace, plus DAC, aggregation and the human filter.

Each sub-metric lives in a small module (collisions, comfort, progress, lane_keeping); this module re-exports
them and adds the few that are one-liners. navsim-reference.md sections 2 (v1.1) and 3 (v2).
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from scoring.collisions import (  # noqa: F401  (re-exports)
    NO_STEP,
    no_at_fault_collisions,
    remove_t0_overlaps,
    time_to_collision,
    traffic_light_compliance,
)
from scoring.comfort import comfort, extended_comfort, history_comfort, history_states  # noqa: F401
from scoring.config import ScorerConfig
from scoring.lane_keeping import ddc_score, ddc_window_max, lane_keeping  # noqa: F401
from scoring.progress import pair_ep, raw_progress  # noqa: F401


def drivable_area_compliance(non_drivable_area: np.ndarray) -> np.ndarray:
    """DAC (P,): 0 if some corner is off the drivable area at any step, no tolerance (ref 2.6)."""
    return np.all(~non_drivable_area, axis=-1).astype(np.float64)


def v1_score(nc: np.ndarray, dac: np.ndarray, ep: np.ndarray, ttc: np.ndarray, c: np.ndarray, ddc: np.ndarray,
             cfg: ScorerConfig) -> np.ndarray:
    """PDMS = NC * DAC * (5 EP + 5 TTC + 2 C + 0 DDC) / 12 (ref 2.11)."""
    w = (cfg.progress_weight, cfg.ttc_weight, cfg.comfort_weight, cfg.driving_direction_weight)
    weighted = (w[0] * ep + w[1] * ttc + w[2] * c + w[3] * ddc) / sum(w)
    return nc * dac * weighted


def v2_multiplier(nc: np.ndarray, dac: np.ndarray, ddc: np.ndarray, tlc: np.ndarray) -> np.ndarray:
    """Product of the v2 multiplicative metrics NC * DAC * DDC * TLC (ref 3.2)."""
    return nc * dac * ddc * tlc


def v2_score(prod: np.ndarray, ep: np.ndarray, ttc: np.ndarray, lk: np.ndarray, hc: np.ndarray, ec: np.ndarray,
             cfg: ScorerConfig) -> tuple[np.ndarray, np.ndarray]:
    """(EPDMS, EPDMS without EC) (ref 3.2): prod * weighted mean of EP, TTC, LK, HC (and EC).

    Where EC is NaN (no previous frame), EC and its weight are dropped, so EPDMS equals the 14-divisor value.
    """
    w = (cfg.progress_weight, cfg.ttc_weight, cfg.lane_keeping_weight, cfg.history_comfort_weight)
    partial = w[0] * ep + w[1] * ttc + w[2] * lk + w[3] * hc
    without_ec = prod * (partial / sum(w))
    we = cfg.extended_comfort_weight
    with np.errstate(invalid="ignore"):
        with_ec = prod * ((partial + we * ec) / (sum(w) + we))
    return np.where(np.isnan(ec), without_ec, with_ec), without_ec


def human_filter(candidate: Mapping[str, np.ndarray], human: Mapping[str, float],
                 columns: Sequence[str]) -> tuple[dict[str, np.ndarray], tuple[tuple[str, ...], ...]]:
    """v2 false-positive filter (ref 3.3): a sub-score the human scores exactly 0 is set to 1 for the candidate.

    Returns the filtered sub-scores and, per candidate, the columns whose value the filter changed.
    """
    out = {k: np.array(v, dtype=np.float64, copy=True) for k, v in candidate.items()}
    n = len(next(iter(candidate.values())))
    changed: list[list[str]] = [[] for _ in range(n)]
    for col in columns:
        if human[col] == 0.0:
            for i in np.flatnonzero(out[col] != 1.0):
                changed[i].append(col)
            out[col][:] = 1.0
    return out, tuple(tuple(c) for c in changed)
