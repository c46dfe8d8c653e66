"""The metric cache file format: exact round trip, validation, atomic writes, clear errors."""
import numpy as np
import pytest

from scenes.metric_cache import (
    MapPolygon,
    MetricCache,
    Observation,
    PastTrajectory,
    load_metric_cache,
    save_metric_cache,
)


def _cache(num_tracks=2, steps=51) -> MetricCache:
    rng = np.random.default_rng(0)
    present = np.ones((steps, num_tracks), bool)
    if num_tracks:
        present[30:, 0] = False
    vals = {k: np.where(present, rng.normal(size=(steps, num_tracks)), np.nan) for k in ("x", "y", "heading", "vx", "vy")}
    obs = Observation(
        tokens=tuple(f"t{i}" for i in range(num_tracks)),
        types=("vehicle", "traffic_cone")[:num_tracks],
        length=np.full(num_tracks, 4.5), width=np.full(num_tracks, 1.9), height=np.full(num_tracks, 1.6),
        present=present, **vals,
    )
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10.0]])
    red = [()] * steps
    red[3] = ("lc_1",)
    return MetricCache(
        token="abc", log_name="log", scene_type="original", t0_us=123, ego_state=np.arange(11.0),
        map_polygons=(MapPolygon("rb_1", "roadblock", square), MapPolygon("lc_1", "lane_connector", square + 1)),
        route_lane_ids=("lc_1",), centerline=np.array([[0, 0, 0], [1, 0, 0.0]]), observation=obs,
        red_lights=tuple(red), pdm_closed_trajectory=np.zeros((51, 3)), human_trajectory=np.ones((8, 3)),
        past_trajectory=PastTrajectory(np.array([-1.5, -1.0, -0.5]), np.zeros((3, 11))),
        previous_token="prev", metadata={"map_name": "m", "speed_limit_mps": 13.9},
    )


@pytest.mark.parametrize("num_tracks", [0, 2])
def test_round_trip_is_exact(tmp_path, num_tracks):
    c = _cache(num_tracks)
    p = save_metric_cache(c, tmp_path / "a" / "abc.npz")
    d = load_metric_cache(p)
    assert (d.token, d.log_name, d.scene_type, d.t0_us, d.previous_token, d.metadata) == (
        c.token, c.log_name, c.scene_type, c.t0_us, c.previous_token, c.metadata)
    assert [(q.id, q.type) for q in d.map_polygons] == [(q.id, q.type) for q in c.map_polygons]
    for q, r in zip(d.map_polygons, c.map_polygons):
        np.testing.assert_array_equal(q.polygon, r.polygon)
    assert d.red_lights == c.red_lights and d.route_lane_ids == c.route_lane_ids
    for k in ("present", "x", "y", "heading", "vx", "vy", "length"):
        np.testing.assert_array_equal(getattr(d.observation, k), getattr(c.observation, k))
    assert d.observation.tokens == c.observation.tokens and d.observation.types == c.observation.types
    for k in ("ego_state", "centerline", "pdm_closed_trajectory", "human_trajectory"):
        np.testing.assert_array_equal(getattr(d, k), getattr(c, k))
    np.testing.assert_array_equal(d.past_trajectory.times_s, c.past_trajectory.times_s)
    assert list(p.parent.iterdir()) == [p]  # no temp file left behind


def test_validation_names_the_problem():
    c = _cache()
    with pytest.raises(ValueError, match="scene_type"):
        MetricCache(**{**c.__dict__, "scene_type": "real"})
    with pytest.raises(ValueError, match="red light 'nope'"):
        MetricCache(**{**c.__dict__, "red_lights": (("nope",),) + c.red_lights[1:]})
    with pytest.raises(ValueError, match="ego_state has shape"):
        MetricCache(**{**c.__dict__, "ego_state": np.zeros(10)})
    with pytest.raises(ValueError, match="type 'road'"):
        MapPolygon("x", "road", np.zeros((3, 2)))
    with pytest.raises(ValueError, match="strictly increasing"):
        PastTrajectory(np.array([-1.0, -1.5]), np.zeros((2, 11)))


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_metric_cache(tmp_path / "nope.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="bad.npz"):
        load_metric_cache(bad)
    other = tmp_path / "other.npz"
    np.savez(other, meta_json=np.array('{"format": "something-else"}'))
    with pytest.raises(ValueError, match="format"):
        load_metric_cache(other)
