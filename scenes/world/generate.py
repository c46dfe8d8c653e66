"""Generate a split of the synthetic world: NAVSIM logs, camera images, maps and per-scene metric caches.

The stage `drivever world` (stages/world.py) calls `generate_split` with the scorer's PDM-Closed reference as
`finalize_cache` and then writes the split's scene filter; without them the caches cannot be scored.

Layout under `out_dir`: `navsim_logs/<split>/<log>.pkl`, `sensor_blobs/<split>/<log>/CAM_*/<token>.jpg`,
`maps/<map>.json`, `metric_cache/<log>/<token>.npz`. Every log is drawn from its own generator seeded by
(seed, log index, split), nothing depends on time or on the worker count, so the same arguments always
write the same bytes. Log names carry the split and the seed, so different splits never share a log.
"""
from __future__ import annotations

import json
import os
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from parallel import Parallel, map_logs
from scenes.atomic import atomic_write_bytes
from scenes.dataclasses import COMMAND_NAMES, SceneFilter, command_index
from scenes.loader import SceneLoader
from scenes.metric_cache import MetricCache, cache_path, save_metric_cache
from scenes.navsim_io import log_path, write_log
from scenes.render.cameras import default_rig
from scenes.world.actors import token_hex
from scenes.world.episode import STEPS_PER_FRAME, run_episode
from scenes.world.log_writer import build_frames, write_images
from scenes.world.metric_cache_builder import build_metric_cache, previous_scene_token
from scenes.world.road_map import RoadMap, map_path
from scenes.world.scenarios import SCENARIOS, pick_scenario, setup_episode
from scenes.world.traffic import DT_S

WORLD_VERSION = "drivever-world/1"
T0_BASE_US = 1_600_000_000_000_000  # [us] first log's start (2020-09-13); logs are 1000 s apart


@dataclass(frozen=True)
class WorldConfig:
    """What the generated logs look like (image size is an argument of `generate_split`)."""

    min_frames: int = 20  # frames per log, drawn uniformly from [min_frames, max_frames] (2 Hz)
    max_frames: int = 40
    warmup_s: float = 2.0  # [s] simulated before the first frame (traffic settles, history for dynamics)
    traffic_density: float = 1.0  # vehicles per 100 m of lane at the start
    inflow_per_s: float = 0.08  # [1/s] new vehicles per entry lane
    pedestrian_density: float = 1.0  # scale of walkway / crosswalk pedestrians
    no_route_fraction: float = 0.08  # logs whose frames all have an empty `roadblock_ids`
    route_dropout_fraction: float = 0.15  # logs with 1-3 consecutive frames without a route
    scenario_weights: tuple[tuple[str, float], ...] | None = None  # None: the weights in scenarios.SCENARIOS
    render: bool = True  # write camera images

    def __post_init__(self) -> None:
        if not 14 <= self.min_frames <= self.max_frames:
            raise ValueError(f"need 14 <= min_frames <= max_frames (a scene has 14 frames), got "
                             f"{self.min_frames}, {self.max_frames}")
        if self.warmup_s < 0.2:
            raise ValueError(f"warmup_s must be >= 0.2 s, got {self.warmup_s}")
        for name in ("traffic_density", "inflow_per_s", "pedestrian_density"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("no_route_fraction", "route_dropout_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.scenario_weights is not None:
            unknown = [n for n, _ in self.scenario_weights if n not in SCENARIOS]
            if unknown or not any(w > 0 for _, w in self.scenario_weights):
                raise ValueError(f"scenario_weights need positive weights over {tuple(SCENARIOS)}, got "
                                 f"{self.scenario_weights}")

    @staticmethod
    def tiny() -> "WorldConfig":
        """Short logs with light traffic: a 2-log split in a few seconds (tests, CI)."""
        return WorldConfig(min_frames=15, max_frames=16, traffic_density=0.4, pedestrian_density=0.5)


DEFAULT_IMAGE_SIZE = (640, 360)  # (W, H) [px] of each camera: NAVSIM's 1920x1080 / 3


def log_name_of(split: str, seed: int, index: int) -> str:
    return f"synth_{split}_s{seed}_{index:05d}"


def log_generator(split: str, seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), zlib.crc32(split.encode())]))


def _route_mask(rng: np.random.Generator, n: int, config: WorldConfig) -> tuple[list[bool], str]:
    if rng.random() < config.no_route_fraction:
        return [False] * n, "none"
    if rng.random() < config.route_dropout_fraction:
        k = int(rng.integers(1, 4))
        f0 = int(rng.integers(0, n - k + 1))
        return [not (f0 <= f < f0 + k) for f in range(n)], "dropout"
    return [True] * n, "full"


