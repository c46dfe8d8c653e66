"""Seeded road layouts: straight and curved two-way roads, 4-way and T intersections, a road with a car park, a
straight road whose outer forward lane ends (a lane drop).

Right-hand traffic. A road is built along a reference polyline (its centre line): forward lanes lie to the
right of it and drive along it, backward lanes lie to the left and drive against it; lane 0 of a roadblock is
the innermost (next to the centre line). Roads are cut into roadblocks of about `SEGMENT_M` metres. Intersections
join road arms with one roadblock connector per movement (left / straight / right) holding its lane connectors,
an intersection polygon covering every connector, stop lines, crosswalks and a split-phase signal plan.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import MultiPoint, Polygon

from scenes.dataclasses import wrap_angle
from scenes.world import geometry as geo
from scenes.world.road_map import Area, Lane, LineFeature, RoadMap, Roadblock, SignalHead, SignalPlan

SPACING_M = 1.0  # [m] baseline sample spacing
SHOULDER_M = 0.5  # [m] paved margin of roadblocks and intersections beyond the outer lane edge
SEGMENT_M = 50.0  # [m] target roadblock length
WALKWAY_M = 3.0  # [m] walkway width beyond the edge line
SPEED_LIMITS_MPS = (11.18, 13.41, 15.65)  # 25, 30, 35 mph
LAYOUT_KINDS = ("straight", "curve", "cross", "tee", "carpark", "lane_drop")


@dataclass
class RoadHandle:
    """The roadblocks of one road, each direction in travel order."""

    fwd_blocks: list[str] = field(default_factory=list)
    bwd_blocks: list[str] = field(default_factory=list)
    ref: np.ndarray | None = None  # (K, 2) reference polyline (local frame until the map is finished)
    lane_width: float = 3.5
    n_fwd: int = 1
    n_bwd: int = 1


@dataclass
class Layout:
    """A generated map plus what the scenario setup needs to know about it (not stored in the map)."""

    map: RoadMap
    kind: str  # one of LAYOUT_KINDS
    roads: list[RoadHandle]
    junction_id: str | None = None
    parking_slots: list[tuple[float, float, float]] = field(default_factory=list)  # (x, y, heading) global


class MapBuilder:
    """Accumulates map objects with fresh numeric ids; `finish` rotates/translates and rounds the geometry."""

    def __init__(self, name: str, first_id: int = 1000):
        self.name = name
        self._next = first_id
        self.lanes: dict[str, dict] = {}
        self.blocks: dict[str, dict] = {}
        self.areas: dict[str, tuple[str, np.ndarray]] = {}
        self.lines: dict[str, tuple[str, np.ndarray]] = {}
        self.heads: dict[str, dict] = {}
        self.plans: dict[str, dict] = {}

    def new_id(self) -> str:
        self._next += 1
        return str(self._next)

    # ------------------------------------------------------------------------------------------ roads
    def add_road(self, ref: np.ndarray, n_fwd: int, n_bwd: int, lane_width: float, speed_limit: float,
                 edge_lines: bool = True, walkways=(True, True), drop_at: int | None = None) -> RoadHandle:
        """Two-way (or one-way when a count is 0) road along `ref`; returns its roadblocks.

        drop_at: index of the forward roadblock over which the outer forward lane tapers into the lane beside it
        (a lane drop); the forward roadblocks after it have one lane fewer."""
        ref = geo.resample(np.asarray(ref, dtype=np.float64), SPACING_M)
        hd = np.unwrap(geo.headings_of(ref))
        n_seg = max(1, int(round(geo.cumulative_length(ref)[-1] / SEGMENT_M)))
        if drop_at is not None and not (n_fwd >= 2 and 0 < drop_at < n_seg - 1):
            raise ValueError(f"a lane drop needs >= 2 forward lanes and an inner roadblock (1..{n_seg - 2}), got "
                             f"drop_at={drop_at} with {n_fwd} forward lanes")
        cuts = np.linspace(0, len(ref) - 1, n_seg + 1).round().astype(int)
        road = RoadHandle(ref=ref, lane_width=lane_width, n_fwd=n_fwd, n_bwd=n_bwd)
        for direction, n in (("fwd", n_fwd), ("bwd", n_bwd)):
            prev_lanes: list[str] | None = None
            order = range(n_seg) if direction == "fwd" else range(n_seg - 1, -1, -1)
            for k in order:
                sl = slice(cuts[k], cuts[k + 1] + 1)
                p, h = ref[sl], hd[sl]
                bid = self.new_id()
                lane_ids = []
                dropped = direction == "fwd" and drop_at is not None and k > drop_at
                n_k = n - 1 if dropped else n
                # [m] of the outer lane's shift towards the inner side: 0 -> one lane width over the taper block
                taper = direction == "fwd" and k == drop_at
                shift = 0.0
                if taper:
                    d = geo.cumulative_length(p)
                    shift = lane_width * geo.smoothstep5(d / d[-1])[:, None]
                for i in range(n_k):
                    if direction == "fwd":
                        c = -(i + 0.5) * lane_width + (shift if i == n - 1 else 0.0)
                        left = geo.offset_polyline(p, h, c + lane_width / 2)
                        right = geo.offset_polyline(p, h, c - lane_width / 2)
                        centre = geo.offset_polyline(p, h, c)
                        tapered = taper and i == n - 1
                        base = np.column_stack([centre, np.unwrap(geo.headings_of(centre)) if tapered else h])
                    else:
                        c = (i + 0.5) * lane_width
                        left = geo.offset_polyline(p, h, c - lane_width / 2)[::-1]
                        right = geo.offset_polyline(p, h, c + lane_width / 2)[::-1]
                        base = np.column_stack([geo.offset_polyline(p, h, c)[::-1], h[::-1] + np.pi])
                    lid = self.new_id()
                    self.lanes[lid] = dict(id=lid, kind="lane", roadblock_id=bid, baseline=base, left=left,
                                           right=right, succ=[], pred=[], speed=speed_limit, turn=None,
                                           width=lane_width)
                    lane_ids.append(lid)
                if n:
                    outer = self.lanes[lane_ids[-1]]["right"]
                    inner = self.lanes[lane_ids[0]]["left"]
                    # the drivable roadblock reaches SHOULDER_M past the outer lane edge, as paved roads do
                    if direction == "fwd":
                        edge = -(n_k * lane_width - shift + SHOULDER_M)
                    else:
                        edge = n * lane_width + SHOULDER_M
                    shoulder = geo.offset_polyline(p, h, edge)
                    shoulder = shoulder if direction == "fwd" else shoulder[::-1]
                    self.blocks[bid] = dict(id=bid, kind="roadblock", polygon=geo.ring(inner, shoulder),
                                            lanes=lane_ids, incoming=[], outgoing=[], intersection=None)
                    if prev_lanes is not None:
                        pb = self.lanes[prev_lanes[0]]["roadblock_id"]
                        self.link_blocks(pb, bid)
                        for a, b in zip(prev_lanes, lane_ids):
                            self.link_lanes(a, b)
                        if len(prev_lanes) > len(lane_ids):  # the tapered lane runs on into the lane beside it
                            self.link_lanes(prev_lanes[-1], lane_ids[-1])
                    getattr(road, f"{direction}_blocks").append(bid)
                    for i in range(n_k - 1):  # dashed dividers between same-direction lanes
                        line = self.lanes[lane_ids[i]]["right"]
                        if taper and i == n - 2:  # ends where the taper closes in
                            line = line[: max(2, int(np.searchsorted(shift[:, 0], 0.5 * lane_width)))]
                        self.add_line("dashed_white", line)
                    if edge_lines:
                        self.add_line("solid_white", outer)
                    if walkways[0 if direction == "fwd" else 1]:
                        hh = geo.headings_of(outer)
                        self.add_area("walkway", geo.ring(geo.offset_polyline(outer, hh, -0.01),
                                                          geo.offset_polyline(outer, hh, -WALKWAY_M)))
                    prev_lanes = lane_ids
        if n_fwd and n_bwd:
            self.add_line("solid_yellow", ref)
        elif edge_lines:
            self.add_line("solid_white", ref)
        return road

    def link_lanes(self, a: str, b: str) -> None:
        self.lanes[a]["succ"].append(b)
        self.lanes[b]["pred"].append(a)

    def link_blocks(self, a: str, b: str) -> None:
        if b not in self.blocks[a]["outgoing"]:
            self.blocks[a]["outgoing"].append(b)
            self.blocks[b]["incoming"].append(a)

    def add_line(self, style: str, polyline: np.ndarray) -> str:
        lid = self.new_id()
        self.lines[lid] = (style, np.asarray(polyline, dtype=np.float64))
        return lid

    def add_area(self, kind: str, polygon: np.ndarray) -> str:
        aid = self.new_id()
        self.areas[aid] = (kind, np.asarray(polygon, dtype=np.float64))
        return aid

    # ------------------------------------------------------------------------------------------ junction
    def add_junction(self, arms: list[RoadHandle], signalized: bool = True) -> str:
        """Join roads whose reference polylines all start at the junction edge (forward = leaving)."""
        jid = self.new_id()
        movements: dict[tuple[int, int], list[str]] = {}
        conn_polys = []
        approach_conns: dict[int, list[str]] = {a: [] for a in range(len(arms))}
        for a, arm_in in enumerate(arms):
            if not arm_in.bwd_blocks:
                continue
            in_block = arm_in.bwd_blocks[-1]
            in_lanes = self.blocks[in_block]["lanes"]
            h_in = self.lanes[in_lanes[0]]["baseline"][-1, 2]
            for b, arm_out in enumerate(arms):
                if b == a or not arm_out.fwd_blocks:
                    continue
                out_block = arm_out.fwd_blocks[0]
                out_lanes = self.blocks[out_block]["lanes"]
                h_out = self.lanes[out_lanes[0]]["baseline"][0, 2]
                rel = float(wrap_angle(h_out - h_in))
                turn = "straight" if abs(rel) < np.pi / 4 else ("left" if rel > 0 else "right")
                if abs(rel) > 0.85 * np.pi:
                    continue  # no U-turns
                if turn == "left":
                    pairs = [(in_lanes[0], out_lanes[0])]
                elif turn == "right":
                    pairs = [(in_lanes[-1], out_lanes[-1])]
                else:  # lane i continues in lane i (arms of a junction have equal lane counts)
                    pairs = list(zip(in_lanes, out_lanes))
                rid = self.new_id()
                conn_ids = []
                for la, lb in pairs:
                    A, B = self.lanes[la], self.lanes[lb]
                    pts = geo.hermite_curve(A["baseline"][-1, :2], A["baseline"][-1, 2], B["baseline"][0, :2],
                                            B["baseline"][0, 2], SPACING_M)
                    h = np.unwrap(geo.headings_of(pts))
                    h = h - 2 * np.pi * np.round((h[0] - A["baseline"][-1, 2]) / (2 * np.pi))
                    w = A["width"]
                    cid = self.new_id()
                    self.lanes[cid] = dict(id=cid, kind="lane_connector", roadblock_id=rid,
                                           baseline=np.column_stack([pts, h]),
                                           left=geo.offset_polyline(pts, h, w / 2),
                                           right=geo.offset_polyline(pts, h, -w / 2), succ=[], pred=[],
                                           speed=min(A["speed"], B["speed"]), turn=turn, width=w)
                    self.link_lanes(la, cid)
                    self.link_lanes(cid, lb)
                    conn_ids.append(cid)
                    conn_polys.append(Polygon(geo.ring(self.lanes[cid]["left"], self.lanes[cid]["right"])))
                union = shapely.unary_union([Polygon(geo.ring(self.lanes[c]["left"], self.lanes[c]["right"]))
                                             for c in conn_ids])
                if union.geom_type != "Polygon":
                    union = union.convex_hull
                union = union.simplify(0.02)
                self.blocks[rid] = dict(id=rid, kind="roadblock_connector",
                                        polygon=np.asarray(union.exterior.coords)[:-1], lanes=conn_ids,
                                        incoming=[], outgoing=[], intersection=jid)
                self.link_blocks(in_block, rid)
                self.link_blocks(rid, out_block)
                movements[(a, b)] = conn_ids
                approach_conns[a].extend(conn_ids)
        # intersection polygon: convex hull of every connector and the arm cross-sections at the junction edge
        pts = [np.asarray(p.exterior.coords) for p in conn_polys]
        for arm in arms:
            for blocks, end in ((arm.fwd_blocks, 0), (arm.bwd_blocks, -1)):
                if blocks:
                    for lid in self.blocks[blocks[0 if end == 0 else -1]]["lanes"]:
                        pts.append(self.lanes[lid]["left"][[end]])
                        pts.append(self.lanes[lid]["right"][[end]])
        # grown by the shoulder width, like the roadblocks, so turning cars that off-track stay on the pavement;
        # near-collinear hull vertices are dropped first (a mitre at a straight angle divides by zero in GEOS)
        hull = MultiPoint(np.concatenate(pts)).convex_hull.simplify(1e-6)
        hull = hull.buffer(SHOULDER_M, join_style="mitre")
        self.areas[jid] = ("intersection", np.asarray(hull.exterior.coords)[:-1])
        # stop lines, crosswalks, signal heads
        phases = []
        for a, arm in enumerate(arms):
            p0, h0 = arm.ref[0], geo.headings_of(arm.ref[:3])[0]  # junction edge, pointing away from the centre
            normal = np.array([-np.sin(h0), np.cos(h0)])
            along = np.array([np.cos(h0), np.sin(h0)])
            half_l, half_r = arm.n_bwd * arm.lane_width, arm.n_fwd * arm.lane_width
            if arm.bwd_blocks:
                self.add_line("stop_line", np.stack([p0, p0 + normal * half_l]))
            # zebra crosswalk inside the intersection, just past the stop line
            cw = np.stack([p0 - along * 0.8 - normal * half_r, p0 - along * 0.8 + normal * half_l,
                           p0 - along * 3.8 + normal * half_l, p0 - along * 3.8 - normal * half_r])
            self.add_area("crosswalk", cw)
            if signalized and approach_conns[a]:
                in_lanes = self.blocks[arm.bwd_blocks[-1]]["lanes"]
                hid = self.new_id()
                pole = p0 + normal * (half_l + 1.0) + along * 0.5
                self.heads[hid] = dict(id=hid, x=float(pole[0]), y=float(pole[1]), heading=float(h0),
                                       lane_id=in_lanes[-1], connector_ids=list(approach_conns[a]))
                phases.append(list(approach_conns[a]))
        if signalized and phases:
            self.plans[jid] = dict(phases=phases)
        return jid

    # ------------------------------------------------------------------------------------------ finish
    def finish(self, rotation: float, translation, metadata: dict) -> RoadMap:
        c, s = np.cos(rotation), np.sin(rotation)
        R = np.array([[c, -s], [s, c]])
        t = np.asarray(translation, dtype=np.float64)

        def xy(a):
            return np.round(np.asarray(a)[:, :2] @ R.T + t, 3)

        def ring(a):  # rounded polygon ring, repaired if rounding made it self-touching
            r = xy(a)
            if Polygon(r).is_valid:
                return r
            fixed = Polygon(r).buffer(0)
            if fixed.geom_type != "Polygon":
                fixed = fixed.convex_hull
            return np.round(np.asarray(fixed.exterior.coords)[:-1], 3)

        def pose(a):
            return np.column_stack([xy(a), np.round(np.unwrap(np.asarray(a)[:, 2] + rotation), 6)])

        m = RoadMap(name=self.name, metadata=dict(metadata))
        for l in self.lanes.values():
            m.lanes[l["id"]] = Lane(id=l["id"], kind=l["kind"], roadblock_id=l["roadblock_id"],
                                    baseline=pose(l["baseline"]), left_boundary=xy(l["left"]),
                                    right_boundary=xy(l["right"]), successors=tuple(l["succ"]),
                                    predecessors=tuple(l["pred"]), speed_limit_mps=float(l["speed"]),
                                    turn=l["turn"], width=round(float(l["width"]), 3))
        for b in self.blocks.values():
            m.roadblocks[b["id"]] = Roadblock(id=b["id"], kind=b["kind"], polygon=ring(b["polygon"]),
                                              lane_ids=tuple(b["lanes"]), incoming=tuple(b["incoming"]),
                                              outgoing=tuple(b["outgoing"]), intersection_id=b["intersection"])
        for aid, (kind, poly) in self.areas.items():
            m.areas[aid] = Area(id=aid, kind=kind, polygon=ring(poly))
        for lid, (style, line) in self.lines.items():
            m.lines[lid] = LineFeature(id=lid, style=style, polyline=xy(line))
        for h in self.heads.values():
            p = xy(np.array([[h["x"], h["y"]]]))[0]
            m.signal_heads[h["id"]] = SignalHead(id=h["id"], x=float(p[0]), y=float(p[1]),
                                                 heading=round(float(wrap_angle(h["heading"] + rotation)), 6),
                                                 lane_id=h["lane_id"], connector_ids=tuple(h["connector_ids"]))
        for jid, p in self.plans.items():
            m.signal_plans[jid] = SignalPlan(intersection_id=jid, phases=tuple(tuple(ph) for ph in p["phases"]),
                                             green_s=float(p.get("green_s", 10.0)))
        return m

    def transform_point(self, rotation: float, translation, p) -> tuple[float, float]:
        c, s = np.cos(rotation), np.sin(rotation)
        q = np.array([[c, -s], [s, c]]) @ np.asarray(p, dtype=np.float64) + np.asarray(translation)
        return float(q[0]), float(q[1])


# ---------------------------------------------------------------------------------------------- layouts


def _road_params(rng: np.random.Generator, max_lanes: int = 3, min_fwd: int = 1) -> tuple[int, int, float, float]:
    lanes = [1, 2, 3][:max_lanes]
    p = np.array([0.35, 0.45, 0.2][:max_lanes])
    n_fwd = max(min_fwd, int(rng.choice(lanes, p=p / p.sum())))
    n_bwd = int(rng.choice(lanes, p=p / p.sum()))
    return n_fwd, n_bwd, float(rng.uniform(3.3, 3.8)), float(rng.choice(SPEED_LIMITS_MPS))


def _pose_of_map(rng: np.random.Generator) -> tuple[float, np.ndarray]:
    return float(rng.uniform(-np.pi, np.pi)), rng.uniform(-3000.0, 3000.0, size=2).round(1)


def _finish(b: MapBuilder, rng, kind: str, roads, seed_info: dict, junction=None, slots=()) -> Layout:
    rot, trans = _pose_of_map(rng)
    m = b.finish(rot, trans, {"layout": kind, **seed_info})
    for r in roads:  # move the handles' reference lines into the global frame too
        r.ref = np.asarray(r.ref) @ np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]]).T + trans
    gslots = []
    for x, y, h in slots:
        gx, gy = b.transform_point(rot, trans, (x, y))
        gslots.append((gx, gy, float(wrap_angle(h + rot))))
    return Layout(map=m, kind=kind, roads=list(roads), junction_id=junction, parking_slots=gslots)


def straight_road(name: str, rng: np.random.Generator, seed_info: dict | None = None,
                  min_fwd_lanes: int = 1) -> Layout:
    n_fwd, n_bwd, w, v = _road_params(rng, min_fwd=min_fwd_lanes)
    length = float(rng.uniform(550.0, 700.0))
    b = MapBuilder(name)
    road = b.add_road(np.array([[0.0, 0.0], [length, 0.0]]), n_fwd, n_bwd, w, v)
    return _finish(b, rng, "straight", [road], seed_info or {})


def lane_drop_road(name: str, rng: np.random.Generator, seed_info: dict | None = None) -> Layout:
    """A straight two-way road whose outer forward lane ends 300-400 m in: over one roadblock (~50 m) it tapers
    into the lane beside it (2 -> 1 or 3 -> 2 forward lanes), the edge line and the shoulder closing in with it."""
    n_fwd, n_bwd, w, v = _road_params(rng, min_fwd=2)
    length = float(rng.uniform(650.0, 750.0))
    b = MapBuilder(name)
    drop_at = int(rng.integers(6, 8))
    road = b.add_road(np.array([[0.0, 0.0], [length, 0.0]]), n_fwd, n_bwd, w, v, drop_at=drop_at)
    return _finish(b, rng, "lane_drop", [road], seed_info or {})


def curved_road(name: str, rng: np.random.Generator, seed_info: dict | None = None,
                min_fwd_lanes: int = 1) -> Layout:
    """Straight, one or two arcs (radius 50-150 m, up to 110 deg each), straight; 550 m or more."""
    n_fwd, n_bwd, w, v = _road_params(rng, min_fwd=min_fwd_lanes)
    pts = [np.array([0.0, 0.0])]
    heading = 0.0
    pos = np.array([float(rng.uniform(60.0, 120.0)), 0.0])
    pts.append(pos.copy())
    prev_sweep = 0.0
    for k in range(int(rng.integers(1, 3))):
        radius = float(rng.uniform(50.0, 150.0))
        sweep = float(rng.uniform(np.radians(40), np.radians(110))) * (1 if rng.random() < 0.5 else -1)
        if k == 1 and rng.random() < 0.7:
            sweep = -np.sign(prev_sweep) * abs(sweep)  # S-bend
        center = pos + radius * np.sign(sweep) * np.array([-np.sin(heading), np.cos(heading)])
        start = np.arctan2(pos[1] - center[1], pos[0] - center[0])
        arc = geo.arc_points(center, radius, start, sweep, SPACING_M)
        pts.extend(arc[1:])
        pos, heading = arc[-1], heading + sweep
        prev_sweep = sweep
        straight = float(rng.uniform(30.0, 80.0))
        pos = pos + straight * np.array([np.cos(heading), np.sin(heading)])
        pts.append(pos.copy())
    total = geo.cumulative_length(np.array(pts))[-1]
    tail = max(150.0, 600.0 - total)
    pts.append(pos + tail * np.array([np.cos(heading), np.sin(heading)]))
    b = MapBuilder(name)
    ref = geo.resample(np.array(pts), SPACING_M)
    road = b.add_road(_smooth(ref), n_fwd, n_bwd, w, v)
    return _finish(b, rng, "curve", [road], seed_info or {})


def _smooth(pts: np.ndarray, window: int = 9) -> np.ndarray:
    """Moving-average smoothing that keeps the ends fixed (softens curvature jumps at arc ends)."""
    out = pts.copy()
    k = window // 2
    for i in range(k, len(pts) - k):
        out[i] = pts[i - k : i + k + 1].mean(axis=0)
    return out


def _junction_layout(name: str, rng, kind: str, angles: list[float], seed_info) -> Layout:
    # every arm has the same lane count each way, so straight movements pair lanes one to one (no merges
    # inside the junction, where two cars side by side would meet)
    n = int(rng.choice([1, 2], p=[0.45, 0.55]))
    w = float(rng.uniform(3.3, 3.8))
    params = [(n, n, w, None) for _ in angles]
    v = float(rng.choice(SPEED_LIMITS_MPS))
    half = max(max(nf, nb) * w for nf, nb, w, _ in params)
    size = half + float(rng.uniform(7.0, 10.0))  # junction edge distance from the centre [m]
    b = MapBuilder(name)
    roads = []
    for ang, (nf, nb, w, _) in zip(angles, params):
        length = float(rng.uniform(260.0, 320.0))
        d = np.array([np.cos(ang), np.sin(ang)])
        roads.append(b.add_road(np.stack([d * size, d * (size + length)]), nf, nb, w, v))
    jid = b.add_junction(roads, signalized=True)
    b.plans[jid]["green_s"] = float(rng.uniform(8.0, 14.0))
    return _finish(b, rng, kind, roads, seed_info or {}, junction=jid)


def cross_intersection(name: str, rng: np.random.Generator, seed_info: dict | None = None) -> Layout:
    angles = [k * np.pi / 2 + float(rng.uniform(-0.15, 0.15)) for k in range(4)]
    return _junction_layout(name, rng, "cross", angles, seed_info)


def t_intersection(name: str, rng: np.random.Generator, seed_info: dict | None = None) -> Layout:
    angles = [0.0, np.pi / 2 + float(rng.uniform(-0.2, 0.2)), np.pi]
    return _junction_layout(name, rng, "tee", angles, seed_info)


def carpark_road(name: str, rng: np.random.Generator, seed_info: dict | None = None) -> Layout:
    """A straight road with a car park (rows of slots) touching its forward edge."""
    n_fwd, n_bwd, w, v = _road_params(rng, max_lanes=2)
    length = float(rng.uniform(550.0, 650.0))
    b = MapBuilder(name)
    road = b.add_road(np.array([[0.0, 0.0], [length, 0.0]]), n_fwd, n_bwd, w, v, walkways=(False, True))
    x0 = float(rng.uniform(120.0, 200.0))
    lot_len, lot_depth = float(rng.uniform(60.0, 100.0)), 2 * 5.5 + 7.0
    edge = -n_fwd * w
    b.add_area("carpark_area", np.array([[x0, edge], [x0 + lot_len, edge], [x0 + lot_len, edge - lot_depth],
                                         [x0, edge - lot_depth]]))
    slots = []
    for row, yc in enumerate((edge - 7.0 - 2.75, edge - 7.0 - 8.25)):
        xs = np.arange(x0 + 2.0, x0 + lot_len - 2.0, 2.7)
        for x in xs:
            slots.append((float(x + 1.35), float(yc), np.pi / 2 if row == 0 else -np.pi / 2))
            b.add_line("solid_white", np.array([[x, yc - 2.5], [x, yc + 2.5]]))
    return _finish(b, rng, "carpark", [road], seed_info or {}, slots=slots)


BUILDERS = {
    "straight": straight_road,
    "curve": curved_road,
    "cross": cross_intersection,
    "tee": t_intersection,
    "carpark": carpark_road,
    "lane_drop": lane_drop_road,
}


def build_layout(kind: str, name: str, rng: np.random.Generator, seed_info: dict | None = None,
                 min_fwd_lanes: int = 1) -> Layout:
    """Layout `kind`; `min_fwd_lanes` > 1 (straight and curved roads only) asks for that many forward lanes."""
    if kind not in BUILDERS:
        raise ValueError(f"unknown layout {kind!r}, expected one of {LAYOUT_KINDS}")
    if min_fwd_lanes == 1:
        return BUILDERS[kind](name, rng, seed_info)
    if kind not in ("straight", "curve") or not 1 <= min_fwd_lanes <= 3:
        raise ValueError(f"min_fwd_lanes={min_fwd_lanes} needs a straight or curve layout and 1-3 lanes, got {kind!r}")
    return BUILDERS[kind](name, rng, seed_info, min_fwd_lanes=min_fwd_lanes)
