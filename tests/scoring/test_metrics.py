"""Definition tests of every PDM sub-metric on hand-built scenes (navsim-reference.md sections 2 and 3).

Most tests feed exactly known ego states to ``score_simulated`` (the scoring half of ``score_candidates``), so
each expectation follows from the definition alone. The road: a straight two-lane carriageway along +x (route
lanes lane_0 at y = 0 and lane_1 at y = 3.5), an oncoming lane_2 at y = 7, roadblocks covering them; the
centerline is y = 0.
"""
from __future__ import annotations

import numpy as np
import pytest

from scenes.metric_cache import MapPolygon, MetricCache, Observation, PastTrajectory
from scenes.vehicle import PACIFICA, STATE_DIM, StateIndex
from scoring import metrics as M
from scoring.collisions import NO_STEP, relative_angle
from scoring.comfort import history_states
from scoring.config import ExtendedComfortConfig, config_for
from scoring.geometry import MapIndex, ego_areas, ego_coords
from scoring.pdm_score import ScoringError, prepare_scene, score_candidates, score_simulated

DT = 0.1
T = 41
V1, V2 = "pdms-v1.1", "epdms-v2"


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def road_map(extra: tuple[MapPolygon, ...] = ()) -> tuple[MapPolygon, ...]:
    return (
        MapPolygon("rb_fwd", "roadblock", rect(-60, -1.75, 300, 5.25)),
        MapPolygon("rb_bwd", "roadblock", rect(-60, 5.25, 300, 8.75)),
        MapPolygon("lane_0", "lane", rect(-60, -1.75, 300, 1.75)),
        MapPolygon("lane_1", "lane", rect(-60, 1.75, 300, 5.25)),
        MapPolygon("lane_2", "lane", rect(-60, 5.25, 300, 8.75)),
    ) + extra


def states_line(v0: float, a: float = 0.0, y: float = 0.0, x0: float = 0.0, heading: float = 0.0,
                n: int = T) -> np.ndarray:
    """Kinematically consistent straight-line states (rear axle), stopping at v = 0."""
    t = np.arange(n) * DT
    if a < 0:
        t_stop = -v0 / a
        tt = np.minimum(t, t_stop)
        s = v0 * tt + 0.5 * a * tt**2
        v = np.maximum(v0 + a * t, 0.0)
        acc = np.where(t < t_stop, a, 0.0)
    else:
        s, v, acc = v0 * t + 0.5 * a * t**2, v0 + a * t, np.full(n, a)
    out = np.zeros((n, STATE_DIM))
    out[:, StateIndex.X] = x0 + s * np.cos(heading)
    out[:, StateIndex.Y] = y + s * np.sin(heading)
    out[:, StateIndex.HEADING] = heading
    out[:, StateIndex.VELOCITY_X] = v
    out[:, StateIndex.ACCELERATION_X] = acc
    return out


def track(token: str, kind: str, x, y, heading=0.0, vx=0.0, vy=0.0, length=4.6, width=1.9, steps=51, present=None):
    """One observation column as a dict of (steps,) arrays."""
    x = np.broadcast_to(np.asarray(x, dtype=np.float64), (steps,)).copy()
    return dict(token=token, type=kind, length=length, width=width, x=x,
                y=np.broadcast_to(np.asarray(y, dtype=np.float64), (steps,)).copy(),
                heading=np.broadcast_to(np.asarray(heading, dtype=np.float64), (steps,)).copy(),
                vx=np.broadcast_to(np.asarray(vx, dtype=np.float64), (steps,)).copy(),
                vy=np.broadcast_to(np.asarray(vy, dtype=np.float64), (steps,)).copy(),
                present=np.ones(steps, dtype=bool) if present is None else np.asarray(present, dtype=bool))


