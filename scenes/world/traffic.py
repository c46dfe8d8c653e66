"""Traffic at 10 Hz: lane-following vehicles and cyclists (IDM), parked vehicles, pedestrians, static objects,
and fixed-time traffic lights on lane connectors.

Every moving road user looks ahead along its own path for the nearest object in its corridor (other actors,
the ego, pedestrians including where they will be in `PEDESTRIAN_LOOKAHEAD_S`, red stop lines) and brakes for it
with the Intelligent Driver Model. Signals use split phasing (one approach green at a time, then yellow and
all-red), so conflicting lane connectors are never green together.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scenes.dataclasses import wrap_angle
from scenes.world.geometry import Polyline, smoothstep5
from scenes.world.lane_path import LanePath
from scenes.world.road_map import RoadMap

DT_S = 0.1  # [s] simulation step
PEDESTRIAN_LOOKAHEAD_S = 1.5  # [s] vehicles also keep clear of where pedestrians will be
CORRIDOR_MARGIN_M = 0.3  # [m] extra lateral clearance when deciding what is "in my lane"
CROSSING_LOOKAHEAD_S = (1.0, 2.0)  # [s] ... and of where crossing vehicles will be
# [m] traffic waiting at a red stops this far before the stop line (the lane connector start), leaving the
# junction mouth clear: NAVSIM's LQR tracker (which starts from zero steering) replays a human's right turn about
# a metre wide of its path, and with the queue's front car at the stop line that replay hit it (issue 16: NC, TTC).
# The human itself pulls up to the line, where PDM-Closed (EP's reference) stops too.
QUEUE_SETBACK_M = 4.0
YELLOW_STOP_DECEL = 3.0  # [m/s^2] stop at a yellow light when this deceleration suffices
AGENT_KINDS = ("vehicle", "pedestrian", "bicycle")
STATIC_KINDS = ("traffic_cone", "barrier", "czone_sign", "generic_object")


# ---------------------------------------------------------------------------------------------- signals
@dataclass(frozen=True)
class SignalController:
    """Light state of every signalized lane connector at time t (plans from the map, one offset per log)."""

    road_map: RoadMap
    offset_s: float = 0.0  # [s] cycle position at t = 0

    def phase_state(self, plan, phase: int, t: float) -> str:
        slot = plan.green_s + plan.yellow_s + plan.all_red_s
        p = (t + self.offset_s) % plan.cycle_s
        k, q = int(p // slot), p % slot
        if k != phase:
            return "red"
        return "green" if q < plan.green_s else ("yellow" if q < plan.green_s + plan.yellow_s else "red")

    def states(self, t: float) -> dict[str, str]:
        """connector id -> "green" | "yellow" | "red" for every signalized connector, in map order."""
        out = {}
        for plan in self.road_map.signal_plans.values():
            for k, phase in enumerate(plan.phases):
                st = self.phase_state(plan, k, t)
                for cid in phase:
                    out[cid] = st
        return out

    def time_until_green(self, connector_id: str, t: float) -> float:
        """[s] until the connector's phase next turns green (0 if green now)."""
        for plan in self.road_map.signal_plans.values():
            for k, phase in enumerate(plan.phases):
                if connector_id in phase:
                    slot = plan.green_s + plan.yellow_s + plan.all_red_s
                    p = (t + self.offset_s) % plan.cycle_s
                    start = k * slot
                    if start <= p < start + plan.green_s:
                        return 0.0
                    return (start - p) % plan.cycle_s
        return 0.0


# ---------------------------------------------------------------------------------------------- actors
@dataclass
class Actor:
    """Anything with a box. Pose is the box centre, global; velocity global [m/s]."""

    token: str  # track token, 16 hex chars
    kind: str
    length: float
    width: float
    height: float
    color: tuple
    x: float = 0.0
    y: float = 0.0
    heading: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    active: bool = True
    parked: bool = False  # a vehicle that never moves (parked, stalled)

    def step(self, t: float, dt: float) -> None:  # static by default
        pass


