"""Plans of the benchmark's base planners on a split, one `PLANS.npz` each (the format `drivever score` reads).

constant-velocity, ego-mlp and mini-drivor go through `models.planners.plan_split` (what `drivever plan` runs);
PDM-Closed (privileged: it reads the map and the objects) and the human come from the metric cache, as the
built-in agents of `drivever score` do.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from scenes.plans import read_plans, write_plans


def plan_all(data_root, split: str, checkpoints: dict, out_dir, progress: bool = False,
             scene_filter: str = "all", blind: dict | None = None,
             agents: tuple[str, ...] = ("pdm-closed", "human")) -> dict:
    """Write out_dir/<planner>.npz for every planner on the split's (filtered) scenes; {planner: {"scenes", "seconds"}}.

    blind: {name: planner in `checkpoints`}: that planner again, fed blank cameras, written as `name`.
    agents: the metric cache's reference agents written beside them."""
    from models.planners import plan_split
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.metric_cache import cache_path, load_metric_cache
    from scoring.split_scoring import agent_trajectory

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    info = {}
    from scenes.scene_filters import resolve_scene_filter

    kept = resolve_scene_filter(data_root, split, scene_filter).tokens
    loader = SceneLoader(data_root, split, SceneFilter(frame_interval=1, tokens=kept))
    tokens = list(loader.tokens)
    runs = [(n, n, False) for n in ("constant-velocity", *checkpoints)] + [(n, p, True) for n, p in (blind or {}).items()]
    for name, planner, blank in runs:
        t0 = time.perf_counter()
        src = planner if planner == "constant-velocity" else checkpoints[planner]
        toks, traj = plan_split(src, data_root, split, frame_interval=1, progress=progress, scene_tokens=kept,
                                blank_cameras=blank)
        if list(map(str, toks)) != tokens:
            raise ValueError(f"{name}: planned tokens differ from the split's scenes")
        write_plans(out_dir / f"{name}.npz", toks, traj)
        info[name] = {"scenes": len(toks), "seconds": time.perf_counter() - t0}
    for agent in agents:
        t0 = time.perf_counter()
        traj = np.zeros((len(tokens), 1, 8, 3), np.float32)
        for i, t in enumerate(tokens):
            cache = load_metric_cache(cache_path(data_root, loader.log_name(t), t))
            traj[i] = agent_trajectory(cache, agent)
        write_plans(out_dir / f"{agent}.npz", tokens, traj)
        info[agent] = {"scenes": len(tokens), "seconds": time.perf_counter() - t0}
    return info


def read_planner_plans(out_dir, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(tokens (S,), trajectories (S, 8, 3)) of one planner's plans (its first candidate)."""
    plans = read_plans(Path(out_dir) / f"{name}.npz")
    return plans.tokens, plans.trajectories[:, 0]