def observation(tracks: list[dict], steps: int = 51) -> Observation:
    if not tracks:
        return Observation.empty(steps)
    present = np.stack([t["present"] for t in tracks], axis=1)
    cols = {k: np.where(present, np.stack([t[k] for t in tracks], axis=1), np.nan)
            for k in ("x", "y", "heading", "vx", "vy")}
    return Observation(tuple(t["token"] for t in tracks), tuple(t["type"] for t in tracks),
                       np.array([t["length"] for t in tracks]), np.array([t["width"] for t in tracks]),
                       np.full(len(tracks), 1.5), present, **cols)


def scene(tracks: list[dict] = (), steps: int = 51, v0: float = 10.0, extra_polys: tuple = (),
          red: tuple | None = None, scene_type: str = "synthetic", human: np.ndarray | None = None,
          past: PastTrajectory | None = None, ref_speed: float = 10.0) -> MetricCache:
    ego = np.zeros(STATE_DIM)
    ego[StateIndex.VELOCITY_X] = v0
    cl = np.stack([np.arange(-60.0, 300.0, 1.0), np.zeros(360), np.zeros(360)], axis=1)
    ref = np.zeros((51, 3))
    ref[:, 0] = ref_speed * np.arange(51) * DT
    return MetricCache(
        token="t", log_name="test", scene_type=scene_type, t0_us=1_000_000, ego_state=ego,
        map_polygons=road_map(tuple(extra_polys)), route_lane_ids=("lane_0", "lane_1"), centerline=cl,
        observation=observation(list(tracks), steps),
        red_lights=red if red is not None else tuple(() for _ in range(steps)),
        pdm_closed_trajectory=ref, human_trajectory=human, past_trajectory=past,
    )


def score(cache: MetricCache, *cands: np.ndarray, metric: str = V1, ref: np.ndarray | None = None, **kw):
    ref = states_line(10.0) if ref is None else ref
    return score_simulated(cache, ref, np.stack(cands), metric, keep_details=True, **kw)


# ----------------------------------------------------------------------------------------------- NC


def test_into_stopped_car_is_at_fault_nc_0():
    car = track("car", "vehicle", x=30.0, y=0.0)
    r = score(scene([car]), states_line(10.0))
    # Front bumper (x + 4.049) reaches the car's rear (30 - 2.3) when x >= 23.651: t = 2.3651 s -> step 24.
    assert r.subscores["NC"][0] == 0.0
    assert r.at_fault_collision_step[0] == 24
    assert r.score[0] == 0.0


def test_into_cone_is_nc_half():
    cone = track("cone", "traffic_cone", x=30.0, y=0.0, length=0.5, width=0.5)
    r = score(scene([cone]), states_line(10.0))
    assert r.subscores["NC"][0] == 0.5
    # PDMS = NC * DAC * (5 TTC + 5 EP + 2 C) / 12 with TTC = 0: the cone is ahead.
    assert r.subscores["TTC"][0] == 0.0


def test_rear_ended_while_stopped_is_not_at_fault():
    chaser = track("chaser", "vehicle", x=-8.0 + 5.0 * np.arange(51) * DT, y=0.0, vx=5.0)
    r = score(scene([chaser], v0=0.0), states_line(0.0), ref=states_line(0.0))
    assert r.subscores["NC"][0] == 1.0 and r.at_fault_collision_step[0] == NO_STEP


def test_rear_ended_while_moving_is_active_rear_not_at_fault():
    chaser = track("chaser", "vehicle", x=-10.0 + 8.0 * np.arange(51) * DT, y=0.0, vx=8.0)
    r = score(scene([chaser], v0=2.0), states_line(2.0))
    assert r.subscores["NC"][0] == 1.0


def test_overlap_at_t0_counts_in_v1_and_is_removed_by_v2_log_replay():
    parked = track("parked", "vehicle", x=6.0, y=0.0, steps=51)
    v1 = score(scene([parked]), states_line(10.0))
    assert v1.subscores["NC"][0] == 0.0 and v1.at_fault_collision_step[0] == 0
    parked41 = track("parked", "vehicle", x=6.0, y=0.0, steps=41)
    v2 = score(scene([parked41], steps=41), states_line(10.0), metric=V2)
    assert v2.removed_tokens == ("parked",)
    assert v2.subscores["NC"][0] == 1.0 and v2.subscores["TTC"][0] == 1.0