@dataclass
class IdmParams:
    v0_factor: float = 1.0  # desired speed / speed limit
    headway_s: float = 1.5  # [s]
    a_max: float = 1.5  # [m/s^2]
    b_comf: float = 2.5  # [m/s^2]
    s0: float = 2.0  # [m]
    a_lat: float = 2.5  # [m/s^2] lateral acceleration allowed in curves
    delta: float = 4.0
    fallback_speed: float = 13.0  # [m/s] when a lane has no speed limit


def idm_accel(v: float, v0: float, gap: float, v_lead: float, p: IdmParams) -> float:
    """IDM acceleration [m/s^2]; gap = inf for free road."""
    free = 1.0 - (max(v, 0.0) / max(v0, 0.1)) ** p.delta
    if not np.isfinite(gap):
        return p.a_max * free
    s_star = p.s0 + max(0.0, v * p.headway_s + v * (v - v_lead) / (2.0 * np.sqrt(p.a_max * p.b_comf)))
    return p.a_max * (free - (s_star / max(gap, 0.1)) ** 2)


def curve_accel(line: Polyline, s: float, v: float, a_lat: float, horizon: float = 80.0) -> float:
    """Acceleration bound [m/s^2] that brings the speed down to sqrt(a_lat / curvature) before every curve
    within `horizon` metres (inf when no curve ahead needs it)."""
    i0 = int(np.searchsorted(line.s, s))
    i1 = int(np.searchsorted(line.s, s + horizon))
    if i1 <= i0:
        return np.inf
    vc2 = a_lat / np.maximum(np.abs(line.curvature[i0:i1]), 1e-4)  # (speed allowed in the curve)^2
    if np.all(vc2 >= v * v):
        return np.inf
    d = np.maximum(line.s[i0:i1] - s, 2.0)
    return float(np.min((vc2 - v * v) / (2.0 * d)) * 1.2)


@dataclass
class Snapshot:
    """Every box at one instant, as arrays (index i = actor i; the ego, if any, last)."""

    xy: np.ndarray  # (N, 2) box centres
    heading: np.ndarray  # (N,)
    length: np.ndarray  # (N,)
    width: np.ndarray  # (N,)
    vel: np.ndarray  # (N, 2)
    is_ped: np.ndarray  # (N,) bool
    permanent: np.ndarray  # (N,) bool: never moves (parked, stalled, static objects)

    def ego_index(self, me: int) -> int | None:
        """The ego's index (the last box) as actor `me` sees it: None when no box comes after `me`."""
        ego = len(self.xy) - 1
        return ego if ego > me else None


def make_snapshot(actors: list[Actor]) -> Snapshot:
    act = list(actors)
    n = len(act)
    return Snapshot(
        xy=np.array([[a.x, a.y] for a in act]).reshape(n, 2),
        heading=np.array([a.heading for a in act]),
        length=np.array([a.length for a in act]),
        width=np.array([a.width for a in act]),
        vel=np.array([[a.vx, a.vy] for a in act]).reshape(n, 2),
        is_ped=np.array([a.kind == "pedestrian" for a in act], dtype=bool),
        permanent=np.array([is_permanent(a) for a in act], dtype=bool),
    )


def is_permanent(a: "Actor") -> bool:
    if a.kind in STATIC_KINDS:
        return True
    if isinstance(a, LaneFollower) and a.stalled:
        return True
    return a.parked


