"""The synthetic world's map: NAVSIM/nuPlan's typed map objects, JSON storage and shapely queries.

Object kinds follow nuPlan (navsim-reference.md 5): roadblocks hold lanes, roadblock connectors hold lane
connectors (inside intersections); both are linked by incoming/outgoing ids, lanes by successors and predecessors.
Intersections and car parks are plain polygons. Every object has a numeric string id, unique in the map, because
NAVSIM logs carry lane-connector ids as ints (`traffic_lights`). Extra render-only features (walkways, crosswalks,
painted lines, traffic-light heads) ride along. All coordinates are global [m], headings [rad].
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from scenes.atomic import atomic_write_bytes

MAP_FORMAT = "drivever-world-map/1"
LANE_KINDS = ("lane", "lane_connector")
BLOCK_KINDS = ("roadblock", "roadblock_connector")
AREA_KINDS = ("intersection", "carpark_area", "walkway", "crosswalk")
LINE_STYLES = ("solid_white", "dashed_white", "solid_yellow", "stop_line")
TURNS = ("left", "straight", "right")


def _arr(value, cols: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64).reshape(-1, cols)
    if not np.all(np.isfinite(a)):
        raise ValueError("map geometry contains non-finite values")
    return a


@dataclass(frozen=True)
class Lane:
    """A lane (in a roadblock) or a lane connector (in a roadblock connector)."""

    id: str
    kind: str  # one of LANE_KINDS
    roadblock_id: str
    baseline: np.ndarray  # (K, 3) x, y, heading of the centre line, ~1 m apart
    left_boundary: np.ndarray  # (K, 2)
    right_boundary: np.ndarray  # (K, 2)
    successors: tuple[str, ...] = ()
    predecessors: tuple[str, ...] = ()
    speed_limit_mps: float | None = None  # [m/s]
    turn: str | None = None  # connectors: one of TURNS
    width: float = 3.5  # [m]

    def __post_init__(self) -> None:
        if self.kind not in LANE_KINDS:
            raise ValueError(f"lane {self.id!r} has kind {self.kind!r}, expected one of {LANE_KINDS}")
        if self.turn is not None and self.turn not in TURNS:
            raise ValueError(f"lane {self.id!r} has turn {self.turn!r}, expected one of {TURNS}")
        object.__setattr__(self, "baseline", _arr(self.baseline, 3))
        object.__setattr__(self, "left_boundary", _arr(self.left_boundary, 2))
        object.__setattr__(self, "right_boundary", _arr(self.right_boundary, 2))
        object.__setattr__(self, "successors", tuple(self.successors))
        object.__setattr__(self, "predecessors", tuple(self.predecessors))

    @property
    def polygon(self) -> np.ndarray:
        """(K, 2) ring: left boundary forward, right boundary backward."""
        return np.concatenate([self.left_boundary, self.right_boundary[::-1]])

    @cached_property
    def length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.baseline[:, :2], axis=0), axis=1)))


@dataclass(frozen=True)
class Roadblock:
    """A roadblock (group of parallel same-direction lanes) or a roadblock connector (one intersection movement)."""

    id: str
    kind: str  # one of BLOCK_KINDS
    polygon: np.ndarray  # (K, 2)
    lane_ids: tuple[str, ...]  # interior edges, left (inner) to right (outer)
    incoming: tuple[str, ...] = ()
    outgoing: tuple[str, ...] = ()
    intersection_id: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in BLOCK_KINDS:
            raise ValueError(f"roadblock {self.id!r} has kind {self.kind!r}, expected one of {BLOCK_KINDS}")
        object.__setattr__(self, "polygon", _arr(self.polygon, 2))
        for name in ("lane_ids", "incoming", "outgoing"):
            object.__setattr__(self, name, tuple(getattr(self, name)))


@dataclass(frozen=True)
class Area:
    """A plain polygon: intersection, car park, walkway or crosswalk."""

    id: str
    kind: str  # one of AREA_KINDS
    polygon: np.ndarray  # (K, 2)

    def __post_init__(self) -> None:
        if self.kind not in AREA_KINDS:
            raise ValueError(f"area {self.id!r} has kind {self.kind!r}, expected one of {AREA_KINDS}")
        object.__setattr__(self, "polygon", _arr(self.polygon, 2))


@dataclass(frozen=True)
class LineFeature:
    """A painted line: lane divider, edge line, centre line or stop line."""

    id: str
    style: str  # one of LINE_STYLES
    polyline: np.ndarray  # (K, 2)

    def __post_init__(self) -> None:
        if self.style not in LINE_STYLES:
            raise ValueError(f"line {self.id!r} has style {self.style!r}, expected one of {LINE_STYLES}")
        object.__setattr__(self, "polyline", _arr(self.polyline, 2))


@dataclass(frozen=True)
class SignalHead:
    """A traffic-light head at a stop line; it shows the state of the connectors leaving `lane_id`."""

    id: str
    x: float  # pole foot [m]
    y: float
    heading: float  # [rad] the way the lamp faces (towards approaching traffic)
    lane_id: str  # the incoming lane it controls
    connector_ids: tuple[str, ...]


@dataclass(frozen=True)
class SignalPlan:
    """Fixed-time split phasing of one intersection: one approach green at a time, then yellow and all-red."""

    intersection_id: str
    phases: tuple[tuple[str, ...], ...]  # lane-connector ids that are green together, one tuple per approach
    green_s: float = 10.0  # [s]
    yellow_s: float = 3.0  # [s]
    all_red_s: float = 1.5  # [s]

    @property
    def cycle_s(self) -> float:
        return len(self.phases) * (self.green_s + self.yellow_s + self.all_red_s)


@dataclass
class RoadMap:
    """All map objects of one synthetic map, keyed by id."""

    name: str
    lanes: dict[str, Lane] = field(default_factory=dict)
    roadblocks: dict[str, Roadblock] = field(default_factory=dict)
    areas: dict[str, Area] = field(default_factory=dict)
    lines: dict[str, LineFeature] = field(default_factory=dict)
    signal_heads: dict[str, SignalHead] = field(default_factory=dict)
    signal_plans: dict[str, SignalPlan] = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)

    # ------------------------------------------------------------------------------------------ lookups
    def lane(self, lane_id: str) -> Lane:
        try:
            return self.lanes[lane_id]
        except KeyError:
            raise KeyError(f"map {self.name!r} has no lane or lane connector {lane_id!r}") from None

    def roadblock(self, block_id: str) -> Roadblock:
        try:
            return self.roadblocks[block_id]
        except KeyError:
            raise KeyError(f"map {self.name!r} has no roadblock or roadblock connector {block_id!r}") from None

    def areas_of(self, kind: str) -> list[Area]:
        return [a for a in self.areas.values() if a.kind == kind]

    def polygon_of(self, obj_id: str) -> np.ndarray:
        for table in (self.lanes, self.roadblocks, self.areas):
            if obj_id in table:
                return table[obj_id].polygon
        raise KeyError(f"map {self.name!r} has no polygon object {obj_id!r}")

    # ------------------------------------------------------------------------------------------ queries
    @cached_property
    def _index(self) -> tuple[list[tuple[str, str]], list[Polygon], shapely.STRtree]:
        keys, geoms = [], []
        for lane in self.lanes.values():
            keys.append((lane.id, lane.kind))
            geoms.append(Polygon(lane.polygon))
        for block in self.roadblocks.values():
            keys.append((block.id, block.kind))
            geoms.append(Polygon(block.polygon))
        for area in self.areas.values():
            keys.append((area.id, area.kind))
            geoms.append(Polygon(area.polygon))
        return keys, geoms, shapely.STRtree(geoms)

    def shapely_polygon(self, obj_id: str) -> Polygon:
        keys, geoms, _ = self._index
        return geoms[self._key_index[obj_id]]

    @cached_property
    def _key_index(self) -> dict[str, int]:
        return {k[0]: i for i, k in enumerate(self._index[0])}

    def objects_within(self, xy, radius: float, kinds=None) -> list[tuple[str, str]]:
        """(id, kind) of the objects whose polygon is within `radius` [m] of the point, in index order."""
        keys, geoms, tree = self._index
        hits = sorted(int(i) for i in tree.query(Point(float(xy[0]), float(xy[1])), predicate="dwithin",
                                                 distance=float(radius)))
        return [keys[i] for i in hits if kinds is None or keys[i][1] in kinds]

    def lanes_containing(self, xy, kinds=LANE_KINDS) -> list[str]:
        """Ids of the lanes / lane connectors whose polygon contains the point (strictly)."""
        keys, geoms, tree = self._index
        pt = Point(float(xy[0]), float(xy[1]))
        hits = sorted(int(i) for i in tree.query(pt, predicate="within"))  # point within polygon
        return [keys[i][0] for i in hits if keys[i][1] in kinds]

    def nearest_lane(self, xy, kinds=LANE_KINDS) -> str:
        """Id of the lane or lane connector whose polygon is nearest to the point (ties: first in map order)."""
        pt = Point(float(xy[0]), float(xy[1]))
        best, best_d = None, np.inf
        keys, geoms, _ = self._index
        for (oid, kind), g in zip(keys, geoms):
            if kind in kinds:
                d = g.distance(pt)
                if d < best_d:
                    best, best_d = oid, d
        if best is None:
            raise ValueError(f"map {self.name!r} has no objects of kinds {kinds}")
        return best

    # ------------------------------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        def pts(a):
            return np.asarray(a).tolist()

        return {
            "format": MAP_FORMAT,
            "name": self.name,
            "metadata": self.metadata,
            "lanes": [
                {
                    "id": l.id, "kind": l.kind, "roadblock_id": l.roadblock_id, "baseline": pts(l.baseline),
                    "left_boundary": pts(l.left_boundary), "right_boundary": pts(l.right_boundary),
                    "successors": list(l.successors), "predecessors": list(l.predecessors),
                    "speed_limit_mps": l.speed_limit_mps, "turn": l.turn, "width": l.width,
                }
                for l in self.lanes.values()
            ],
            "roadblocks": [
                {
                    "id": b.id, "kind": b.kind, "polygon": pts(b.polygon), "lane_ids": list(b.lane_ids),
                    "incoming": list(b.incoming), "outgoing": list(b.outgoing), "intersection_id": b.intersection_id,
                }
                for b in self.roadblocks.values()
            ],
            "areas": [{"id": a.id, "kind": a.kind, "polygon": pts(a.polygon)} for a in self.areas.values()],
            "lines": [{"id": f.id, "style": f.style, "polyline": pts(f.polyline)} for f in self.lines.values()],
            "signal_heads": [
                {"id": h.id, "x": h.x, "y": h.y, "heading": h.heading, "lane_id": h.lane_id,
                 "connector_ids": list(h.connector_ids)}
                for h in self.signal_heads.values()
            ],
            "signal_plans": [
                {"intersection_id": p.intersection_id, "phases": [list(ph) for ph in p.phases],
                 "green_s": p.green_s, "yellow_s": p.yellow_s, "all_red_s": p.all_red_s}
                for p in self.signal_plans.values()
            ],
        }

    @staticmethod
    def from_dict(d: dict) -> "RoadMap":
        if d.get("format") != MAP_FORMAT:
            raise ValueError(f"map has format {d.get('format')!r}, expected {MAP_FORMAT!r}")
        try:
            m = RoadMap(name=d["name"], metadata=dict(d["metadata"]))
            for l in d["lanes"]:
                m.lanes[l["id"]] = Lane(
                    id=l["id"], kind=l["kind"], roadblock_id=l["roadblock_id"], baseline=l["baseline"],
                    left_boundary=l["left_boundary"], right_boundary=l["right_boundary"],
                    successors=tuple(l["successors"]), predecessors=tuple(l["predecessors"]),
                    speed_limit_mps=l["speed_limit_mps"], turn=l["turn"], width=l["width"],
                )
            for b in d["roadblocks"]:
                m.roadblocks[b["id"]] = Roadblock(
                    id=b["id"], kind=b["kind"], polygon=b["polygon"], lane_ids=tuple(b["lane_ids"]),
                    incoming=tuple(b["incoming"]), outgoing=tuple(b["outgoing"]),
                    intersection_id=b["intersection_id"],
                )
            for a in d["areas"]:
                m.areas[a["id"]] = Area(id=a["id"], kind=a["kind"], polygon=a["polygon"])
            for f in d["lines"]:
                m.lines[f["id"]] = LineFeature(id=f["id"], style=f["style"], polyline=f["polyline"])
            for h in d["signal_heads"]:
                m.signal_heads[h["id"]] = SignalHead(
                    id=h["id"], x=h["x"], y=h["y"], heading=h["heading"], lane_id=h["lane_id"],
                    connector_ids=tuple(h["connector_ids"]),
                )
            for p in d["signal_plans"]:
                m.signal_plans[p["intersection_id"]] = SignalPlan(
                    intersection_id=p["intersection_id"], phases=tuple(tuple(ph) for ph in p["phases"]),
                    green_s=p["green_s"], yellow_s=p["yellow_s"], all_red_s=p["all_red_s"],
                )
        except KeyError as e:
            raise ValueError(f"map {d.get('name')!r} lacks field {e}") from e
        return m

    def save(self, root: str | os.PathLike) -> Path:
        """Write `root/maps/<name>.json` atomically; returns the path."""
        return atomic_write_bytes(map_path(root, self.name),
                                  json.dumps(self.to_dict(), separators=(",", ":")).encode())

    @staticmethod
    def load(root: str | os.PathLike, name: str) -> "RoadMap":
        path = map_path(root, name)
        if not path.is_file():
            raise FileNotFoundError(f"map file not found: {path}")
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"corrupt map file {path}: {e}") from e
        return RoadMap.from_dict(d)


def map_path(root: str | os.PathLike, name: str) -> Path:
    return Path(root) / "maps" / f"{name}.json"