def test_lateral_contact_at_fault_only_when_in_multiple_lanes():
    # A car beside the ego (centre 1.4 m ahead of the rear axle, same speed) drifts in and touches its side
    # around step 24 (not the front bumper): a lateral collision.
    k = np.arange(51)
    side = track("side", "vehicle", x=10.0 * k * DT + 1.4, y=3.5 - 0.06 * k, vx=10.0)
    r = score(scene([side]), states_line(10.0))
    assert r.subscores["NC"][0] == 1.0  # not at fault: the ego is inside lane_0
    straddling = states_line(10.0, y=1.75)  # the ego on the lane_0 / lane_1 boundary: multiple lanes
    side2 = track("side", "vehicle", x=10.0 * k * DT + 1.4, y=5.25 - 0.06 * k, vx=10.0)
    r2 = score(scene([side2]), straddling)
    assert r2.details.areas.multiple_lanes[1].all()
    assert r2.subscores["NC"][0] == 0.0 and 20 <= r2.at_fault_collision_step[0] <= 30


# ----------------------------------------------------------------------------------------------- DAC, areas


def test_off_road_dac_0_and_strict_boundary():
    off = states_line(10.0, heading=-0.12)  # leaves the roadblock to the right
    r = score(scene(), off)
    assert r.subscores["DAC"][0] == 0.0 and r.score[0] == 0.0
    # A corner exactly on a drivable boundary is outside (shapely contains is strict).
    edge = MapPolygon("rb_edge", "roadblock", rect(-60, -PACIFICA.half_width, 300, 1.0))
    cache = MetricCache(**{**scene().__dict__, "map_polygons": (edge,)})
    r = score(cache, states_line(10.0))
    assert r.details.areas.non_drivable_area[1].all() and r.subscores["DAC"][0] == 0.0
    edge_in = MapPolygon("rb_edge", "roadblock", rect(-60, -PACIFICA.half_width - 1e-9, 300, 1.5))
    cache = MetricCache(**{**scene().__dict__, "map_polygons": (edge_in,)})
    assert score(cache, states_line(10.0)).subscores["DAC"][0] == 1.0


def test_ego_area_flags():
    states = np.stack([states_line(5.0, y=0.0), states_line(5.0, y=1.75), states_line(5.0, y=7.0)])
    coords = ego_coords(states)
    a = ego_areas(coords, states, MapIndex(road_map()), ("lane_0", "lane_1"))
    assert not a.multiple_lanes[0].any() and a.multiple_lanes[1].all() and not a.multiple_lanes[2].any()
    assert not a.oncoming_traffic[0].any() and a.oncoming_traffic[2].all()
    assert not a.non_drivable_area.any()


# ----------------------------------------------------------------------------------------------- TTC


def test_too_close_braking_behind_stopped_car_ttc_0_nc_1():
    # Brake at 2 m/s^2 from 10 m/s: stops after 25 m with the front bumper at 29.05 m, 0.65 m short of the car.
    car = track("car", "vehicle", x=32.0, y=0.0)
    r = score(scene([car]), states_line(10.0, a=-2.0))
    assert r.subscores["NC"][0] == 1.0
    assert r.subscores["TTC"][0] == 0.0 and r.ttc_violation_step[0] >= 0