def obstacle_ahead(line: Polyline, s_front: float, lateral: float, half_width: float, snap: Snapshot,
                   candidates: np.ndarray, lookahead: float,
                   ped_lookahead_s: float = PEDESTRIAN_LOOKAHEAD_S) -> tuple[float, float, int]:
    """(gap [m], lead speed along the path [m/s], index) of the nearest box in the corridor ahead of s_front.

    `lateral` is where the follower drives relative to `line` (left positive); candidates are indices into snap.
    """
    if len(candidates) == 0:
        return np.inf, 0.0, -1
    peds = candidates[snap.is_ped[candidates]]
    # vehicles crossing our path (moving, heading off ours by > 30 deg): also where they will be in 1 and 2 s
    own = np.interp(s_front, line.s, line.headings)
    speed = np.hypot(snap.vel[candidates, 0], snap.vel[candidates, 1])
    off = np.abs(wrap_angle(snap.heading[candidates] - own))
    cross = candidates[(speed > 1.0) & (off > 0.5) & (off < np.pi - 0.5) & ~snap.is_ped[candidates]]
    idx = np.concatenate([candidates, peds, cross, cross])  # the same box may appear at several positions
    xy = np.concatenate([snap.xy[candidates], snap.xy[peds] + snap.vel[peds] * ped_lookahead_s,
                         snap.xy[cross] + snap.vel[cross] * CROSSING_LOOKAHEAD_S[0],
                         snap.xy[cross] + snap.vel[cross] * CROSSING_LOOKAHEAD_S[1]])
    s, lat = line.project(xy, s_min=s_front - 6.0, s_max=s_front + lookahead)
    ph = np.interp(s, line.s, line.headings)
    dh = snap.heading[idx] - ph
    hl, hw = snap.length[idx] / 2.0, snap.width[idx] / 2.0
    ext_lat = np.abs(hl * np.sin(dh)) + np.abs(hw * np.cos(dh))
    ext_lon = np.abs(hl * np.cos(dh)) + np.abs(hw * np.sin(dh))
    gap = s - ext_lon - s_front
    ok = ((np.abs(lat - lateral) < half_width + ext_lat + CORRIDOR_MARGIN_M) & (gap > -0.5)
          & (s < s_front + lookahead - 1e-6))
    if not ok.any():
        return np.inf, 0.0, -1
    j = int(np.argmin(np.where(ok, gap, np.inf)))
    tangent = np.array([np.cos(ph[j]), np.sin(ph[j])])
    return float(gap[j]), float(max(0.0, snap.vel[idx[j]] @ tangent)), int(idx[j])


def candidates_ahead(snap: Snapshot, me: int, radius: float) -> np.ndarray:
    """Indices of boxes within `radius` of box `me` and not behind it (pedestrians: also beside it)."""
    d = snap.xy - snap.xy[me]
    c, s = np.cos(snap.heading[me]), np.sin(snap.heading[me])
    lon = d[:, 0] * c + d[:, 1] * s
    near = (np.einsum("ij,ij->i", d, d) < radius * radius) & (lon > -snap.length[me] / 2 - 6.0)
    near[me] = False
    return np.flatnonzero(near)


def signal_gap(path: LanePath, s_front: float, v: float, lights: dict[str, str], setback: float = 0.0) -> float:
    """[m] to where to stop (`setback` metres before the stop line) for the next red (or stoppable yellow)
    connector on the path; inf if none."""
    for s_start, cid in path.stops:
        s_line = s_start - setback
        if s_line < s_front - 0.2:
            continue
        gap = s_line - s_front - 0.5
        state = lights.get(cid, "green")
        if state == "red" or (state == "yellow" and gap > v * v / (2.0 * YELLOW_STOP_DECEL)):
            return max(gap, 0.0)
        return np.inf  # the first light ahead is green: go
    return np.inf


@dataclass
class LaneChange:
    """A planned move of a traffic vehicle into the parallel lane chain `target` (`offset` metres to the left of
    its current lane centre, negative = right). It starts at sim time `start_time_s`, when the vehicle's arc
    length reaches `start_s` or when the ego (the snapshot's last box) has come to within `start_gap_m` behind
    it (its front to this vehicle's rear, along this vehicle's path), whichever comes first, and takes
    `duration_s` at the speed it has then. The gap trigger keeps a cut-in as close as planned whatever speed the
    ego has driven at until then."""

    target: LanePath
    offset: float
    start_time_s: float = np.inf
    start_s: float = np.inf
    start_gap_m: float = -np.inf
    duration_s: float = 2.5
    s0: float | None = None  # arc length where it started (None: not yet)
    length: float = 0.0  # [m] along the path


