"""Real-data path throughput on the NAVSIM v1.1 cache fixture (shared/golden/navsim-cache-v1.1, 24 scenes):

- import: official `metric_cache.pkl` -> restricted unpickle -> convert -> our `.npz`, scenes per second;
- scoring on the imported caches: N = 64 candidates per scene (the fixture's 7, repeated and jittered), candidate-
  scores per second over all 24 scenes.

Run ``python -m pytest perf/test_navsim_import_throughput.py --benchmark-json=import.json`` and read
``scenes_per_s`` / ``candidate_scores_per_s`` in extra_info.
"""
from __future__ import annotations

import numpy as np
import pytest

from navsim_import.convert import convert_metric_cache
from navsim_import.unpickler import read_cache_file
from scenes.metric_cache import cache_path, load_metric_cache, save_metric_cache
from scoring.golden import default_golden_root
from scoring.pdm_score import score_candidates

FIXTURE = default_golden_root() / "navsim-cache-v1.1"
N = 64


def _files():
    files = sorted((FIXTURE / "metric_cache").glob("*/*/*/metric_cache.pkl"))
    if len(files) != 24:
        raise FileNotFoundError(f"expected the 24-scene NAVSIM cache fixture at {FIXTURE}")
    return files


def _import_all(files, out):
    for f in files:
        cache = convert_metric_cache(read_cache_file(f))
        save_metric_cache(cache, cache_path(out, cache.log_name, cache.token))


def test_import_fixture(benchmark, tmp_path):
    files = _files()
    benchmark.pedantic(_import_all, args=(files, tmp_path), rounds=5, iterations=1, warmup_rounds=1)
    assert len(list((tmp_path / "metric_cache").glob("*/*.npz"))) == 24
    benchmark.extra_info["scenes"] = len(files)
    if benchmark.stats is not None:
        benchmark.extra_info["scenes_per_s"] = len(files) / benchmark.stats.stats.median


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    out = tmp_path_factory.mktemp("imported")
    _import_all(_files(), out)
    with np.load(FIXTURE / "candidates.npz", allow_pickle=False) as z:
        tokens, traj = [str(t) for t in z["tokens"]], z["trajectories"].astype(np.float64)
    caches = [load_metric_cache(next((out / "metric_cache").glob(f"*/{t}.npz"))) for t in tokens]
    rng = np.random.default_rng(0)
    k = traj.shape[1]
    jitter = rng.normal(0, 0.05, (len(tokens), N, 8, 3)) * (np.arange(N) >= k)[None, :, None, None]
    cands = traj[:, np.arange(N) % k] + jitter
    return caches, cands


def _score_all(caches, cands):
    return [score_candidates(c, x, "pdms-v1.1").score for c, x in zip(caches, cands)]


def test_score_imported_caches_n64(benchmark, imported):
    caches, cands = imported
    scores = benchmark.pedantic(_score_all, args=(caches, cands), rounds=5, iterations=1, warmup_rounds=1)
    assert len(scores) == 24 and all(s.shape == (N,) for s in scores)
    benchmark.extra_info["n_candidates"] = N
    if benchmark.stats is not None:
        benchmark.extra_info["candidate_scores_per_s"] = len(caches) * N / benchmark.stats.stats.median
