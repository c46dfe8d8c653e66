"""The ego's human driver: follows its route's lane centerline with IDM, stops for red lights and leaders,
changes lane around blocked lanes, yields early to cars moving into its lane, with a per-log driving style so
no two logs drive alike.

The pose is the rear axle: the route centerline point at arc length `s`, shifted left by the lateral offset
(style offset + slow wander + lane change). Heading follows the shifted path. Speed changes are jerk-limited
(gentle), except that emergencies may brake hard.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from scenes.dataclasses import wrap_angle
from scenes.vehicle import PACIFICA, VehicleParameters
from scenes.world.lane_path import LanePath
from scenes.world.road_map import RoadMap
from scenes.world.route import centerline_lanes
from scenes.world.traffic import (
    DT_S,
    Actor,
    IdmParams,
    Snapshot,
    curve_accel,
    idm_accel,
    obstacle_ahead,
    signal_gap,
    smoothstep5,
)

EGO_TOKEN = "ego"
EGO_PEDESTRIAN_LOOKAHEAD_S = 2.5  # [s] the human anticipates pedestrians heading into the road
MERGE_LOOKAHEAD_S = 1.5  # [s] ... and vehicles moving into its lane (where they will be then)
CAH_MIN_LEAD_SPEED = 2.0  # [m/s] leaders at least this fast get the ACC heuristic (slower ones: plain IDM)
MERGE_MIN_LATERAL_SPEED = 0.3  # [m/s] lateral speed towards the ego's lane that marks a lane change
LANE_CHANGE_MARGIN_M = 0.4  # [m] lateral clearance the human wants to boxes in the lane it changes into


@dataclass(frozen=True)
class DriverStyle:
    """One human's habits (sampled per log)."""

    speed_factor: float = 0.95  # desired speed / speed limit
    headway_s: float = 1.6  # [s]
    a_max: float = 1.4  # [m/s^2]
    b_comf: float = 2.2  # [m/s^2]
    s0: float = 2.5  # [m] standstill gap to a leader
    stop_gap: float = 1.2  # [m] front bumper to stop line when stopped at a red
    # [m/s^2] lateral acceleration accepted in curves and turns. NAVSIM scores a trajectory by replaying it with an
    # LQR tracker that starts from zero steering; it lags a junction turn (radius 7-12 m) to the outside and then
    # overshoots the exit, by more the faster the turn: at 1.8-2.8 m/s^2 the replayed human left the drivable area
    # or touched the opposing queue in a quarter of its right-turn scenes (issue 16), at 1.1-1.7 in few.
    a_lat: float = 1.4
    lateral_offset: float = 0.0  # [m] preferred offset from the lane centre (left positive)
    wander_amp: float = 0.1  # [m] slow lateral wander
    wander_period_s: float = 10.0  # [s]
    wander_phase: float = 0.0  # [rad]
    jerk_up: float = 2.0  # [m/s^3] how fast acceleration may rise / brake pressure may ease
    jerk_brake: float = 4.0  # [m/s^3] normal brake onset
    lane_change_s: float = 4.0  # [s] lane change duration

    @staticmethod
    def sample(rng: np.random.Generator) -> "DriverStyle":
        return DriverStyle(
            speed_factor=float(rng.uniform(0.85, 1.05)),
            headway_s=float(rng.uniform(1.2, 2.0)),
            a_max=float(rng.uniform(1.0, 1.8)),
            b_comf=float(rng.uniform(1.8, 2.8)),
            s0=float(rng.uniform(2.0, 3.5)),
            stop_gap=float(rng.uniform(0.8, 2.0)),
            a_lat=float(rng.uniform(1.1, 1.7)),
            lateral_offset=float(rng.uniform(-0.25, 0.25)),
            wander_amp=float(rng.uniform(0.0, 0.15)),
            wander_period_s=float(rng.uniform(7.0, 15.0)),
            wander_phase=float(rng.uniform(0.0, 2 * np.pi)),
            jerk_up=float(rng.uniform(1.5, 3.0)),
            jerk_brake=float(rng.uniform(3.0, 6.0)),
            lane_change_s=float(rng.uniform(3.5, 5.0)),
        )

    def idm(self) -> IdmParams:
        return IdmParams(v0_factor=self.speed_factor, headway_s=self.headway_s, a_max=self.a_max,
                         b_comf=self.b_comf, s0=self.s0, a_lat=self.a_lat)


