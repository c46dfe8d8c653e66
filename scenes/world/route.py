"""Route → lanes → centerline, as PDM-Closed builds it (navsim-reference.md 4, steps 1, 4 and 5).

Used by the driving command, the human driver's path and the metric cache, so all three agree.
Route correction (step 2) is not needed: the world's routes always contain the ego's roadblock.
"""
from __future__ import annotations

import heapq

import numpy as np
from shapely.geometry import Polygon

from scenes.dataclasses import wrap_angle
from scenes.vehicle import PACIFICA, VehicleParameters
from scenes.world.road_map import RoadMap

MAX_ROUTE_BLOCKS = 30  # centerline window [roadblocks]


def dedupe(ids) -> list[str]:
    """Route ids without repeats, first occurrence kept, order preserved."""
    seen, out = set(), []
    for i in ids:
        i = str(i)
        if i not in seen:
            seen.add(i)
            out.append(i)
    return out


def route_blocks(road_map: RoadMap, route) -> list[str]:
    """The de-duplicated route ids that exist in the map (roadblocks or roadblock connectors)."""
    return [b for b in dedupe(route) if b in road_map.roadblocks]


def route_lane_ids(road_map: RoadMap, route) -> list[str]:
    """All interior lanes / lane connectors of the route's blocks, in route order."""
    return [lid for b in route_blocks(road_map, route) for lid in road_map.roadblock(b).lane_ids]


def footprint(pose, params: VehicleParameters = PACIFICA) -> Polygon:
    """Ego footprint polygon for a rear-axle pose (x, y, heading)."""
    x, y, h = pose
    c, s = np.cos(h), np.sin(h)
    cx, cy = x + params.rear_axle_to_center * c, y + params.rear_axle_to_center * s
    hl, hw = params.half_length, params.half_width
    corners = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
    return Polygon([(cx + c * a - s * b, cy + s * a + c * b) for a, b in corners])


def _heading_error(road_map: RoadMap, lane_id: str, pose) -> float:
    base = road_map.lane(lane_id).baseline
    j = int(np.argmin(np.sum((base[:, :2] - np.asarray(pose[:2])) ** 2, axis=1)))
    return abs(float(wrap_angle(base[j, 2] - pose[2])))


def starting_lane(road_map: RoadMap, route, pose, params: VehicleParameters = PACIFICA) -> str | None:
    """The on-route lane the ego starts in (step 4), or None when the route has no lanes in the map."""
    lanes = route_lane_ids(road_map, route)
    if not lanes:
        return None
    on_route = set(lanes)
    inside = [l for l in road_map.lanes_containing(pose[:2]) if l in on_route]
    if inside:
        return min(inside, key=lambda l: _heading_error(road_map, l, pose))
    c = np.cos(pose[2]), np.sin(pose[2])
    center = (pose[0] + params.rear_axle_to_center * c[0], pose[1] + params.rear_axle_to_center * c[1])
    inside = [l for l in road_map.lanes_containing(center) if l in on_route]
    if inside:
        return inside[0]
    fp = footprint(pose, params)
    return min(lanes, key=lambda l: road_map.shapely_polygon(l).distance(fp))


def centerline_lanes(road_map: RoadMap, route, start_lane: str, max_blocks: int = MAX_ROUTE_BLOCKS) -> list[str]:
    """Dijkstra over route lanes from `start_lane` to any lane of the last block of the window (step 5)."""
    blocks = route_blocks(road_map, route)
    start_block = road_map.lane(start_lane).roadblock_id
    i0 = blocks.index(start_block) if start_block in blocks else 0
    window = blocks[i0 : i0 + max_blocks]
    depth = {lid: k for k, b in enumerate(window) for lid in road_map.roadblock(b).lane_ids}
    goal_depth = len(window) - 1
    dist = {start_lane: road_map.lane(start_lane).length}
    prev: dict[str, str | None] = {start_lane: None}
    heap = [(dist[start_lane], 0, start_lane)]
    counter = 1
    expanded = []
    while heap:
        d, _, lid = heapq.heappop(heap)
        if d > dist.get(lid, np.inf):
            continue
        expanded.append(lid)
        if depth.get(lid, -1) == goal_depth:
            return _backtrack(prev, lid)
        for nxt in road_map.lane(lid).successors:
            if nxt not in depth:
                continue
            nd = d + road_map.lane(nxt).length
            if nd < dist.get(nxt, np.inf):
                dist[nxt] = nd
                prev[nxt] = lid
                heapq.heappush(heap, (nd, counter, nxt))
                counter += 1
    deepest = max(depth.get(l, -1) for l in expanded)
    best = min((l for l in expanded if depth.get(l, -1) == deepest), key=lambda l: dist[l])
    return _backtrack(prev, best)


def _backtrack(prev: dict, lid: str) -> list[str]:
    path = []
    while lid is not None:
        path.append(lid)
        lid = prev[lid]
    return path[::-1]


def lanes_centerline(road_map: RoadMap, lane_ids) -> np.ndarray:
    """(C, 3) concatenated baselines with unwrapped headings; repeated joint points are dropped."""
    parts = [road_map.lane(l).baseline for l in lane_ids]
    pts = np.concatenate(parts, axis=0)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1) > 1e-6])
    pts = pts[keep].copy()
    pts[:, 2] = np.unwrap(pts[:, 2])
    return pts


def route_centerline(road_map: RoadMap, route, pose) -> tuple[str | None, list[str], np.ndarray | None]:
    """(starting lane, centerline lanes, (C, 3) centerline) for an ego pose; (None, [], None) without a route."""
    start = starting_lane(road_map, route, pose)
    if start is None:
        return None, [], None
    lanes = centerline_lanes(road_map, route, start)
    return start, lanes, lanes_centerline(road_map, lanes)
