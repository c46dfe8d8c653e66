"""A candidate's scores do not depend on the BLAS thread count nor on the batch it is scored in.

Both hold by construction: the simulator reduces every proposal's rows on its own in a fixed order (no BLAS
kernel chosen by batch shape), and the only LAPACK calls factor one proposal's matrix at a time. The README
section "Numerical guarantees" states what holds across machines.
"""
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from scoring import simulation
from scoring.golden import load_golden_dir, require_golden_dir
from scoring.pdm_score import score_candidates

from test_vectorised import _candidates, _road_scene


def _score(cache, cands, metric, threads):
    simulation._speed_fit_operator.cache_clear()  # recompute the cached operator under this thread count
    with threadpool_limits(limits=threads):
        return score_candidates(cache, cands, metric, keep_states=True)


@pytest.mark.parametrize("name", ["pdms-v1.1", "epdms-v2"])
def test_blas_thread_count_does_not_change_scores(name):
    for g in load_golden_dir(require_golden_dir(name))[:6]:
        one = _score(g.cache, g.candidate_array(), g.metric, 1)
        two = _score(g.cache, g.candidate_array(), g.metric, 2)
        for k, v in one.subscores.items():
            np.testing.assert_array_equal(two.subscores[k], v, err_msg=k)  # NaN == NaN here
        for field in ("score", "progress_m", "ep_max_progress_m", "at_fault_collision_step", "ttc_violation_step"):
            np.testing.assert_array_equal(getattr(two, field), getattr(one, field), err_msg=field)
        np.testing.assert_array_equal(two.candidate_states, one.candidate_states)
        np.testing.assert_array_equal(two.reference_states, one.reference_states)


@pytest.mark.parametrize("metric", ["pdms-v1.1", "epdms-v2"])
def test_any_batch_composition_gives_the_same_numbers(metric):
    cache, cands = _road_scene(51), _candidates(24, seed=1)
    full = score_candidates(cache, cands, metric, keep_states=True)
    order = np.random.default_rng(0).permutation(len(cands))
    start = 0
    for size in (1, 2, 3, 5, 6, 7):  # chunks of a shuffled batch
        idx = order[start:start + size]
        part = score_candidates(cache, cands[idx], metric, keep_states=True)
        for j, i in enumerate(idx):
            for k, v in full.subscores.items():
                a, b = v[i], part.subscores[k][j]
                assert (a == b) or (np.isnan(a) and np.isnan(b)), (k, a, b)
            assert full.score[i] == part.score[j] and full.progress_m[i] == part.progress_m[j]
            np.testing.assert_array_equal(full.candidate_states[i], part.candidate_states[j])
        start += size
    assert start == len(cands)
