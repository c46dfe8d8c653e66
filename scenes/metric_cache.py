"""The per-scene metric cache: everything the PDM scorer needs, in our own documented, pickle-free format.

One file per scene at ``<root>/metric_cache/<log_name>/<token>.npz`` (NumPy ``.npz``, loaded with
``allow_pickle=False``). It mirrors NAVSIM's ``MetricCache`` (navsim-reference.md section 6): typed map
polygons near the ego, the route lane ids, the route centerline, every object's box at 10 Hz, the red-light
lane connectors per step, the PDM-Closed reference, the human future and past, and the initial ego state.

Frames: all poses are global (map frame) rear-axle poses, except ``human_trajectory`` which is in the
current rear-axle frame (NAVSIM ``Trajectory`` format, 8 poses at 0.5 s).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.contract import N_POSES, POSE_DIM
from scenes.atomic import read_npz, str_array, write_npz
from scenes.vehicle import STATE_DIM

FORMAT_VERSION = "drivever-metric-cache/1"

POLYGON_TYPES = ("roadblock", "lane", "lane_connector", "intersection", "carpark_area", "drivable_area")
AGENT_TYPES = ("vehicle", "pedestrian", "bicycle")
STATIC_TYPES = ("traffic_cone", "barrier", "czone_sign", "generic_object")
OBJECT_TYPES = AGENT_TYPES + STATIC_TYPES
SCENE_TYPES = ("original", "synthetic")

OBSERVATION_DT_S = 0.1  # [s] step of the observation and of the simulation
NUM_OBSERVATION_STEPS = 51  # t = 0 .. 5.0 s (v1 TTC looks up to step 49)
PDM_CLOSED_STEPS = 51  # PDM-Closed reference poses, t = 0 .. 5.0 s


def _finite(name: str, a: np.ndarray) -> None:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")


def _shape(name: str, a: np.ndarray, shape: tuple) -> None:
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise ValueError(f"{name} has shape {a.shape}, expected {tuple('*' if s is None else s for s in shape)}")


@dataclass(frozen=True)
class MapPolygon:
    """One typed map polygon (global frame, ring not repeated)."""

    id: str
    type: str
    polygon: np.ndarray  # (K, 2) float64 [m]

    def __post_init__(self) -> None:
        if self.type not in POLYGON_TYPES:
            raise ValueError(f"map polygon {self.id!r} has type {self.type!r}, expected one of {POLYGON_TYPES}")
        poly = np.asarray(self.polygon, dtype=np.float64)
        _shape(f"polygon {self.id!r}", poly, (None, 2))
        if len(poly) < 3:
            raise ValueError(f"polygon {self.id!r} has {len(poly)} vertices, expected at least 3")
        _finite(f"polygon {self.id!r}", poly)
        object.__setattr__(self, "polygon", poly)


@dataclass(frozen=True)
class Observation:
    """Object boxes at 10 Hz from t0 (step k at t0 + 0.1 k s); one column per track.

    Absent entries (the track is not observed at that step) have ``present == False`` and NaN values.
    ``x, y`` is the box centre, ``heading`` its yaw, ``vx, vy`` its global velocity.
    """

    tokens: tuple[str, ...]  # (M,) track tokens
    types: tuple[str, ...]  # (M,) one of OBJECT_TYPES
    length: np.ndarray  # (M,) [m] along heading
    width: np.ndarray  # (M,) [m]
    height: np.ndarray  # (M,) [m]
    present: np.ndarray  # (S, M) bool
    x: np.ndarray  # (S, M) [m]
    y: np.ndarray  # (S, M) [m]
    heading: np.ndarray  # (S, M) [rad]
    vx: np.ndarray  # (S, M) [m/s]
    vy: np.ndarray  # (S, M) [m/s]

    def __post_init__(self) -> None:
        m = len(self.tokens)
        if len(self.types) != m:
            raise ValueError(f"observation has {m} tokens but {len(self.types)} types")
        if len(set(self.tokens)) != m:
            raise ValueError("observation track tokens are not unique")
        for t in self.types:
            if t not in OBJECT_TYPES:
                raise ValueError(f"object type {t!r} is not one of {OBJECT_TYPES}")
        for name in ("length", "width", "height"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            _shape(name, a, (m,))
            _finite(name, a)
            object.__setattr__(self, name, a)
        present = np.asarray(self.present, dtype=bool)
        _shape("present", present, (None, m))
        object.__setattr__(self, "present", present)
        for name in ("x", "y", "heading", "vx", "vy"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            _shape(name, a, present.shape)
            _finite(f"observation {name} where present", a[present])
            object.__setattr__(self, name, a)

    @property
    def num_steps(self) -> int:
        return self.present.shape[0]

    @property
    def num_tracks(self) -> int:
        return len(self.tokens)

    def first_index(self) -> np.ndarray:
        """(M,) step of each track's first appearance (-1 if never present)."""
        any_present = self.present.any(axis=0)
        return np.where(any_present, self.present.argmax(axis=0), -1)

    @staticmethod
    def empty(num_steps: int = NUM_OBSERVATION_STEPS) -> "Observation":
        z = np.zeros((num_steps, 0))
        return Observation((), (), np.zeros(0), np.zeros(0), np.zeros(0), z.astype(bool), z, z, z, z, z)


