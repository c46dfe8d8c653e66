"""Episode set-ups: which layout, where the ego starts, its route, the traffic and the one event that makes the
log interesting for a verifier (a curve, a turn, a red light, a stopped car, a blocked lane, a hard brake, a car
cutting in or out of the ego's lane, a pedestrian stepping out between parked cars, a light turning amber and red
with cross traffic behind it, the ego's lane ending so that it must merge).

Every set-up is drawn from the log's own random generator, so a (seed, log index) pair always gives the same
episode. `SCENARIOS` lists the labels with their sampling weights and layouts, `SETUPS` their set-up functions.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from scenes.world.actors import (
    TokenSource,
    lane_vehicle,
    parked_box,
    pedestrian,
    static_object,
)
from scenes.world.expert import DriverStyle, HumanDriver
from scenes.world.geometry import headings_of, offset_polyline
from scenes.world.lane_path import LanePath, random_lane_walk
from scenes.world.layouts import Layout, build_layout
from scenes.world.road_map import RoadMap
from scenes.world.route import dedupe
from scenes.world.traffic import Actor, LaneChange, LaneFollower, SignalController

LANE_CHANGE_EVENTS = ("cut_out", "cut_in")  # need a second lane in the ego's direction
# label -> (sampling weight, layouts it may use). The weights are tuned so that NAVSIM's `challenging` filter
# (constant velocity PDMS < 0.8, human >= 0.8) keeps >= 40% of a world's scenes with no scenario above 25% of the
# kept ones (issue 16): scenarios that constant velocity mostly solves (queues, red lights, car parks, approaches
# to a turn) are drawn rarely; weight ~ wanted share of the kept scenes / the scenario's keep rate. Re-weighted
# twice from a full run's navtrain keep rates only (never navtest's): last from the run at c711ff6 (navtrain 44.0%
# kept, navtest 39.2%): the rarely kept ones (car park, red light, amber, free flow, following, straight through,
# turns; cut_in 28.6%) down, curve, stopped_leader, parked_in_lane, construction and merge up, which those rates
# expect to keep 47.3% of navtrain (largest share curve 20.2%), a margin for the split-to-split spread seen (-4.8).
SCENARIOS: dict[str, tuple[float, tuple[str, ...]]] = {
    "free_flow": (0.01, ("straight", "curve", "carpark")),
    "following": (0.015, ("straight", "curve", "cross", "tee")),
    "curve": (0.13, ("curve",)),
    "turn_left": (0.025, ("cross", "tee")),
    "turn_right": (0.02, ("cross", "tee")),
    "straight_through": (0.015, ("cross",)),
    "red_light_stop": (0.01, ("cross", "tee")),
    "stopped_leader": (0.14, ("straight", "curve", "carpark")),
    "parked_in_lane": (0.08, ("straight", "carpark")),
    "construction": (0.1, ("straight", "curve")),
    "hard_brake": (0.11, ("straight", "curve", "carpark")),
    "carpark": (0.005, ("carpark",)),
    "cut_out": (0.07, ("straight",)),
    "cut_in": (0.08, ("straight",)),
    "pedestrian_between_parked": (0.11, ("straight",)),
    "amber_red_cross": (0.01, ("cross",)),
    "merge": (0.09, ("lane_drop",)),
}
# what the scenarios whose event the ego history cannot foretell (the cameras show it) are about
DESCRIPTIONS: dict[str, str] = {
    "cut_out": "the ego follows a leader that swerves into the next lane at the last moment, revealing a car "
               "stopped in the ego's lane: the human brakes to a stop behind it",
    "cut_in": "a slower car in the next lane cuts in close ahead of the ego: the human brakes to follow it",
    "pedestrian_between_parked": "a pedestrian steps into the ego's lane from a gap between cars parked along "
                                 "its edge: the human brakes hard for them",
    "construction": "a lane closed by cones ahead (cones_lane_closed): a taper of cones from the right edge to the "
                    "left edge of the ego's lane, then cones and barriers along it; the human changes into the free "
                    "lane beside (on a one-lane road a car parked half in the lane instead)",
    "amber_red_cross": "the light ahead turns amber, then red, while the ego cruises towards it; cross traffic "
                       "then enters the junction on its green: the human stops at the line",
    "merge": "the ego's lane ends (a lane drop: it tapers into the lane beside over ~50 m) with a slower car in "
             "that lane just ahead: the human merges in behind it; driving on straight leaves the road",
}


@dataclass
class EpisodeSetup:
    scenario: str
    layout: Layout
    route: list[str]
    ego: HumanDriver
    actors: list[Actor]
    signals: SignalController
    entry_lanes: list[str] = field(default_factory=list)  # lanes where new traffic flows in
    notes: dict = field(default_factory=dict)


def pick_scenario(rng: np.random.Generator, weights: dict | None = None) -> str:
    table = weights or {k: w for k, (w, _) in SCENARIOS.items()}
    names = list(table)
    p = np.array([table[n] for n in names], dtype=float)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


# ---------------------------------------------------------------------------------------------- placement
def _locate(road_map: RoadMap, lanes: list[str], s: float) -> tuple[int, float]:
    """(index into lanes, arc length inside that lane) of arc length s along the chain."""
    for i, lid in enumerate(lanes):
        ln = road_map.lane(lid).length
        if s < ln or i == len(lanes) - 1:
            return i, float(min(max(s, 0.0), ln))
        s -= ln
    raise AssertionError


def _chain(road_map: RoadMap, blocks: list[str], index: int) -> list[str]:
    """Lane `index` (clipped) of each roadblock, in order."""
    out = []
    for b in blocks:
        ids = road_map.roadblock(b).lane_ids
        out.append(ids[min(index, len(ids) - 1)])
    return out


def _route_of(road_map: RoadMap, lanes: list[str]) -> list[str]:
    return dedupe(road_map.lane(l).roadblock_id for l in lanes)


def _forced_walk(road_map: RoadMap, lane_id: str, turn: str, rng) -> list[str]:
    weights = {"straight": 0.0, "left": 0.0, "right": 0.0}
    weights[turn] = 1.0
    return random_lane_walk(road_map, lane_id, rng, min_length=10_000.0, turn_weights=weights)


def _point_on(path: LanePath, s: float, lateral: float = 0.0) -> tuple[float, float, float]:
    x, y, h = path.line.interpolate(s)
    return float(x - np.sin(h) * lateral), float(y + np.cos(h) * lateral), float(h)


# ---------------------------------------------------------------------------------------------- traffic
def populate(layout: Layout, rng, tokens: TokenSource, density: float, keep_clear: list[tuple[LanePath, float, float]],
             taken: list[Actor], bicycle_share: float = 0.04) -> list[LaneFollower]:
    """Vehicles on every lane (Poisson, `density` per 100 m), away from the corridors in `keep_clear`
    ((path, s_from, s_to) stretches of the ego's path) and from boxes already placed."""
    m = layout.map
    placed: list[Actor] = list(taken)
    out = []
    for lane in m.lanes.values():
        if lane.kind != "lane":
            continue
        for _ in range(int(rng.poisson(density * lane.length / 100.0))):
            s = float(rng.uniform(2.0, max(2.5, lane.length - 2.0)))
            kind = "bicycle" if rng.random() < bicycle_share else "vehicle"
            veh = lane_vehicle(m, rng, tokens, lane.id, s, kind=kind,
                               lateral=-0.9 if kind == "bicycle" else 0.0)
            if _conflicts(veh, placed) or _in_corridor(veh, keep_clear):
                continue
            placed.append(veh)
            out.append(veh)
    return out


def _conflicts(a: Actor, others: list[Actor], lon_gap: float = 6.0) -> bool:
    for b in others:
        dx, dy = b.x - a.x, b.y - a.y
        c, s = np.cos(a.heading), np.sin(a.heading)
        lon, lat = c * dx + s * dy, -s * dx + c * dy
        if abs(lat) < 0.5 * (a.width + b.width) + 0.3 and abs(lon) < 0.5 * (a.length + b.length) + lon_gap:
            return True
    return False


def _in_corridor(a: Actor, keep_clear) -> bool:
    for path, s_lo, s_hi in keep_clear:
        s, lat = path.line.project(np.array([[a.x, a.y]]), s_min=s_lo, s_max=s_hi)
        if s_lo - 3.0 <= s[0] <= s_hi + 3.0 and abs(lat[0]) < 2.2:
            return True
    return False


def entry_lanes(road_map: RoadMap) -> list[str]:
    return [l.id for l in road_map.lanes.values() if l.kind == "lane" and not l.predecessors]


def walkway_strollers(layout: Layout, rng, tokens: TokenSource, density: float) -> list[Actor]:
    """Pedestrians walking along walkways (their long axis), a few standing."""
    out = []
    for area in layout.map.areas_of("walkway"):
        poly = area.polygon
        half = len(poly) // 2
        edge = poly[:half]
        if len(edge) < 4:
            continue
        for _ in range(int(rng.poisson(density * 0.6))):
            i = int(rng.integers(0, len(edge) - 3))
            j = int(np.clip(i + rng.integers(-40, 40), 0, len(edge) - 1))
            if abs(j - i) < 3:
                j = min(len(edge) - 1, i + 3)
            inner = edge[[i, j]]
            hd = headings_of(edge)[[i, j]]
            pts = offset_polyline(inner, hd, -1.5)  # middle of the walkway
            out.append(pedestrian(rng, tokens, pts, start_s=float(rng.uniform(0.0, 4.0))))
    return out


def crosswalk_walkers(layout: Layout, rng, tokens: TokenSource, density: float) -> list[Actor]:
    out = []
    for area in layout.map.areas_of("crosswalk"):
        if rng.random() > 0.35 * density:
            continue
        c = area.polygon  # c0 -> c1 spans the road
        mid0 = 0.5 * (c[0] + c[3])
        mid1 = 0.5 * (c[1] + c[2])
        d = (mid1 - mid0) / np.linalg.norm(mid1 - mid0)
        a, b = mid0 - 2.0 * d, mid1 + 2.0 * d
        if rng.random() < 0.5:
            a, b = b, a
        out.append(pedestrian(rng, tokens, np.stack([a, b]), start_s=float(rng.uniform(0.0, 15.0)),
                              vanish_at_end=True))
    return out


# ---------------------------------------------------------------------------------------------- ego
def _road_start(layout: Layout, rng, lane_index: int | None = None, s_range=(10.0, 50.0)):
    """Ego on the forward direction of road 0: (lanes of its lane chain, start lane, s in lane, route)."""
    m = layout.map
    blocks = layout.roads[0].fwd_blocks
    n = len(m.roadblock(blocks[0]).lane_ids)
    i = int(rng.integers(n)) if lane_index is None else min(lane_index, n - 1) if lane_index >= 0 else n - 1
    lanes = _chain(m, blocks, i)
    k, s_in = _locate(m, lanes, float(rng.uniform(*s_range)))
    return lanes[k:], lanes[k], s_in, _route_of(m, lanes[k:])


def _junction_start(layout: Layout, rng, turn: str, d_range=(45.0, 110.0)):
    """Ego approaching the junction to make `turn`: (lanes, start lane, s in lane, route, connector, distance)."""
    m = layout.map
    options = []
    for arm in layout.roads:
        if not arm.bwd_blocks:
            continue
        last = m.roadblock(arm.bwd_blocks[-1])
        for idx, lid in enumerate(last.lane_ids):
            for c in m.lane(lid).successors:
                if m.lane(c).turn == turn:
                    options.append((arm, idx, c))
    if not options:
        return None
    arm, idx, conn = options[int(rng.integers(len(options)))]
    approach = _chain(m, arm.bwd_blocks, idx)
    total = sum(m.lane(l).length for l in approach)
    d0 = float(min(rng.uniform(*d_range), total - 5.0))
    k, s_in = _locate(m, approach, total - d0)
    lanes = approach[k:] + _forced_walk(m, conn, turn, rng)
    return lanes, lanes[0], s_in, _route_of(m, lanes), conn, d0


def _signal_offset(road_map: RoadMap, connector: str, green_at: float) -> float:
    """Offset that makes the connector's phase turn green at sim time `green_at`."""
    for plan in road_map.signal_plans.values():
        for k, phase in enumerate(plan.phases):
            if connector in phase:
                slot = plan.green_s + plan.yellow_s + plan.all_red_s
                return float((k * slot - green_at) % plan.cycle_s)
    return 0.0


# ---------------------------------------------------------------------------------------------- set-up
JUNCTION_LAYOUTS = ("cross", "tee")
ROADSIDE_START = -1  # `_road_start` lane index: the lane next to the kerb


@dataclass
class _Draft:
    """One episode while it is set up: the common draws first, then its scenario's start and event fill it in."""

    scenario: str
    kind: str  # layout kind
    layout: Layout
    rng: np.random.Generator
    tokens: TokenSource
    style: DriverStyle
    duration_s: float
    warmup_s: float
    signal_offset: float
    notes: dict
    actors: list[Actor] = field(default_factory=list)
    allow_lc: bool = True  # may the human change lanes
    clear_ahead: float = 150.0  # [m] of the ego's path ahead kept free of random traffic
    extra_clear: list[tuple[LanePath, float, float]] = field(default_factory=list)  # other stretches kept free
    blocked_entries: set[str] = field(default_factory=set)  # entry lanes where no traffic flows in
    # the ego's start, set by `_drive`
    lanes: list[str] = field(default_factory=list)
    route: list[str] = field(default_factory=list)
    v_start: float = 0.0
    ego: HumanDriver | None = None
    path: LanePath | None = None
    s_ego: float = 0.0

    @property
    def map(self) -> RoadMap:
        return self.layout.map


def setup_episode(scenario: str, layout_kind: str | None, rng: np.random.Generator, map_name: str,
                  token_key, duration_s: float, warmup_s: float, traffic_density: float,
                  pedestrian_density: float, seed_info: dict) -> EpisodeSetup:
    """Build the map and every actor for one episode of label `scenario` (its set-up: `SETUPS[scenario]`)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}, expected one of {tuple(SCENARIOS)}")
    kinds = SCENARIOS[scenario][1]
    if layout_kind is not None and layout_kind not in kinds:
        raise ValueError(f"scenario {scenario!r} takes a layout of {kinds}, got {layout_kind!r}")
    kind = layout_kind or kinds[int(rng.integers(len(kinds)))]
    layout = build_layout(kind, map_name, rng, seed_info, min_fwd_lanes=2 if scenario in LANE_CHANGE_EVENTS else 1)
    tokens = TokenSource(token_key)
    style = DriverStyle.sample(rng)
    d = _Draft(scenario, kind, layout, rng, tokens, style, duration_s, warmup_s,
               signal_offset=float(rng.uniform(0.0, 200.0)), notes={"layout": kind})
    SETUPS[scenario](d)
    _roadside_objects(d)
    m, ego = layout.map, d.ego
    keep_clear = [(d.path, d.s_ego - 15.0, d.s_ego + d.clear_ahead)] + d.extra_clear
    density = traffic_density * (0.35 if scenario == "free_flow" else 1.0)
    actors = d.actors
    actors.extend(populate(layout, rng, tokens, density, keep_clear, actors + [ego.as_actor()]))
    strollers = walkway_strollers(layout, rng, tokens, pedestrian_density)
    if scenario == "pedestrian_between_parked":  # nobody strolls through the parked row
        strollers = [p for p in strollers if not _near_any(p.route.points, actors, 3.0)]
    actors.extend(strollers)
    actors.extend(crosswalk_walkers(layout, rng, tokens, pedestrian_density))
    ego.allow_lane_change = d.allow_lc
    d.notes["start_speed_mps"] = round(d.v_start, 3)
    return EpisodeSetup(scenario=scenario, layout=layout, route=d.route, ego=ego, actors=actors,
                        signals=SignalController(m, d.signal_offset),
                        entry_lanes=[l for l in entry_lanes(m) if l not in d.blocked_entries], notes=d.notes)


def _roadside_objects(d: _Draft) -> None:
    """Cars in a car park's slots; odd objects on a straight road's walkways (not where a row of cars is parked)."""
    rng = d.rng
    if d.kind == "carpark":
        for x, y, h in d.layout.parking_slots:
            if rng.random() < 0.6:
                d.actors.append(parked_box(rng, d.tokens, x, y, h))
    if d.kind == "straight" and rng.random() < 0.4 and d.scenario != "pedestrian_between_parked":
        for area in d.map.areas_of("walkway")[: 4]:
            if rng.random() < 0.3:
                poly = area.polygon
                i = int(rng.integers(len(poly) // 2))
                p = 0.5 * (poly[i] + poly[len(poly) - 1 - i])  # middle of the walkway
                d.actors.append(static_object(d.tokens, "generic_object", p[0], p[1], float(rng.uniform(-3, 3))))


# ---------------------------------------------------------------------------------------------- starts
def _drive(d: _Draft, lanes: list[str], lane0: str, s_in: float, route: list[str], v_start: float) -> None:
    """Put the human driver at its start: lane `lane0`, `s_in` into it, at `v_start`."""
    d.lanes, d.route, d.v_start = lanes, route, v_start
    d.ego = HumanDriver(d.map, route, lane0, s_in, v_start, d.style, allow_lane_change=True)
    d.path, d.s_ego = d.ego.path, d.ego.s


def _road_start_speed(d: _Draft, lane_index: int | None) -> tuple[list[str], str, float, list[str], float]:
    """A start on road 0 (`_road_start`) and a speed of 80-100% of its lane's limit times the style's factor."""
    lanes, lane0, s_in, route = _road_start(d.layout, d.rng, lane_index)
    limit = d.map.lane(lane0).speed_limit_mps
    return lanes, lane0, s_in, route, float(limit * d.style.speed_factor * d.rng.uniform(0.8, 1.0))


def _on_road(d: _Draft, lane_index: int | None = None) -> None:
    """Start on road 0: lane `lane_index` (None: a random one, ROADSIDE_START: the kerb's)."""
    _drive(d, *_road_start_speed(d, lane_index))


def _junction_speed(d: _Draft, turn: str | None) -> tuple[str, float, float]:
    """(turn, speed limit, start speed) of a junction approach; a random turn when `turn` is None."""
    if turn is None:
        turn = str(d.rng.choice(["left", "straight", "right"], p=[0.3, 0.45, 0.25]))
    limit = next(iter(d.map.lanes.values())).speed_limit_mps  # junction layouts share one limit
    return turn, limit, float(limit * d.style.speed_factor * d.rng.uniform(0.75, 1.0))


def _approach(d: _Draft, turn: str, d_range: tuple[float, float]):
    """An approach making `turn` (else straight) `d_range` from the stop line: (lanes, lane0, s_in, route, connector,
    distance to the line); notes the connector's turn."""
    start = _junction_start(d.layout, d.rng, turn, d_range) or _junction_start(d.layout, d.rng, "straight", d_range)
    d.notes["turn"] = d.map.lane(start[4]).turn
    return start


def _green_on_arrival(rng: np.random.Generator, arrive: float) -> float:
    """The light turned green 2-6 s before the ego reaches the line."""
    return arrive - float(rng.uniform(2.0, 6.0))


def _red_on_arrival(rng: np.random.Generator, arrive: float) -> float:
    """The light turns green 2-14 s after the ego reaches the line: it stops and waits."""
    return arrive + float(rng.uniform(2.0, 14.0))


def _at_junction(d: _Draft, turn: str | None, green_at=_green_on_arrival) -> None:
    """Start on a junction approach (on another layout: on the road), reaching the stop line 3 s after the start at
    the earliest and 5 s before the end at the latest; its light turns green at `green_at(rng, arrival time)`."""
    if d.kind not in JUNCTION_LAYOUTS:
        _on_road(d)
        return
    turn, _, v_start = _junction_speed(d, turn)
    d_range = (max(15.0, 3.0 * v_start), max(20.0, min(150.0, v_start * (d.duration_s - 5.0))))
    lanes, lane0, s_in, route, conn, d0 = _approach(d, turn, d_range)
    arrive = d0 / max(v_start, 3.0) + (1.0 if turn != "straight" else 0.0)  # sim time at the stop line
    d.signal_offset = _signal_offset(d.map, conn, green_at(d.rng, arrive))
    d.clear_ahead = d0 + 40.0
    _drive(d, lanes, lane0, s_in, route, v_start)


# ---------------------------------------------------------------------------------------------- scenarios
def _free_flow(d: _Draft) -> None:
    _on_road(d)  # and light traffic (setup_episode)


def _curve(d: _Draft) -> None:
    _on_road(d)
    d.clear_ahead = 200.0


def _carpark(d: _Draft) -> None:
    _on_road(d, ROADSIDE_START)  # the slots fill up in `_roadside_objects`


def _turn_left(d: _Draft) -> None:
    _at_junction(d, "left")


def _turn_right(d: _Draft) -> None:
    _at_junction(d, "right")


def _straight_through(d: _Draft) -> None:
    _at_junction(d, "straight")


def _red_light_stop(d: _Draft) -> None:
    _at_junction(d, None, _red_on_arrival)


def _following(d: _Draft) -> None:
    """A slower leader 15-35 m ahead (at a junction: through it)."""
    _at_junction(d, None)
    rng = d.rng
    gap = float(rng.uniform(15.0, 35.0))
    lead = _follower_on(d.map, rng, d.tokens, d.path, d.s_ego + 4.0 + gap + 2.5,
                        speed=d.v_start * rng.uniform(0.7, 1.0))
    lead.params.v0_factor = float(rng.uniform(0.55, 0.95))
    d.actors.append(lead)
    d.clear_ahead = 4.0 + gap + 30.0


def _stopped_leader(d: _Draft) -> None:
    """A car stalled 45-110 m ahead in the ego's lane (sometimes a short queue behind it): the human waits."""
    _on_road(d)
    rng = d.rng
    dist = float(rng.uniform(45.0, 110.0))
    lead = _follower_on(d.map, rng, d.tokens, d.path, d.s_ego + dist, speed=0.0, stalled=True)
    d.actors.append(lead)
    d.allow_lc = False  # the human waits behind it (e.g. a car waiting to turn, a breakdown)
    d.clear_ahead = dist + 10.0
    if rng.random() < 0.4:  # a short queue behind the stalled car
        d.actors.append(_follower_on(d.map, rng, d.tokens, d.path, d.s_ego + dist - lead.length - 2.5 - 2.5,
                                     speed=0.0))


def _blocked_lane(d: _Draft, parked: bool) -> None:
    """50-110 m ahead, a car parked in the lane (`parked`, or a one-lane road) or a lane closed by cones."""
    _on_road(d, ROADSIDE_START)
    rng, m = d.rng, d.map
    dist = float(rng.uniform(50.0, 110.0))
    lane = m.lane(d.path.lane_at(d.s_ego + dist))
    if parked or len(m.roadblock(lane.roadblock_id).lane_ids) < 2:
        x, y, h = _point_on(d.path, d.s_ego + dist, lateral=-float(rng.uniform(0.3, 0.8)))
        d.actors.append(parked_box(rng, d.tokens, x, y, h))
        d.notes["blocker"] = "parked_vehicle"
    else:
        d.actors.extend(_construction(d.path, rng, d.tokens, d.s_ego + dist, lane.width))
        d.notes["blocker"] = "construction"
    d.clear_ahead = dist + 10.0


def _parked_in_lane(d: _Draft) -> None:
    _blocked_lane(d, parked=True)


def _construction_zone(d: _Draft) -> None:
    _blocked_lane(d, parked=False)


def _hard_brake(d: _Draft) -> None:
    """The leader brakes hard (half the logs), else a pedestrian darts out in front of the ego."""
    _on_road(d)
    rng = d.rng
    if rng.random() < 0.5:
        gap = float(rng.uniform(10.0, 20.0))
        lead = _follower_on(d.map, rng, d.tokens, d.path, d.s_ego + 4.0 + gap + 2.5, speed=d.v_start)
        lead.params.v0_factor = d.style.speed_factor
        lead.brake_at_s = d.warmup_s + float(rng.uniform(1.5, min(6.0, d.duration_s - 6.0)))
        lead.brake_decel = float(rng.uniform(5.0, 7.5))
        d.actors.append(lead)
        d.notes["event"] = "leader_emergency_brake"
        d.clear_ahead = gap + 30.0
    else:
        d.actors.append(_dart_out(d.map, rng, d.tokens, d.path, d.s_ego, d.v_start, d.warmup_s, d.duration_s))
        d.notes["event"] = "pedestrian_dart_out"
        d.clear_ahead = 30.0 + d.v_start * 6.0


def _pedestrian_between_parked(d: _Draft) -> None:
    _on_road(d, ROADSIDE_START)
    rng = d.rng
    walker, s_cross, to_curb = _dart_out(d.map, rng, d.tokens, d.path, d.s_ego, d.v_start, d.warmup_s, d.duration_s,
                                         start_beyond_m=PARKED_ROW_GAP_M + 1.0, details=True)
    # steps out when the ego is WALK_TRIGGER_S from the crossing: late enough that constant velocity hits them,
    # early enough for a firm stop
    walker.speed *= 0.65  # a step out, not a dash (1.0-1.4 m/s)
    walker.start_s = np.inf
    walker.trigger = (*_point_on(d.path, s_cross)[:2], float(rng.uniform(*WALK_TRIGGER_S)))
    row = _parked_row(rng, d.tokens, d.path, s_cross, to_curb)
    d.actors.extend(row + [walker])
    d.allow_lc = False
    d.clear_ahead = s_cross - d.s_ego + 20.0
    d.notes["event"] = "pedestrian_between_parked"


def _amber_red_cross(d: _Draft) -> None:
    """Straight through a junction whose light shows amber after the first frame, AMBER_LEAD_S before the ego would
    reach the line at its desired speed; then cross traffic on its green."""
    rng, m = d.rng, d.map
    turn, limit, v_start = _junction_speed(d, "straight")
    v_desired = limit * d.style.speed_factor  # the human speeds up to it on the way
    lo = v_desired * (d.warmup_s + 0.5 + AMBER_LEAD_S[1])
    lanes, lane0, s_in, route, conn, d0 = _approach(d, turn, (lo, max(lo + 1.0, v_desired * (d.duration_s - 3.0))))
    arrive = d0 / v_desired
    lead = min(float(rng.uniform(*AMBER_LEAD_S)), arrive - d.warmup_s - 0.5)
    plan = _plan_of(m, conn)
    d.signal_offset = _signal_offset(m, conn, arrive - lead - plan.green_s)
    d.clear_ahead = d0 + 40.0
    _drive(d, lanes, lane0, s_in, route, v_start)
    cross = _cross_platoon(m, rng, d.tokens, conn, arrive - lead + plan.yellow_s + plan.all_red_s)
    d.actors.extend(cross)
    d.extra_clear.extend((a.path, 0.0, a.path.length) for a in cross)
    d.allow_lc = False
    d.notes["event"] = "amber_red_cross"


def _merge(d: _Draft) -> None:
    """Start in the lane that ends, reaching its taper at a random time of the log, a slower car in the lane beside."""
    *_, v_start = _road_start_speed(d, ROADSIDE_START)
    lanes, lane0, s_in, route, t_taper = _drop_start(d.layout, d.rng, v_start, d.warmup_s, d.duration_s)
    _drive(d, lanes, lane0, s_in, route, v_start)
    m, layout = d.map, d.layout
    car, s_taper = _merge_partner(m, d.rng, d.tokens, layout, d.path, d.s_ego, v_start, t_taper)
    d.actors.append(car)
    d.allow_lc = False  # the taper is the lane change
    d.clear_ahead = s_taper - d.s_ego + 110.0
    # the lane merged into stays free behind the ego too, and no traffic flows into it: a car coming up from
    # behind at the taper would need the human to check its mirror, which it does not model
    blocks = layout.roads[0].fwd_blocks
    whole = _chain(m, blocks, len(m.roadblock(blocks[0]).lane_ids) - 2)
    k = _taper_block(m, blocks)
    d.extra_clear.append((LanePath(m, whole), 0.0, sum(m.lane(l).length for l in whole[: k + 1]) + 60.0))
    d.blocked_entries.add(whole[0])
    d.notes["event"] = "merge"


def _lane_change_event(d: _Draft) -> None:
    """cut_out / cut_in: a car leaves the ego's lane (revealing a stopped one) or cuts into it from the next lane."""
    _on_road(d)
    m = d.map
    side_lanes, offset = _side_lanes(m, d.layout, d.lanes)
    side = LanePath(m, side_lanes)
    maker = _cut_out if d.scenario == "cut_out" else _cut_in
    event, reach = maker(m, d.rng, d.tokens, d.path, side, side_lanes, offset, d.s_ego, d.v_start, d.style,
                         d.warmup_s, d.duration_s)
    d.actors.extend(event)
    d.allow_lc = False  # the human brakes (it does not swerve around the event)
    d.clear_ahead = reach
    d.extra_clear.append((side, d.s_ego - 40.0, d.s_ego + reach))
    d.notes["event"] = d.scenario


# scenario -> its set-up: the ego's start, then its event (`setup_episode` adds the common traffic)
SETUPS: dict[str, Callable[[_Draft], None]] = {
    "free_flow": _free_flow,
    "following": _following,
    "curve": _curve,
    "turn_left": _turn_left,
    "turn_right": _turn_right,
    "straight_through": _straight_through,
    "red_light_stop": _red_light_stop,
    "stopped_leader": _stopped_leader,
    "parked_in_lane": _parked_in_lane,
    "construction": _construction_zone,
    "hard_brake": _hard_brake,
    "carpark": _carpark,
    "cut_out": _lane_change_event,
    "cut_in": _lane_change_event,
    "pedestrian_between_parked": _pedestrian_between_parked,
    "amber_red_cross": _amber_red_cross,
    "merge": _merge,
}


def _follower_on(m: RoadMap, rng, tokens, path: LanePath, s: float, speed: float, stalled: bool = False):
    """A vehicle on the ego's own path at arc length s (box centre), continuing along the ego's lanes."""
    i = path.lane_index_at(s)
    a, _ = path.spans[i]
    lanes = path.lane_ids[i:]
    return lane_vehicle(m, rng, tokens, lanes[0], s - a, speed=speed, lanes=lanes, stalled=stalled)


CONE_LINE_INSET_M = 0.9  # [m] closed lane's cone line -> its left edge (0.4 let curves cost the human its TTC)


def _construction(path: LanePath, rng, tokens, s: float, lane_width: float) -> list[Actor]:
    """Cones tapering across the lane, barriers along it and a sign on the shoulder before.

    The cones along the lane stand CONE_LINE_INSET_M inside its left edge: the human passing them in the next lane
    keeps its time to collision even where NAVSIM's straight-ahead projection of the ego cuts a curve."""
    out = []
    taper, length = 15.0, float(rng.uniform(25.0, 40.0))
    left = 0.5 * lane_width - CONE_LINE_INSET_M
    for k, ds in enumerate(np.arange(0.0, taper, 3.0)):  # from the right edge across to the cone line
        lat = -0.5 * lane_width + 0.3 + (left + 0.5 * lane_width - 0.3) * ds / taper
        x, y, h = _point_on(path, s + ds, lat)
        out.append(static_object(tokens, "traffic_cone", x, y, h))
    for ds in np.arange(taper, taper + length, 4.0):
        x, y, h = _point_on(path, s + ds, left)
        out.append(static_object(tokens, "traffic_cone", x, y, h))
        if rng.random() < 0.4:
            x, y, h = _point_on(path, s + ds + 2.0, 0.0)
            out.append(static_object(tokens, "barrier", x, y, h))
    x, y, h = _point_on(path, s - 25.0, -0.5 * lane_width - 1.5)
    out.append(static_object(tokens, "czone_sign", x, y, h + np.pi / 2))
    return out


def _dart_out(m: RoadMap, rng, tokens, path: LanePath, s_ego: float, v: float, warmup_s: float,
              duration_s: float, start_beyond_m: float = 2.0, details: bool = False):
    """A pedestrian who steps into the road from the right, starting `start_beyond_m` past the curb, so that the
    ego must brake hard. With `details`: (walker, arc length of the crossing, ego lane centre -> curb [m])."""
    t_event = warmup_s + float(rng.uniform(2.0, max(2.5, duration_s - 8.0)))  # when the walker reaches the curb
    react = float(rng.uniform(2.2, 3.2))  # [s] the ego is this far (in time) from the crossing point then
    s_cross = s_ego + 4.0 + v * (t_event + react)  # ego front reaches the crossing at t_event + react
    lane = m.lane(path.lane_at(s_cross))
    block = m.roadblock(lane.roadblock_id)
    k = block.lane_ids.index(lane.id)
    to_curb = (len(block.lane_ids) - k - 0.5) * lane.width  # lateral distance from the ego lane centre to the curb
    speed = float(rng.uniform(1.5, 2.2))
    a = _point_on(path, s_cross, -(to_curb + start_beyond_m))
    b = _point_on(path, s_cross, +lane.width * 2.0)
    start = t_event - start_beyond_m / speed
    walker = pedestrian(rng, tokens, np.array([a[:2], b[:2]]), start_s=start, speed=speed, vanish_at_end=True)
    return (walker, s_cross, to_curb) if details else walker


WALK_TRIGGER_S = (2.6, 3.2)  # [s] time for the ego's front to reach the crossing when a walker steps out
PARKED_ROW_GAP_M = 0.3  # [m] from the curb (the outer lane edge) to the parked cars' inner side


def _parked_row(rng, tokens, path: LanePath, s_gap: float, to_curb: float) -> list[Actor]:
    """Cars parked nose to tail just outside the lane edge (on the shoulder and walkway), with a gap of 1.2-1.8 m
    centred on arc length `s_gap` where a pedestrian waits, hidden from the ego."""
    out = []
    half_gap = 0.5 * float(rng.uniform(1.2, 1.8))
    for direction, reach in ((-1.0, float(rng.uniform(25.0, 45.0))), (1.0, float(rng.uniform(10.0, 25.0)))):
        edge = s_gap + direction * half_gap  # the near end of the next car
        while abs(edge - s_gap) < reach:
            car = parked_box(rng, tokens, 0.0, 0.0, 0.0)
            s_c = edge + direction * car.length / 2
            car.x, car.y, car.heading = _point_on(path, s_c, -(to_curb + PARKED_ROW_GAP_M + car.width / 2))
            out.append(car)
            edge = s_c + direction * (car.length / 2 + float(rng.uniform(0.8, 2.5)))
    return out


def _near_any(points: np.ndarray, actors: list[Actor], radius: float) -> bool:
    """Whether the polyline through `points` passes within `radius` of any parked actor's centre."""
    centres = np.array([[a.x, a.y] for a in actors if a.parked])
    if len(centres) == 0:
        return False
    for p, q in zip(points[:-1], points[1:]):
        d = q - p
        u = np.clip(((centres - p) @ d) / max(float(d @ d), 1e-9), 0.0, 1.0)
        if np.min(np.linalg.norm(p + u[:, None] * d - centres, axis=1)) < radius:
            return True
    return False


# ---------------------------------------------------------------------------------------------- amber -> red
# [s] the ego's light turns amber this long before the ego would reach the line at its desired speed: the human
# stops gently, constant velocity runs the red just as the cross traffic's green comes
AMBER_LEAD_S = (4.5, 5.5)
CROSS_HEADWAY_S = 1.3  # [s] between the cars of the cross platoon
CROSS_TIMING_S = 5.0  # [s] before its green, cross traffic stops heeding its red (it has timed the light)


def _plan_of(m: RoadMap, connector: str):
    return next(p for p in m.signal_plans.values() if any(connector in ph for ph in p.phases))


def _cross_platoon(m: RoadMap, rng, tokens, connector: str, t_green: float) -> list[Actor]:
    """Four cars a lane, going straight on the approach whose green (from sim time `t_green`) follows the ego's,
    across the ego's path in a cross junction: at their own speed, timed to reach their stop line just after
    their light turns green (drivers who see the light change coming and roll on)."""
    plan = _plan_of(m, connector)
    k = next(i for i, ph in enumerate(plan.phases) if connector in ph)
    out = []
    for conn in plan.phases[(k + 1) % len(plan.phases)]:
        if m.lane(conn).turn != "straight":
            continue
        lanes = [m.lane(conn).predecessors[0]]
        while m.lane(lanes[0]).predecessors and sum(m.lane(l).length for l in lanes) < 400.0:
            lanes.insert(0, m.lane(lanes[0]).predecessors[0])
        lanes += _forced_walk(m, conn, "straight", rng)
        path = LanePath(m, lanes)
        s_line = path.spans[lanes.index(conn)][0]
        t0 = t_green + float(rng.uniform(0.0, 0.6))
        for j in range(4):
            car = lane_vehicle(m, rng, tokens, lanes[0], 1.0, speed=0.0, lanes=lanes)
            v = (path.speed_limit_at(s_line) or 13.0) * car.params.v0_factor
            t_line = t0 + j * CROSS_HEADWAY_S
            car.s = s_line - car.length / 2 - v * t_line
            if car.s < car.length:
                continue
            car.v = v
            car.lights_ignored_from_s = t_green - CROSS_TIMING_S
            car.place()
            out.append(car)
    return out


# ---------------------------------------------------------------------------------------------- cut-in / cut-out
def _side_lanes(m: RoadMap, layout: Layout, ego_lanes: list[str]) -> tuple[list[str], float]:
    """The lane chain beside the ego's (the inner one when there is one) from the ego's roadblock, and its
    lateral offset from the ego's lane centre (left positive)."""
    lane = m.lane(ego_lanes[0])
    blocks = layout.roads[0].fwd_blocks
    b0 = blocks.index(lane.roadblock_id)
    k = m.roadblock(lane.roadblock_id).lane_ids.index(lane.id)
    j, sign = (k - 1, 1.0) if k > 0 else (k + 1, -1.0)
    side = _chain(m, blocks[b0:], j)
    return side, sign * 0.5 * (lane.width + m.lane(side[0]).width)


def _cut_out(m: RoadMap, rng, tokens, path: LanePath, side: LanePath, side_lanes, offset: float, s_ego: float,
             v: float, style: DriverStyle, warmup_s: float, duration_s: float) -> tuple[list[Actor], float]:
    """A leader at the human's following distance and a stalled car further on in the ego's lane; the leader
    starts its lane change when its front is `trigger` metres from the stalled car's rear (distance-based, so
    the reveal happens whatever speed the leader has by then). Returns (actors, reach of the event ahead)."""
    v0 = (path.speed_limit_at(s_ego) or 13.0) * style.speed_factor
    gap = float(rng.uniform(0.9, 1.2)) * (style.s0 + style.headway_s * v)
    s_lead = s_ego + 4.0 + gap + 2.5  # arc lengths along the ego's path (box centres)
    lead = _follower_on(m, rng, tokens, path, s_lead, speed=v)
    lead.params.v0_factor = style.speed_factor
    t_reveal = float(rng.uniform(3.0, max(3.5, duration_s - warmup_s - 7.0)))  # [s] after the first frame
    duration = float(rng.uniform(2.0, 2.6))
    trigger = v0 * duration * float(rng.uniform(0.65, 0.85))  # the leader is > 2/3 across when it passes it
    s_lc = s_lead + v0 * (warmup_s + t_reveal)
    s_stall = s_lc + lead.length / 2 + trigger + 2.5
    stall = _follower_on(m, rng, tokens, path, s_stall, speed=0.0, stalled=True)
    lead_origin = path.spans[path.lane_index_at(s_lead)][0]  # where the leader's own path starts
    lead.lane_change = LaneChange(target=_path_from(m, side, side_lanes, s_lc), offset=offset,
                                  start_s=s_lc - lead_origin, duration_s=duration)
    return [lead, stall], s_stall - s_ego + 15.0


def _cut_in(m: RoadMap, rng, tokens, path: LanePath, side: LanePath, side_lanes, offset: float, s_ego: float,
            v: float, style: DriverStyle, warmup_s: float, duration_s: float) -> tuple[list[Actor], float]:
    """A car in the side lane, slower than the ego, placed so that it is `gap` ahead of the ego's front when
    it starts to cut into the ego's lane at a random time of the log. It starts then, or earlier if the ego has
    come that close already (an ego faster than its start speed would otherwise meet it far closer than `gap`,
    and the human could not keep its time to collision). Returns (actors, reach ahead)."""
    limit = path.speed_limit_at(s_ego) or 13.0
    v_car = v * float(rng.uniform(0.45, 0.65))
    t_cut = warmup_s + float(rng.uniform(2.5, max(3.0, duration_s - warmup_s - 6.0)))
    gap = v * float(rng.uniform(1.4, 2.0)) + 3.0  # ego front -> car rear when the cut-in starts
    length_guess = 4.7
    s_car = s_ego + 4.05 + gap + length_guess / 2 + (v - v_car) * t_cut  # box centre at t = 0 (ego-path arc)
    k, s_in = _locate(m, side_lanes, s_car)
    car = lane_vehicle(m, rng, tokens, side_lanes[k], s_in, speed=v_car, lanes=side_lanes[k:])
    car.params.v0_factor = v_car / limit
    ego_lanes = path.lane_ids
    car.lane_change = LaneChange(target=_path_from(m, path, ego_lanes, s_car), offset=-offset,
                                 start_time_s=t_cut, start_gap_m=gap, duration_s=float(rng.uniform(2.0, 3.0)))
    return [car], s_car - s_ego + v_car * duration_s + 20.0


def _path_from(m: RoadMap, path: LanePath, lanes: list[str], s: float) -> LanePath:
    """The part of a lane chain from the lane at arc length s (a lane change's target, ending where it ends)."""
    return LanePath(m, lanes[path.lane_index_at(s):])


# ---------------------------------------------------------------------------------------------- merge
MERGE_GAP_S = (0.8, 1.6)  # [s] ego front -> partner's rear when the ego reaches the taper, at the ego's speed


def _taper_block(m: RoadMap, blocks: list[str]) -> int:
    """Index of the roadblock over which the outer forward lane tapers (the next one has a lane fewer)."""
    counts = [len(m.roadblock(b).lane_ids) for b in blocks]
    return next(i for i in range(len(counts) - 1) if counts[i + 1] < counts[i])


def _drop_start(layout: Layout, rng, v: float, warmup_s: float, duration_s: float):
    """Ego in the lane that ends, its front reaching the taper 2.5 s after the first frame at the earliest and 6 s
    before the log ends at the latest: (lanes, start lane, s in lane, route, sim time at the taper)."""
    m = layout.map
    blocks = layout.roads[0].fwd_blocks
    k = _taper_block(m, blocks)
    chain = _chain(m, blocks, len(m.roadblock(blocks[0]).lane_ids) - 1)
    s_taper = sum(m.lane(l).length for l in chain[:k])
    t_taper = warmup_s + float(rng.uniform(2.5, max(3.0, duration_s - warmup_s - 6.0)))
    i, s_in = _locate(m, chain, max(5.0, s_taper - 4.0 - v * t_taper))
    return chain[i:], chain[i], s_in, _route_of(m, chain[i:]), t_taper


def _merge_partner(m: RoadMap, rng, tokens, layout: Layout, path: LanePath, s_ego: float, v: float,
                   t_taper: float) -> tuple[Actor, float]:
    """A car in the lane the ego merges into, slower than the ego and MERGE_GAP_S ahead of it when the ego reaches
    the taper (so the human has to merge in behind it). Returns (car, taper start on the ego's path)."""
    blocks = layout.roads[0].fwd_blocks
    k = _taper_block(m, blocks)
    taper_lane = m.roadblock(blocks[k]).lane_ids[-1]
    s_taper = path.spans[path.lane_ids.index(taper_lane)][0]
    b0 = blocks.index(m.lane(path.lane_ids[0]).roadblock_id)
    side_lanes = _chain(m, blocks[b0:], len(m.roadblock(blocks[0]).lane_ids) - 2)
    # the side lanes start where the ego's path does, so (a straight road) their arc lengths agree
    limit = path.speed_limit_at(s_ego) or 13.0
    v_car = v * float(rng.uniform(0.75, 0.92))
    length_guess = 4.7
    s_at_taper = s_taper + 4.05 + v * float(rng.uniform(*MERGE_GAP_S)) + length_guess / 2
    s_car = s_at_taper - v_car * t_taper
    i, s_in = _locate(m, side_lanes, max(s_car, 2.0))
    car = lane_vehicle(m, rng, tokens, side_lanes[i], s_in, speed=v_car, lanes=side_lanes[i:])
    car.params.v0_factor = v_car / limit
    return car, s_taper