def test_ttc_ignores_a_track_first_met_sideways():
    # A slow ego (0.5 m/s, so the 0.9 s projection is short) and a car alongside, same speed, merging into its
    # lane. The first contact is lateral (centroid ~50 deg off the heading, ego inside one lane): no violation,
    # and the token is ignored for the rest of the horizon, although the car later sits straight ahead of the
    # rear axle (the official order-dependent ignore list, navsim-reference.md 2.7).
    k = np.arange(51)
    y = np.maximum(3.5 - 0.1 * k, 0.0)
    merge = track("merge", "vehicle", x=0.5 * k * DT + 1.4, y=y, vx=0.5)
    r = score(scene([merge], v0=0.5), states_line(0.5), ref=states_line(0.5))
    assert r.subscores["TTC"][0] == 1.0
    # The same merge 5.5 m ahead is first met inside the 30 deg cone: a violation.
    ahead = track("ahead", "vehicle", x=0.5 * k * DT + 5.5, y=y, vx=0.5)
    r2 = score(scene([ahead], v0=0.5), states_line(0.5), ref=states_line(0.5))
    assert r2.subscores["TTC"][0] == 0.0


def test_ttc_v2_evaluates_ego_steps_up_to_31_only():
    # Braking towards a stopped car: the 0.9 s projection first reaches it at ego step 34.
    car = track("car", "vehicle", x=35.8, y=0.0, steps=51)
    car41 = track("car", "vehicle", x=35.8, y=0.0, steps=41)
    ego = states_line(10.0, a=-1.5)
    r1 = score(scene([car]), ego)
    r2 = score(scene([car41], steps=41), ego, metric=V2)
    assert r1.subscores["NC"][0] == 1.0
    assert r1.subscores["TTC"][0] == 0.0 and r1.ttc_violation_step[0] == 34
    assert r2.subscores["TTC"][0] == 1.0


def _ordered_loop(states, coords, areas, obs, cfg, kind):
    """Literal per-step / per-offset loop with an ignore list (the official structure), for cross-checking."""
    import shapely

    from scoring.geometry import polygons_from_corners

    P = states.shape[0]
    score_, first = np.ones(P), np.full(P, NO_STEP)
    ignore = [set() for _ in range(P)]
    offsets = (0,) if kind == "nc" else cfg.ttc_future_steps
    last = T - 1 if kind == "nc" else cfg.ttc_last_ego_step
    for k in range(last + 1):
        for f in offsets:
            for p in range(P):
                s = states[p, k]
                speed = np.hypot(s[3], s[4])
                c = coords[p, k, :4] + (0 if kind == "nc" else np.array([np.cos(s[2]), np.sin(s[2])]) * speed * f * DT)
                ego = polygons_from_corners(c)
                for m, tok in enumerate(obs.tokens):
                    if not obs.present[k + f, m] or "red_light" in tok or tok in ignore[p]:
                        continue
                    poly = obs.polygons[k + f, m]
                    if not shapely.intersects(ego, poly):
                        continue
                    cen = shapely.get_coordinates(shapely.centroid(poly))[0]
                    ang = relative_angle(s[0], s[1], s[2], cen[0], cen[1])
                    if kind == "ttc":
                        if speed < cfg.ttc_stopped_speed:
                            continue
                        risky = areas.multiple_lanes[p, k] or areas.non_drivable_area[p, k] or \
                            areas.rear_axle_in_intersection[p, k]
                        bad = ang < np.deg2rad(30) or (risky and not ang > np.deg2rad(150))
                        value = 0.0
                    else:
                        front = shapely.intersects(shapely.linestrings(coords[p, k, [0, 3]]), poly)
                        lateral = areas.multiple_lanes[p, k] or areas.non_drivable_area[p, k]
                        bad = speed > cfg.collision_stopped_speed and (
                            obs.stopped[m] or (not ang > np.deg2rad(150) and (front or lateral)))
                        value = 0.0 if obs.is_agent[m] else 0.5
                    if bad:
                        score_[p] = min(score_[p], value)
                        first[p] = k if first[p] == NO_STEP else min(first[p], k)
                    else:
                        ignore[p].add(tok)
    return score_, first