@dataclass(frozen=True)
class PastTrajectory:
    """Logged human ego states before t0 (frames at -1.5, -1.0, -0.5 s), for v2 history comfort."""

    times_s: np.ndarray  # (P,) seconds relative to t0, increasing, < 0
    states: np.ndarray  # (P, 11) StateIndex layout: global rear-axle pose, ego-frame vx, vy, ax, ay

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=np.float64)
        s = np.asarray(self.states, dtype=np.float64)
        _shape("past times", t, (None,))
        _shape("past states", s, (len(t), STATE_DIM))
        _finite("past times", t)
        _finite("past states", s)
        if len(t) and (np.any(np.diff(t) <= 0) or t[-1] >= 0):
            raise ValueError(f"past times must be strictly increasing and negative, got {t.tolist()}")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "states", s)


@dataclass(frozen=True)
class MetricCache:
    """Everything needed to score trajectories in one scene (see module docstring)."""

    token: str
    log_name: str
    scene_type: str  # "original" or "synthetic" (the v2 human filter runs only on original scenes)
    t0_us: int  # [us] time stamp of the current frame
    ego_state: np.ndarray  # (11,) initial ego state, StateIndex layout
    map_polygons: tuple[MapPolygon, ...]
    route_lane_ids: tuple[str, ...]  # on-route lane / lane-connector ids
    centerline: np.ndarray  # (C, 3) global (x, y, heading) route polyline: EP and LK reference
    observation: Observation  # NUM_OBSERVATION_STEPS steps
    red_lights: tuple[tuple[str, ...], ...]  # per observation step: ids of on-route lane connectors that are red
    pdm_closed_trajectory: np.ndarray | None  # (51, 3) global rear-axle poses at t0 + 0.1 k, or None if not yet run
    human_trajectory: np.ndarray | None  # (8, 3) local poses at 0.5 .. 4.0 s; None for synthetic scenes
    past_trajectory: PastTrajectory | None = None
    previous_token: str | None = None  # the log's previous scene (<= 0.55 s earlier), for v2 EC
    metadata: dict = field(default_factory=dict)  # free-form provenance (map name, seed, world version)

    def __post_init__(self) -> None:
        if self.scene_type not in SCENE_TYPES:
            raise ValueError(f"scene_type {self.scene_type!r} is not one of {SCENE_TYPES}")
        ego = np.asarray(self.ego_state, dtype=np.float64)
        _shape("ego_state", ego, (STATE_DIM,))
        _finite("ego_state", ego)
        object.__setattr__(self, "ego_state", ego)
        object.__setattr__(self, "map_polygons", tuple(self.map_polygons))
        ids = [p.id for p in self.map_polygons]
        if len(set(ids)) != len(ids):
            raise ValueError("map polygon ids are not unique")
        object.__setattr__(self, "route_lane_ids", tuple(str(i) for i in self.route_lane_ids))
        c = np.asarray(self.centerline, dtype=np.float64)
        _shape("centerline", c, (None, 3))
        if len(c) < 2:
            raise ValueError(f"centerline has {len(c)} points, expected at least 2")
        _finite("centerline", c)
        object.__setattr__(self, "centerline", c)
        if len(self.red_lights) != self.observation.num_steps:
            raise ValueError(
                f"red_lights has {len(self.red_lights)} steps, observation has {self.observation.num_steps}"
            )
        object.__setattr__(self, "red_lights", tuple(tuple(str(i) for i in step) for step in self.red_lights))
        known = set(ids)
        for step in self.red_lights:
            for rid in step:
                if rid not in known:
                    raise ValueError(f"red light {rid!r} is not a map polygon id")
        if self.pdm_closed_trajectory is not None:
            p = np.asarray(self.pdm_closed_trajectory, dtype=np.float64)
            _shape("pdm_closed_trajectory", p, (PDM_CLOSED_STEPS, 3))
            _finite("pdm_closed_trajectory", p)
            object.__setattr__(self, "pdm_closed_trajectory", p)
        if self.human_trajectory is not None:
            h = np.asarray(self.human_trajectory, dtype=np.float64)
            _shape("human_trajectory", h, (N_POSES, POSE_DIM))
            _finite("human_trajectory", h)
            object.__setattr__(self, "human_trajectory", h)

    def polygons_of_type(self, *types: str) -> list[MapPolygon]:
        return [p for p in self.map_polygons if p.type in types]

    def polygon_by_id(self, poly_id: str) -> MapPolygon:
        for p in self.map_polygons:
            if p.id == poly_id:
                return p
        raise KeyError(f"no map polygon with id {poly_id!r}")


