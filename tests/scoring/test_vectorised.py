"""Scoring N candidates in one call gives each candidate exactly the score of its own [reference, candidate]
pair: EP is normalised within that pair only, never across the N candidates (design.md section 3).

"Exactly" is bit-for-bit on every CPU class: nothing in the scorer reduces across candidates or lets BLAS pick
a kernel by batch shape (scoring.simulation.rowwise_apply), so these equalities hold by construction."""

import numpy as np
import pytest

from scenes.metric_cache import MapPolygon, MetricCache, Observation
from scenes.vehicle import STATE_DIM, StateIndex
from scoring.golden import load_golden_dir, require_golden_dir
from scoring.pdm_score import score_candidates



def _road_scene(steps: int = 51) -> MetricCache:
    rect = lambda x0, y0, x1, y1: np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)  # noqa: E731
    polys = (MapPolygon("rb", "roadblock", rect(-60, -1.75, 300, 5.25)),
             MapPolygon("l0", "lane", rect(-60, -1.75, 300, 1.75)),
             MapPolygon("l1", "lane", rect(-60, 1.75, 300, 5.25)))
    k = np.arange(steps) * 0.1
    present = np.ones((steps, 1), dtype=bool)
    obs = Observation(("car",), ("vehicle",), np.array([4.6]), np.array([1.9]), np.array([1.5]), present,
                      x=(45.0 + 4.0 * k)[:, None], y=np.zeros((steps, 1)), heading=np.zeros((steps, 1)),
                      vx=np.full((steps, 1), 4.0), vy=np.zeros((steps, 1)))
    ego = np.zeros(STATE_DIM)
    ego[StateIndex.VELOCITY_X] = 9.0
    ref = np.zeros((51, 3))
    ref[:, 0] = 8.0 * np.arange(51) * 0.1
    cl = np.stack([np.arange(-60.0, 300.0), np.zeros(360), np.zeros(360)], axis=1)
    return MetricCache("v", "test", "synthetic", 5_000_000, ego, polys, ("l0", "l1"), cl, obs,
                       tuple(() for _ in range(steps)), ref, None)


def _candidates(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(1, 9)
    speed = rng.uniform(0.0, 16.0, n)[:, None]
    accel = rng.uniform(-3.0, 1.5, n)[:, None]
    x = np.maximum(speed * t + 0.5 * accel * t**2, 0.0)
    y = rng.uniform(-0.3, 0.3, n)[:, None] * t**2
    cands = np.stack([x, y, np.arctan2(np.gradient(y, axis=1), np.maximum(np.gradient(x, axis=1), 1e-3))], axis=-1)
    return cands.astype(np.float32).astype(np.float64)


def _assert_same(batch, alone, i):
    for k, v in batch.subscores.items():
        a, b = v[i], alone.subscores[k][0]
        assert (a == b) or (np.isnan(a) and np.isnan(b)), (k, a, b)
    assert batch.score[i] == alone.score[0]
    assert batch.progress_m[i] == alone.progress_m[0]
    assert batch.ep_max_progress_m[i] == alone.ep_max_progress_m[0]
    assert batch.at_fault_collision_step[i] == alone.at_fault_collision_step[0]
    assert batch.ttc_violation_step[i] == alone.ttc_violation_step[0]


@pytest.mark.parametrize("metric", ["pdms-v1.1", "epdms-v2"])
def test_batch_equals_one_by_one(metric):
    cache = _road_scene(51)
    cands = _candidates(24)
    batch = score_candidates(cache, cands, metric)
    for i in range(len(cands)):
        _assert_same(batch, score_candidates(cache, cands[i:i + 1], metric), i)


def test_ep_is_per_pair_not_across_candidates():
    cache = _road_scene(51)
    cands = np.zeros((2, 8, 3))
    cands[0, :, 0] = 8.0 * 0.5 * np.arange(1, 9) * 0.5  # slow: about half the reference's progress
    cands[1, :, 0] = 8.0 * 0.5 * np.arange(1, 9) * 1.5  # fast: further than the reference
    r = score_candidates(cache, cands, "pdms-v1.1")
    ref = r.reference_progress_m
    assert r.progress_m[1] > ref > r.progress_m[0] > 5.0
    # The slow candidate is normalised by the reference, not by the fast candidate.
    assert r.subscores["EP"][0] == pytest.approx(r.progress_m[0] / ref, abs=1e-12)
    assert r.subscores["EP"][1] == 1.0 and r.reference_ep[1] == pytest.approx(ref / r.progress_m[1], abs=1e-12)
    assert r.ep_max_progress_m[0] == pytest.approx(ref) and r.ep_max_progress_m[1] == pytest.approx(r.progress_m[1])


@pytest.mark.parametrize("name", ["pdms-v1.1", "epdms-v2"])
def test_golden_scenes_batch_equals_one_by_one(name):
    for g in load_golden_dir(require_golden_dir(name)):
        cands = g.candidate_array()
        batch = score_candidates(g.cache, cands, g.metric)
        for i in range(len(cands)):
            _assert_same(batch, score_candidates(g.cache, cands[i:i + 1], g.metric), i)
