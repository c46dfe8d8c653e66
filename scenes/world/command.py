"""The driving command as OpenScene derives it (navsim-reference.md 1.2, "Driving command generation").

Project the ego rear axle onto the route centerline, take the centerline point 20 m further on and express it
in the frame of the centerline pose at the projection: lateral >= +2 m is left, <= -2 m is right, otherwise
straight; without a route (or a route with no lanes in the map) the command is unknown.
"""
from __future__ import annotations

import numpy as np

from scenes.world.geometry import Polyline
from scenes.world.road_map import RoadMap
from scenes.world.route import route_centerline

LOOKAHEAD_M = 20.0  # [m]
LATERAL_THRESHOLD_M = 2.0  # [m]
LEFT, STRAIGHT, RIGHT, UNKNOWN = 0, 1, 2, 3


def command_from_centerline(centerline: np.ndarray, pose) -> int:
    """Command index (0 left, 1 straight, 2 right) for a rear-axle pose and a (C, 3) centerline."""
    path = Polyline(centerline[:, :2], centerline[:, 2])
    s, _ = path.project(np.asarray(pose[:2])[None])
    x0, y0, h0 = path.interpolate(s[0])
    x1, y1, _ = path.interpolate(s[0] + LOOKAHEAD_M)
    lateral = -np.sin(h0) * (x1 - x0) + np.cos(h0) * (y1 - y0)
    if lateral >= LATERAL_THRESHOLD_M:
        return LEFT
    if lateral <= -LATERAL_THRESHOLD_M:
        return RIGHT
    return STRAIGHT


def driving_command(road_map: RoadMap, route, pose) -> int:
    """Command index for the ego at `pose` (x, y, heading) following the roadblock route `route`."""
    if not route:
        return UNKNOWN
    _, _, centerline = route_centerline(road_map, route, pose)
    if centerline is None or len(centerline) < 2:
        return UNKNOWN
    return command_from_centerline(centerline, pose)
