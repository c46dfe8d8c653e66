"""A driveable path through consecutive lanes: one arc-length polyline plus where each lane starts and ends."""
from __future__ import annotations

import numpy as np

from scenes.world.geometry import Polyline
from scenes.world.road_map import RoadMap
from scenes.world.route import lanes_centerline

TURN_WEIGHTS = {"straight": 0.6, "left": 0.2, "right": 0.2}


class LanePath:
    """Concatenated baselines of `lane_ids` with per-lane arc-length spans."""

    def __init__(self, road_map: RoadMap, lane_ids):
        self.lane_ids = list(lane_ids)
        cl = lanes_centerline(road_map, self.lane_ids)
        self.line = Polyline(cl[:, :2], cl[:, 2])
        spans, s = [], 0.0
        for lid in self.lane_ids:
            ln = road_map.lane(lid).length
            spans.append((s, s + ln))
            s += ln
        scale = self.line.length / max(s, 1e-9)  # baseline lengths and the joined polyline agree up to rounding
        self.spans = [(a * scale, b * scale) for a, b in spans]
        self.blocks = [road_map.lane(l).roadblock_id for l in self.lane_ids]
        signalized = {c for h in road_map.signal_heads.values() for c in h.connector_ids}
        # (arc length where the connector starts = stop line, connector id) for every signalized connector
        self.stops = [(a, lid) for lid, (a, _) in zip(self.lane_ids, self.spans) if lid in signalized]
        self.speed_limits = [road_map.lane(l).speed_limit_mps for l in self.lane_ids]

    @property
    def length(self) -> float:
        return self.line.length

    def lane_index_at(self, s: float) -> int:
        for i, (a, b) in enumerate(self.spans):
            if s < b:
                return i
        return len(self.spans) - 1

    def lane_at(self, s: float) -> str:
        return self.lane_ids[self.lane_index_at(s)]

    def speed_limit_at(self, s: float) -> float | None:
        return self.speed_limits[self.lane_index_at(s)]


def random_lane_walk(road_map: RoadMap, start_lane: str, rng: np.random.Generator, min_length: float = 400.0,
                     turn_weights: dict = TURN_WEIGHTS) -> list[str]:
    """Lanes from `start_lane` following successors (connectors picked by turn weights) until `min_length`."""
    lanes, total = [start_lane], road_map.lane(start_lane).length
    while total < min_length:
        succ = road_map.lane(lanes[-1]).successors
        if not succ:
            break
        if len(succ) == 1:
            nxt = succ[0]
        else:
            w = np.array([turn_weights.get(road_map.lane(s).turn or "straight", 0.1) for s in succ], dtype=float)
            nxt = succ[int(rng.choice(len(succ), p=w / w.sum()))]
        lanes.append(nxt)
        total += road_map.lane(nxt).length
    return lanes
