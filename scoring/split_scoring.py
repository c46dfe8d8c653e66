"""Score candidates (or a built-in agent) in every scene of a split, write a CSV, summarise (`drivever score`:
stages/score.py).

Aggregation follows NAVSIM (navsim-reference.md 2.11): the split score is the mean of per-scene scores; a scene
that cannot be scored becomes a NaN row that is excluded from the mean and counted. For EPDMS, each scene's
two-frame extended comfort (EC) compares its plan with the plan of the log's previous scene when that scene is
scored too (one-stage protocol, 3.4); otherwise EC is NaN and dropped from the weights.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import os
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from parallel import Parallel, map_logs
from runtime.contract import N_POSES
from scenes.atomic import atomic_open, atomic_write_bytes
from scenes.dataclasses import global_to_local
from scenes.metric_cache import MetricCache, cache_path, load_metric_cache
from scenes.plans import read_plans
from scenes.vehicle import StateIndex
from scoring.config import METRIC_V1, METRIC_V2, ExtendedComfortConfig, config_for

BUILTIN_AGENTS = ("human", "constant-velocity", "pdm-closed")
METRIC_NAMES = {"pdms": METRIC_V1, "epdms": METRIC_V2}


def constant_velocity_trajectory(cache: MetricCache) -> np.ndarray:
    """NAVSIM's constant-velocity agent: straight ahead at the current speed, 8 poses at 0.5 s."""
    speed = float(np.hypot(cache.ego_state[StateIndex.VELOCITY_X], cache.ego_state[StateIndex.VELOCITY_Y]))
    t = 0.5 * np.arange(1, N_POSES + 1)
    return np.stack([speed * t, np.zeros(N_POSES), np.zeros(N_POSES)], axis=-1)


def agent_trajectory(cache: MetricCache, agent: str) -> np.ndarray:
    """(1, 8, 3) local trajectory of a built-in agent."""
    if agent == "human":
        if cache.human_trajectory is None:
            raise ValueError(f"scene {cache.token} has no human trajectory")
        return cache.human_trajectory[None]
    if agent == "constant-velocity":
        return constant_velocity_trajectory(cache)[None]
    if agent == "pdm-closed":
        if cache.pdm_closed_trajectory is None:
            raise ValueError(f"scene {cache.token} has no PDM-Closed trajectory")
        return global_to_local(cache.pdm_closed_trajectory[5:41:5], cache.ego_state[:3])[None]
    raise ValueError(f"unknown agent {agent!r}, expected one of {BUILTIN_AGENTS} or an .npz file")


@dataclass(frozen=True)
class _Job:
    data_root: str
    log_name: str
    tokens: tuple[str, ...]
    metric: str
    agent: str | None
    trajectories: dict | None


class PlanChain:
    """The previous-scene plans EPDMS's extended comfort (EC) compares with, while a log is scored in time order.

    A scene's EC sees its predecessor's simulated candidates when the predecessor was scored, has as many
    candidates, and lies less than `ExtendedComfortConfig.max_frame_gap_s` before it; otherwise EC is NaN.
    """

    def __init__(self, config: ExtendedComfortConfig | None = None):
        self.max_gap_s = (config or config_for(METRIC_V2).extended_comfort).max_frame_gap_s
        self._states: dict[str, tuple[int, np.ndarray]] = {}  # token -> (t0_us, simulated candidate states)

    def previous(self, cache: MetricCache, n_candidates: int) -> dict:
        """`score_candidates` keyword arguments for this scene: previous_states and previous_gap_s, or none."""
        if cache.previous_token not in self._states:
            return {}
        t_prev, states = self._states[cache.previous_token]
        gap = (cache.t0_us - t_prev) * 1e-6
        if len(states) != n_candidates or not 0.0 < gap < self.max_gap_s:
            return {}
        return {"previous_states": states, "previous_gap_s": gap}

    def record(self, token: str, cache: MetricCache, states: np.ndarray | None) -> None:
        if states is not None:
            self._states[token] = (cache.t0_us, states)


def load_log_caches(data_root: str | os.PathLike, log_name: str, tokens) -> tuple[list, list[int]]:
    """Metric caches of one log's scenes (an exception in place of a missing or corrupt one) and the indices in
    time order, so EPDMS's EC can see the previous scene's plan."""
    caches = []
    for token in tokens:
        try:
            caches.append(load_metric_cache(cache_path(data_root, log_name, token)))
        except (ValueError, FileNotFoundError) as e:
            caches.append(e)
    order = sorted(range(len(caches)), key=lambda i: caches[i].t0_us if isinstance(caches[i], MetricCache) else 0)
    return caches, order


def _score_log(job: _Job) -> list[dict]:
    """Score the scenes of one log in time order (so EC can see the previous scene's plan)."""
    from scoring.pdm_score import score_candidates

    caches, order = load_log_caches(job.data_root, job.log_name, job.tokens)
    chain = PlanChain()
    rows = []
    for i in order:
        token, cache = job.tokens[i], caches[i]
        try:
            if isinstance(cache, Exception):
                raise cache
            cand = agent_trajectory(cache, job.agent) if job.agent else job.trajectories[token]
            previous = chain.previous(cache, len(cand)) if job.metric == METRIC_V2 else {}
            result = score_candidates(cache, cand, job.metric, **previous, keep_states=job.metric == METRIC_V2)
            chain.record(token, cache, result.candidate_states)
            for row in result.to_rows(token=token):
                row["log_name"] = job.log_name
                row["error"] = ""
                rows.append(row)
        except (ValueError, FileNotFoundError) as e:
            rows.append({"metric": job.metric, "token": token, "log_name": job.log_name, "candidate": "",
                         "score": math.nan, "error": f"{type(e).__name__}: {e}"})
    return rows