@pytest.mark.parametrize("seed", range(6))
def test_nc_ttc_match_a_literal_ordered_loop(seed):
    rng = np.random.default_rng(seed)
    k = np.arange(51) * DT
    tracks = []
    for i in range(6):
        kind = ["vehicle", "pedestrian", "traffic_cone"][i % 3]
        x0, y0 = rng.uniform(5, 45), rng.uniform(-3, 6)
        vx, vy = (0.0, 0.0) if kind == "traffic_cone" or rng.random() < 0.3 else rng.uniform(-6, 6, 2)
        tracks.append(track(f"o{i}", kind, x=x0 + vx * k, y=y0 + vy * k, vx=vx, vy=vy,
                            heading=float(np.arctan2(vy, vx)) if vx or vy else 0.0, length=rng.uniform(0.5, 5),
                            width=rng.uniform(0.5, 2.2), present=k >= rng.uniform(0, 1.5)))
    cache = scene(tracks)
    props = np.stack([states_line(rng.uniform(0, 12), a=rng.uniform(-3, 1), y=rng.uniform(-1, 4),
                                  heading=rng.uniform(-0.08, 0.08)) for _ in range(12)])
    cfg = config_for(V1)
    sc = prepare_scene(cache, cfg)
    coords = ego_coords(props)
    areas = ego_areas(coords, props, sc.map_index, cache.route_lane_ids)
    nc, nc_step = M.no_at_fault_collisions(props, coords, areas, sc.observation, cfg)
    ttc, ttc_step = M.time_to_collision(props, coords, areas, sc.observation, cfg)
    ref_nc, ref_nc_step = _ordered_loop(props, coords, areas, sc.observation, cfg, "nc")
    ref_ttc, ref_ttc_step = _ordered_loop(props, coords, areas, sc.observation, cfg, "ttc")
    np.testing.assert_array_equal(nc, ref_nc)
    np.testing.assert_array_equal(nc_step, ref_nc_step)
    np.testing.assert_array_equal(ttc, ref_ttc)
    np.testing.assert_array_equal(ttc_step, ref_ttc_step)


# ----------------------------------------------------------------------------------------------- comfort


def test_zig_zag_is_uncomfortable_smooth_is_comfortable():
    smooth = states_line(10.0)
    zig = smooth.copy()
    t = np.arange(T) * DT
    zig[:, StateIndex.HEADING] = 0.25 * np.sin(2 * np.pi * t / 1.0)  # yaw rate up to 1.57 rad/s
    zig[:, StateIndex.Y] = np.cumsum(10.0 * np.sin(zig[:, StateIndex.HEADING]) * DT) - 10.0 * np.sin(zig[0, 2]) * DT
    r = score(scene(), smooth, zig)
    assert r.subscores["C"].tolist() == [1.0, 0.0]
    assert not r.details.comfort.ok["yaw_rate"][2]


def test_hard_braking_fails_lon_accel():
    r = score(scene(), states_line(10.0, a=-5.0))
    assert r.subscores["C"][0] == 0.0 and not r.details.comfort.ok["lon_accel"][1]


def test_history_comfort_uses_nine_past_states():
    past = PastTrajectory(np.array([-1.5, -1.0, -0.5]), np.stack([states_line(10.0, x0=-15.0)[0],
                                                                  states_line(10.0, x0=-10.0)[0],
                                                                  states_line(10.0, x0=-5.0)[0]]))
    h = history_states(past)
    assert h.shape == (9, STATE_DIM)
    np.testing.assert_allclose(h[:, 0], -15.0 + np.arange(9), atol=1e-12)
    smooth = scene(steps=41, past=past)
    r = score(smooth, states_line(10.0), metric=V2)
    assert r.subscores["HC"][0] == 1.0
    jerky_states = np.stack([states_line(10.0, x0=x)[0] for x in (-15.0, -10.0, -5.0)])
    jerky_states[:, StateIndex.ACCELERATION_X] = [3.0, -3.5, 3.0]
    jerky = scene(steps=41, past=PastTrajectory(np.array([-1.5, -1.0, -0.5]), jerky_states))
    assert score(jerky, states_line(10.0), metric=V2).subscores["HC"][0] == 0.0


