"""Object geometry of the observation and the metrics that test the ego box against it: NC, TTC, TLC.

navsim-reference.md 2.5 (NC), 2.7 (TTC), 3.1-3.2 (TLC, log replay). Candidate pairs come from a conservative
axis-aligned-bounds test over all proposals and steps at once, then vectorised shapely ``intersects`` (touching
counts). The official code walks the hits in step order (TTC: step, then offset) with a per-proposal ignore list;
whether a hit is at fault never depends on that list, so a track's first hit decides everything: at fault, it sets
the score and the (earliest) step, and later hits of the same track can only repeat that value later; not at
fault, the track is ignored from then on. We therefore only need the first hit of each (proposal, track), which
``find_hits(first_only=True)`` finds without a Python loop over hits.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np
import shapely

from scenes.metric_cache import AGENT_TYPES, MapPolygon, Observation
from scenes.vehicle import StateIndex
from scoring.config import RED_LIGHT_TOKEN, ScorerConfig
from scoring.geometry import (
    FRONT_LEFT,
    FRONT_RIGHT,
    EgoAreas,
    box_corners,
    corner_bounds,
    polygons_from_corners,
)

NO_STEP = -1  # "no such event" in the first-step outputs


@dataclass(frozen=True)
class ObservationGeometry:
    """Box polygons of every observed object (and red light) per step; columns = tokens.

    ``stopped`` and ``is_agent`` are properties of a track's first appearance (ref 2.5). Red lights are
    extra columns whose token is ``red_light_<lane connector id>`` (ref 3.1).
    """

    tokens: tuple[str, ...]  # (M,)
    is_agent: np.ndarray  # (M,) bool: vehicle / pedestrian / bicycle
    is_red_light: np.ndarray  # (M,) bool: token contains "red_light" (the official substring test)
    stopped: np.ndarray  # (M,) bool: static, or |v| <= 0.05 m/s at first appearance
    present: np.ndarray  # (S, M) bool
    polygons: np.ndarray  # (S, M) shapely polygons, None where absent
    bounds: np.ndarray  # (S, M, 4) xmin, ymin, xmax, ymax; NaN where absent

    @property
    def num_steps(self) -> int:
        return self.present.shape[0]

    def drop_columns(self, drop: np.ndarray) -> "ObservationGeometry":
        keep = ~np.asarray(drop, dtype=bool)
        return replace(
            self,
            tokens=tuple(t for t, k in zip(self.tokens, keep) if k),
            is_agent=self.is_agent[keep],
            is_red_light=self.is_red_light[keep],
            stopped=self.stopped[keep],
            present=self.present[:, keep],
            polygons=self.polygons[:, keep],
            bounds=self.bounds[:, keep],
        )


def build_observation_geometry(observation: Observation, red_lights: Sequence[Sequence[str]],
                               map_polygons: Sequence[MapPolygon], num_steps: int,
                               stopped_speed: float) -> ObservationGeometry:
    """Polygons of the first ``num_steps`` observation steps plus red-light polygons (a step lists red ids)."""
    if observation.num_steps < num_steps:
        raise ValueError(f"observation has {observation.num_steps} steps, the scorer needs {num_steps}")
    S, M = num_steps, observation.num_tracks
    present = observation.present[:S].copy()
    polys = np.full((S, M), None, dtype=object)
    bounds = np.full((S, M, 4), np.nan)
    if M:
        corners = box_corners(observation.x[:S], observation.y[:S], observation.heading[:S],
                              observation.length[None, :], observation.width[None, :])  # (S, M, 4, 2)
        polys[present] = polygons_from_corners(corners[present])
        bounds[present] = corner_bounds(corners[present])
    first = observation.first_index()
    is_agent = np.array([t in AGENT_TYPES for t in observation.types], dtype=bool)
    speed0 = np.full(M, np.inf)
    seen = first >= 0
    speed0[seen] = np.hypot(observation.vx[first[seen], np.flatnonzero(seen)],
                            observation.vy[first[seen], np.flatnonzero(seen)])
    # nuPlan is_track_stopped: a non-agent is always stopped; an agent if |v| <= threshold (first appearance).
    stopped = ~is_agent | (speed0 <= stopped_speed)
    tokens = list(observation.tokens)

    red_ids = sorted({rid for step in red_lights[:S] for rid in step})
    if red_ids:
        by_id = {p.id: p for p in map_polygons}
        geoms = [shapely.polygons(by_id[r].polygon) for r in red_ids]
        shapely.prepare(geoms)  # lane connectors can have many vertices; each is tested against many ego boxes
        rb = np.array([shapely.bounds(g) for g in geoms])
        r_present = np.array([[r in set(step) for r in red_ids] for step in red_lights[:S]], dtype=bool)
        r_polys = np.full((S, len(red_ids)), None, dtype=object)
        r_bounds = np.full((S, len(red_ids), 4), np.nan)
        for j, g in enumerate(geoms):
            r_polys[r_present[:, j], j] = g
            r_bounds[r_present[:, j], j] = rb[j]
        tokens += [f"{RED_LIGHT_TOKEN}_{r}" for r in red_ids]
        present = np.concatenate([present, r_present], axis=1)
        polys = np.concatenate([polys, r_polys], axis=1)
        bounds = np.concatenate([bounds, r_bounds], axis=1)
        is_agent = np.concatenate([is_agent, np.zeros(len(red_ids), dtype=bool)])
        stopped = np.concatenate([stopped, np.ones(len(red_ids), dtype=bool)])
    is_red = np.array([RED_LIGHT_TOKEN in t for t in tokens], dtype=bool)
    return ObservationGeometry(tuple(tokens), is_agent, is_red, stopped, present, polys, bounds)


def remove_t0_overlaps(obs: ObservationGeometry, ego_polygon_t0) -> tuple[ObservationGeometry, tuple[str, ...]]:
    """v2 log replay: drop every track whose box intersects the initial ego box at step 0 (ref 3.1)."""
    cand = obs.present[0] & ~obs.is_red_light
    hit = np.zeros(len(obs.tokens), dtype=bool)
    idx = np.flatnonzero(cand)
    if len(idx):
        hit[idx] = shapely.intersects(ego_polygon_t0, obs.polygons[0, idx])
    removed = tuple(t for t, h in zip(obs.tokens, hit) if h)
    return (obs.drop_columns(hit) if hit.any() else obs), removed


def find_hits(ego_bounds: np.ndarray, ego_corners: Callable[[np.ndarray, np.ndarray], np.ndarray],
              obs: ObservationGeometry, obs_steps: np.ndarray, columns: np.ndarray,
              valid: np.ndarray | None = None, first_only: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(proposal, column, track) index triples of intersecting boxes; ego column j is tested at ``obs_steps[j]``.

    ego_bounds (P, J, 4); ``ego_corners(p, j)`` gives the (h, 4, 2) corners of those ego boxes; ``columns``
    (M,) bool restricts the tracks; ``valid`` (P, J) bool drops ego columns. A conservative inclusive bounds test
    selects candidate pairs; ego polygons are built only for those and tested with shapely ``intersects``
    (touching counts). With ``first_only`` only the first hit in column order of each (proposal, track) is
    returned, found in rounds of growing size so that later candidates are rarely tested.
    """
    P, J = ego_bounds.shape[:2]
    cols = np.flatnonzero(columns)
    e = np.zeros(0, dtype=np.int64)
    if P == 0 or J == 0 or len(cols) == 0:
        return e, e, e
    ob = obs.bounds[obs_steps][:, cols][None]  # (1, J, m, 4)
    eb = ego_bounds[:, :, None, :]  # (P, J, 1, 4)
    # Inclusive bounds overlap: touching boxes stay candidates (NaN bounds of absent tracks never overlap).
    cand = ((eb[..., 0] <= ob[..., 2]) & (ob[..., 0] <= eb[..., 2])
            & (eb[..., 1] <= ob[..., 3]) & (ob[..., 1] <= eb[..., 3]))
    if valid is not None:
        cand &= valid[:, :, None]
    p, j, c = np.nonzero(cand)  # C order: sorted by p, then j, then c
    if len(p) == 0:
        return e, e, e

    def test(idx: np.ndarray) -> np.ndarray:
        # Symmetric predicate; the observation polygon goes first so that prepared (red-light) ones are used.
        return shapely.intersects(obs.polygons[obs_steps[j[idx]], cols[c[idx]]],
                                  polygons_from_corners(ego_corners(p[idx], j[idx])))

    if not first_only:
        ok = test(np.arange(len(p)))
        return p[ok], j[ok], cols[c[ok]]
    order = np.argsort(p * len(cols) + c, kind="stable")  # group by (p, track); j stays increasing
    p, j, c = p[order], j[order], c[order]
    grp_key = p * len(cols) + c
    new_grp = np.r_[True, grp_key[1:] != grp_key[:-1]]
    grp = np.cumsum(new_grp) - 1
    rank = np.arange(len(p)) - np.flatnonzero(new_grp)[grp]
    resolved = np.zeros(grp[-1] + 1, dtype=bool)
    first: list[np.ndarray] = []
    lo, chunk = 0, 1
    while True:
        sel = np.flatnonzero(~resolved[grp] & (rank >= lo) & (rank < lo + chunk))
        if len(sel) == 0:
            break
        hit = sel[test(sel)]
        g_hit, at = np.unique(grp[hit], return_index=True)  # sel is sorted: first hit per group
        first.append(hit[at])
        resolved[g_hit] = True
        lo, chunk = lo + chunk, chunk * 2
    idx = np.sort(np.concatenate(first)) if first else e
    return p[idx], j[idx], cols[c[idx]]