@dataclass
class LaneFollower(Actor):
    """A vehicle or cyclist driving along a `LanePath` with IDM; `s` is the box centre's arc length."""

    path: LanePath | None = None
    s: float = 0.0
    v: float = 0.0
    lateral: float = 0.0  # [m] offset from the lane centre (left positive)
    params: IdmParams = field(default_factory=IdmParams)
    stalled: bool = False  # never moves (broken down / parked in lane)
    brake_at_s: float | None = None  # [s] sim time of an emergency stop (hard-brake scenarios)
    brake_decel: float = 6.0  # [m/s^2]
    accel: float = 0.0
    fresh: bool = True  # has not decided yet
    lane_change: LaneChange | None = None  # a planned lane change (cut-in / cut-out scenarios)
    lights_ignored_from_s: float | None = None  # [s] sim time from which it drives on through red (it has timed
    # the light to turn green as it arrives: amber-red scenarios)

    def _lc_lateral(self, s: float) -> float:
        lc = self.lane_change
        if lc is None or lc.s0 is None:
            return 0.0
        return lc.offset * smoothstep5((s - lc.s0) / lc.length)

    def place(self) -> None:
        x, y, h = self.path.line.interpolate(self.s)
        lat = self.lateral + self._lc_lateral(self.s)
        slope = (self._lc_lateral(self.s + 0.1) - self._lc_lateral(self.s - 0.1)) / 0.2
        self.x, self.y = x - np.sin(h) * lat, y + np.cos(h) * lat
        self.heading = float(h + np.arctan(slope))
        self.vx, self.vy = self.v * np.cos(self.heading), self.v * np.sin(self.heading)

    def decide(self, t: float, snap: Snapshot, me: int, lights: dict[str, str]) -> None:
        if self.stalled or not self.active:
            self.accel = 0.0
            return
        if self.brake_at_s is not None and t >= self.brake_at_s:
            self.accel = -self.brake_decel if self.v > 0 else 0.0
            return
        lc = self.lane_change
        if lc is not None and lc.s0 is None and (t >= lc.start_time_s or self.s >= lc.start_s or (
                lc.start_gap_m > -np.inf and self._ego_gap(snap, me) <= lc.start_gap_m)):
            lc.s0, lc.length = self.s, max(self.v, 3.0) * lc.duration_s
        line = self.path.line
        limit = self.path.speed_limit_at(self.s) or self.params.fallback_speed
        v0 = limit * self.params.v0_factor
        s_front = self.s + self.length / 2.0
        lookahead = max(40.0, 4.0 * self.v + 20.0)
        near = candidates_ahead(snap, me, lookahead + 10.0)
        # while changing lane it keeps clear of what is in the lane it moves into
        lateral = self.lateral + (lc.offset if lc is not None and lc.s0 is not None else 0.0)
        gap, v_lead, _ = obstacle_ahead(line, s_front, lateral, self.width / 2.0, snap, near, lookahead)
        g_sig = signal_gap(self.path, s_front, self.v, lights, QUEUE_SETBACK_M)
        if self.lights_ignored_from_s is not None and t >= self.lights_ignored_from_s:
            g_sig = np.inf
        if g_sig < gap:
            gap, v_lead = g_sig, 0.0
        a = min(idm_accel(self.v, v0, gap, v_lead, self.params), curve_accel(line, self.s, self.v, self.params.a_lat))
        self.accel = float(np.clip(a, -8.0, self.params.a_max))

    def _ego_gap(self, snap: Snapshot, me: int) -> float:
        """[m] from the ego's front to this vehicle's rear along this vehicle's path (the ego is the snapshot's
        last box); inf when the snapshot has no ego or the ego is not behind."""
        ego = snap.ego_index(me)
        if ego is None:
            return np.inf
        s, _ = self.path.line.project(snap.xy[ego:], s_min=self.s - 150.0, s_max=self.s)
        gap = (self.s - self.length / 2.0) - (float(s[0]) + snap.length[ego] / 2.0)
        return gap if gap > -snap.length[ego] else np.inf

    def step(self, t: float, dt: float) -> None:
        if self.stalled or not self.active:
            self.vx = self.vy = 0.0
            return
        v_new = max(0.0, self.v + self.accel * dt)
        self.s += 0.5 * (self.v + v_new) * dt
        self.v = v_new
        lc = self.lane_change
        if lc is not None and lc.s0 is not None and self.s - lc.s0 >= lc.length:
            self._finish_lane_change()
        if self.s >= self.path.length - 1.0:
            self.active = False  # drove off the end of the map
            return
        self.place()

    def _finish_lane_change(self) -> None:
        """Continue along the target lanes from the point reached (the lanes are parallel: no jump)."""
        self.place()
        target = self.lane_change.target
        self.lane_change = None
        s, lat = target.line.project(np.array([[self.x, self.y]]))
        self.path, self.s, self.lateral = target, float(s[0]), float(lat[0])


