"""Build a scene's `MetricCache` from the written log frames and the map, as NAVSIM's metric caching does.

Only what is in the log (a `Scene` cut by `SceneLoader`) and the map is used, never the simulator state:
- map polygons within `MAP_RADIUS_M` of the ego centre (navsim-reference.md 4 step 3): roadblocks, the lanes of
  roadblocks, the lane connectors of roadblock connectors, intersections and car parks. Roadblock connectors
  themselves are not drivable polygons; the world's intersection polygons cover every connector instead;
- route lane ids: every lane of the (de-duplicated) route roadblocks of the current frame;
- the centerline from the starting lane through the route (steps 4-5, `scenes.world.route`);
- the observation: current + 10 future frames interpolated to 51 steps (`scenes.world.observation`);
- red lights per step k: on-route lane connectors red in frame floor(k / 5);
- the human future (8 poses), the past (the 3 earlier history frames) and the previous scene's token.
`pdm_closed_trajectory` stays None: PDM-Closed is added later through `finalize_cache`.
"""
from __future__ import annotations

import numpy as np

from scenes.dataclasses import Scene
from scenes.metric_cache import NUM_OBSERVATION_STEPS, MapPolygon, MetricCache, PastTrajectory
from scenes.vehicle import PACIFICA, STATE_DIM, StateIndex
from scenes.world.observation import build_observation
from scenes.world.road_map import RoadMap
from scenes.world.route import route_centerline, route_lane_ids

MAP_RADIUS_M = 100.0  # [m]
STEPS_PER_FRAME = 5
PREVIOUS_SCENE_MAX_US = 550_000  # the previous scene counts when it is at most 0.55 s earlier


def drivable_polygons(road_map: RoadMap, center_xy) -> tuple[MapPolygon, ...]:
    """Typed polygons around the ego centre (map order within each query)."""
    out: list[MapPolygon] = []
    seen: set[str] = set()

    def add(pid: str, kind: str, poly) -> None:
        if pid not in seen:
            seen.add(pid)
            out.append(MapPolygon(pid, kind, poly))

    for bid, kind in road_map.objects_within(center_xy, MAP_RADIUS_M, ("roadblock", "roadblock_connector")):
        block = road_map.roadblock(bid)
        if kind == "roadblock":
            add(bid, "roadblock", block.polygon)
        for lid in block.lane_ids:
            lane = road_map.lane(lid)
            add(lid, "lane" if lane.kind == "lane" else "lane_connector", lane.polygon)
    for aid, kind in road_map.objects_within(center_xy, MAP_RADIUS_M, ("intersection", "carpark_area")):
        add(aid, kind, road_map.areas[aid].polygon)
    return tuple(out)


def build_metric_cache(scene: Scene, road_map: RoadMap, previous_token: str | None = None,
                       metadata: dict | None = None) -> MetricCache:
    """The metric cache of one original scene (4 history + >= 10 future frames)."""
    h = scene.metadata.num_history_frames
    frames = scene.frames
    cur = frames[h - 1]
    if len(frames) - h < 10:
        raise ValueError(f"scene {cur.token} has {len(frames) - h} future frames, the metric cache needs 10")
    route = list(cur.roadblock_ids)
    if not route:
        raise ValueError(f"scene {cur.token} has no route; cut scenes with has_route=True")
    pose = cur.ego_status.ego_pose
    start, _, centerline = route_centerline(road_map, route, pose)
    if start is None:
        raise ValueError(f"scene {cur.token}: no route roadblock of {route[:3]}... exists in map {road_map.name}")
    center = pose[:2] + PACIFICA.rear_axle_to_center * np.array([np.cos(pose[2]), np.sin(pose[2])])
    polygons = drivable_polygons(road_map, center)
    poly_ids = {p.id for p in polygons}
    route_lanes = route_lane_ids(road_map, route)
    on_route = set(route_lanes)
    obs_frames = frames[h - 1 : h + 10]
    red_per_frame = [
        tuple(str(cid) for cid, red in f.traffic_lights if red and str(cid) in on_route and str(cid) in poly_ids)
        for f in obs_frames
    ]
    red = tuple(red_per_frame[k // STEPS_PER_FRAME] for k in range(NUM_OBSERVATION_STEPS))
    past_frames = frames[max(0, h - 4) : h - 1]
    past = PastTrajectory(
        times_s=np.array([(f.timestamp - cur.timestamp) / 1e6 for f in past_frames]),
        states=np.stack([_state(f.ego_status) for f in past_frames]) if past_frames else np.zeros((0, STATE_DIM)),
    )
    meta = {
        "map_name": road_map.name,
        "speed_limit_mps": road_map.lane(start).speed_limit_mps,
        "starting_lane": start,
        **(metadata or {}),
    }
    return MetricCache(
        token=cur.token,
        log_name=scene.metadata.log_name,
        scene_type="original",
        t0_us=int(cur.timestamp),
        ego_state=_state(cur.ego_status),
        map_polygons=polygons,
        route_lane_ids=tuple(route_lanes),
        centerline=centerline,
        observation=build_observation(obs_frames),
        red_lights=red,
        pdm_closed_trajectory=None,
        human_trajectory=np.asarray(scene.get_future_trajectory(8).poses, dtype=np.float64),
        past_trajectory=past,
        previous_token=previous_token,
        metadata=meta,
    )


def _state(status) -> np.ndarray:
    s = np.zeros(STATE_DIM)
    s[[StateIndex.X, StateIndex.Y, StateIndex.HEADING]] = status.ego_pose
    s[[StateIndex.VELOCITY_X, StateIndex.VELOCITY_Y]] = status.ego_velocity
    s[[StateIndex.ACCELERATION_X, StateIndex.ACCELERATION_Y]] = status.ego_acceleration
    return s


def previous_scene_token(scene: Scene, scene_tokens: set[str]) -> str | None:
    """The token of the log's previous scene (current frame one earlier) when it is a scene <= 0.55 s earlier."""
    h = scene.metadata.num_history_frames
    if h < 2:
        return None
    prev, cur = scene.frames[h - 2], scene.frames[h - 1]
    if prev.token in scene_tokens and 0 < cur.timestamp - prev.timestamp <= PREVIOUS_SCENE_MAX_US:
        return prev.token
    return None
