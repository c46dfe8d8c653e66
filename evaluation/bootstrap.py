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


def seed_pooled_bootstrap(deltas, n_boot: int = DEFAULT_RESAMPLES, seed: int = 0,
                          level: float = DEFAULT_LEVEL) -> Interval:
    """Interval of the seed-mean paired difference that accounts for both the scenes and the training seeds.

    deltas: (K, S) per-scene differences of K independently trained models (seeds) on the same S scenes. Each
    resample draws the scenes with replacement (one draw shared by every seed: the comparison stays paired) and
    the K seeds with replacement, and takes the mean over the drawn seeds of each one's mean over the drawn scenes.
    The point estimate is the mean over seeds and scenes. Scenes with a NaN for any seed are dropped. With one seed
    it is exactly `bootstrap_mean` of that seed's differences (the same scene draws for the same `seed`)."""
    if not isinstance(n_boot, int) or n_boot < 1:
        raise ValueError(f"n_boot must be a positive integer, got {n_boot!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    d = np.asarray(deltas, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] < 1:
        raise ValueError(f"deltas must be (seeds, scenes), got shape {d.shape}")
    d = d[:, np.all(np.isfinite(d), axis=0)]
    k_seeds, n = d.shape
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0, level)
    if k_seeds == 1:
        return bootstrap_mean(d[0], n_boot=n_boot, seed=seed, level=level)
    scene_rng, seed_rng = np.random.default_rng(seed), np.random.default_rng([seed, 1])
    pooled = np.empty(n_boot)
    per_chunk = max(1, _CHUNK // (n * k_seeds))
    for start in range(0, n_boot, per_chunk):
        k = min(per_chunk, n_boot - start)
        idx = scene_rng.integers(0, n, size=(k, n))  # the same scene draws as bootstrap_mean's
        per_seed = d[:, idx].mean(axis=2)  # (K, k): each seed's mean over each resample's scenes
        picks = seed_rng.integers(0, k_seeds, size=(k, k_seeds))
        pooled[start:start + k] = per_seed[picks, np.arange(k)[:, None]].mean(axis=1)
    a = (1.0 - level) / 2.0
    low, high = np.quantile(pooled, [a, 1.0 - a])
    mean = float(d.mean())
    if np.all(d == d.flat[0]):
        low = high = mean
    return Interval(mean, float(low), float(high), n, level)


def half_width_for(sd: float, n: int, level: float = DEFAULT_LEVEL) -> float:
    """Normal-approximation half-width of the interval of a mean of n values with standard deviation `sd` (the
    power statement: how many scenes an interval of a given width needs)."""
    from scipy.stats import norm

    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return float(norm.ppf(0.5 + level / 2) * sd / math.sqrt(n))
