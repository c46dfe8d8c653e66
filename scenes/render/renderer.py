"""OpenCV rasteriser for the synthetic world: sky and ground, road surfaces and markings, shaded boxes and lights.

Everything is turned into flat 3-D polygons in the global frame once per world (`prepare_world`). Per camera the
polygons are moved into the camera frame, classified against the view frustum (near plane, far plane and the four
image-edge planes, the latter with a small margin), clipped in 3-D with Sutherland-Hodgman where they cross a plane,
projected with the pinhole model and filled with `cv2.fillPoly`. Because every polygon is clipped to z >= near before
the perspective divide, polygons that pass behind the camera are drawn exactly (projection maps the clipped planar
polygon to the correct image polygon), and no projected coordinate can become huge.

Draw order (painter's algorithm, no depth buffer):
1. sky gradient above the horizon, plain ground below (cached per camera);
2. ground surfaces by kind (sidewalk, carpark, road, intersection; listed order within a kind), then markings;
3. objects (boxes and traffic lights) from far to near by the distance of their centre to the camera; per object only
   the faces whose outward normal points at the camera, each shaded by its normal against a fixed sun.
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from scenes.render.cameras import CameraModel
from scenes.render.types import LIGHT_STATES, MARKING_STYLES, SURFACE_KINDS, Box, RenderWorld, TrafficLight

# ------------------------------------------------------------------------------------------------ appearance
SKY_ZENITH = np.array([78.0, 128.0, 196.0])
SKY_HORIZON = np.array([196.0, 212.0, 226.0])
GROUND_COLOR = np.array([104.0, 112.0, 78.0])  # dry grass / dirt

SURFACE_COLORS = {
    "sidewalk": (150, 147, 140),
    "carpark": (98, 97, 95),
    "road": (78, 78, 80),
    "intersection": (86, 85, 84),
}
SURFACE_DRAW_ORDER = ("sidewalk", "carpark", "road", "intersection")

MARKING_COLORS = {
    "solid_white": (228, 228, 222),
    "dashed_white": (228, 228, 222),
    "solid_yellow": (222, 180, 40),
    "stop_line": (232, 232, 226),
}
DASH_LENGTH = 3.0  # [m] painted part of a dashed line
DASH_PERIOD = 12.0  # [m] dash + gap (US 10 ft / 30 ft)
STOP_LINE_MIN_WIDTH = 0.4  # [m] stop lines are drawn at least this wide

# Sun: elevation 55 deg, from the south-west in the global frame (fixed, so shading is consistent as the ego turns).
_SUN_ELEVATION = math.radians(55.0)
_SUN_AZIMUTH = math.radians(-140.0)
SUN_DIRECTION = np.array([
    math.cos(_SUN_ELEVATION) * math.cos(_SUN_AZIMUTH),
    math.cos(_SUN_ELEVATION) * math.sin(_SUN_AZIMUTH),
    math.sin(_SUN_ELEVATION),
])
AMBIENT = 0.5  # shade factor of a face turned away from the sun; a face towards the sun gets up to 1.0

WINDOW_COLOR = (38, 44, 56)
PED_LEGS_COLOR = (52, 54, 66)
PED_SKIN_COLOR = (214, 178, 148)
PED_HAIR_COLOR = (58, 44, 34)
CONE_STRIPE_COLOR = (240, 240, 240)

POLE_COLOR = (70, 72, 74)
HOUSING_COLOR = (34, 34, 36)
LAMP_LIT = {"red": (255, 36, 28), "yellow": (255, 196, 24), "green": (40, 232, 96)}
LAMP_DIM = {"red": (72, 26, 24), "yellow": (72, 60, 22), "green": (22, 60, 34)}
POLE_SIZE = 0.18  # [m] square pole section
HOUSING_WIDTH, HOUSING_DEPTH, HOUSING_HEIGHT = 0.45, 0.30, 1.10  # [m]
LAMP_RADIUS = 0.15  # [m]
LAMP_SPACING = 0.34  # [m] between lamp centres
_LAMP_SEGMENTS = 12

_DECAL_OFFSET = 0.01  # [m] decals sit this far in front of their face
_FRUSTUM_MARGIN = 4.0  # [px] the side clip planes lie this far outside the image
_SHIFT = 4  # fractional bits passed to cv2.fillPoly
_SCALE = float(1 << _SHIFT)


@dataclass(frozen=True)
class RenderSettings:
    near: float = 0.1  # [m] near clip plane (camera z)
    ground_far: float = 400.0  # [m] far clip plane (camera z) for ground surfaces and objects
    marking_far: float = 150.0  # [m] far clip plane for markings (farther ones would only be sub-pixel speckle)
    object_far: float = 120.0  # [m] objects whose centre is farther from the camera are not drawn
    antialias: bool = True  # anti-alias markings and objects (ground surfaces are never anti-aliased, so that
    # adjacent road polygons show no seams)

    def __post_init__(self) -> None:
        if not (0.0 < self.near < min(self.ground_far, self.marking_far)) or not (self.object_far > 0):
            raise ValueError(f"bad clip distances: {self}")


DEFAULT_SETTINGS = RenderSettings()


# ------------------------------------------------------------------------------------------------ polygon soups
@dataclass(frozen=True, eq=False)
class _Soup:
    """Flat polygons in the global frame, stored back to back."""

    verts: np.ndarray  # (N, 3)
    starts: np.ndarray  # (M,) index of each polygon's first vertex
    counts: np.ndarray  # (M,) vertex count (>= 3)
    colors: tuple  # M RGB int tuples
    smooth: np.ndarray  # (M,) bool, anti-alias this polygon
    normals: np.ndarray | None = None  # (M, 3) outward normals for back-face culling (None: never culled)
    anchors: np.ndarray | None = None  # (M, 3) a point on each polygon's plane
    owner: np.ndarray | None = None  # (M,) object index
    layer: np.ndarray | None = None  # (M,) 0 or 1: draw order of parts within an object (may flip per camera)

    @property
    def size(self) -> int:
        return len(self.counts)


class _SoupBuilder:
    def __init__(self) -> None:
        self.polys: list[np.ndarray] = []
        self.colors: list[tuple] = []
        self.smooth: list[bool] = []
        self.normals: list[np.ndarray] = []
        self.anchors: list[np.ndarray] = []
        self.owner: list[int] = []
        self.layer: list[int] = []

    def add(self, poly: np.ndarray, color, smooth: bool, normal=None, anchor=None, owner: int = -1,
            layer: int = 0) -> None:
        self.polys.append(poly)
        self.colors.append(tuple(int(c) for c in color))
        self.smooth.append(smooth)
        self.normals.append(normal if normal is not None else np.zeros(3))
        self.anchors.append(anchor if anchor is not None else poly[0])
        self.owner.append(owner)
        self.layer.append(layer)

    def add_flat(self, polys, color, smooth: bool) -> None:
        """Add ground polygons given as (K, 2) arrays (z = 0); no culling data."""
        n = len(polys)
        self.polys.extend(polys)
        self.colors.extend([tuple(int(c) for c in color)] * n)
        self.smooth.extend([smooth] * n)

    def build(self, with_culling: bool) -> _Soup:
        if not self.polys:
            empty = np.zeros((0, 3))
            return _Soup(empty, np.zeros(0, int), np.zeros(0, int), (), np.zeros(0, bool),
                         empty if with_culling else None, empty if with_culling else None,
                         np.zeros(0, int) if with_culling else None, np.zeros(0, int) if with_culling else None)
        counts = np.array([len(p) for p in self.polys], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        verts = np.concatenate(self.polys, axis=0).astype(np.float64)
        if verts.shape[1] == 2:  # flat ground polygons
            verts = np.column_stack([verts, np.zeros(len(verts))])
        return _Soup(
            verts=verts,
            starts=starts, counts=counts, colors=tuple(self.colors), smooth=np.array(self.smooth, dtype=bool),
            normals=np.array(self.normals) if with_culling else None,
            anchors=np.array(self.anchors) if with_culling else None,
            owner=np.array(self.owner, dtype=np.int64) if with_culling else None,
            layer=np.array(self.layer, dtype=np.int64) if with_culling else None,
        )


@dataclass(frozen=True, eq=False)
class PreparedWorld:
    """Camera-independent geometry of a `RenderWorld`; build it once to render many cameras of the same instant."""

    surfaces: _Soup  # ground surfaces, in draw order
    markings: _Soup  # painted markings, drawn after the surfaces
    objects: _Soup  # faces and decals of boxes and lights, grouped by owner
    centers: np.ndarray  # (O, 3) object centres for the painter's order
    fronts: np.ndarray  # (O, 3) seen from behind this direction (through the centre), an object draws its layers
    # in reverse (a traffic light draws its housing before its pole); zero for boxes


# ------------------------------------------------------------------------------------------------ tessellation
def _clean_polyline(points, closed: bool) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"expected (K, 2) points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("polygon / polyline points must be finite")
    if len(p) == 0:
        return p
    step = np.abs(p[1:] - p[:-1])
    moved = (step[:, 0] > 1e-9) | (step[:, 1] > 1e-9)
    if not moved.all():
        p = p[np.concatenate([[True], moved])]
    if closed and len(p) > 1 and np.all(np.abs(p[0] - p[-1]) <= 1e-9):
        p = p[:-1]
    return p


def _strip(points: np.ndarray, width: float) -> np.ndarray:
    """Outline (2K, 2) of a polyline widened to `width`, with mitred joints."""
    seg = np.diff(points, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    seg_n = np.column_stack([-seg[:, 1], seg[:, 0]])
    vert_n = np.empty((len(points), 2))
    vert_n[0], vert_n[-1] = seg_n[0], seg_n[-1]
    half = np.full(len(points), 0.5 * width)
    if len(points) > 2:
        m = seg_n[:-1] + seg_n[1:]
        norm = np.linalg.norm(m, axis=1, keepdims=True)
        m = np.where(norm > 1e-9, m / np.maximum(norm, 1e-12), seg_n[1:])
        vert_n[1:-1] = m
        cos_half = np.einsum("ij,ij->i", m, seg_n[1:])
        half[1:-1] = 0.5 * width / np.maximum(cos_half, 0.35)  # limit the miter at sharp corners
    left = points + vert_n * half[:, None]
    right = points - vert_n * half[:, None]
    return np.concatenate([left, right[::-1]], axis=0)


def _dashes(points: np.ndarray, width: float) -> list[np.ndarray]:
    """Quads (4, 2) of the dashes of a dashed polyline (dash chords; curvature inside a dash is ignored)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    total = s[-1]
    starts = np.arange(0.0, total, DASH_PERIOD)
    ends = np.minimum(starts + DASH_LENGTH, total)
    keep = ends - starts > 0.05
    starts, ends = starts[keep], ends[keep]
    if len(starts) == 0:
        return []
    a = np.column_stack([np.interp(starts, s, points[:, 0]), np.interp(starts, s, points[:, 1])])
    b = np.column_stack([np.interp(ends, s, points[:, 0]), np.interp(ends, s, points[:, 1])])
    d = b - a
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    n = np.column_stack([-d[:, 1], d[:, 0]]) * (0.5 * width)
    quads = np.stack([a + n, b + n, b - n, a - n], axis=1)
    return list(quads)