# ----------------------------------------------------------------------------------------------- EP


def test_ep_pair_normalisation_and_standing_still():
    slow = states_line(5.0)
    r = score(scene(), slow)  # reference progresses 40 m, candidate 20 m
    assert r.subscores["EP"][0] == pytest.approx(0.5, abs=1e-9)
    assert r.ep_normalised[0] and r.ep_max_progress_m[0] == pytest.approx(40.0, abs=1e-9)
    assert r.reference_ep[0] == 1.0 and r.progress_m[0] == pytest.approx(20.0, abs=1e-9)
    # Both below 5 m: EP = 1, except v1 where a multiplier is 0.
    still_ref = states_line(0.0)
    cone = track("cone", "traffic_cone", x=3.0, y=0.0, length=0.5, width=0.5)
    r = score(scene([cone], v0=1.0), states_line(1.0), states_line(0.5), ref=still_ref)
    assert not r.ep_normalised.any()
    assert r.subscores["EP"].tolist() == [1.0, 1.0]  # NC 0.5 (static) is not 0
    car = track("car", "vehicle", x=6.5, y=0.0)
    r = score(scene([car], v0=1.0), states_line(1.0), ref=still_ref)
    assert r.subscores["NC"][0] == 0.0 and r.subscores["EP"][0] == 0.0
    car41 = track("car", "vehicle", x=6.5, y=0.0, steps=41)
    r2 = score(scene([car41], v0=1.0, steps=41), states_line(1.0), ref=still_ref, metric=V2)
    assert r2.subscores_before_filter["NC"][0] == 0.0 and r2.subscores["EP"][0] == 1.0


def test_ep_v2_unmasked_and_clipped():
    car41 = track("car", "vehicle", x=30.0, y=0.0, steps=41)
    r = score(scene([car41], steps=41), states_line(12.0), metric=V2)
    assert r.subscores["NC"][0] == 0.0
    assert r.subscores["EP"][0] == 1.0  # 48 m / 40 m clipped, although the multiplier is 0


# ----------------------------------------------------------------------------------------------- DDC


def test_wrong_way_ddc():
    fast, slow, crawl = states_line(10.0, y=7.0), states_line(4.0, y=7.0), states_line(1.0, y=7.0)
    r = score(scene(), fast, slow, crawl)
    # Window [k-10, k] holds 11 centre displacements of v * 0.1 m: 11, 4.4, 1.1 m.
    np.testing.assert_allclose(r.details.ddc_window_m[1:], [11.0, 4.4, 1.1], atol=1e-9)
    assert r.subscores["DDC"].tolist() == [0.0, 0.5, 1.0]
    assert r.subscores["EP"][0] > 0 and r.score[0] > 0  # v1.1: DDC has weight 0
    r2 = score(scene(steps=41), fast, slow, crawl, metric=V2)
    assert r2.subscores["DDC"].tolist() == [0.0, 0.5, 1.0]
    # EPDMS = DDC * (5 EP + 5 TTC + 2 LK + 2 HC) / 14 with LK = 0 (7 m off the centerline), EP = 16 / 40, 4 / 40.
    assert r2.score[0] == 0.0
    assert r2.score[1] == pytest.approx(0.5 * (5 * 0.4 + 5 + 2) / 14, abs=1e-9)
    assert r2.score[2] == pytest.approx((5 * 0.1 + 5 + 2) / 14, abs=1e-9)


def test_v2_ddc_skips_intersection_steps():
    inter = MapPolygon("junction", "intersection", rect(-60, 5.25, 300, 8.75))
    r = score(scene(steps=41, extra_polys=(inter,)), states_line(10.0, y=7.0), metric=V2)
    assert r.subscores["DDC"][0] == 1.0