def relative_angle(x: np.ndarray, y: np.ndarray, heading: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Angle [rad] between the heading and the vector (x, y) -> (px, py), as nuPlan's arccos formula.

    The official formula normalises the vector first and can return NaN for a point exactly on the heading
    line (|dot| rounds above 1) or on the rear axle; NaN then fails every comparison, as upstream.
    """
    dx, dy = px - x, py - y
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.sqrt(dx * dx + dy * dy)
        dot = np.cos(heading) * (dx / norm) + np.sin(heading) * (dy / norm)
        return np.arccos(dot)


def no_at_fault_collisions(states: np.ndarray, coords: np.ndarray, areas: EgoAreas, obs: ObservationGeometry,
                           config: ScorerConfig) -> tuple[np.ndarray, np.ndarray]:
    """NC per proposal (1, 0.5 static, 0 agent) and the first at-fault collision step (ref 2.5).

    Collision typing (nuPlan): stopped ego -> not at fault; stopped track -> at fault; track centroid > 150 deg
    off the heading seen from the rear axle -> rear, not at fault; front bumper (FL-FR) touches -> at fault; else
    lateral, at fault only in multiple lanes / non-drivable area. Non-at-fault tracks are ignored afterwards.
    """
    P, T = coords.shape[:2]
    nc = np.ones(P)
    first = np.full(P, NO_STEP, dtype=np.int64)
    steps = np.arange(T)
    if T > obs.num_steps:
        raise ValueError(f"NC needs {T} observation steps, got {obs.num_steps}")
    # Only a track's first hit matters: at fault, it sets NC and the step (later hits of the same track give
    # the same value at a later step); not at fault, the track is ignored from then on (ref 2.5).
    p, k, m = find_hits(corner_bounds(coords[:, :, :4]), lambda p, j: coords[p, j, :4], obs, steps,
                        ~obs.is_red_light, first_only=True)
    if len(p) == 0:
        return nc, first
    st = states[p, k]
    speed = np.hypot(st[:, StateIndex.VELOCITY_X], st[:, StateIndex.VELOCITY_Y])
    stopped_ego = speed <= config.collision_stopped_speed
    stopped_track = obs.stopped[m]
    cen = shapely.get_coordinates(shapely.centroid(obs.polygons[k, m]))
    angle = relative_angle(st[:, StateIndex.X], st[:, StateIndex.Y], st[:, StateIndex.HEADING], cen[:, 0], cen[:, 1])
    behind = angle > np.deg2rad(config.behind_angle_deg)
    front_edge = shapely.linestrings(coords[p, k][:, [FRONT_LEFT, FRONT_RIGHT]])
    front = shapely.intersects(front_edge, obs.polygons[k, m])
    lateral_fault = areas.multiple_lanes[p, k] | areas.non_drivable_area[p, k]
    at_fault = ~stopped_ego & (stopped_track | (~behind & (front | lateral_fault)))
    value = np.where(obs.is_agent[m], 0.0, 0.5)
    np.minimum.at(nc, p[at_fault], value[at_fault])
    return nc, _first_step(P, p[at_fault], k[at_fault])


def _first_step(P: int, p: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(P,) minimum of k per proposal, NO_STEP where a proposal has none."""
    big = np.iinfo(np.int64).max
    out = np.full(P, big, dtype=np.int64)
    np.minimum.at(out, p, k)
    return np.where(out == big, NO_STEP, out)


def time_to_collision(states: np.ndarray, coords: np.ndarray, areas: EgoAreas, obs: ObservationGeometry,
                      config: ScorerConfig) -> tuple[np.ndarray, np.ndarray]:
    """TTC per proposal (1 / 0) and the first ego step of a violation (ref 2.7, v2 range ref 3.1).

    For ego steps k = 0..ttc_last_ego_step and offsets f in {0, 3, 6, 9}, the ego box is shifted by
    speed * f * 0.1 s along the heading and tested against the boxes at step k + f. A hit (ego speed >= 5e-3)
    is a violation if the object centroid is < 30 deg off the heading, or if the ego is in multiple lanes /
    non-drivable area / has its rear axle in an intersection and the object is not > 150 deg behind;
    otherwise the token is ignored for the rest of the (k, f) order.
    """
    P = states.shape[0]
    K = config.ttc_last_ego_step + 1
    offsets = np.asarray(config.ttc_future_steps, dtype=np.int64)
    F = len(offsets)
    ttc = np.ones(P)
    first = np.full(P, NO_STEP, dtype=np.int64)
    if K + offsets.max() > obs.num_steps:
        raise ValueError(f"TTC needs {K + offsets.max()} observation steps, got {obs.num_steps}")
    st = states[:, :K]
    speed = np.hypot(st[..., StateIndex.VELOCITY_X], st[..., StateIndex.VELOCITY_Y])  # (P, K)
    dxy = np.stack([np.cos(st[..., StateIndex.HEADING]) * speed, np.sin(st[..., StateIndex.HEADING]) * speed], -1)
    delta_t = offsets.astype(np.float64) * config.dt_s  # float(f) * interval, as upstream
    shift = dxy[:, :, None, :] * delta_t[None, None, :, None]  # (P, K, F, 2)
    # Bounds of a translated box are the translated bounds exactly (rounding is monotonic), so the shifted
    # corners coords + shift are only formed for candidate pairs.
    base = corner_bounds(coords[:, :K, :4])  # (P, K, 4)
    bounds = (base[:, :, None, :] + np.concatenate([shift, shift], axis=-1)).reshape(P, K * F, 4)
    col_k = np.repeat(np.arange(K), F)
    col_f = np.tile(np.arange(F), K)
    obs_steps = col_k + offsets[col_f]

    def shifted(p: np.ndarray, j: np.ndarray) -> np.ndarray:
        return coords[p, col_k[j], :4] + shift[p, col_k[j], col_f[j]][:, None, :]

    # Slow ego steps are skipped without ignoring the track; after that only a track's first hit in (k, f)
    # order matters: a violation sets TTC = 0 at step k, anything else puts the track on the ignore list.
    moving = np.repeat(speed >= config.ttc_stopped_speed, F, axis=1)  # (P, K * F)
    p, j, m = find_hits(bounds, shifted, obs, obs_steps, ~obs.is_red_light, valid=moving, first_only=True)
    if len(p) == 0:
        return ttc, first
    k = col_k[j]
    s = obs_steps[j]
    cen = shapely.get_coordinates(shapely.centroid(obs.polygons[s, m]))
    sk = st[p, k]
    angle = relative_angle(sk[:, StateIndex.X], sk[:, StateIndex.Y], sk[:, StateIndex.HEADING], cen[:, 0], cen[:, 1])
    ahead = angle < np.deg2rad(config.ahead_angle_deg)
    behind = angle > np.deg2rad(config.behind_angle_deg)
    risky_area = (areas.multiple_lanes[p, k] | areas.non_drivable_area[p, k]
                  | areas.rear_axle_in_intersection[p, k])
    violation = ahead | (risky_area & ~behind)
    ttc[p[violation]] = 0.0
    return ttc, _first_step(P, p[violation], k[violation])


def traffic_light_compliance(coords: np.ndarray, obs: ObservationGeometry,
                             all_steps: bool = True) -> tuple[np.ndarray, list[list[int]]]:
    """TLC per proposal (0 if the ego box intersects a red-light polygon at any step, t0 included, ref 3.2)
    and, per proposal, the sorted steps with such an overlap (only the first one unless ``all_steps``)."""
    P, T = coords.shape[:2]
    p, k, _ = find_hits(corner_bounds(coords[:, :, :4]), lambda p, j: coords[p, j, :4], obs, np.arange(T),
                        obs.is_red_light, first_only=not all_steps)
    tlc = np.ones(P)
    tlc[p] = 0.0
    steps: list[list[int]] = [[] for _ in range(P)]
    for pi, ki in sorted(set(zip(p.tolist(), k.tolist()))):
        if all_steps or not steps[pi]:
            steps[pi].append(ki)
    return tlc, steps