def generate_log(out_dir: str | os.PathLike, split: str, seed: int, index: int, image_size=DEFAULT_IMAGE_SIZE,
                 config: WorldConfig = WorldConfig(), finalize_cache: Callable | None = None) -> dict:
    """Simulate, write and cache one log; returns its statistics."""
    out_dir = Path(out_dir)
    t_start = time.perf_counter()
    rng = log_generator(split, seed, index)
    key = (split, int(seed), int(index))
    log_name = log_name_of(split, seed, index)
    weights = dict(config.scenario_weights) if config.scenario_weights is not None else None
    scenario = pick_scenario(rng, weights)
    kinds = SCENARIOS[scenario][1]
    layout_kind = kinds[int(rng.integers(len(kinds)))]
    map_name = f"synth-{layout_kind}-{token_hex(key, 'map')[:10]}"
    num_frames = int(rng.integers(config.min_frames, config.max_frames + 1))
    warmup_steps = max(2, int(round(config.warmup_s / DT_S)))
    duration_s = warmup_steps * DT_S + (num_frames - 1) * STEPS_PER_FRAME * DT_S
    seed_info = {"world_seed": int(seed), "log_index": int(index), "split": split, "world_version": WORLD_VERSION}
    setup = setup_episode(scenario, layout_kind, rng, map_name, key, duration_s, warmup_steps * DT_S,
                          config.traffic_density, config.pedestrian_density, seed_info)
    record = run_episode(setup, num_frames, warmup_steps, rng, key, config.inflow_per_s)
    mask, route_kind = _route_mask(rng, num_frames, config)
    rig = default_rig(*image_size)
    frames = build_frames(record, log_name, key, mask, T0_BASE_US + index * 1_000_000_000, rig)
    setup.layout.map.save(out_dir)
    write_log(out_dir, split, log_name, frames)
    t_sim = time.perf_counter()
    images = write_images(record, frames, out_dir, split, rig) if config.render else 0
    t_render = time.perf_counter()

    road_map = RoadMap.load(out_dir, map_name)  # caches are built from what was written, like NAVSIM's caching
    loader = SceneLoader(out_dir, split, SceneFilter(frame_interval=1, log_names=(log_name,)))
    tokens = set(loader.tokens)
    cache_meta = {"world_seed": int(seed), "log_index": int(index), "scenario": scenario, "layout": layout_kind,
                  "world_version": WORLD_VERSION}
    cache_bytes, scene_commands = 0, []
    for token in loader.tokens:
        scene = loader.get_scene(token)
        cache = build_metric_cache(scene, road_map, previous_scene_token(scene, tokens), cache_meta)
        if finalize_cache is not None:
            cache = finalize_cache(cache)
            if not isinstance(cache, MetricCache):
                raise TypeError(f"finalize_cache returned {type(cache).__name__}, expected a MetricCache")
        p = save_metric_cache(cache, cache_path(out_dir, log_name, token))
        cache_bytes += p.stat().st_size
        scene_commands.append(command_index(scene.current_frame.ego_status.driving_command))
    t_cache = time.perf_counter()

    jpg_bytes = sum(
        (out_dir / "sensor_blobs" / split / c["data_path"]).stat().st_size
        for d in frames for c in d["cams"].values() if c["data_path"] is not None
    ) if config.render else 0
    return {
        "log_name": log_name,
        "scenario": scenario,
        "layout": layout_kind,
        "map_name": map_name,
        "route": route_kind,
        "num_frames": num_frames,
        "num_scenes": len(tokens),
        "num_images": images,
        "frame_commands": [command_index(d["driving_command"]) for d in frames],
        "scene_commands": scene_commands,
        "frame_speeds": [float(d["ego_dynamic_state"][0]) for d in frames],
        "min_accel": float(record.dynamics[:, 2].min()),
        "max_abs_lat_accel": float(np.abs(record.dynamics[:, 3]).max()),
        "collisions": record.collisions,
        "lane_changes": setup.ego.lane_changes,
        "notes": setup.notes,
        "bytes": {"pkl": log_path(out_dir, split, log_name).stat().st_size, "jpg": int(jpg_bytes),
                  "npz": int(cache_bytes), "map": map_path(out_dir, map_name).stat().st_size},
        "seconds": {"simulate_and_write": t_sim - t_start, "render": t_render - t_sim, "cache": t_cache - t_render},
    }


def done_path(out_dir: str | os.PathLike, split: str, log_name: str) -> Path:
    """A finished log's record (its statistics without timings), written last: a rerun skips the log."""
    return Path(out_dir) / "world_state" / split / f"{log_name}.json"


def _log_fingerprint(job: tuple) -> dict:
    _, split, seed, index, size, config, finalize_cache = job
    hook = None if finalize_cache is None else f"{finalize_cache.__module__}.{finalize_cache.__qualname__}"
    return {"world_version": WORLD_VERSION, "split": split, "seed": seed, "log_index": index,
            "image_size": list(size), "config": asdict(config), "finalize_cache": hook}