def parts_dir(out: str | os.PathLike) -> Path:
    """Where `drivever score --out OUT` keeps each finished log's rows until OUT is written (`OUT.parts/`)."""
    return Path(str(out) + ".parts")


def _score_log_kept(args: tuple) -> list[dict]:
    """Score one log and keep its rows in a part file (atomically), so an interrupted run can skip it."""
    job, part_path, key = args
    rows = _score_log(job)
    atomic_write_bytes(part_path, json.dumps({"key": key, "rows": rows}).encode())
    return rows


def _kept_rows(part_path: Path, key: dict) -> list[dict] | None:
    try:
        part = json.loads(part_path.read_text())
    except (OSError, ValueError):
        return None
    return part["rows"] if part.get("key") == key else None


def score_split(data_root: str | os.PathLike, split: str, trajectories: str, metric: str = "pdms",
                workers: int = 1, progress: bool = True, frame_interval: int = 1,
                parallel: Parallel | None = None, scene_tokens: tuple[str, ...] | None = None,
                resume_dir: str | os.PathLike | None = None) -> list[dict]:
    """One row per (token, candidate) for every scene of the split (windows every `frame_interval` frames,
    as navtrain/navtest cut them) that has a metric cache, in log order; only `scene_tokens` if given (a scene
    filter's).

    parallel: the backend (default: local processes, `workers` of them); the rows do not depend on it.
    resume_dir: keep each finished log's rows here and reuse those of an earlier call with the same inputs.
    """
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader

    if metric not in METRIC_NAMES:
        raise ValueError(f"metric {metric!r} is not one of {tuple(METRIC_NAMES)}")
    loader = SceneLoader(data_root, split, SceneFilter(frame_interval=frame_interval))
    kept = set(loader.tokens) if scene_tokens is None else set(scene_tokens)
    if trajectories in BUILTIN_AGENTS:
        agent, table = trajectories, None
        tokens = [t for t in loader.tokens if t in kept]
    else:
        agent, table = None, read_plans(trajectories).by_token()
        unknown = sorted(set(table) - set(loader.tokens))
        if unknown:
            raise ValueError(f"{len(unknown)} tokens of {trajectories} are not scenes of {split}, e.g. {unknown[:3]}")
        table = {t: v for t, v in table.items() if t in kept}  # plans of scenes the filter drops are not scored
        tokens = list(table)
    by_log: dict[str, list[str]] = defaultdict(list)
    for t in tokens:
        by_log[loader.log_name(t)].append(t)
    jobs = [
        _Job(os.path.abspath(data_root), log, tuple(ts), METRIC_NAMES[metric], agent,
             {t: table[t] for t in ts} if table is not None else None)
        for log, ts in sorted(by_log.items())
    ]
    parts: list = [None] * len(jobs)
    fn, items = _score_log, list(jobs)
    if resume_dir is not None:
        source = agent or hashlib.sha256(Path(trajectories).read_bytes()).hexdigest()
        keys = [{"data": str(Path(data_root).resolve()), "split": split, "trajectories": source, "metric": metric,
                 "log_name": job.log_name, "tokens": list(job.tokens)} for job in jobs]
        paths = [Path(os.path.abspath(resume_dir)) / f"{job.log_name}.json" for job in jobs]
        parts = [_kept_rows(p, k) for p, k in zip(paths, keys)]
        fn, items = _score_log_kept, [(job, str(p), k) for job, p, k in zip(jobs, paths, keys)]
    todo = [i for i, part in enumerate(parts) if part is None]
    done = map_logs(fn, [items[i] for i in todo], [jobs[i].log_name for i in todo],
                    parallel or Parallel(workers=workers), desc=f"score {split} ({metric})", unit="scene",
                    weights=[len(jobs[i].tokens) for i in todo], progress=progress)
    for i, part in zip(todo, done):
        parts[i] = part
    return [row for part in parts for row in part]


def summarise(rows: list[dict]) -> dict:
    """Mean of per-scene values of every numeric column; failed scenes excluded and counted."""
    ok = [r for r in rows if not r.get("error")]
    failed_tokens = {r["token"] for r in rows if r.get("error")}
    per_scene: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    skip = {"metric", "token", "candidate", "log_name", "error", "overridden"}
    for r in ok:
        for k, v in r.items():
            if k not in skip and isinstance(v, (int, float)) and not k.endswith("_step"):
                per_scene[r["token"]][k].append(float(v))
    columns = sorted({k for s in per_scene.values() for k in s})
    means = {}
    for k in columns:
        vals = [np.mean(s[k]) for s in per_scene.values() if k in s and not np.all(np.isnan(s[k]))]
        means[k] = float(np.mean(vals)) if vals else math.nan
    return {"scenes": len(per_scene), "failed": len(failed_tokens), "rows": len(ok), "mean": means}


def write_csv(rows: list[dict], out: str | os.PathLike) -> Path:
    fields: list[str] = []
    for r in rows:
        fields.extend(k for k in r if k not in fields)
    with atomic_open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    return Path(out)


def format_summary(summary: dict, metric: str) -> str:
    order = ["NC", "DAC", "DDC", "TLC", "TTC", "EP", "C", "LK", "HC", "EC", "score"]
    cols = [c for c in order if c in summary["mean"]]
    head = " ".join(f"{c:>7}" for c in cols)
    vals = " ".join(f"{100 * summary['mean'][c]:7.2f}" for c in cols)
    label = "PDMS" if metric == "pdms" else "EPDMS"
    return (f"{METRIC_NAMES[metric]}: {summary['scenes']} scenes scored, {summary['failed']} failed (excluded)\n"
            f"{head.replace('  score', label.rjust(7))}\n{vals}")

