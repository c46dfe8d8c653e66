"""Ego box geometry and the per-step ego-area flags of the PDM scorer (navsim-reference.md 2.3, 2.4).

All point-in-polygon tests are strict (a point on a polygon boundary is outside), as shapely ``contains``
in the official code. Arrays of states have shape (P, T, 11): P proposals, T time steps.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import shapely

from scenes.metric_cache import MapPolygon
from scenes.vehicle import PACIFICA, StateIndex, VehicleParameters

# Index of each point in an ego-coords array (..., 5, 2), in the PDM order (ref 2.3).
FRONT_LEFT, REAR_LEFT, REAR_RIGHT, FRONT_RIGHT, CENTER = range(5)

LANE_TYPES = ("lane", "lane_connector")
# DAC's drivable polygons. navsim-reference.md 2.4 notes DRIVABLE_AREA is listed in the official code; the
# golden README counts it, so a "drivable_area" polygon, when present, counts as drivable.
DRIVABLE_TYPES = ("roadblock", "intersection", "carpark_area", "drivable_area")
INTERSECTION_TYPES = ("intersection",)


def translate_lon_lat(x: np.ndarray, y: np.ndarray, heading: np.ndarray, lon: float | np.ndarray,
                      lat: float | np.ndarray) -> np.ndarray:
    """Shift points along and across a heading; the lateral axis is heading + pi/2 as in nuPlan."""
    half_pi = np.pi / 2.0
    px = x + lon * np.cos(heading) + lat * np.cos(heading + half_pi)
    py = y + lon * np.sin(heading) + lat * np.sin(heading + half_pi)
    return np.stack([px, py], axis=-1)


def ego_coords(states: np.ndarray, vehicle: VehicleParameters = PACIFICA) -> np.ndarray:
    """(..., 11) rear-axle states -> (..., 5, 2) global corners FL, RL, RR, FR and the box centre."""
    states = np.asarray(states, dtype=np.float64)
    if states.shape[-1] != len(StateIndex):
        raise ValueError(f"states have {states.shape[-1]} columns, expected {len(StateIndex)}")
    heading = states[..., StateIndex.HEADING]
    cx = states[..., StateIndex.X] + vehicle.rear_axle_to_center * np.cos(heading)
    cy = states[..., StateIndex.Y] + vehicle.rear_axle_to_center * np.sin(heading)
    hl, hw = vehicle.half_length, vehicle.half_width
    out = np.empty(states.shape[:-1] + (5, 2), dtype=np.float64)
    out[..., FRONT_LEFT, :] = translate_lon_lat(cx, cy, heading, hl, hw)
    out[..., REAR_LEFT, :] = translate_lon_lat(cx, cy, heading, -hl, hw)
    out[..., REAR_RIGHT, :] = translate_lon_lat(cx, cy, heading, -hl, -hw)
    out[..., FRONT_RIGHT, :] = translate_lon_lat(cx, cy, heading, hl, -hw)
    out[..., CENTER, 0] = cx
    out[..., CENTER, 1] = cy
    return out


def box_corners(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray,
                width: np.ndarray) -> np.ndarray:
    """Object boxes (centre pose, size) -> (..., 4, 2) corners FL, RL, RR, FR (nuPlan OrientedBox order)."""
    hl, hw = np.asarray(length) / 2.0, np.asarray(width) / 2.0
    return np.stack(
        [
            translate_lon_lat(x, y, heading, hl, hw),
            translate_lon_lat(x, y, heading, -hl, hw),
            translate_lon_lat(x, y, heading, -hl, -hw),
            translate_lon_lat(x, y, heading, hl, -hw),
        ],
        axis=-2,
    )


def polygons_from_corners(corners: np.ndarray) -> np.ndarray:
    """(..., 4, 2) corners -> shapely polygon array of shape (...)."""
    return shapely.polygons(np.ascontiguousarray(corners[..., :4, :]))


def corner_bounds(corners: np.ndarray) -> np.ndarray:
    """(..., 4, 2) box corners -> (..., 4) axis-aligned bounds (xmin, ymin, xmax, ymax), as GEOS computes them."""
    c = [corners[..., i, :] for i in range(corners.shape[-2])]
    lo, hi = c[0], c[0]
    for ci in c[1:]:  # pairwise minimum / maximum: much faster than a reduction over a short axis
        lo, hi = np.minimum(lo, ci), np.maximum(hi, ci)
    return np.concatenate([lo, hi], axis=-1)


class MapIndex:
    """Typed map polygons for strict point-in-polygon queries (the boundary is outside, ref 2.3).

    Containment is GEOS's own (``shapely.contains_xy`` on prepared polygons), so boundary cases agree with the
    official code exactly; a strict bounding-box window over x-sorted points keeps the candidate set small.
    """

    def __init__(self, polygons: Sequence[MapPolygon]):
        n = len(polygons)
        self.ids = tuple(p.id for p in polygons)
        self.types = np.array([p.type for p in polygons], dtype=object)
        self.geoms = np.empty(n, dtype=object)
        for i, p in enumerate(polygons):  # rings differ in length: one polygon at a time
            self.geoms[i] = shapely.polygons(p.polygon)
        shapely.prepare(self.geoms)
        self.bounds = shapely.bounds(self.geoms).reshape(n, 4)

    def __len__(self) -> int:
        return len(self.ids)

    def type_mask(self, types: Sequence[str]) -> np.ndarray:
        """(n_polygons,) bool: polygons of one of the given types."""
        return np.isin(self.types, list(types)) if len(self) else np.zeros(0, dtype=bool)

    def id_mask(self, ids: Sequence[str]) -> np.ndarray:
        ids = set(ids)
        return np.array([i in ids for i in self.ids], dtype=bool)

    def _candidates(self, pts: np.ndarray, order: np.ndarray, xs: np.ndarray, g: int,
                    todo: np.ndarray | None = None) -> np.ndarray:
        """Indices of points strictly inside polygon g's bounding box (optionally only those still ``todo``)."""
        xmin, ymin, xmax, ymax = self.bounds[g]
        lo, hi = np.searchsorted(xs, xmin, side="right"), np.searchsorted(xs, xmax, side="left")
        cand = order[lo:hi]
        if todo is not None:
            cand = cand[todo[cand]]
        y = pts[cand, 1]
        return cand[(y > ymin) & (y < ymax)]

    def containing(self, points: np.ndarray, polygons: np.ndarray | None = None,
                   order: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) points -> (point_idx, polygon_idx) of every pair where the polygon strictly contains the point.

        ``polygons`` (n_polygons,) bool restricts the polygons tested; ``order`` is an optional argsort of x.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        sel = np.arange(len(self)) if polygons is None else np.flatnonzero(polygons)
        e = np.zeros(0, dtype=np.int64)
        if len(sel) == 0 or len(pts) == 0:
            return e, e
        order = np.argsort(pts[:, 0], kind="stable") if order is None else order
        xs = pts[order, 0]
        pis, gis = [], []
        for g in sel:
            # A point strictly inside a polygon lies strictly inside its bounding box.
            cand = self._candidates(pts, order, xs, g)
            if len(cand):
                inside = cand[shapely.contains_xy(self.geoms[g], pts[cand, 0], pts[cand, 1])]
                pis.append(inside)
                gis.append(np.full(len(inside), g, dtype=np.int64))
        if not pis:
            return e, e
        return np.concatenate(pis), np.concatenate(gis)

    def covered(self, points: np.ndarray, polygons: np.ndarray, order: np.ndarray | None = None) -> np.ndarray:
        """(K, 2) points -> (K,) bool: strictly inside at least one of the selected polygons.

        Each polygon only tests the points no earlier polygon holds (largest polygons first).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = np.zeros(len(pts), dtype=bool)
        sel = np.flatnonzero(polygons)
        if len(sel) == 0 or len(pts) == 0:
            return out
        b = self.bounds[sel]
        sel = sel[np.argsort(-(b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), kind="stable")]
        order = np.argsort(pts[:, 0], kind="stable") if order is None else order
        xs = pts[order, 0]
        for g in sel:
            cand = self._candidates(pts, order, xs, g, todo=~out)
            if len(cand):
                out[cand[shapely.contains_xy(self.geoms[g], pts[cand, 0], pts[cand, 1])]] = True
        return out


@dataclass(frozen=True)
class EgoAreas:
    """Per proposal and step (P, T) boolean flags of where the ego box is (ref 2.4, 2.7, 3.2)."""

    multiple_lanes: np.ndarray
    non_drivable_area: np.ndarray
    oncoming_traffic: np.ndarray
    center_in_intersection: np.ndarray
    rear_axle_in_intersection: np.ndarray


def ego_areas(coords: np.ndarray, states: np.ndarray, map_index: MapIndex,
              route_lane_ids: Sequence[str]) -> EgoAreas:
    """Ego-area flags from (P, T, 5, 2) ego coords and (P, T, 11) states.

    - multiple_lanes: >= 2 lane / lane-connector polygons each hold >= 1 corner and none holds all four;
    - non_drivable_area: some corner lies in no roadblock / intersection / carpark / drivable-area polygon;
    - oncoming_traffic: the box centre lies in no polygon whose id is a route lane id (the official code
      compares every drivable-map polygon's id with the route lane ids);
    - center_in_intersection (v2 DDC and LK), rear_axle_in_intersection (TTC).
    """
    P, T = coords.shape[:2]
    n_pose = P * T
    lane_m = map_index.type_mask(LANE_TYPES)
    drive_m = map_index.type_mask(DRIVABLE_TYPES)
    inter_m = map_index.type_mask(INTERSECTION_TYPES)
    route_m = map_index.id_mask(route_lane_ids)

    corners = coords[:, :, :4].reshape(n_pose * 4, 2)
    corner_order = np.argsort(corners[:, 0], kind="stable")
    pi, gi = map_index.containing(corners, lane_m, corner_order)
    pose = pi // 4
    n_poly = max(len(map_index), 1)
    uniq, counts = np.unique(pose * n_poly + gi, return_counts=True)
    lanes_touched = np.bincount(uniq // n_poly, minlength=n_pose)
    lane_holds_all = np.zeros(n_pose, dtype=bool)
    lane_holds_all[uniq[counts == 4] // n_poly] = True
    multiple_lanes = (lanes_touched > 1) & ~lane_holds_all
    non_drivable = ~map_index.covered(corners, drive_m, corner_order).reshape(n_pose, 4).all(axis=1)

    centers = coords[:, :, CENTER].reshape(n_pose, 2)
    center_order = np.argsort(centers[:, 0], kind="stable")
    on_route = map_index.covered(centers, route_m, center_order)
    center_inter = map_index.covered(centers, inter_m, center_order)
    rear_inter = map_index.covered(states[..., :2].reshape(n_pose, 2), inter_m)

    shape = (P, T)
    return EgoAreas(
        multiple_lanes=multiple_lanes.reshape(shape),
        non_drivable_area=non_drivable.reshape(shape),
        oncoming_traffic=(~on_route).reshape(shape),
        center_in_intersection=center_inter.reshape(shape),
        rear_axle_in_intersection=rear_inter.reshape(shape),
    )