def _finished(job: tuple) -> dict | None:
    """The recorded statistics of a log this job already wrote (same arguments), else None."""
    path = done_path(job[0], job[1], log_name_of(job[1], job[2], job[3]))
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if rec.get("fingerprint") != json.loads(json.dumps(_log_fingerprint(job))):
        return None
    return dict(rec["stats"], seconds=dict.fromkeys(("simulate_and_write", "render", "cache"), 0.0))


def _work(job: tuple) -> dict:
    """One log: generate it, then record it as done (atomically, deterministic bytes)."""
    stats = generate_log(*job)
    record = {"fingerprint": _log_fingerprint(job), "stats": {k: v for k, v in stats.items() if k != "seconds"}}
    atomic_write_bytes(done_path(job[0], job[1], stats["log_name"]),
                       json.dumps(record, indent=1, sort_keys=True).encode())
    return stats


def generate_split(out_dir: str | os.PathLike, split: str, num_logs: int, seed: int, image_size=DEFAULT_IMAGE_SIZE,
                   workers: int = 1, progress: bool = True, finalize_cache: Callable | None = None,
                   config: WorldConfig | None = None, parallel: Parallel | None = None) -> dict:
    """Write `num_logs` logs of `split` under `out_dir`; returns a summary (per-log stats plus totals).

    Logs already written by an earlier call with the same arguments are skipped (their timings count as 0).
    parallel: the backend (default: local processes, `workers` of them); the bytes do not depend on it.
    """
    config = config or WorldConfig()
    if num_logs < 1:
        raise ValueError(f"num_logs must be >= 1, got {num_logs}")
    parallel = parallel or Parallel(workers=workers)
    w, h = (int(v) for v in image_size)
    jobs = [(os.path.abspath(out_dir), split, int(seed), i, (w, h), config, finalize_cache) for i in range(num_logs)]
    t0 = time.perf_counter()
    logs = [_finished(job) for job in jobs]
    todo = [i for i, stats in enumerate(logs) if stats is None]
    results = map_logs(_work, [jobs[i] for i in todo], [log_name_of(split, seed, i) for i in todo], parallel,
                       desc=f"world {split}", progress=progress)
    for i, stats in zip(todo, results):
        logs[i] = stats
    return summarize(logs, time.perf_counter() - t0, split=split, seed=seed, image_size=(w, h),
                     workers=parallel.workers, backend=parallel.backend, resumed_logs=num_logs - len(todo),
                     config=config)


def summarize(logs: list[dict], wall_s: float, **info) -> dict:
    frames = sum(l["num_frames"] for l in logs)
    scenes = sum(l["num_scenes"] for l in logs)
    images = sum(l["num_images"] for l in logs)
    speeds = np.array([v for l in logs for v in l["frame_speeds"]])
    bytes_total = {k: sum(l["bytes"][k] for l in logs) for k in ("pkl", "jpg", "npz", "map")}
    secs = {k: sum(l["seconds"][k] for l in logs) for k in ("simulate_and_write", "render", "cache")}

    def counts(values, names=None):
        out = {}
        for v in values:
            k = names[v] if names else v
            out[k] = out.get(k, 0) + 1
        return dict(sorted(out.items()))

    config = info.pop("config")
    return {
        **info,
        "config": asdict(config),
        "num_logs": len(logs),
        "num_frames": frames,
        "num_scenes": scenes,
        "num_images": images,
        "wall_s": wall_s,
        "seconds_per_log": wall_s / max(len(logs), 1),
        "cpu_seconds": secs,
        "seconds_per_rendered_frame": secs["render"] / max(frames, 1) if images else None,
        "bytes": bytes_total,
        "bytes_per_scene": (bytes_total["pkl"] + bytes_total["jpg"] + bytes_total["npz"]) / max(scenes, 1),
        "scenario_logs": counts(l["scenario"] for l in logs),
        "scenario_scenes": {k: sum(l["num_scenes"] for l in logs if l["scenario"] == k)
                            for k in sorted({l["scenario"] for l in logs})},
        "layouts": counts(l["layout"] for l in logs),
        "routes": counts(l["route"] for l in logs),
        "frame_commands": counts((c for l in logs for c in l["frame_commands"]), COMMAND_NAMES),
        "scene_commands": counts((c for l in logs for c in l["scene_commands"]), COMMAND_NAMES),
        "speed_quantiles_mps": {f"q{int(q * 100):02d}": float(np.quantile(speeds, q))
                                for q in (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)} if len(speeds) else {},
        "stopped_frame_share": float(np.mean(speeds < 0.3)) if len(speeds) else 0.0,
        "hard_brake_logs": sum(l["min_accel"] < -3.0 for l in logs),
        "collisions": sum(l["collisions"] for l in logs),
        "lane_changes": sum(l["lane_changes"] for l in logs),
        "logs": logs,
    }
