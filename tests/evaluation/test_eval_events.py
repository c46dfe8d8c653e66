"""The events the evaluation stage records for the browser agree with the sub-scores they explain."""
import numpy as np

from evaluation.evaluate import EVENTS, PATH_VARIANTS, SIM_STEPS, load_planner_eval


def test_event_steps_match_the_subscores(small_benchmark):
    # by construction: NC < 1 iff an at-fault collision step exists; DAC = 0 iff some step is off-road;
    # TTC = 0 iff a TTC violation step exists (scoring/collisions.py, scoring/metrics.py)
    for npz in sorted((small_benchmark / "run" / "eval").glob("*.npz")):
        ev = load_planner_eval(npz)
        sc = ev["scores"]
        ok = np.isfinite(sc["pdms/score"])
        assert ok.any()
        for k in EVENTS:
            e = ev["events"][k]
            assert e.shape == sc["pdms/score"].shape
            assert np.all(np.isnan(e[~ok])) and np.all(e[ok] >= -1) and np.all(e[ok] < SIM_STEPS)
            assert np.all(e[ok] == np.round(e[ok]))
        assert np.array_equal(sc["pdms/NC"][ok] < 1, ev["events"]["collision_step"][ok] >= 0)
        assert np.array_equal(sc["pdms/DAC"][ok] == 0, ev["events"]["offroad_step"][ok] >= 0)
        assert np.array_equal(sc["pdms/TTC"][ok] == 0, ev["events"]["ttc_step"][ok] >= 0)
        names = [str(n) for n in ev["events"]["path_variants"]]
        assert names == [n for n in PATH_VARIANTS if n in ev["names"]]
        path = ev["events"]["path_xy"]
        assert path.shape == (len(ev["tokens"]), len(names), SIM_STEPS, 2)
        row_ok = ok[:, ev["names"].index("original")]
        # the simulated path starts at the rear axle at t0, the ego frame's origin
        assert np.allclose(path[row_ok, names.index("original"), 0], 0.0, atol=1e-6)


def test_paths_are_the_scorers_simulation(small_benchmark):
    from scenes.dataclasses import SceneFilter, global_to_local
    from scenes.loader import SceneLoader
    from scenes.metric_cache import cache_path, load_metric_cache
    from scoring.pdm_score import score_candidates

    data = small_benchmark / "run" / "data"
    loader = SceneLoader(data, "navtest", SceneFilter(frame_interval=1))
    ev = load_planner_eval(small_benchmark / "run" / "eval" / "ego-mlp.npz")
    names = [str(n) for n in ev["events"]["path_variants"]]
    for i, tok in enumerate(ev["tokens"][:2]):
        cache = load_metric_cache(cache_path(data, loader.log_name(tok), tok))
        cols = [ev["names"].index(n) for n in names]
        r = score_candidates(cache, ev["trajectories"][i, cols].astype(np.float64), "pdms-v1.1", keep_states=True)
        want = global_to_local(r.candidate_states[..., :3], cache.ego_state[:3])[..., :2]
        assert np.allclose(ev["events"]["path_xy"][i], want, atol=1e-9)
        for k, field in (("collision_step", "at_fault_collision_step"), ("ttc_step", "ttc_violation_step")):
            assert np.array_equal(ev["events"][k][i, cols], getattr(r, field))


def test_scores_are_unchanged_by_keeping_details(small_benchmark):
    """The evaluation now asks the scorer to keep its details (for the off-road step): same scores."""
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.metric_cache import cache_path, load_metric_cache
    from scoring.pdm_score import score_candidates

    data = small_benchmark / "run" / "data"
    loader = SceneLoader(data, "navtest", SceneFilter(frame_interval=1))
    ev = load_planner_eval(small_benchmark / "run" / "eval" / "constant-velocity.npz")
    for i, tok in enumerate(ev["tokens"][:3]):
        cache = load_metric_cache(cache_path(data, loader.log_name(tok), tok))
        cand = ev["trajectories"][i, :4].astype(np.float64)
        a = score_candidates(cache, cand, "pdms-v1.1")
        b = score_candidates(cache, cand, "pdms-v1.1", keep_states=True, keep_details=True)
        assert np.array_equal(a.score, b.score)
        for k, v in a.subscores.items():
            assert np.array_equal(v, b.subscores[k])
