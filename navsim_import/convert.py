"""Convert an unpickled NAVSIM v1.1 ``MetricCache`` (Record / Call tree) into DriveVer's ``MetricCache``.

Field by field (fixture README ``navsim-cache-v1.1``, "How the scorer uses the fields"):

- ego state: ``ego_state`` rear-axle pose, body-frame velocity / acceleration, steering angle and rate, yaw rate
  and yaw acceleration; t0 = its ``time_us``;
- PDM-Closed reference: the 51 ``InterpolatedTrajectory`` knots' rear-axle poses, **exactly as stored, knot 0
  included** (a real cache's knot 0 is the ego projected onto PDM-Closed's path, not the ego pose); knots must be
  at t0 + 0.1 k s;
- objects: step k's boxes are the polygons of ``_occupancy_maps[_global_to_local_idcs[k]]``; centre, heading
  and size are recovered from the four corners (nuPlan order FL, RL, RR, FR). Type and global velocity come from
  ``_unique_objects`` (first sighting), which is what the official collision / TTC checks read;
- map: the ``PDMDrivableMap`` polygons with their ``SemanticMapLayer``; route lane ids and centerline as stored.

v1.1 caches carry no red lights, human trajectory, past or previous token, so those stay empty / None.

nuPlan computes some attributes lazily (``functools.cached_property``): they are in a pickle only if something
read them before the dump, and navsim dumps the metric cache's ego state fresh. Audit of what this converter reads:

- ``CarFootprint.rear_axle`` is lazy: derived here from ``_center`` and ``_vehicle_parameters`` (nuPlan: the rear
  axle lies ``rear_axle_to_center = (front_length - rear_length) / 2`` behind the centre along the heading). When
  it is present it must agree with the derived pose (``REAR_AXLE_TOLERANCE_M``, ``HEADING_TOLERANCE_RAD``) and is
  then used as stored (it is what navsim reads); ``DynamicCarState._rear_axle_to_center_dist`` must agree too;
- everything else read is set by a constructor, not lazily: ``OrientedBox._center / _length / _width / _height``,
  ``DynamicCarState``'s rear-axle velocity, acceleration, yaw rate / acceleration and steering rate,
  ``StateSE2`` / ``StateVector2D`` / ``TimePoint`` fields, the occupancy-map footprints (stored polygons);
- lazy attributes never read, so neither required nor checked: ``OrientedBox.geometry`` (the footprints come
  from the occupancy maps), ``DynamicCarState.center_velocity_2d / center_acceleration_2d / speed /
  acceleration``, ``EgoState.agent / waypoint``.
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import shapely

from navsim_import.unpickler import Call, Record, Wkb, unwrap
from scenes.metric_cache import (
    NUM_OBSERVATION_STEPS,
    PDM_CLOSED_STEPS,
    MapPolygon,
    MetricCache,
    Observation,
)
from scenes.vehicle import STATE_DIM, StateIndex

SOURCE_FORMAT = "navsim-metric-cache-v1.1"
REFERENCE_INTERVAL_US = 100_000  # PDM-Closed knots every 0.1 s
BOX_SIZE_TOLERANCE_M = 1e-6  # a track's box must keep its size over the steps (our cache holds one size per track)
# a stored rear axle must lie where nuPlan's geometry puts it (float64 rounding at UTM coordinates is ~1e-10 m)
REAR_AXLE_TOLERANCE_M = 1e-6
HEADING_TOLERANCE_RAD = 1e-9
VEHICLE_PARAMETER_ARGS = ("width", "front_length", "rear_length", "cog_position_from_rear_axle", "wheel_base",
                          "vehicle_name", "vehicle_type", "height")

# nuPlan SemanticMapLayer values emitted by navsim's PDMDrivableMap.from_simulation -> our polygon types
MAP_LAYERS = {0: "lane", 1: "intersection", 5: "drivable_area", 11: "lane_connector", 15: "carpark_area",
              17: "roadblock"}
# nuPlan TrackedObjectType values -> our object types (EGO is an agent: it has a velocity)
OBJECT_TYPES = {0: "vehicle", 1: "pedestrian", 2: "bicycle", 3: "traffic_cone", 4: "barrier", 5: "czone_sign",
                6: "generic_object", 7: "vehicle"}
ROUTE_LAYERS = ("lane", "lane_connector")


def _record(value, class_name: str, where: str) -> Record:
    if not isinstance(value, Record) or value.class_name != class_name:
        raise ValueError(f"{where} is {value!r}, expected a {class_name}")
    return value


def _call(value, name: str, nargs: int | None, where: str) -> tuple:
    if not isinstance(value, Call) or value.name != name:
        raise ValueError(f"{where} is {value!r}, expected {name}(...)")
    if nargs is not None and len(value.args) != nargs:
        raise ValueError(f"{where}: {name} has {len(value.args)} arguments, expected {nargs}")
    return tuple(unwrap(a) for a in value.args)


def _float(value, where: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{where} is {type(value).__name__}, expected a number")
    return float(value)


def _int(value, where: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{where} is {type(value).__name__}, expected an integer")
    return int(value)


def _se2(value, where: str) -> tuple[float, float, float]:
    r = _record(value, "StateSE2", where)
    return _float(r.get("x"), f"{where}.x"), _float(r.get("y"), f"{where}.y"), _float(r.get("heading"),
                                                                                     f"{where}.heading")


def _vec2(value, where: str) -> tuple[float, float]:
    r = _record(value, "StateVector2D", where)
    return _float(r.get("_x"), f"{where}._x"), _float(r.get("_y"), f"{where}._y")


def _time_us(value, where: str) -> int:
    return _int(_record(value, "TimePoint", where).get("time_us"), f"{where}.time_us")


def rear_axle_to_center(value, where: str) -> float:
    """nuPlan's ``VehicleParameters.rear_axle_to_center`` [m] from its 8 constructor arguments."""
    args = dict(zip(VEHICLE_PARAMETER_ARGS, _call(value, "VehicleParameters", len(VEHICLE_PARAMETER_ARGS), where)))
    front = _float(args["front_length"], f"{where}.front_length")
    rear = _float(args["rear_length"], f"{where}.rear_length")
    return 0.5 * (front - rear)


