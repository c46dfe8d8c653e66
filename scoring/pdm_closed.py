"""PDM-Closed, the privileged reference planner that NAVSIM's EP is normalised against (navsim-reference.md 4).

Three paths (the route centerline and copies shifted +-1 m) x five IDM target-speed fractions give 15
proposals; each is unrolled along its path with IDM behind the leading object, simulated with the PDM
tracker, scored, and the best one is kept. The result is stored in the metric cache as 51 unsimulated
rear-axle poses (0..5 s at 0.1 s); the scorer re-simulates it beside every candidate.

Deviations, all because our metric cache replaces the nuPlan map API: the centerline, red lights and the
starting lane's speed limit come from the cache (its metadata key ``speed_limit_mps``); the forecast of
other agents (constant velocity along heading, static objects fixed) is sampled at the cache's 0.1 s.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import shapely

from runtime.contract import wrap_heading
from scenes.metric_cache import AGENT_TYPES, MetricCache, Observation
from scenes.vehicle import PACIFICA, StateIndex

DT_S = 0.1  # [s]
NUM_PROPOSAL_STEPS = 40  # scored horizon, 4 s
NUM_OUTPUT_STEPS = 50  # stored horizon, 5 s


@dataclass(frozen=True)
class PDMClosedConfig:
    """PDM-Closed parameters (NAVSIM `MetricCacheProcessor` defaults, navsim-reference.md 4)."""

    lateral_offsets: tuple[float, ...] = (-1.0, 1.0)  # [m] extra paths beside the centerline (positive = left)
    speed_limit_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    fallback_target_speed: float = 15.0  # [m/s] when the lane has no speed limit
    min_gap: float = 1.0  # [m] IDM s0
    headway: float = 1.5  # [s] IDM T
    accel_max: float = 1.5  # [m/s^2] IDM a
    decel_max: float = 3.0  # [m/s^2] IDM b
    delta: float = 10.0  # IDM exponent
    leader_update_interval: int = 2  # [steps] leading object is searched every 2 steps and held in between
    corridor_horizon_s: float = 5.0  # [s] corridor length = max target speed x this
    metric: str = "pdms-v1.1"  # scorer used to rank proposals


class Path:
    """A polyline (x, y, heading) parameterised by arc length; lookups are clipped to [1e-5, length]."""

    def __init__(self, points: np.ndarray):
        pts = np.asarray(points, dtype=np.float64)
        seg = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
        keep = np.concatenate([[True], seg > 1e-9])  # drop repeated points so arc length is strictly increasing
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("path needs at least two distinct points")
        self.points = pts.copy()
        self.points[:, 2] = np.unwrap(pts[:, 2])
        self.s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1])))])
        self.length = float(self.s[-1])
        self.line = shapely.LineString(self.points[:, :2])
        shapely.prepare(self.line)  # the corridor search asks many distance predicates of it

    def interpolate(self, s: np.ndarray) -> np.ndarray:
        s = np.clip(np.asarray(s, dtype=np.float64), 1e-5, self.length)
        out = np.empty(s.shape + (3,))
        for i in range(3):
            out[..., i] = np.interp(s, self.s, self.points[:, i])
        out[..., 2] = wrap_heading(out[..., 2])
        return out

    def substring(self, s0: float, s1: float):
        """The part of the path between arc lengths s0 < s1, as a shapely LineString."""
        inner = (self.s > s0) & (self.s < s1)
        ends = self.interpolate(np.array([s0, s1]))[:, :2]
        return shapely.linestrings(np.vstack([ends[:1], self.points[inner, :2], ends[1:]]))

    def project(self, xy: np.ndarray) -> np.ndarray:
        return shapely.line_locate_point(self.line, shapely.points(np.asarray(xy).reshape(-1, 2)))

    def offset(self, lateral: float) -> "Path":
        h = self.points[:, 2]
        shifted = self.points.copy()
        shifted[:, 0] += lateral * np.cos(h + np.pi / 2)
        shifted[:, 1] += lateral * np.sin(h + np.pi / 2)
        return Path(shifted)


def _box_corners(x, y, c, s, hl, hw) -> tuple:
    """Front-left, rear-left, rear-right, front-right (x, y) corners of boxes centred at x, y with heading
    cosine c and sine s and half sizes hl, hw (scalars or arrays alike)."""
    return ((x + c * hl - s * hw, y + s * hl + c * hw), (x - c * hl - s * hw, y - s * hl + c * hw),
            (x - c * hl + s * hw, y - s * hl - c * hw), (x + c * hl + s * hw, y + s * hl - c * hw))


def _box_polygons(x, y, heading, length, width) -> np.ndarray:
    corners = _box_corners(x, y, np.cos(heading), np.sin(heading), length / 2.0, width / 2.0)
    return shapely.polygons(np.stack([np.stack(p, -1) for p in corners], axis=-2))


def _ego_polygon(pose: np.ndarray):
    """The ego's box at a rear-axle pose (scalar arithmetic: this runs once per simulated step)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    x = pose[0] + PACIFICA.rear_axle_to_center * c
    y = pose[1] + PACIFICA.rear_axle_to_center * s
    return shapely.Polygon(_box_corners(x, y, c, s, PACIFICA.length / 2.0, PACIFICA.width / 2.0))