# ----------------------------------------------------------------------------------------------- TLC


def test_red_light_tlc():
    conn = MapPolygon("5001", "lane_connector", rect(30, -1.75, 40, 1.75))
    red = tuple(("5001",) for _ in range(41))
    cache = MetricCache(**{**scene(steps=41, extra_polys=(conn,), red=red).__dict__,
                           "route_lane_ids": ("lane_0", "lane_1", "5001")})
    run = states_line(10.0)
    stop = states_line(10.0, a=-4.0)  # stops after 12.5 m
    r = score(cache, run, stop, metric=V2)
    assert r.subscores["TLC"].tolist() == [0.0, 1.0]
    steps = r.details.red_light_steps[1]
    assert steps[0] == 26 and steps == sorted(steps)  # front bumper x + 4.049 > 30 from t = 2.6 s
    assert r.subscores["NC"].tolist() == [1.0, 1.0] and r.subscores["TTC"].tolist() == [1.0, 1.0]


# ----------------------------------------------------------------------------------------------- LK


def test_lane_keeping_drift():
    far, near = states_line(10.0, y=0.8), states_line(10.0, y=0.4)
    bump = states_line(10.0)
    bump[10:25, StateIndex.Y] = 0.8  # 15 steps > 0.5 m
    r = score(scene(steps=41), far, near, bump, metric=V2)
    assert r.subscores["LK"].tolist() == [0.0, 1.0, 1.0]
    lk = r.details.lane_keeping
    assert lk.first_fail_step[1] == 19 and lk.max_consecutive[1] == 41 and lk.max_consecutive[3] == 15


def test_lane_keeping_intersection_neither_counts_nor_resets():
    inter = MapPolygon("junction", "intersection", rect(5, -1.75, 11, 5.25))
    far = states_line(10.0, y=0.8)  # centre x = 1.461 + 10 t: inside the junction at steps 4..9
    r = score(scene(steps=41, extra_polys=(inter,)), far, metric=V2)
    lk = r.details.lane_keeping
    skipped = r.details.areas.center_in_intersection[1]
    assert np.flatnonzero(skipped).tolist() == [4, 5, 6, 7, 8, 9]
    assert lk.max_consecutive[1] == 41 - 6 and lk.first_fail_step[1] == 19 + 6


# ----------------------------------------------------------------------------------------------- EC


def _frames(a_prev: float, a_cur: float, yaw_prev: float = 0.0, yaw_cur: float = 0.0):
    """Previous frame's plan from t = -0.5 s and the current one from t = 0 (same start speed at t = 0)."""
    t = np.arange(T) * DT
    prev, cur = states_line(10.0, a=a_prev), states_line(10.0, a=a_cur)
    prev[:, StateIndex.HEADING] = yaw_prev * (t - 0.5)
    cur[:, StateIndex.HEADING] = yaw_cur * t
    return cur, prev


def test_extended_comfort_consistent_vs_jumping_plans():
    cfg = ExtendedComfortConfig()
    t = np.arange(T + 5) * DT - 0.5
    prev = np.zeros((T, STATE_DIM))
    full = np.zeros((T + 5, STATE_DIM))
    full[:, StateIndex.X] = 10 * t + 0.5 * t**2
    full[:, StateIndex.VELOCITY_X] = 10 + t
    full[:, StateIndex.ACCELERATION_X] = 1.0
    full[:, StateIndex.HEADING] = 0.05 * t
    prev, cur = full[:T], full[5:]
    assert M.extended_comfort(cur[None], prev[None], 0.5, DT, cfg).tolist() == [1.0]
    cur_j, prev_j = _frames(a_prev=-4.0, a_cur=2.0)
    assert M.extended_comfort(cur_j[None], prev_j[None], 0.5, DT, cfg).tolist() == [0.0]
    cur_y, prev_y = _frames(0.0, 0.0, yaw_prev=0.3, yaw_cur=-0.3)
    assert M.extended_comfort(cur_y[None], prev_y[None], 0.5, DT, cfg).tolist() == [0.0]
    with pytest.raises(ValueError, match="frame gap"):
        M.extended_comfort(cur[None], prev[None], 0.7, DT, cfg)