@dataclass
class Walker(Actor):
    """A pedestrian walking a polyline at constant speed from `start_s` seconds; stands still before and after."""

    route: Polyline | None = None
    speed: float = 1.4  # [m/s]
    start_s: float = 0.0  # [s] sim time when walking starts
    vanish_at_end: bool = False
    progress: float = 0.0
    blocked: bool = False  # a vehicle is right in front: wait
    # (x, y, seconds): start walking (whatever `start_s` says) once the ego (the snapshot's last box) would reach
    # the point x, y in that many seconds at its speed
    trigger: tuple[float, float, float] | None = None

    def decide(self, snap: Snapshot, me: int) -> None:
        """Wait while a vehicle box is within ~1.5 m ahead on the walking line."""
        if not self.active or self.route is None:
            return
        ego = snap.ego_index(me)
        if self.trigger is not None and ego is not None:
            x, y, seconds = self.trigger
            to_front = np.hypot(x - snap.xy[ego, 0], y - snap.xy[ego, 1]) - snap.length[ego] / 2
            if to_front <= seconds * np.hypot(*snap.vel[ego]):
                self.start_s, self.trigger = 0.0, None
        h = self.heading
        probes = np.array([[self.x, self.y]]) + np.outer([0.8, 1.6], [np.cos(h), np.sin(h)])  # (2, 2)
        others = np.flatnonzero(~snap.is_ped)
        if len(others) == 0:
            self.blocked = False
            return
        d = probes[:, None, :] - snap.xy[None, others]  # (2, M, 2)
        c, s = np.cos(snap.heading[others]), np.sin(snap.heading[others])
        lon = d[..., 0] * c + d[..., 1] * s
        lat = -d[..., 0] * s + d[..., 1] * c
        inside = (np.abs(lon) < snap.length[others] / 2 + 0.4) & (np.abs(lat) < snap.width[others] / 2 + 0.4)
        speed = np.hypot(snap.vel[others, 0], snap.vel[others, 1])
        self.blocked = bool(np.any(inside & (speed[None] > 0.05)) or np.any(inside[0]))

    def place(self, moving: bool) -> None:
        x, y, h = self.route.interpolate(self.progress)
        self.x, self.y, self.heading = float(x), float(y), float(h)
        self.vx, self.vy = (self.speed * np.cos(h), self.speed * np.sin(h)) if moving else (0.0, 0.0)

    def step(self, t: float, dt: float) -> None:
        if not self.active:
            return
        moving = t >= self.start_s and self.progress < self.route.length and not self.blocked
        if moving:
            self.progress = min(self.route.length, self.progress + self.speed * dt)
        if self.progress >= self.route.length and self.vanish_at_end:
            self.active = False
            return
        self.place(moving and self.progress < self.route.length)


class TrafficSim:
    """Owns the actors and the lights; each step: snapshot (actors + ego), every follower decides, all advance."""

    def __init__(self, road_map: RoadMap, signals: SignalController, actors: list[Actor], decide_every: int = 2):
        self.road_map = road_map
        self.signals = signals
        self.actors = actors
        self.decide_every = decide_every  # traffic re-plans every n steps and holds its acceleration between
        self._step = 0

    def active(self) -> list[Actor]:
        return [a for a in self.actors if a.active]

    def decide(self, t: float, lights: dict[str, str], ego: Actor | None) -> tuple[Snapshot, list[Actor]]:
        """Let every active follower choose its acceleration; returns the snapshot (ego last) and its actors."""
        boxes = self.active() + ([ego] if ego is not None else [])
        snap = make_snapshot(boxes)
        replan = self._step % self.decide_every == 0
        self._step += 1
        for i, a in enumerate(boxes[: len(boxes) - (ego is not None)]):
            if isinstance(a, LaneFollower) and (replan or a.fresh):
                a.decide(t, snap, i, lights)
                a.fresh = False
            elif isinstance(a, Walker):
                a.decide(snap, i)
        return snap, boxes

    def advance(self, t: float, dt: float = DT_S) -> None:
        for a in self.actors:
            a.step(t, dt)