def footprint_rear_axle(value, where: str) -> tuple[tuple[float, float, float], float]:
    """Rear-axle pose of a nuPlan CarFootprint and its rear axle -> centre distance.

    The pose is derived from ``_center`` and the vehicle parameters; a stored ``rear_axle`` (a cached property,
    present only if it was read before the dump) must agree with it, and is then returned as stored."""
    fp = _record(value, "CarFootprint", where)
    cx, cy, heading = _se2(fp.get("_center"), f"{where}._center")
    dist = rear_axle_to_center(fp.get("_vehicle_parameters"), f"{where}._vehicle_parameters")
    derived = (cx - dist * np.cos(heading), cy - dist * np.sin(heading), heading)
    stored = fp.find("rear_axle")
    if stored is None:
        return derived, dist
    pose = _se2(stored, f"{where}.rear_axle")
    off = float(np.hypot(pose[0] - derived[0], pose[1] - derived[1]))
    turn = abs(float(np.angle(np.exp(1j * (pose[2] - heading)))))
    if off > REAR_AXLE_TOLERANCE_M or turn > HEADING_TOLERANCE_RAD:
        raise ValueError(f"{where}: CarFootprint attribute 'rear_axle' ({pose[0]:.6f}, {pose[1]:.6f}, "
                         f"{pose[2]:.9f}) disagrees with the pose derived from '_center' and "
                         f"'_vehicle_parameters' ({derived[0]:.6f}, {derived[1]:.6f}, {derived[2]:.9f}): "
                         f"{off:.3g} m, {turn:.3g} rad apart (tolerance {REAR_AXLE_TOLERANCE_M} m, "
                         f"{HEADING_TOLERANCE_RAD} rad) - a corrupt or foreign cache")
    return pose, dist