def cah_blend(a_idm: float, v: float, gap: float, v_lead: float, b_comf: float, coolness: float = 0.99) -> float:
    """The ACC model's constant-acceleration heuristic (Kesting, Treiber and Helbing 2010) with a leader that keeps
    its speed: IDM brakes far harder than needed when a car cuts in close but faster than a standstill; the
    heuristic asks only for the deceleration that avoids the collision, plus a margin."""
    if not np.isfinite(gap) or a_idm >= 0.0:
        return a_idm
    a_cah = -max(v - v_lead, 0.0) ** 2 / (2.0 * max(gap, 0.1))
    if a_idm >= a_cah:
        return a_idm
    return (1 - coolness) * a_idm + coolness * (a_cah + b_comf * np.tanh((a_idm - a_cah) / b_comf))


class HumanDriver:
    """The ego. `route` is its roadblock route; it starts `s_start` metres into `start_lane` at `v_start` m/s."""

    def __init__(self, road_map: RoadMap, route: list[str], start_lane: str, s_start: float, v_start: float,
                 style: DriverStyle, params: VehicleParameters = PACIFICA, allow_lane_change: bool = True):
        self.road_map = road_map
        self.route = list(route)
        self.style = style
        self.idm = style.idm()
        self.params = params
        self.allow_lane_change = allow_lane_change
        self.path = self._plan(start_lane)
        self.s = float(s_start)
        self.v = float(v_start)
        self.a = 0.0
        # while changing lane: (start arc length, length of the manoeuvre, target offset, target lane)
        self.lc: tuple[float, float, float, str] | None = None
        self.lane_changes = 0
        self.t = 0.0
        self.odometer = 0.0  # [m] distance driven
        self._feeders: dict = {}  # lane id -> polyline of the lanes that feed a merge (see _merge_leader)

    def _plan(self, lane_id: str) -> LanePath:
        return LanePath(self.road_map, centerline_lanes(self.road_map, self.route, lane_id, max_blocks=10_000))

    # ------------------------------------------------------------------------------------------ pose
    def _lc_offset(self, s: float) -> tuple[float, float]:
        """(offset, d offset / ds) of the lane change in progress (a function of distance, not time)."""
        if self.lc is None:
            return 0.0, 0.0
        s0, dist, target, _ = self.lc
        u, du = (s - s0) / dist, 1e-3
        o = target * smoothstep5(u)
        return o, target * (smoothstep5(u + du) - smoothstep5(u - du)) / (2 * du * dist)

    def _offset(self, s: float, odometer: float) -> float:
        st = self.style
        k = 2 * np.pi / (st.wander_period_s * 12.0)  # wander wavelength ~ the distance driven in that time
        return st.lateral_offset + st.wander_amp * np.sin(k * odometer + st.wander_phase) + self._lc_offset(s)[0]

    def lateral(self) -> tuple[float, float]:
        """(offset [m], d offset / ds) of the rear axle from the path, left positive.

        The wander follows the odometer (so it survives re-planning), the lane change the path arc length."""
        d = 0.05
        o = self._offset(self.s, self.odometer)
        do = (self._offset(self.s + d, self.odometer + d) - self._offset(self.s - d, self.odometer - d)) / (2 * d)
        return o, do

    def curvature(self) -> float:
        """[1/m] curvature of the driven (offset) path at the current position."""
        d = 0.25
        o = self._offset(self.s, self.odometer)
        dd = (self._offset(self.s + d, self.odometer + d) - 2 * o + self._offset(self.s - d, self.odometer - d)) / d**2
        kappa = float(self.path.line.curvature_at(self.s))
        return kappa / max(1.0 - kappa * o, 0.5) + dd

    def pose(self) -> np.ndarray:
        """(3,) rear-axle x, y, heading at the current arc length."""
        x, y, h = self.path.line.interpolate(self.s)
        o, do = self.lateral()
        kappa = float(self.path.line.curvature_at(self.s))
        slope = do / max(1.0 - kappa * o, 0.5)  # heading of the offset path relative to the tangent
        return np.array([x - np.sin(h) * o, y + np.cos(h) * o, h + np.arctan(slope)])

    def as_actor(self) -> Actor:
        x, y, h = self.pose()
        c, s = np.cos(h), np.sin(h)
        d = self.params.rear_axle_to_center
        return Actor(EGO_TOKEN, "vehicle", self.params.length, self.params.width, 1.78, (0, 0, 0), x + d * c,
                     y + d * s, h, self.v * c, self.v * s)

    # ------------------------------------------------------------------------------------------ decide
    def decide(self, t: float, snap: Snapshot, me: int, lights: dict[str, str]) -> None:
        self.t = t
        line = self.path.line
        limit = self.path.speed_limit_at(self.s) or self.idm.fallback_speed
        v0 = limit * self.style.speed_factor
        s_front = self.s + self.params.front_length
        lookahead = max(50.0, 4.0 * self.v + 25.0)
        near = np.flatnonzero(np.sum((snap.xy - snap.xy[me]) ** 2, axis=1) < (lookahead + 15.0) ** 2)
        near = near[near != me]  # the ego keeps everything around (lane-change checks look behind too)
        o, _ = self.lateral()
        lane_off = o if self.lc is None else self.lc[2] + self.style.lateral_offset
        gap, v_lead, who = obstacle_ahead(line, s_front, lane_off, self.params.half_width, snap, near, lookahead,
                                          EGO_PEDESTRIAN_LOOKAHEAD_S)
        if self.lc is not None:  # also keep clear of what is still beside/ahead in the current corridor
            g2, v2, w2 = obstacle_ahead(line, s_front, o, self.params.half_width, snap, near, lookahead,
                                        EGO_PEDESTRIAN_LOOKAHEAD_S)
            if g2 < min(gap, 3.0):  # only a true emergency aborts into braking
                gap, v_lead, who = g2, v2, w2
        merging = self._merging(snap, near, lane_off)
        if len(merging):  # where a car moving into our lane will be: the human sees it coming and yields early
            ahead = replace(snap, xy=snap.xy + snap.vel * MERGE_LOOKAHEAD_S)
            g3, v3, w3 = obstacle_ahead(line, s_front, lane_off, self.params.half_width, ahead, merging, lookahead)
            if g3 < gap:
                gap, v_lead, who = g3, v3, w3
        g4, v4, w4 = self._merge_leader(snap, near, s_front, lookahead)
        if g4 < gap:  # a car on the lane that ours runs into (a lane drop): merge in behind it
            gap, v_lead, who = g4, v4, w4
        if self.lc is None and self.allow_lane_change:
            self._maybe_change_lane(t, snap, near, gap, who, s_front)
        g_sig = signal_gap(self.path, s_front, self.v, lights)
        if np.isfinite(g_sig):
            g_sig = g_sig + self.style.s0 - self.style.stop_gap  # stop `stop_gap` before the line
        if g_sig < gap:
            gap, v_lead = g_sig, 0.0
        a_idm = idm_accel(self.v, v0, gap, v_lead, self.idm)
        if v_lead > CAH_MIN_LEAD_SPEED:  # a moving leader that is too close (a cut-in): brake as much as needed
            a_idm = cah_blend(a_idm, self.v, gap, v_lead, self.style.b_comf)
        elif who >= 0 and snap.is_ped[who] and gap < g_sig:  # a pedestrian stepping out: stop short of where
            # they will be, braking as much as that needs (IDM brakes at its limit for a sudden obstacle)
            a_idm = cah_blend(a_idm, self.v, gap, 0.0, self.style.b_comf)
        a_cmd = min(a_idm, curve_accel(line, self.s, self.v, self.style.a_lat))
        a_cmd = float(np.clip(a_cmd, -8.0, self.style.a_max))
        if self.v < 0.05 and a_cmd < 0:
            a_cmd = 0.0  # at standstill the brake just holds
        jerk_down = self.style.jerk_brake if a_cmd > -3.0 else 25.0  # emergencies brake at once
        self.a = float(np.clip(a_cmd, self.a - jerk_down * DT_S, self.a + self.style.jerk_up * DT_S))

    def _merging(self, snap: Snapshot, near: np.ndarray, lane_off: float) -> np.ndarray:
        """Indices of vehicles beside or ahead whose heading points off their lane towards ours (a lane change
        into our lane: its heading is measured against our path where the vehicle is, so curves do not count)."""
        cand = near[~snap.is_ped[near] & ~snap.permanent[near]]
        if len(cand) == 0:
            return cand
        s, lat = self.path.line.project(snap.xy[cand], s_min=self.s - 10.0, s_max=self.s + 80.0)
        off = wrap_angle(snap.heading[cand] - np.interp(s, self.path.line.s, self.path.line.headings))
        v_lat = np.hypot(snap.vel[cand, 0], snap.vel[cand, 1]) * np.sin(off)  # left positive
        side = lat - lane_off
        toward = (np.abs(v_lat) > MERGE_MIN_LATERAL_SPEED) & (np.sign(v_lat) == -np.sign(side))
        return cand[toward & (np.abs(side) > 0.5) & (np.abs(side) < 6.0) & (np.abs(off) < 0.6)]

    def _merge_leader(self, snap: Snapshot, near: np.ndarray, s_front: float, lookahead: float):
        """(gap, speed, index) of the nearest vehicle beside or ahead of the ego on the other lane that runs into
        the same lane as the ego's (a lane drop), placed on the ego's path as far before the merge point as it is
        on its own lane: the human lets it in first. (inf, 0, -1) when no lane-to-lane merge is ahead."""
        m, path = self.road_map, self.path
        cand = near[~snap.is_ped[near] & ~snap.permanent[near]]
        best = (np.inf, 0.0, -1)
        for (a, b), lid, nxt in zip(path.spans, path.lane_ids, path.lane_ids[1:]):
            if b < self.s or a > s_front + lookahead:
                continue
            preds = m.lane(nxt).predecessors
            if len(preds) < 2 or any(m.lane(q).kind != "lane" for q in preds) or len(cand) == 0:
                continue  # junction exits are shared by connectors, not merges
            for other in (q for q in preds if q != lid):
                line = self._feeder(other)
                s_o, lat = line.project(snap.xy[cand])
                gap = b - (line.length - s_o) - snap.length[cand] / 2 - s_front  # its rear on our path
                ok = ((np.abs(lat) < 0.5 * m.lane(other).width) & (s_o > 0.0) & (s_o < line.length)
                      & (gap > -self.params.length - 1.0))  # beside or ahead of us
                if ok.any():
                    j = int(np.argmin(np.where(ok, gap, np.inf)))
                    if gap[j] < best[0]:
                        best = (max(float(gap[j]), 0.1), float(np.hypot(*snap.vel[cand[j]])), int(cand[j]))
        return best

    def _feeder(self, lane_id: str):
        """Polyline of `lane_id` and the lanes before it (up to ~150 m back): where merging traffic comes from."""
        if lane_id not in self._feeders:
            lanes = [lane_id]
            while self.road_map.lane(lanes[0]).predecessors and sum(self.road_map.lane(l).length
                                                                     for l in lanes) < 150.0:
                lanes.insert(0, self.road_map.lane(lanes[0]).predecessors[0])
            self._feeders[lane_id] = LanePath(self.road_map, lanes).line
        return self._feeders[lane_id]

    def _maybe_change_lane(self, t, snap: Snapshot, near, gap, who, s_front) -> None:
        if who < 0 or not snap.permanent[who] or self.v < 3.0 or gap > 20.0 + 3.5 * self.v or gap < 8.0:
            return
        idx = self.path.lane_index_at(self.s)
        lane = self.road_map.lane(self.path.lane_ids[idx])
        if lane.kind != "lane":
            return
        # no lane change into or through a junction: the straight run ahead must hold the whole manoeuvre
        run_end = next((a for (a, _), lid in zip(self.path.spans[idx:], self.path.lane_ids[idx:])
                        if self.road_map.lane(lid).kind == "lane_connector"), self.path.length)
        if run_end - self.s < self.v * self.style.lane_change_s + 15.0:
            return
        block = self.road_map.roadblock(lane.roadblock_id)
        k = block.lane_ids.index(lane.id)
        for nk, sign in ((k - 1, 1.0), (k + 1, -1.0)):  # inner (left) first, then outer (right)
            if not 0 <= nk < len(block.lane_ids):
                continue
            target_lane = block.lane_ids[nk]
            w = 0.5 * (lane.width + self.road_map.lane(target_lane).width)
            target = sign * w
            if not self._target_free(snap, near, target + self.style.lateral_offset, s_front, gap):
                continue
            lanes = centerline_lanes(self.road_map, self.route, target_lane, max_blocks=10_000)
            if self.road_map.lane(lanes[-1]).roadblock_id != self.path.blocks[-1]:
                continue  # the route cannot be finished from that lane
            length = min(max(self.v, 3.0) * self.style.lane_change_s, 1.5 * gap)  # clear the blocker in time
            self.lc = (self.s, max(length, 10.0), target, target_lane)
            self.lane_changes += 1
            return

    def _target_free(self, snap: Snapshot, near, offset: float, s_front: float, block_gap: float) -> bool:
        if len(near) == 0:
            return True
        s, lat = self.path.line.project(snap.xy[near], s_min=self.s - 40.0, s_max=self.s + 120.0)
        # what the ego's body would sweep in the target lane (a half lane here counted the cones along the edge
        # of a closed lane narrower than 3.5 m as in the free lane, and the human stopped behind them; issue 16)
        in_lane = np.abs(lat - offset) < self.params.half_width + 0.5 * snap.width[near] + LANE_CHANGE_MARGIN_M
        speed = np.linalg.norm(snap.vel[near], axis=1)
        behind = (s < s_front + 5.0) & (s > self.s - 25.0 - 1.5 * speed)  # cars about to be beside or behind us
        ahead = (s >= s_front + 5.0) & (s < s_front + block_gap + 25.0)
        return not np.any(in_lane & (behind | ahead))

    # ------------------------------------------------------------------------------------------ advance
    def step(self, t: float, dt: float = DT_S) -> None:
        v_new = max(0.0, self.v + self.a * dt)
        if v_new == 0.0 and self.a < 0:
            self.a = 0.0
        self.s += 0.5 * (self.v + v_new) * dt
        self.odometer += 0.5 * (self.v + v_new) * dt
        self.v = v_new
        self.t = t + dt
        if self.lc is not None and self.s - self.lc[0] >= self.lc[1]:
            self._finish_lane_change()

    def _finish_lane_change(self) -> None:
        """Re-plan along the new lane's centerline; the pose does not jump (the lanes are parallel)."""
        pose = self.pose()
        _, _, target, lane_id = self.lc
        self.lc = None
        self.path = self._plan(lane_id)
        s, _ = self.path.line.project(pose[None, :2])
        self.s = float(s[0])
