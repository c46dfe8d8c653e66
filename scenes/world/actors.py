"""Factories for road users and objects: sizes, colours, placement on lanes, walkways and car-park slots."""
from __future__ import annotations

import hashlib

import numpy as np

from scenes.world.geometry import Polyline
from scenes.world.lane_path import LanePath, random_lane_walk
from scenes.world.road_map import RoadMap
from scenes.world.traffic import Actor, IdmParams, LaneFollower, Walker

CAR_COLORS = ((200, 200, 200), (30, 30, 32), (245, 245, 245), (120, 122, 128), (150, 20, 25), (25, 45, 110),
              (60, 90, 60), (170, 140, 90), (90, 20, 20), (200, 170, 40))
CLOTHES = ((40, 40, 60), (150, 30, 30), (30, 90, 150), (200, 180, 150), (60, 60, 60), (220, 220, 220))
STATIC_LOOK = {  # kind -> (length, width, height, colour)
    "traffic_cone": (0.4, 0.4, 0.75, (255, 110, 0)),
    "barrier": (2.0, 0.5, 1.0, (235, 235, 230)),
    "czone_sign": (0.7, 0.25, 1.6, (255, 150, 0)),
    "generic_object": (0.8, 0.7, 0.7, (120, 95, 70)),
}


def token_hex(*parts) -> str:
    """A 16-hex-char token that depends only on `parts` (no randomness, no time)."""
    return hashlib.blake2b(repr(parts).encode(), digest_size=8).hexdigest()


class TokenSource:
    """Track tokens for one log: token i = hash(log seed key, "track", i)."""

    def __init__(self, key):
        self.key = key
        self.count = 0

    def __call__(self) -> str:
        self.count += 1
        return token_hex(self.key, "track", self.count)


def vehicle_dims(rng: np.random.Generator) -> tuple[float, float, float]:
    r = rng.random()
    if r < 0.80:  # cars, SUVs, vans
        return float(rng.uniform(4.2, 5.2)), float(rng.uniform(1.75, 2.05)), float(rng.uniform(1.45, 1.95))
    if r < 0.95:  # box trucks
        return float(rng.uniform(6.5, 9.0)), float(rng.uniform(2.3, 2.55)), float(rng.uniform(2.8, 3.4))
    return float(rng.uniform(11.0, 12.5)), 2.55, 3.2  # buses


def traffic_idm(rng: np.random.Generator) -> IdmParams:
    return IdmParams(v0_factor=float(rng.uniform(0.85, 1.1)), headway_s=float(rng.uniform(1.0, 1.8)),
                     a_max=float(rng.uniform(1.0, 2.0)), b_comf=2.5, s0=float(rng.uniform(1.5, 3.0)),
                     a_lat=float(rng.uniform(2.0, 3.0)))


def lane_vehicle(road_map: RoadMap, rng: np.random.Generator, tokens: TokenSource, lane_id: str, s: float,
                 speed: float | None = None, lanes: list[str] | None = None, kind: str = "vehicle",
                 **kw) -> LaneFollower:
    """A vehicle (or cyclist) whose box centre is `s` metres into `lane_id`, driving a random lane walk."""
    lanes = lanes or random_lane_walk(road_map, lane_id, rng)
    path = LanePath(road_map, lanes)
    if kind == "bicycle":
        length, width, height = 1.8, 0.6, 1.7
        color = CLOTHES[int(rng.integers(len(CLOTHES)))]
        params = IdmParams(v0_factor=0.35, headway_s=1.5, a_max=1.0, b_comf=2.0, s0=2.0, a_lat=2.0)
    else:
        length, width, height = vehicle_dims(rng)
        color = CAR_COLORS[int(rng.integers(len(CAR_COLORS)))]
        params = traffic_idm(rng)
    limit = path.speed_limit_at(s) or params.fallback_speed
    v = float(limit * params.v0_factor * rng.uniform(0.7, 1.0)) if speed is None else float(speed)
    veh = LaneFollower(tokens(), kind, length, width, height, color, path=path, s=float(s), v=v, params=params,
                       **kw)
    veh.place()
    if veh.stalled:
        veh.v, veh.vx, veh.vy = 0.0, 0.0, 0.0
        veh.parked = True
    return veh


def parked_box(rng: np.random.Generator, tokens: TokenSource, x: float, y: float, heading: float) -> Actor:
    length, width, height = vehicle_dims(rng) if rng.random() < 0.9 else (4.6, 1.9, 1.6)
    length = min(length, 5.2)
    return Actor(tokens(), "vehicle", length, width, min(height, 2.0), CAR_COLORS[int(rng.integers(len(CAR_COLORS)))],
                 x=float(x), y=float(y), heading=float(heading), parked=True)


def static_object(tokens: TokenSource, kind: str, x: float, y: float, heading: float) -> Actor:
    length, width, height, color = STATIC_LOOK[kind]
    return Actor(tokens(), kind, length, width, height, color, x=float(x), y=float(y), heading=float(heading))


def pedestrian(rng: np.random.Generator, tokens: TokenSource, waypoints: np.ndarray, start_s: float,
               speed: float | None = None, vanish_at_end: bool = False) -> Walker:
    w = Walker(tokens(), "pedestrian", float(rng.uniform(0.5, 0.7)), float(rng.uniform(0.5, 0.7)),
               float(rng.uniform(1.55, 1.9)), CLOTHES[int(rng.integers(len(CLOTHES)))],
               route=Polyline(np.asarray(waypoints, dtype=np.float64)),
               speed=float(rng.uniform(1.1, 1.6)) if speed is None else float(speed), start_s=float(start_s),
               vanish_at_end=vanish_at_end)
    w.place(False)
    return w