def _shade(color, normal: np.ndarray) -> tuple[int, int, int]:
    f = AMBIENT + (1.0 - AMBIENT) * max(0.0, float(np.dot(normal, SUN_DIRECTION)))
    return tuple(int(round(min(255.0, c * f))) for c in color)


def _box_faces(cx: float, cy: float, z0: float, heading: float, length: float, width: float, height: float):
    """Top and four side faces of an upright box, as (polygon (4, 3), outward normal, local axis info)."""
    c, s = math.cos(heading), math.sin(heading)
    fwd = np.array([c, s, 0.0])
    left = np.array([-s, c, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    centre = np.array([cx, cy, z0])
    hl, hw = 0.5 * length, 0.5 * width
    faces = []
    # (normal, offset of the face centre along the normal, in-plane horizontal axis, its half extent)
    for normal, off, axis, half in ((fwd, hl, left, hw), (-fwd, hl, -left, hw), (left, hw, -fwd, hl),
                                    (-left, hw, fwd, hl)):
        base = centre + normal * off
        quad = np.array([base - axis * half, base + axis * half, base + axis * half + up * height,
                         base - axis * half + up * height])
        faces.append(("side", quad, normal, base, axis, half))
    top = centre + up * height
    quad = np.array([top + fwd * hl + left * hw, top - fwd * hl + left * hw, top - fwd * hl - left * hw,
                     top + fwd * hl - left * hw])
    faces.append(("top", quad, up, top, None, None))
    return faces


def _side_band(base, normal, axis, half, z_lo, z_hi, inset) -> np.ndarray:
    b = base + normal * _DECAL_OFFSET
    h = half * (1.0 - inset)
    return np.array([b - axis * h + [0, 0, z_lo], b + axis * h + [0, 0, z_lo], b + axis * h + [0, 0, z_hi],
                     b - axis * h + [0, 0, z_hi]])


def _add_box(builder: _SoupBuilder, box: Box, owner: int, smooth: bool) -> None:
    values = (box.x, box.y, box.heading, box.length, box.width, box.height)
    if not all(math.isfinite(float(v)) for v in values) or min(box.length, box.width, box.height) <= 0.0:
        raise ValueError(f"box needs a finite pose and positive size, got {box}")
    h = float(box.height)
    kind = box.kind
    for face, quad, normal, base, axis, half in _box_faces(box.x, box.y, 0.0, box.heading, box.length, box.width, h):
        top_color = box.color
        if kind == "pedestrian" and face == "top":
            top_color = PED_HAIR_COLOR
        builder.add(quad, _shade(top_color, normal), smooth, normal, base, owner)
        if face != "side":
            continue
        bands = ()
        if kind == "vehicle":
            bands = ((0.55 * h, 0.86 * h, 0.10, WINDOW_COLOR),)
        elif kind == "pedestrian":
            bands = ((0.0, 0.45 * h, 0.0, PED_LEGS_COLOR), (0.86 * h, h, 0.15, PED_SKIN_COLOR))
        elif kind == "traffic_cone":
            bands = ((0.45 * h, 0.65 * h, 0.0, CONE_STRIPE_COLOR),)
        for z_lo, z_hi, inset, color in bands:
            builder.add(_side_band(base, normal, axis, half, z_lo, z_hi, inset), _shade(color, normal), smooth,
                        normal, base, owner)


def _add_light(builder: _SoupBuilder, light: TrafficLight, owner: int, smooth: bool) -> None:
    if light.state not in LIGHT_STATES:
        raise ValueError(f"unknown traffic-light state {light.state!r}; expected one of {LIGHT_STATES}")
    if not all(math.isfinite(float(v)) for v in (light.x, light.y, light.heading, light.height)) or light.height <= 0:
        raise ValueError(f"traffic light needs a finite pose and a positive height, got {light}")
    lamp_z = float(light.height)
    top = lamp_z + 0.5 * HOUSING_HEIGHT + 0.1
    for face, quad, normal, base, _, _ in _box_faces(light.x, light.y, 0.0, light.heading, POLE_SIZE, POLE_SIZE,
                                                     top):
        builder.add(quad, _shade(POLE_COLOR, normal), smooth, normal, base, owner, layer=0)
    c, s = math.cos(light.heading), math.sin(light.heading)
    hx = light.x + c * (0.5 * POLE_SIZE + 0.5 * HOUSING_DEPTH)
    hy = light.y + s * (0.5 * POLE_SIZE + 0.5 * HOUSING_DEPTH)
    z0 = lamp_z - 0.5 * HOUSING_HEIGHT
    for face, quad, normal, base, axis, half in _box_faces(hx, hy, z0, light.heading, HOUSING_DEPTH, HOUSING_WIDTH,
                                                           HOUSING_HEIGHT):
        builder.add(quad, _shade(HOUSING_COLOR, normal), smooth, normal, base, owner, layer=1)
        if face == "side" and np.dot(normal, [c, s, 0.0]) > 0.5:  # the front face carries the lamps
            centre = base + normal * _DECAL_OFFSET
            angles = np.linspace(0.0, 2.0 * math.pi, _LAMP_SEGMENTS, endpoint=False)
            ring = (np.cos(angles)[:, None] * axis[None, :] + np.sin(angles)[:, None] * np.array([0, 0, 1.0])) \
                * LAMP_RADIUS
            for state, dz in (("red", LAMP_SPACING), ("yellow", 0.0), ("green", -LAMP_SPACING)):
                color = LAMP_LIT[state] if state == light.state else LAMP_DIM[state]
                lamp = centre + np.array([0.0, 0.0, 0.5 * HOUSING_HEIGHT + dz]) + ring
                builder.add(lamp, color, smooth, normal, base, owner, layer=1)


_item_cache: dict[int, tuple] = {}  # id(surface or marking) -> (weakref, tessellation)


def _cached(item, fn):
    """fn(item), memoised per live item (items are frozen; their arrays are treated as immutable)."""
    key = id(item)
    hit = _item_cache.get(key)
    if hit is not None and hit[0]() is item:
        return hit[1]
    result = fn(item)

    def _drop(ref, key=key):
        entry = _item_cache.get(key)
        if entry is not None and entry[0] is ref:
            del _item_cache[key]

    try:
        _item_cache[key] = (weakref.ref(item, _drop), result)
    except TypeError:  # not weak-referenceable: do not cache
        pass
    return result


def _surface_polygon(surface) -> np.ndarray:
    return _clean_polyline(surface.polygon, closed=True)


def _marking_polygons(marking) -> list[np.ndarray]:
    pts = _clean_polyline(marking.polyline, closed=False)
    if len(pts) < 2:
        return []
    width = float(marking.width)
    if not (width > 0.0 and math.isfinite(width)):
        raise ValueError(f"marking width must be positive, got {marking.width!r}")
    if marking.style == "stop_line":
        width = max(width, STOP_LINE_MIN_WIDTH)
    if marking.style == "dashed_white":
        return _dashes(pts, width)
    return [_strip(pts, width)]


def prepare_world(world: RenderWorld, settings: RenderSettings = DEFAULT_SETTINGS) -> PreparedWorld:
    """Tessellate a `RenderWorld` into global-frame polygons (independent of the camera)."""
    if isinstance(world, PreparedWorld):
        return world
    surfaces = _SoupBuilder()
    by_kind: dict[str, list] = {k: [] for k in SURFACE_KINDS}
    for surface in world.surfaces:
        if surface.kind not in SURFACE_COLORS:
            raise ValueError(f"unknown surface kind {surface.kind!r}; expected one of {SURFACE_KINDS}")
        poly = _cached(surface, _surface_polygon)
        if len(poly) >= 3:
            by_kind[surface.kind].append(poly)
    for kind in SURFACE_DRAW_ORDER:
        surfaces.add_flat(by_kind.get(kind, ()), SURFACE_COLORS[kind], False)
    markings = _SoupBuilder()
    for marking in world.markings:
        if marking.style not in MARKING_COLORS:
            raise ValueError(f"unknown marking style {marking.style!r}; expected one of {MARKING_STYLES}")
        markings.add_flat(_cached(marking, _marking_polygons), MARKING_COLORS[marking.style], settings.antialias)

    objects = _SoupBuilder()
    centers, fronts = [], []
    for box in world.boxes:
        _add_box(objects, box, len(centers), settings.antialias)
        centers.append((box.x, box.y, 0.5 * box.height))
        fronts.append((0.0, 0.0, 0.0))
    for light in world.lights:
        _add_light(objects, light, len(centers), settings.antialias)
        centers.append((light.x, light.y, 0.5 * light.height))
        fronts.append((math.cos(light.heading), math.sin(light.heading), 0.0))
    return PreparedWorld(surfaces=surfaces.build(with_culling=False), markings=markings.build(with_culling=False),
                         objects=objects.build(with_culling=True),
                         centers=np.array(centers, dtype=np.float64).reshape(-1, 3),
                         fronts=np.array(fronts, dtype=np.float64).reshape(-1, 3))


_prepare_cache: list = [None, None, None]  # (weakref to world, settings, prepared)


def _prepared(world, settings: RenderSettings) -> PreparedWorld:
    if isinstance(world, PreparedWorld):
        return world
    if not isinstance(world, RenderWorld):
        raise TypeError(f"expected a RenderWorld or PreparedWorld, got {type(world).__name__}")
    ref, cached_settings, prepared = _prepare_cache
    if ref is not None and ref() is world and cached_settings == settings:
        return prepared
    prepared = prepare_world(world, settings)
    _prepare_cache[:] = [weakref.ref(world), settings, prepared]
    return prepared


# ------------------------------------------------------------------------------------------------ per camera
@lru_cache(maxsize=8)
def _background(width: int, height: int, fx: float, fy: float, cx: float, cy: float, rot: tuple) -> np.ndarray:
    """Sky gradient above the horizon, plain ground below, with an anti-aliased horizon line."""
    r = np.array(rot).reshape(3, 3)
    u = (np.arange(width) - cx) / fx
    v = (np.arange(height) - cy) / fy
    # ego-frame direction of each pixel's ray; its z component is linear in (u, v)
    rz = r[2, 0] * u[None, :] + r[2, 1] * v[:, None] + r[2, 2]
    grad = math.hypot(r[2, 0] / fx, r[2, 1] / fy)
    signed_px = rz / max(grad, 1e-12)  # > 0 above the horizon, in pixels
    sky_alpha = np.clip(0.5 + signed_px, 0.0, 1.0)[..., None]
    rx = r[0, 0] * u[None, :] + r[0, 1] * v[:, None] + r[0, 2]
    ry = r[1, 0] * u[None, :] + r[1, 1] * v[:, None] + r[1, 2]
    sin_elev = np.clip(rz / np.sqrt(rx * rx + ry * ry + rz * rz), 0.0, 1.0)
    t = np.clip(sin_elev / 0.6, 0.0, 1.0)[..., None] ** 0.8
    sky = SKY_HORIZON * (1.0 - t) + SKY_ZENITH * t
    img = sky * sky_alpha + GROUND_COLOR * (1.0 - sky_alpha)
    out = np.ascontiguousarray(np.round(img).astype(np.uint8))
    out.setflags(write=False)
    return out


def _frustum(camera: CameraModel, settings: RenderSettings, far: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip planes n . p + d >= 0 in camera coordinates: near, far, left, right, top, bottom."""
    m = _FRUSTUM_MARGIN
    w, h = camera.width - 1.0, camera.height - 1.0
    normals = np.array([
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
        [camera.fx, 0.0, camera.cx + m],
        [-camera.fx, 0.0, w - camera.cx + m],
        [0.0, camera.fy, camera.cy + m],
        [0.0, -camera.fy, h - camera.cy + m],
    ])
    offsets = np.array([-settings.near, far, 0.0, 0.0, 0.0, 0.0])
    return normals, offsets


def _near_of(planes: tuple[np.ndarray, np.ndarray]) -> float:
    return -float(planes[1][0])


def _clip_plane(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a planar polygon (K, 3) with normal . p + offset >= 0."""
    dist = poly @ normal + offset
    inside = dist >= 0.0
    if inside.all():
        return poly
    if not inside.any():
        return poly[:0]
    nxt = np.roll(poly, -1, axis=0)
    dist_n = np.roll(dist, -1)
    crossing = inside != np.roll(inside, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(crossing, dist / (dist - dist_n), 0.0)
    inter = poly + t[:, None] * (nxt - poly)
    out = np.stack([poly, inter], axis=1).reshape(-1, 3)
    return out[np.stack([inside, crossing], axis=1).reshape(-1)]


def _clip_plane_list(poly: list, normal, offset: float) -> list:
    """Sutherland-Hodgman on a list of (x, y, z) tuples; faster than numpy for small polygons."""
    nx, ny, nz = normal
    out = []
    px, py, pz = poly[-1]
    pd = px * nx + py * ny + pz * nz + offset
    for cur in poly:
        cx, cy, cz = cur
        cd = cx * nx + cy * ny + cz * nz + offset
        if (cd >= 0.0) != (pd >= 0.0):
            t = pd / (pd - cd)
            out.append((px + t * (cx - px), py + t * (cy - py), pz + t * (cz - pz)))
        if cd >= 0.0:
            out.append(cur)
        px, py, pz, pd = cx, cy, cz, cd
    return out


_SMALL_POLYGON = 24  # clip polygons up to this many vertices in pure Python


def _clip_polygon(poly: np.ndarray, planes_idx, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray | None:
    """Clip a (K, 3) camera-frame polygon against the listed planes; None when (almost) nothing is left."""
    if len(poly) <= _SMALL_POLYGON:
        pts = [tuple(p) for p in poly.tolist()]
        for k in planes_idx:
            pts = _clip_plane_list(pts, normals[k].tolist(), float(offsets[k]))
            if len(pts) < 3:
                return None
        return np.array(pts)
    for k in planes_idx:
        poly = _clip_plane(poly, normals[k], offsets[k])
        if len(poly) < 3:
            return None
    return poly


def _to_pixels(points_cam: np.ndarray, camera: CameraModel) -> np.ndarray:
    z = points_cam[:, 2]
    u = camera.fx * points_cam[:, 0] / z + camera.cx
    v = camera.fy * points_cam[:, 1] / z + camera.cy
    return np.round(np.column_stack([u, v]) * _SCALE).astype(np.int32)


def _draw_soup(img: np.ndarray, soup: _Soup, order: np.ndarray, a: np.ndarray, b: np.ndarray,
               camera: CameraModel, planes: tuple[np.ndarray, np.ndarray]) -> None:
    """Fill the polygons of `soup` listed in `order` (global verts, p_cam = A p + b)."""
    if len(order) == 0:
        return
    pc = soup.verts @ a.T + b
    normals, offsets = planes
    dist = pc @ normals.T + offsets  # (N, 6)
    mins = np.minimum.reduceat(dist, soup.starts, axis=0)
    maxs = np.maximum.reduceat(dist, soup.starts, axis=0)
    culled = np.any(maxs < 0.0, axis=1)
    straddles = mins < 0.0
    whole = ~np.any(straddles, axis=1)
    # pixels of every vertex; only used for polygons entirely inside the frustum (other vertices get dummy depths)
    z = np.where(pc[:, 2] >= 0.5 * _near_of(planes), pc[:, 2], 1.0)
    uv = np.round(np.column_stack([camera.fx * pc[:, 0] / z + camera.cx, camera.fy * pc[:, 1] / z + camera.cy])
                  * _SCALE).astype(np.int32)
    starts, counts, colors, smooth = soup.starts, soup.counts, soup.colors, soup.smooth
    for i in order[~culled[order]]:
        s, c = starts[i], counts[i]
        if whole[i]:
            pts = uv[s:s + c]
        else:
            poly = _clip_polygon(pc[s:s + c], np.flatnonzero(straddles[i]), normals, offsets)
            if poly is None:
                continue
            pts = _to_pixels(poly, camera)
        cv2.fillPoly(img, [pts], colors[i], lineType=cv2.LINE_AA if smooth[i] else cv2.LINE_8, shift=_SHIFT)


def _check_pose(ego_pose) -> tuple[float, float, float]:
    pose = np.asarray(ego_pose, dtype=np.float64).reshape(-1)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"ego_pose must be finite (x, y, heading), got {ego_pose!r}")
    return float(pose[0]), float(pose[1]), float(pose[2])


def global_to_camera(ego_pose, camera: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, b, C): p_cam = A @ p_global + b for the camera on the ego at `ego_pose`; C is the camera centre, global."""
    x, y, heading = _check_pose(ego_pose)
    c, s = math.cos(heading), math.sin(heading)
    global_to_ego = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    a = camera.rotation.T @ global_to_ego
    b = -camera.rotation.T @ (global_to_ego @ np.array([x, y, 0.0]) + camera.translation)
    centre = global_to_ego.T @ camera.translation + np.array([x, y, 0.0])
    return a, b, centre


def render_camera(world: RenderWorld | PreparedWorld, ego_pose, camera: CameraModel,
                  settings: RenderSettings = DEFAULT_SETTINGS) -> np.ndarray:
    """Render one camera of the ego at `ego_pose` = (x, y, heading) of its rear axle, global frame.

    Returns an (H, W, 3) uint8 RGB image. Deterministic: the same inputs give the same pixels."""
    if not isinstance(camera, CameraModel):
        raise TypeError(f"expected a CameraModel, got {type(camera).__name__}")
    prepared = _prepared(world, settings)
    a, b, cam_centre = global_to_camera(ego_pose, camera)
    img = _background(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy,
                      tuple(camera.rotation.ravel().tolist())).copy()
    planes = _frustum(camera, settings, settings.ground_far)

    _draw_soup(img, prepared.surfaces, np.arange(prepared.surfaces.size), a, b, camera, planes)
    _draw_soup(img, prepared.markings, np.arange(prepared.markings.size), a, b, camera,
               _frustum(camera, settings, settings.marking_far))

    objects = prepared.objects
    if objects.size:
        obj_dist = np.linalg.norm(prepared.centers - cam_centre, axis=1)
        facing = np.einsum("ij,ij->i", objects.normals, cam_centre - objects.anchors) > 1e-9
        keep = facing & (obj_dist[objects.owner] <= settings.object_far)
        idx = np.flatnonzero(keep)
        owner = objects.owner[idx]
        behind = np.einsum("ij,ij->i", prepared.fronts, cam_centre - prepared.centers) < 0.0
        layer = np.where(behind[owner], 1 - objects.layer[idx], objects.layer[idx])
        # far to near; within one object by layer, then the build order (faces before their decals)
        order = idx[np.lexsort((idx, layer, -obj_dist[owner]))]
        _draw_soup(img, objects, order, a, b, camera, planes)
    return img


def render_rig(world: RenderWorld | PreparedWorld, ego_pose, rig, settings: RenderSettings = DEFAULT_SETTINGS
               ) -> dict[str, np.ndarray]:
    """Render every camera of `rig`; returns {camera name: (H, W, 3) uint8 RGB image}, in rig order."""
    prepared = _prepared(world, settings)
    images = {}
    for camera in rig:
        if camera.name in images:
            raise ValueError(f"duplicate camera name {camera.name!r} in the rig")
        images[camera.name] = render_camera(prepared, ego_pose, camera, settings)
    return images