def forecast_observation(cache: MetricCache, num_steps: int) -> Observation:
    """Constant-velocity forecast of the objects seen at t0 (PDM-Closed does not see the GT future)."""
    obs = cache.observation
    seen = obs.present[0]
    idx = np.flatnonzero(seen)
    t = np.arange(num_steps)[:, None] * DT_S
    is_agent = np.array([obs.types[i] in AGENT_TYPES for i in idx], dtype=bool)
    vx0 = np.where(is_agent, obs.vx[0, idx], 0.0)
    vy0 = np.where(is_agent, obs.vy[0, idx], 0.0)
    head = obs.heading[0, idx]
    speed = np.hypot(vx0, vy0)
    # move along the heading, backwards when the velocity points backwards (navsim-reference.md 4 step 8)
    sign = np.where(np.cos(head) * vx0 + np.sin(head) * vy0 < 0, -1.0, 1.0)
    x = obs.x[0, idx] + sign * speed * np.cos(head) * t
    y = obs.y[0, idx] + sign * speed * np.sin(head) * t
    shape = (num_steps, len(idx))
    return Observation(
        tokens=tuple(obs.tokens[i] for i in idx),
        types=tuple(obs.types[i] for i in idx),
        length=obs.length[idx],
        width=obs.width[idx],
        height=obs.height[idx],
        present=np.ones(shape, bool),
        x=x,
        y=y,
        heading=np.broadcast_to(head, shape).copy(),
        vx=np.broadcast_to(vx0, shape).copy(),
        vy=np.broadcast_to(vy0, shape).copy(),
    )


def _leader(path: Path, progress: float, step: int, objects, corridor_length: float) -> tuple[float, float, float]:
    """(leading progress, leading speed, l_rear) for the ego at `progress` on `path`: the nearest object (or red
    light) ahead of it in the corridor. `objects` holds per step (geometries, speeds) near the path (`_near_path`)."""
    end = min(progress + corridor_length, path.length)
    if end - progress < 1e-3:
        return path.length, 0.0, PACIFICA.half_length
    geoms, speeds = objects[step]
    if not len(geoms):
        return path.length, 0.0, PACIFICA.half_length
    corridor = shapely.buffer(path.substring(progress, end), PACIFICA.half_width, cap_style="square")
    hit = np.flatnonzero(shapely.intersects(corridor, geoms))
    if not len(hit):
        return path.length, 0.0, PACIFICA.half_length
    centroids = shapely.get_coordinates(shapely.centroid(geoms[hit]))
    ahead = hit[path.project(centroids) > progress]
    if not len(ahead):
        return path.length, 0.0, PACIFICA.half_length
    d = shapely.distance(_ego_polygon(path.interpolate(progress)), geoms[ahead])
    i = int(np.argmin(d))  # the first of equally near objects, in table order
    return progress + float(d[i]), float(speeds[ahead[i]]), 0.0


def unroll_proposal(path: Path, ego_state: np.ndarray, target_speed: float, objects, num_steps: int,
                    cfg: PDMClosedConfig, corridor_length: float) -> np.ndarray:
    """Path-following poses (num_steps + 1, 3) from IDM along `path` (navsim-reference.md 4 step 7)."""
    progress = float(path.project(ego_state[None, :2])[0])
    v = float(ego_state[StateIndex.VELOCITY_X])
    stations = [progress]  # step 0 is snapped onto the path too
    lead = (path.length, 0.0, PACIFICA.half_length)
    for k in range(num_steps):
        if k % cfg.leader_update_interval == 0:
            lead = _leader(path, progress, min(k, len(objects) - 1), objects, corridor_length)
        x_lead, v_lead, l_rear = lead
        s_star = cfg.min_gap + v * cfg.headway + v * (v - v_lead) / (2.0 * np.sqrt(cfg.accel_max * cfg.decel_max))
        gap = max(x_lead - progress - l_rear, cfg.min_gap)
        acc = cfg.accel_max * (1.0 - (v / target_speed) ** cfg.delta - (s_star / gap) ** 2)
        acc = float(np.clip(acc, -cfg.decel_max, cfg.accel_max))
        progress += v * DT_S
        v = max(v + acc * DT_S, 0.0)
        stations.append(progress)
    return path.interpolate(np.array(stations))


