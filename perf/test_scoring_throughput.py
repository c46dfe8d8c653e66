"""Scorer throughput: candidate-scores per second for N = 1, 16, 64 candidates per scene (goal: >= 2,000/s at N = 64).

Scenes: golden v1.1 A1 (a stopped car, three lanes, an oncoming road) and v2 F1 (a parked car, the human
filter runs), so every sub-metric does real work; candidates are its own candidates, repeated and jittered to N. Run:
    python -m pytest perf/test_scoring_throughput.py --benchmark-json=scoring.json
and read `candidate_scores_per_s` in each benchmark's extra_info.
"""

import numpy as np
import pytest

from scoring.golden import default_golden_root, load_golden
from scoring.pdm_score import score_candidates

GOLDEN = default_golden_root()


SCENES = {"pdms-v1.1": "pdms-v1.1/A1_stopped_car_3lane.json", "epdms-v2": "epdms-v2/F1_human_overtakes_parked_car.json"}


@pytest.mark.parametrize("metric", ["pdms-v1.1", "epdms-v2"])
@pytest.mark.parametrize("n", [1, 16, 64])
def test_score_candidates(benchmark, n, metric):
    scene = load_golden(GOLDEN / SCENES[metric])
    base = np.stack(list(scene.candidates.values()))
    rng = np.random.default_rng(0)
    cands = base[np.arange(n) % len(base)] + rng.normal(0, 0.05, (n, 8, 3)) * (np.arange(n) >= len(base))[:, None, None]
    result = benchmark(score_candidates, scene.cache, cands, metric)
    assert result.score.shape == (n,)
    benchmark.extra_info["n_candidates"] = n
    if benchmark.stats is not None:  # None under --benchmark-disable (the quick functional pass in CI)
        benchmark.extra_info["candidate_scores_per_s"] = n / benchmark.stats.stats.median