def ego_state_row(value, where: str = "ego_state") -> tuple[np.ndarray, int]:
    """(11,) StateIndex row and time [us] of a nuPlan EgoState."""
    ego = _record(value, "EgoState", where)
    dyn = _record(ego.get("_dynamic_car_state"), "DynamicCarState", f"{where}._dynamic_car_state")
    rear_axle, dist = footprint_rear_axle(ego.get("_car_footprint"), f"{where}._car_footprint")
    stored_dist = _float(dyn.get("_rear_axle_to_center_dist"), f"{where}._dynamic_car_state._rear_axle_to_center_dist")
    if abs(stored_dist - dist) > REAR_AXLE_TOLERANCE_M:
        raise ValueError(f"{where}: DynamicCarState attribute '_rear_axle_to_center_dist' is {stored_dist:.6f} m, "
                         f"but the footprint's vehicle parameters give {dist:.6f} m - a corrupt or foreign cache")
    s = np.zeros(STATE_DIM)
    s[StateIndex.X], s[StateIndex.Y], s[StateIndex.HEADING] = rear_axle
    s[StateIndex.VELOCITY_X], s[StateIndex.VELOCITY_Y] = _vec2(dyn.get("_rear_axle_velocity_2d"), f"{where}.velocity")
    s[StateIndex.ACCELERATION_X], s[StateIndex.ACCELERATION_Y] = _vec2(dyn.get("_rear_axle_acceleration_2d"),
                                                                       f"{where}.acceleration")
    s[StateIndex.STEERING_ANGLE] = _float(ego.get("_tire_steering_angle"), f"{where}._tire_steering_angle")
    s[StateIndex.STEERING_RATE] = _float(dyn.get("_tire_steering_rate"), f"{where}._tire_steering_rate")
    s[StateIndex.ANGULAR_VELOCITY] = _float(dyn.get("_angular_velocity"), f"{where}._angular_velocity")
    s[StateIndex.ANGULAR_ACCELERATION] = _float(dyn.get("_angular_acceleration"), f"{where}._angular_acceleration")
    return s, _time_us(ego.get("_time_point"), f"{where}._time_point")


def _reference(value, t0_us: int) -> np.ndarray:
    (states,) = _call(value, "InterpolatedTrajectory", 1, "trajectory")
    if not isinstance(states, list) or len(states) != PDM_CLOSED_STEPS:
        n = len(states) if isinstance(states, list) else type(states).__name__
        raise ValueError(f"trajectory has {n} states, expected {PDM_CLOSED_STEPS} (PDM-Closed, 0 .. 5 s at 0.1 s)")
    poses = np.zeros((PDM_CLOSED_STEPS, 3))
    for k, st in enumerate(states):
        row, t = ego_state_row(st, f"trajectory[{k}]")
        if t != t0_us + REFERENCE_INTERVAL_US * k:
            raise ValueError(f"trajectory[{k}] is at {t} us, expected t0 + {REFERENCE_INTERVAL_US * k} us = "
                             f"{t0_us + REFERENCE_INTERVAL_US * k}")
        poses[k] = row[:3]
    return poses


def _geometries(items: list, where: str) -> list:
    if not all(isinstance(g, (Wkb, bytes)) for g in items):
        raise ValueError(f"{where}: every geometry must be shapely.io.from_wkb(bytes)")
    try:
        geoms = shapely.from_wkb(np.array(items, dtype=object))
    except shapely.errors.GEOSException as e:
        raise ValueError(f"{where}: invalid WKB geometry ({e})") from e
    return list(geoms)


def _map_polygons(value) -> tuple[MapPolygon, ...]:
    tokens, layers, geoms, _ = _call(value, "PDMDrivableMap", 4, "drivable_area_map")
    if not (isinstance(tokens, list) and isinstance(layers, list) and isinstance(geoms, list)
            and len(tokens) == len(layers) == len(geoms)):
        raise ValueError("drivable_area_map: tokens, map types and geometries must be lists of equal length")
    entries = []
    for tok, layer, geom in zip(tokens, layers, _geometries(geoms, "drivable_area_map")):
        (code,) = _call(layer, "SemanticMapLayer", 1, f"drivable_area_map layer of {tok!r}")
        code = _int(code, f"SemanticMapLayer of {tok!r}")
        if code not in MAP_LAYERS:
            raise ValueError(f"map object {tok!r} has SemanticMapLayer {code}, expected one of {sorted(MAP_LAYERS)}")
        kind = MAP_LAYERS[code]
        if shapely.get_type_id(geom) != 3:
            raise ValueError(f"map object {tok!r} is a {geom.geom_type}, expected a Polygon")
        if shapely.get_num_interior_rings(geom):
            raise ValueError(f"map object {tok!r} ({kind}) has holes, which DriveVer's metric cache cannot hold")
        entries.append((str(tok), kind, shapely.get_coordinates(geom.exterior)[:-1]))
    # nuPlan numbers each layer's objects separately, so an id can recur across layers: lanes and lane
    # connectors keep theirs (route ids name them), the others become "<id>@<layer>".
    counts = Counter(pid for pid, _, _ in entries)
    pairs = Counter((pid, kind) for pid, kind, _ in entries)
    for (pid, kind), n in pairs.items():
        if n > 1:
            raise ValueError(f"map id {pid!r} occurs {n} times in layer {kind}")
    return tuple(MapPolygon(pid if counts[pid] == 1 or kind in ROUTE_LAYERS else f"{pid}@{kind}", kind, ring)
                 for pid, kind, ring in entries)