def test_epdms_with_and_without_ec():
    cache = scene(steps=41)
    cand = states_line(10.0)
    no_ec = score(cache, cand, metric=V2)
    assert np.isnan(no_ec.subscores["EC"][0]) and no_ec.score[0] == pytest.approx(1.0)
    jump = score(cache, cand, metric=V2, previous_states=states_line(10.0, a=-4.0)[None])
    assert jump.subscores["EC"][0] == 0.0
    assert jump.score[0] == pytest.approx(14.0 / 16.0) and jump.score_without_ec[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="only exist in epdms-v2"):
        score(scene(), cand, previous_states=cand[None])


# ----------------------------------------------------------------------------------------------- human filter


def test_human_filter_sets_zeros_of_the_human_to_one():
    filtered, changed = M.human_filter({"NC": np.array([0.0, 1.0, 0.5]), "DDC": np.array([0.5, 0.0, 1.0])},
                                       {"NC": 0.0, "DDC": 0.5}, ("NC", "DDC"))
    assert filtered["NC"].tolist() == [1.0, 1.0, 1.0] and filtered["DDC"].tolist() == [0.5, 0.0, 1.0]
    assert changed == (("NC",), (), ("NC",))


def test_human_filter_in_scoring():
    car41 = track("car", "vehicle", x=30.0, y=0.0, steps=41)
    cache = scene([car41], steps=41, scene_type="original", human=np.zeros((8, 3)))
    hit = states_line(10.0)
    r = score(cache, hit, metric=V2, human_states=states_line(10.0))  # the human hits the car too
    assert r.subscores_before_filter["NC"][0] == 0.0 and r.subscores["NC"][0] == 1.0
    assert set(r.overridden[0]) == {"NC", "TTC"} and r.human_subscores["HC"] == 1.0
    with pytest.raises(ScoringError, match="human"):
        score(cache, hit, metric=V2)
    synthetic = scene([car41], steps=41)
    assert score(synthetic, hit, metric=V2).subscores["NC"][0] == 0.0


# ----------------------------------------------------------------------------------------------- pipeline, errors


def test_score_candidates_pipeline_and_errors():
    cache = scene([track("car", "vehicle", x=60.0, y=0.0)])
    cands = np.zeros((2, 8, 3))
    cands[0, :, 0] = 5.0 * np.arange(1, 9)  # 10 m/s
    cands[1, :, 0] = 8.0 * np.arange(1, 9)  # 16 m/s: into the car
    r = score_candidates(cache, cands, V1, keep_states=True)
    assert r.subscores["NC"].tolist() == [1.0, 0.0]
    assert r.candidate_states.shape == (2, T, STATE_DIM) and r.reference_states.shape == (T, STATE_DIM)
    rows = r.to_rows(["a", "b"], token="t")
    assert rows[1]["NC"] == 0.0 and rows[0]["candidate"] == "a" and rows[0]["metric"] == V1
    with pytest.raises(ScoringError, match="non-finite"):
        score_candidates(cache, np.full((1, 8, 3), np.nan), V1)
    with pytest.raises(ScoringError, match=r"\(N >= 1, 8, 3\)"):
        score_candidates(cache, np.zeros((1, 7, 3)), V1)
    with pytest.raises(ValueError, match="metric"):
        score_candidates(cache, cands, "pdms-v9")
    no_ref = MetricCache(**{**cache.__dict__, "pdm_closed_trajectory": None})
    with pytest.raises(ScoringError, match="PDM-Closed"):
        score_candidates(no_ref, cands, V1)
    short = scene(steps=41)
    with pytest.raises(ValueError, match="observation has 41 steps"):
        score_candidates(short, cands, V1)