# ----------------------------------------------------------------------------------------------- I/O


def cache_path(root: str | os.PathLike, log_name: str, token: str) -> Path:
    """Where the metric cache of one scene lives under a data root."""
    return Path(root) / "metric_cache" / log_name / f"{token}.npz"


def save_metric_cache(cache: MetricCache, path: str | os.PathLike) -> Path:
    """Write atomically (temp file in the same folder, then rename): an interruption never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    obs = cache.observation
    polys = cache.map_polygons
    offsets = np.cumsum([0] + [len(p.polygon) for p in polys]).astype(np.int64)
    vertices = np.concatenate([p.polygon for p in polys]) if polys else np.zeros((0, 2))
    red_step = [k for k, step in enumerate(cache.red_lights) for _ in step]
    red_ids = [rid for step in cache.red_lights for rid in step]
    meta = {
        "format": FORMAT_VERSION,
        "token": cache.token,
        "log_name": cache.log_name,
        "scene_type": cache.scene_type,
        "t0_us": int(cache.t0_us),
        "previous_token": cache.previous_token,
        "has_pdm_closed": cache.pdm_closed_trajectory is not None,
        "has_human": cache.human_trajectory is not None,
        "has_past": cache.past_trajectory is not None,
        "metadata": cache.metadata,
    }
    arrays = {
        "ego_state": cache.ego_state,
        "poly_ids": str_array(p.id for p in polys),
        "poly_types": str_array(p.type for p in polys),
        "poly_offsets": offsets,
        "poly_vertices": vertices,
        "route_lane_ids": str_array(cache.route_lane_ids),
        "centerline": cache.centerline,
        "obs_tokens": str_array(obs.tokens),
        "obs_types": str_array(obs.types),
        "obs_length": obs.length,
        "obs_width": obs.width,
        "obs_height": obs.height,
        "obs_present": obs.present,
        "obs_x": obs.x,
        "obs_y": obs.y,
        "obs_heading": obs.heading,
        "obs_vx": obs.vx,
        "obs_vy": obs.vy,
        "red_step": np.asarray(red_step, dtype=np.int64),
        "red_ids": str_array(red_ids),
        "num_steps": np.asarray(obs.num_steps, dtype=np.int64),
    }
    if cache.pdm_closed_trajectory is not None:
        arrays["pdm_closed_trajectory"] = cache.pdm_closed_trajectory
    if cache.human_trajectory is not None:
        arrays["human_trajectory"] = cache.human_trajectory
    if cache.past_trajectory is not None:
        arrays["past_times_s"] = cache.past_trajectory.times_s
        arrays["past_states"] = cache.past_trajectory.states
    return write_npz(path, arrays, meta)


def load_metric_cache(path: str | os.PathLike) -> MetricCache:
    """Read a metric cache file; a missing, corrupt or foreign file raises an error naming it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"metric cache file not found: {path}")
    a, meta = read_npz(path)
    if meta.get("format") != FORMAT_VERSION:
        raise ValueError(f"{path} has format {meta.get('format')!r}, expected {FORMAT_VERSION!r}")
    try:
        off = a["poly_offsets"]
        polys = tuple(
            MapPolygon(str(i), str(t), a["poly_vertices"][off[j] : off[j + 1]])
            for j, (i, t) in enumerate(zip(a["poly_ids"], a["poly_types"]))
        )
        obs = Observation(
            tokens=tuple(str(t) for t in a["obs_tokens"]),
            types=tuple(str(t) for t in a["obs_types"]),
            length=a["obs_length"],
            width=a["obs_width"],
            height=a["obs_height"],
            present=a["obs_present"],
            x=a["obs_x"],
            y=a["obs_y"],
            heading=a["obs_heading"],
            vx=a["obs_vx"],
            vy=a["obs_vy"],
        )
        red: list[list[str]] = [[] for _ in range(int(a["num_steps"]))]
        for k, rid in zip(a["red_step"], a["red_ids"]):
            red[int(k)].append(str(rid))
        past = PastTrajectory(a["past_times_s"], a["past_states"]) if meta["has_past"] else None
        return MetricCache(
            token=meta["token"],
            log_name=meta["log_name"],
            scene_type=meta["scene_type"],
            t0_us=int(meta["t0_us"]),
            ego_state=a["ego_state"],
            map_polygons=polys,
            route_lane_ids=tuple(str(i) for i in a["route_lane_ids"]),
            centerline=a["centerline"],
            observation=obs,
            red_lights=tuple(tuple(s) for s in red),
            pdm_closed_trajectory=a["pdm_closed_trajectory"] if meta["has_pdm_closed"] else None,
            human_trajectory=a["human_trajectory"] if meta["has_human"] else None,
            past_trajectory=past,
            previous_token=meta["previous_token"],
            metadata=meta["metadata"],
        )
    except KeyError as e:
        raise ValueError(f"metric cache file {path} lacks field {e}") from e