def _box_poses(corners: np.ndarray) -> tuple[np.ndarray, ...]:
    """Centre x, y, heading, length, width of boxes (n, 4, 2) with corners FL, RL, RR, FR."""
    centre = corners.mean(axis=1)
    front = corners[:, 0] - corners[:, 1]
    side = corners[:, 0] - corners[:, 3]
    return (centre[:, 0], centre[:, 1], np.arctan2(front[:, 1], front[:, 0]), np.hypot(front[:, 0], front[:, 1]),
            np.hypot(side[:, 0], side[:, 1]))


def _object_info(token: str, obj) -> tuple[str, float, float, float, float, float]:
    """Type, length, width, height and global velocity of one `_unique_objects` entry."""
    where = f"_unique_objects[{token!r}]"
    if not isinstance(obj, Record) or obj.class_name not in ("Agent", "StaticObject"):
        raise ValueError(f"{where} is {obj!r}, expected an Agent or StaticObject")
    (code,) = _call(obj.get("_tracked_object_type"), "TrackedObjectType", 1, f"{where}._tracked_object_type")
    code = _int(code, f"{where} TrackedObjectType")
    if code not in OBJECT_TYPES:
        raise ValueError(f"{where} has TrackedObjectType {code}, expected one of {sorted(OBJECT_TYPES)}")
    box = _record(obj.get("_box"), "OrientedBox", f"{where}._box")
    size = [_float(box.get(k), f"{where}._box.{k}") for k in ("_length", "_width", "_height")]
    vx = vy = 0.0
    if obj.class_name == "Agent":
        vx, vy = _vec2(obj.get("_velocity"), f"{where}._velocity")
    return (OBJECT_TYPES[code], *size, vx, vy)