def _near_path(path: Path, objects, red_polys) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per step, the (geometries, speeds) that can touch `path`'s corridor: the objects of that step, then the red
    lights (speed 0), in that order; the rest can never lead.

    A corridor is a piece of the path buffered by half the ego width with square caps, so every point of it is
    within half_width * sqrt(2) of the path; anything farther (plus a margin) is dropped, keeping the order."""
    reach = PACIFICA.half_width * np.sqrt(2.0) + 0.5
    reds = [r for r in red_polys if shapely.dwithin(path.line, r, reach)]
    out = []
    for polys, speeds in objects:
        m = shapely.dwithin(path.line, polys, reach)
        geoms = np.empty(int(m.sum()) + len(reds), dtype=object)
        geoms[:int(m.sum())] = polys[m]
        geoms[int(m.sum()):] = reds
        out.append((geoms, np.concatenate([np.asarray(speeds[m], dtype=np.float64), np.zeros(len(reds))])))
    return out


def _object_table(obs: Observation, ego_heading: float, num_steps: int):
    """Per step: (shapely boxes, speed projected on the ego heading) of the forecast objects."""
    is_agent = np.array([t in AGENT_TYPES for t in obs.types], dtype=bool)
    proj = np.where(is_agent, obs.vx * np.cos(ego_heading) + obs.vy * np.sin(ego_heading), 0.0)
    table = []
    for k in range(num_steps):
        m = obs.present[k]
        table.append((_box_polygons(obs.x[k, m], obs.y[k, m], obs.heading[k, m], obs.length[m], obs.width[m]),
                      proj[k, m]))
    return table


def pdm_closed_trajectory(cache: MetricCache, cfg: PDMClosedConfig = PDMClosedConfig()) -> np.ndarray:
    """The chosen PDM-Closed proposal as (51, 3) global rear-axle poses at t0 + 0.1 k."""
    speed_limit = cache.metadata.get("speed_limit_mps")
    base_speed = float(speed_limit) if speed_limit else cfg.fallback_target_speed
    targets = [max(f * base_speed, 0.1) for f in cfg.speed_limit_fractions]
    centre = Path(cache.centerline)
    paths = [centre] + [centre.offset(o) for o in cfg.lateral_offsets]
    forecast = forecast_observation(cache, NUM_OUTPUT_STEPS + 1)
    objects = _object_table(forecast, float(cache.ego_state[StateIndex.HEADING]), NUM_OUTPUT_STEPS + 1)
    red_polys = [shapely.Polygon(cache.polygon_by_id(i).polygon) for i in cache.red_lights[0]]
    corridor = max(targets) * cfg.corridor_horizon_s
    proposals = np.stack(
        [
            unroll_proposal(p, cache.ego_state, v, near, NUM_OUTPUT_STEPS, cfg, corridor)
            for p in paths
            for near in [_near_path(p, objects, red_polys)]
            for v in targets
        ]
    )  # (15, 51, 3), path-major
    forecast_cache = replace(cache, observation=forecast, red_lights=(cache.red_lights[0],) * forecast.num_steps)
    scores = score_proposal_set(forecast_cache, proposals, metric=cfg.metric)
    best = int(np.argmax(scores))  # the first proposal wins ties
    return proposals[best]


def score_proposal_set(cache: MetricCache, proposals: np.ndarray, metric: str = "pdms-v1.1") -> np.ndarray:
    """(P,) scores of P proposals (P, 51, 3) simulated and scored together, EP normalised across all P.

    This is how PDM-Closed ranks its own proposals (navsim-reference.md 4 step 9); candidates of an agent are
    scored pairwise instead (`scoring.pdm_score.score_candidates`).
    """
    from scoring import metrics as M
    from scoring.config import config_for
    from scoring.pdm_score import evaluate_proposals, prepare_scene
    from scoring.simulation import simulate
    from scoring.trajectory import reference_input_states

    cfg = config_for(metric)
    inputs = np.stack([reference_input_states(cache.t0_us, p) for p in proposals])
    pm = evaluate_proposals(prepare_scene(cache, cfg), simulate(cache.ego_state, inputs))
    ep, _, _ = M.pair_ep(pm.progress_m, pm.multiplier(cfg), cfg.progress_distance_threshold, cfg.ep_masked)
    if cfg.is_v2:
        nan = np.full(len(ep), np.nan)
        return M.v2_score(pm.multiplier(cfg), ep, pm.ttc, pm.lane_keeping.score, pm.history_comfort.score, nan,
                          cfg)[0]
    return M.v1_score(pm.nc, pm.dac, ep, pm.ttc, pm.comfort.score, pm.ddc, cfg)


def add_pdm_closed_reference(cache: MetricCache) -> MetricCache:
    """Metric-cache hook for the world generator: fill in `pdm_closed_trajectory`."""
    return replace(cache, pdm_closed_trajectory=pdm_closed_trajectory(cache))
