"""PDM-Closed on hand-built scenes: it follows the route, brakes behind a stopped car, and is a valid EP reference."""
import numpy as np
import pytest

from scenes.dataclasses import global_to_local
from scenes.metric_cache import MapPolygon, MetricCache, Observation
from scoring.pdm_closed import (
    Path,
    PDMClosedConfig,
    _near_path,
    _object_table,
    add_pdm_closed_reference,
    forecast_observation,
    unroll_proposal,
)
from scoring.pdm_score import score_candidates


def _road_cache(objects=(), speed=10.0, speed_limit=15.0, steps=51) -> MetricCache:
    """A straight two-lane road along +x (lanes at y = 0 and y = 3.5), ego at the origin in the right lane."""
    def rect(x0, x1, y0, y1):
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)

    polys = (
        MapPolygon("rb", "roadblock", rect(-60, 400, -1.75, 5.25)),
        MapPolygon("lane_r", "lane", rect(-60, 400, -1.75, 1.75)),
        MapPolygon("lane_l", "lane", rect(-60, 400, 1.75, 5.25)),
    )
    xs = np.arange(-60.0, 400.0, 1.0)
    centerline = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], -1)
    m = len(objects)
    shape = (steps, m)
    obs = Observation(
        tokens=tuple(f"obj{i}" for i in range(m)),
        types=tuple(o["type"] for o in objects),
        length=np.array([4.5] * m), width=np.array([1.9] * m), height=np.array([1.6] * m),
        present=np.ones(shape, bool),
        x=np.array([[o["x"] + o.get("vx", 0.0) * 0.1 * k for o in objects] for k in range(steps)]).reshape(shape),
        y=np.array([[o["y"] for o in objects]] * steps).reshape(shape),
        heading=np.zeros(shape), vx=np.array([[o.get("vx", 0.0) for o in objects]] * steps).reshape(shape),
        vy=np.zeros(shape),
    )
    ego = np.zeros(11)
    ego[3] = speed
    return MetricCache(
        token="t", log_name="l", scene_type="original", t0_us=1_000_000, ego_state=ego, map_polygons=polys,
        route_lane_ids=("lane_r", "lane_l"), centerline=centerline, observation=obs, red_lights=((),) * steps,
        pdm_closed_trajectory=None, human_trajectory=np.zeros((8, 3)),
        metadata={"speed_limit_mps": speed_limit},
    )


def _local_plan(cache: MetricCache) -> np.ndarray:
    return global_to_local(cache.pdm_closed_trajectory[5:41:5], cache.ego_state[:3])


def test_free_road_accelerates_to_the_speed_limit_along_the_route():
    cache = add_pdm_closed_reference(_road_cache())
    plan = cache.pdm_closed_trajectory
    assert plan.shape == (51, 3)
    np.testing.assert_allclose(plan[:, 1], 0.0, atol=1e-6)  # on the centerline (the offsets lose on progress)
    speeds = np.diff(plan[:, 0]) / 0.1
    assert np.all(np.diff(speeds) >= -1e-9) and speeds[-1] == pytest.approx(15.0, abs=0.6)
    res = score_candidates(cache, _local_plan(cache)[None])
    assert res.subscores["NC"][0] == 1 and res.subscores["DAC"][0] == 1 and res.score[0] > 0.95


def test_brakes_behind_a_stopped_car_without_collision():
    cache = add_pdm_closed_reference(_road_cache([{"type": "vehicle", "x": 35.0, "y": 0.0}]))
    plan = cache.pdm_closed_trajectory
    # the front bumper (rear axle + 4.049 m) stays behind the car's rear (35 - 2.25) at every step
    assert np.all(plan[:, 0] + 4.049 < 35.0 - 2.25)
    res = score_candidates(cache, _local_plan(cache)[None])
    assert res.subscores["NC"][0] == 1.0


def test_follows_a_moving_leader_at_its_speed_or_slower():
    cache = add_pdm_closed_reference(_road_cache([{"type": "vehicle", "x": 25.0, "y": 0.0, "vx": 6.0}]))
    plan = cache.pdm_closed_trajectory
    leader_x = 25.0 + 6.0 * 0.1 * np.arange(51)
    assert np.all(plan[:, 0] + 4.049 < leader_x - 2.25)


def test_forecast_is_constant_velocity_from_t0():
    cache = _road_cache([{"type": "vehicle", "x": 10.0, "y": 3.5, "vx": 4.0}, {"type": "traffic_cone", "x": 5.0,
                                                                                 "y": -1.0, "vx": 3.0}])
    f = forecast_observation(cache, 51)
    np.testing.assert_allclose(f.x[:, 0], 10.0 + 0.4 * np.arange(51))
    np.testing.assert_allclose(f.x[:, 1], 5.0)  # static objects never move, whatever velocity they carry


def test_path_lookup_and_offsets():
    p = Path(np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 0.0, 0.0], [20.0, 0.0, 0.0]]))
    assert p.length == pytest.approx(20.0)
    np.testing.assert_allclose(p.interpolate(np.array([-5.0, 5.0, 50.0]))[:, 0], [1e-5, 5.0, 20.0])
    np.testing.assert_allclose(p.offset(1.0).points[:, 1], 1.0)  # positive offset = left
    assert PDMClosedConfig().speed_limit_fractions == (0.2, 0.4, 0.6, 0.8, 1.0)


def test_objects_out_of_the_corridors_reach_are_dropped_without_changing_the_unroll():
    """`_near_path` keeps what can touch a corridor (half the ego width, square caps) and drops only the rest."""
    objects = [{"type": "vehicle", "x": 30.0, "y": 0.0, "vx": 2.0},  # the leader
               {"type": "vehicle", "x": 20.0, "y": 3.0, "vx": 8.0},  # within reach (box edge at y = 2.05), never hit
               {"type": "vehicle", "x": 40.0, "y": 12.0}]  # far off the road
    cache = _road_cache(objects)
    table = _object_table(forecast_observation(cache, 51), 0.0, 51)
    path = Path(cache.centerline)
    near = _near_path(path, table, [])
    assert [len(p) for p, _ in near] == [2] * 51
    assert all(np.array_equal(v, full[1][:2]) for (_, v), full in zip(near, table))
    everything = [(np.asarray(polys, dtype=object), np.asarray(speeds, np.float64)) for polys, speeds in table]
    for target in (3.0, 15.0):
        a = unroll_proposal(path, cache.ego_state, target, everything, 50, PDMClosedConfig(), 75.0)
        b = unroll_proposal(path, cache.ego_state, target, near, 50, PDMClosedConfig(), 75.0)
        assert np.array_equal(a, b)  # the same floating-point operations on the same leader