def _observation(value) -> Observation:
    obs = _record(value, "PDMObservation", "observation")
    maps = obs.get("_occupancy_maps")
    idcs = obs.get("_global_to_local_idcs")
    objects = obs.get("_unique_objects")
    if not isinstance(maps, list) or not isinstance(idcs, list) or not isinstance(objects, dict):
        raise ValueError("observation: _occupancy_maps, _global_to_local_idcs and _unique_objects are malformed")
    if len(idcs) < NUM_OBSERVATION_STEPS:
        raise ValueError(f"observation has {len(idcs)} steps, expected {NUM_OBSERVATION_STEPS} (0 .. 5 s at 0.1 s)")
    step_tokens, step_wkb = [], []
    for k in range(NUM_OBSERVATION_STEPS):
        j = _int(idcs[k], f"_global_to_local_idcs[{k}]")
        if not 0 <= j < len(maps):
            raise ValueError(f"_global_to_local_idcs[{k}] = {j} is outside the {len(maps)} occupancy maps")
        tokens, geoms, _ = _call(maps[j], "PDMOccupancyMap", 3, f"_occupancy_maps[{j}]")
        if not (isinstance(tokens, list) and isinstance(geoms, list) and len(tokens) == len(geoms)):
            raise ValueError(f"_occupancy_maps[{j}]: tokens and geometries must be lists of equal length")
        step_tokens.append([str(t) for t in tokens])
        step_wkb.extend(geoms)
    geoms = _geometries(step_wkb, "observation")
    if geoms and (np.any(shapely.get_type_id(geoms) != 3) or np.any(shapely.get_num_coordinates(geoms) != 5)):
        raise ValueError("observation: every object footprint must be a 4-corner Polygon")
    corners = shapely.get_coordinates(geoms).reshape(-1, 5, 2)[:, :4] if geoms else np.zeros((0, 4, 2))
    bx, by, bh, bl, bw = _box_poses(corners)

    order: dict[str, int] = {}
    for tokens in step_tokens:
        for t in tokens:
            order.setdefault(t, len(order))
    info = []
    for t in order:
        if t not in objects:
            raise ValueError(f"observation: track {t!r} is in an occupancy map but not in _unique_objects")
        info.append(_object_info(t, objects[t]))
    M, S = len(order), NUM_OBSERVATION_STEPS
    present = np.zeros((S, M), dtype=bool)
    cols = {k: np.full((S, M), np.nan) for k in ("x", "y", "heading", "vx", "vy")}
    length = np.array([i[1] for i in info], dtype=np.float64)
    width = np.array([i[2] for i in info], dtype=np.float64)
    n = 0
    for k, tokens in enumerate(step_tokens):
        for t in tokens:
            m = order[t]
            if present[k, m]:
                raise ValueError(f"observation: track {t!r} appears twice at step {k}")
            if abs(bl[n] - length[m]) > BOX_SIZE_TOLERANCE_M or abs(bw[n] - width[m]) > BOX_SIZE_TOLERANCE_M:
                raise ValueError(f"observation: track {t!r} at step {k} is {bl[n]:.6f} x {bw[n]:.6f} m, its box "
                                 f"{length[m]:.6f} x {width[m]:.6f} m (DriveVer's cache holds one size per track)")
            present[k, m] = True
            cols["x"][k, m], cols["y"][k, m], cols["heading"][k, m] = bx[n], by[n], bh[n]
            cols["vx"][k, m], cols["vy"][k, m] = info[m][4], info[m][5]
            n += 1
    return Observation(tokens=tuple(order), types=tuple(i[0] for i in info), length=length, width=width,
                       height=np.array([i[3] for i in info], dtype=np.float64), present=present, **cols)


def cache_location(value) -> tuple[str, str]:
    """(log name, token) from the cache's ``file_path`` ``.../<log>/<scenario type>/<token>/metric_cache.pkl``."""
    parts = _call(value, "PosixPath", None, "file_path")
    if len(parts) < 4 or not all(isinstance(p, str) for p in parts):
        raise ValueError(f"file_path {parts!r} is not .../<log>/<scenario type>/<token>/metric_cache.pkl")
    return parts[-4], parts[-2]


def convert_metric_cache(root, metadata: dict | None = None) -> MetricCache:
    """Our MetricCache from the unpickled NAVSIM object; ``metadata`` is merged into its provenance."""
    mc = _record(root, "MetricCache", "the pickle's root object")
    log_name, token = cache_location(mc.get("file_path"))
    ego, t0_us = ego_state_row(mc.get("ego_state"))
    (centre,) = _call(mc.get("centerline"), "PDMPath", 1, "centerline")
    if not isinstance(centre, list):
        raise ValueError("centerline: PDMPath must hold a list of StateSE2")
    centerline = np.array([_se2(s, f"centerline[{i}]") for i, s in enumerate(centre)], dtype=np.float64)
    route = mc.get("route_lane_ids")
    if not isinstance(route, list) or not all(isinstance(r, str) for r in route):
        raise ValueError("route_lane_ids must be a list of strings")
    observation = _observation(mc.get("observation"))
    return MetricCache(
        token=token,
        log_name=log_name,
        scene_type="original",
        t0_us=t0_us,
        ego_state=ego,
        map_polygons=_map_polygons(mc.get("drivable_area_map")),
        route_lane_ids=tuple(route),
        centerline=centerline.reshape(-1, 3),
        observation=observation,
        red_lights=tuple(() for _ in range(observation.num_steps)),
        pdm_closed_trajectory=_reference(mc.get("trajectory"), t0_us),
        human_trajectory=None,
        metadata={"source_format": SOURCE_FORMAT, **(metadata or {})},
    )
