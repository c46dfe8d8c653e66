"""Loader of the official-result golden sets (``shared/golden/pdms-v1.1``, ``shared/golden/epdms-v2``).

A golden scene becomes an ordinary ``MetricCache`` plus its candidates (name -> 8 x 3 local poses) and the
official expected values, so that it is scored by exactly the same ``score_candidates`` path as any scene.
The schema is described in the two golden READMEs; the set is detected from ``format`` (v1.1) or the v2-only
fields (``scene_type``, ``traffic_lights``).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenes.metric_cache import MapPolygon, MetricCache, Observation, PastTrajectory
from scenes.vehicle import STATE_DIM, StateIndex
from scoring.config import METRIC_V1, METRIC_V2

V1_FORMAT = "pdms-v1.1-golden/1"
GOLDEN_DIR_ENV = "DRIVEVER_GOLDEN_DIR"


def default_golden_root() -> Path:
    """`$DRIVEVER_GOLDEN_DIR`, else `shared/golden` beside the checkout (where the project keeps it)."""
    if GOLDEN_DIR_ENV in os.environ:
        return Path(os.environ[GOLDEN_DIR_ENV])
    return Path(__file__).resolve().parents[2] / "shared" / "golden"


def require_golden_dir(name: str) -> Path:
    """The named shared golden set; a missing set is an error, so tests can never pass without it."""
    path = default_golden_root() / name
    if not any(path.glob("*.json")):
        raise FileNotFoundError(f"golden set {name!r} not found at {path} (set ${GOLDEN_DIR_ENV} to its parent)")
    return path
OBSERVATION_STEPS = {METRIC_V1: 51, METRIC_V2: 41}  # v1.1: 0..5 s; v2: 0..4 s (extend_observation_for_ttc=False)


@dataclass(frozen=True, eq=False)
class GoldenScene:
    """One golden file: the metric cache it describes, its candidates and the official results."""

    path: Path
    scene_id: str
    metric: str
    cache: MetricCache
    candidates: dict[str, np.ndarray]  # name -> (8, 3) local rear-axle poses
    expected: dict[str, dict]  # name -> the file's results[name]
    reference: dict | None  # v1.1 only: the reference proposal's pair-independent values
    raw: dict

    @property
    def names(self) -> list[str]:
        return list(self.candidates)

    def candidate_array(self) -> np.ndarray:
        """(N, 8, 3) candidates in file order."""
        return np.stack([self.candidates[n] for n in self.names])


def detect_metric(data: dict) -> str:
    """Which golden set a parsed file belongs to."""
    fmt = data.get("format")
    if fmt == V1_FORMAT:
        return METRIC_V1
    if fmt is not None:
        raise ValueError(f"unknown golden format {fmt!r}")
    inputs = data.get("inputs", {})
    if "scene_type" in inputs or "traffic_lights" in inputs:
        return METRIC_V2
    raise ValueError("golden file has neither a 'format' field nor the v2 fields 'scene_type' / 'traffic_lights'")


def _observation(tracks: list[dict], num_steps: int) -> Observation:
    M = len(tracks)
    present = np.zeros((num_steps, M), dtype=bool)
    cols = {k: np.full((num_steps, M), np.nan) for k in ("x", "y", "heading", "vx", "vy")}
    for j, tr in enumerate(tracks):
        steps = np.rint(np.asarray(tr["t"], dtype=np.float64) / 0.1).astype(np.int64)
        if np.any(steps < 0) or np.any(steps >= num_steps):
            raise ValueError(f"track {tr['track_token']!r} has times outside 0 .. {(num_steps - 1) / 10} s")
        present[steps, j] = True
        for k in cols:
            cols[k][steps, j] = np.asarray(tr[k], dtype=np.float64)
    return Observation(
        tokens=tuple(tr["track_token"] for tr in tracks),
        types=tuple(tr["type"] for tr in tracks),
        length=np.array([tr["length"] for tr in tracks], dtype=np.float64),
        width=np.array([tr["width"] for tr in tracks], dtype=np.float64),
        height=np.array([tr["height"] for tr in tracks], dtype=np.float64),
        present=present,
        **cols,
    )


def _ego_state(ego: dict) -> np.ndarray:
    s = np.zeros(STATE_DIM)
    s[StateIndex.X], s[StateIndex.Y], s[StateIndex.HEADING] = ego["x"], ego["y"], ego["heading"]
    s[StateIndex.VELOCITY_X], s[StateIndex.VELOCITY_Y] = ego["vx"], ego["vy"]
    s[StateIndex.ACCELERATION_X], s[StateIndex.ACCELERATION_Y] = ego["ax"], ego["ay"]
    return s


def _past(past: dict | None) -> PastTrajectory | None:
    if not past:
        return None
    n = len(past["t"])
    states = np.zeros((n, STATE_DIM))
    for col, key in ((StateIndex.X, "x"), (StateIndex.Y, "y"), (StateIndex.HEADING, "heading"),
                     (StateIndex.VELOCITY_X, "vx"), (StateIndex.VELOCITY_Y, "vy"),
                     (StateIndex.ACCELERATION_X, "ax"), (StateIndex.ACCELERATION_Y, "ay")):
        states[:, col] = past[key]
    return PastTrajectory(np.asarray(past["t"], dtype=np.float64), states)


def load_golden(path: str | Path) -> GoldenScene:
    """Parse one golden JSON file into a ``GoldenScene``."""
    path = Path(path)
    data = json.loads(path.read_text())
    metric = detect_metric(data)
    inp = data["inputs"]
    num_steps = OBSERVATION_STEPS[metric]
    ref = inp["reference_trajectory"]
    pdm_closed = np.stack([ref["x"], ref["y"], ref["heading"]], axis=1).astype(np.float64)
    if metric == METRIC_V2:
        red = tuple(tuple(str(r["lane_connector_id"]) for r in step) for step in inp["red_light_polygons"])
        if len(red) != num_steps:
            raise ValueError(f"{path}: red_light_polygons has {len(red)} steps, expected {num_steps}")
        human = inp.get("human_trajectory")
        scene_type = inp["scene_type"]
    else:
        red = tuple(() for _ in range(num_steps))
        human, scene_type = None, "original"  # v1.1 has no human filter; the field is unused
    cache = MetricCache(
        token=data["scene_id"],
        log_name=f"golden-{metric}",
        scene_type=scene_type,
        t0_us=int(inp["t0_us"]),
        ego_state=_ego_state(inp["ego"]),
        map_polygons=tuple(MapPolygon(str(m["id"]), m["type"], np.asarray(m["polygon"], dtype=np.float64))
                           for m in inp["map"]),
        route_lane_ids=tuple(str(i) for i in inp["route_lane_ids"]),
        centerline=np.asarray(inp["centerline"], dtype=np.float64),
        observation=_observation(inp["tracks"], num_steps),
        red_lights=red,
        pdm_closed_trajectory=pdm_closed,
        human_trajectory=None if human is None else np.asarray(human, dtype=np.float64),
        past_trajectory=_past(inp.get("past_trajectory")),
        metadata={"source": str(path), "metric": metric},
    )
    candidates = {name: np.asarray(p, dtype=np.float64) for name, p in inp["candidates"].items()}
    return GoldenScene(path, data["scene_id"], metric, cache, candidates, data["results"], data.get("reference"), data)


def load_golden_dir(directory: str | Path) -> list[GoldenScene]:
    """All ``*.json`` scenes of a golden directory, sorted by file name."""
    directory = Path(directory)
    files = sorted(directory.glob("*.json"))
    if not files:
        raise FileNotFoundError(f"no golden *.json files in {directory}")
    return [load_golden(f) for f in files]
