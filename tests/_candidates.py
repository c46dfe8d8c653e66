"""Plausible candidate trajectories for head tests: constant speed and yaw rate, 8 poses at 0.5 s."""
from __future__ import annotations

import numpy as np


def candidates(n: int, seed: int = 0) -> np.ndarray:
    """(n, 8, 3) float32: speeds 2-12 m/s, yaw rates -0.3..0.3 rad/s, seeded."""
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(1, 9)
    v = rng.uniform(2, 12, (n, 1))
    yaw = rng.uniform(-0.3, 0.3, (n, 1))
    return np.stack([v * t, 0.5 * v * yaw * t ** 2, yaw * t], -1).astype(np.float32)
