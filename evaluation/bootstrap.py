"""Paired bootstrap confidence intervals over scenes (seeded, percentile method).

A benchmark row differs from its original by a fraction of a PDMS point, so every change is reported with a
95% interval of the mean per-scene difference: resample the scenes with replacement, take the mean difference
of each resample, read the 2.5% and 97.5% quantiles. The same seed draws the same resampled scene sets for
every comparison of a split, so the intervals of two rows over the same scenes are comparable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DEFAULT_RESAMPLES = 2000
DEFAULT_LEVEL = 0.95
_CHUNK = 4_000_000  # resample indices drawn per chunk (n_boot x n ints), to bound memory


@dataclass(frozen=True)
class Interval:
    """The mean of per-scene values (or differences) and its bootstrap interval."""

    mean: float
    low: float
    high: float
    n: int  # scenes used (pairs with a NaN on either side are dropped)
    level: float = DEFAULT_LEVEL

    @property
    def excludes_zero(self) -> bool:
        return self.n > 0 and (self.low > 0 or self.high < 0)

    def scaled(self, k: float) -> "Interval":
        return Interval(self.mean * k, self.low * k, self.high * k, self.n, self.level)

    def format(self, scale: float = 100.0, digits: int = 2) -> str:
        """'+0.31 [+0.12, +0.50]' (in points when scale=100)."""
        if self.n == 0 or not math.isfinite(self.mean):
            return "n/a"
        s = self.scaled(scale)
        return f"{s.mean:+.{digits}f} [{s.low:+.{digits}f}, {s.high:+.{digits}f}]"

    def to_dict(self) -> dict:
        return {"mean": self.mean, "low": self.low, "high": self.high, "n": self.n, "level": self.level}


def bootstrap_mean(values, n_boot: int = DEFAULT_RESAMPLES, seed: int = 0, level: float = DEFAULT_LEVEL) -> Interval:
    """Percentile bootstrap interval of the mean of `values` (NaNs dropped)."""
    if not isinstance(n_boot, int) or n_boot < 1:
        raise ValueError(f"n_boot must be a positive integer, got {n_boot!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    n = len(v)
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0, level)
    rng = np.random.default_rng(seed)
    means = np.empty(n_boot)
    per_chunk = max(1, _CHUNK // n)
    for start in range(0, n_boot, per_chunk):
        k = min(per_chunk, n_boot - start)
        idx = rng.integers(0, n, size=(k, n))  # (k, n) resampled scene indices
        means[start:start + k] = v[idx].mean(axis=1)
    a = (1.0 - level) / 2.0
    low, high = np.quantile(means, [a, 1.0 - a])
    mean = float(v.mean())
    # a constant sample gives identical resample means; keep the interval exactly on the mean (no float drift)
    if np.all(v == v[0]):
        low = high = mean
    return Interval(mean, float(low), float(high), n, level)


def paired_bootstrap(treatment, baseline, n_boot: int = DEFAULT_RESAMPLES, seed: int = 0,
                     level: float = DEFAULT_LEVEL) -> Interval:
    """Interval of mean(treatment - baseline) over scenes; both (S,) in the same scene order."""
    t = np.asarray(treatment, dtype=np.float64).reshape(-1)
    b = np.asarray(baseline, dtype=np.float64).reshape(-1)
    if t.shape != b.shape:
        raise ValueError(f"paired samples need equal lengths, got {t.shape} and {b.shape}")
    return bootstrap_mean(t - b, n_boot=n_boot, seed=seed, level=level)
