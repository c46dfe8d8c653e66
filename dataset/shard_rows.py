"""One log's shard: retrieve, score, sample and label each scene into its rows (`SceneRows`), stack them into the
shard's arrays (`ShardRows.arrays`) and write the shard.

A shard with S scenes and R = N_d rows per scene (row 0 = the human) holds the arrays listed in dataset/build.py.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dataset.config import DATASET_FORMAT, DatasetConfig
from scenes.atomic import read_npz_if_valid, str_array, write_json, write_npz
from dataset.io import token_seed
from dataset.library import PrimitiveLibrary
from dataset.perturb import perturbed_humans
from dataset.sampling import SIDE_HUMAN, BalancedSample, TooFewCandidates, balanced_sample, direction_labels
from dataset.scene_pool import read_log_scenes, retrieve_scene
from dataset.scores import HUMAN_NAME
from runtime.contract import N_POSES, POSE_DIM

PERTURBED_PREFIX = "perturbed-human-"  # source_token of a perturbed copy of the scene's human (then its index)
STAGES = ("read_log", "load_cache", "retrieve", "score", "sample_label", "write")
POSE = (N_POSES, POSE_DIM)


@dataclass(frozen=True)
class ShardJob:
    """Everything a worker needs to build one log's shard (plain values, so it pickles to a spawned process)."""

    data_root: str
    split: str
    log_name: str
    out_path: str
    timings_path: str
    config: dict
    library_path: str
    library_version: str
    fingerprint: str
    csv_scores: dict | None = None  # token -> candidate name -> values (CSV score source)
    candidates: dict | None = None  # token -> (trajectories, names) (CSV score source)


@dataclass(frozen=True)
class Candidates:
    """A scene's retrieved candidates and the scores of [human, candidates...]."""

    trajectories: np.ndarray  # (n, 8, 3)
    names: np.ndarray  # (n,) source tokens
    score: np.ndarray  # (n + 1,) PDMS, human first
    subs: dict  # sub-score name -> (n + 1,)
    cluster: int = -1
    clusters_used: int = 0
    crossed_command: bool = False
    n_perturbed: int = 0  # the last this many candidates are perturbed copies of the human, not retrieved


@dataclass(frozen=True)
class SceneRows:
    """One scene's R rows (human first, then the sampled candidates) and its retrieval / sampling record."""

    scene: int  # index into the log's scenes
    trajectories: np.ndarray  # (R, 8, 3)
    side: np.ndarray  # (R,) SIDE_HUMAN / SIDE_HIGH / SIDE_LOW
    source_token: list  # (R,) the scene's own token, then each candidate's source token
    pdms: np.ndarray  # (R,)
    subs: dict  # sub-score name -> (R,)
    residual: np.ndarray  # (R, 8, 3) tau_gt - tau
    u_gt: np.ndarray  # (R, 8, 3)
    u_mask: np.ndarray  # (R,)
    retrieved_pdms: np.ndarray  # (N_c,) NaN-padded
    n_retrieved: int
    cluster: int
    clusters_used: int
    crossed_command: bool
    n_high: int
    n_low: int
    fill: int


def scene_rows(s: int, token: str, human: np.ndarray, c: Candidates, pick: BalancedSample,
               cfg: DatasetConfig) -> SceneRows:
    """The rows of scene `s`: the human, then the sampled candidates, with their direction labels."""
    rows = np.concatenate([[0], pick.indices + 1])  # into [human, candidates...]
    traj = np.concatenate([human[None], c.trajectories[pick.indices]]).astype(np.float32)  # (R, 8, 3)
    residual, u, mask = direction_labels(human, traj, cfg.direction_eps)
    mask[0] = False  # the human itself: no direction
    u[0] = 0.0
    n_retrieved = len(c.trajectories) - c.n_perturbed
    rp = np.full(cfg.n_candidates, np.nan)
    rp[:n_retrieved] = c.score[1:1 + n_retrieved]
    return SceneRows(scene=s, trajectories=traj, side=np.concatenate([[SIDE_HUMAN], pick.side]).astype(np.int8),
                     source_token=[token] + [str(x) for x in np.asarray(c.names)[pick.indices]],
                     pdms=c.score[rows], subs={k: v[rows] for k, v in c.subs.items()}, residual=residual, u_gt=u,
                     u_mask=mask, retrieved_pdms=rp, n_retrieved=n_retrieved, cluster=c.cluster,
                     clusters_used=c.clusters_used, crossed_command=c.crossed_command, n_high=pick.n_high,
                     n_low=pick.n_low, fill=pick.fill)


@dataclass
class ShardRows:
    """The kept scenes of one log, in order, and what happened to the others."""

    rows: list[SceneRows] = field(default_factory=list)
    failures: list[dict] = field(default_factory=list)  # {"token", "reason"}: bad input
    skipped: list[dict] = field(default_factory=list)  # {"token", "reason"}: too few candidates

    def arrays(self, scenes: dict, cfg: DatasetConfig, subnames: set[str]) -> dict[str, np.ndarray]:
        """The shard's arrays (every row field stacked over the kept scenes) plus `sub_<name>` per sub-score."""
        keep = np.asarray([r.scene for r in self.rows], dtype=np.int64)
        S, R, N_c = len(keep), cfg.n_rows, cfg.n_candidates

        def stack(name: str, dtype, shape: tuple = ()) -> np.ndarray:
            return np.asarray([getattr(r, name) for r in self.rows], dtype=dtype).reshape((S,) + shape)

        arrays = {
            "tokens": str_array(scenes["tokens"][keep]),
            "command": scenes["command"][keep].astype(np.int8),
            "ego_status": scenes["ego_status"][keep].astype(np.float32),
            "human": scenes["human"][keep].astype(np.float32),
            "trajectories": stack("trajectories", np.float32, (R, *POSE)),
            "side": stack("side", np.int8, (R,)),
            "source_token": str_array(stack("source_token", str, (R,)).reshape(-1)).reshape(S, R),
            "pdms": stack("pdms", np.float64, (R,)),
            "residual": stack("residual", np.float32, (R, *POSE)),
            "u_gt": stack("u_gt", np.float32, (R, *POSE)),
            "u_mask": stack("u_mask", bool, (R,)),
            "retrieved_pdms": stack("retrieved_pdms", np.float64, (N_c,)),
            "n_retrieved": stack("n_retrieved", np.int32),
            "cluster": stack("cluster", np.int32),
            "clusters_used": stack("clusters_used", np.int32),
            "crossed_command": stack("crossed_command", bool),
            "n_high": stack("n_high", np.int32),
            "n_low": stack("n_low", np.int32),
            "fill": stack("fill", np.int8),
        }
        for k in sorted({k for r in self.rows for k in r.subs} | subnames):
            arrays[f"sub_{k}"] = np.asarray([r.subs.get(k, np.full(R, np.nan)) for r in self.rows],
                                            dtype=np.float64).reshape(S, R)
        return arrays


def _csv_candidates(job: ShardJob, token: str, human: np.ndarray, n_c: int) -> Candidates:
    """Candidates of one scene and their scores from the CSV source (names = source tokens)."""
    if token not in job.candidates:
        raise ValueError(f"scene {token} is not in the candidates file")
    traj, names = job.candidates[token]
    rows = job.csv_scores.get(token, {})
    hum = [i for i, n in enumerate(names) if n == HUMAN_NAME]
    if len(hum) != 1 or not np.allclose(traj[hum[0]], human, atol=1e-4):
        raise ValueError(f"scene {token}: the candidates file's human row does not match the scene's human future")
    idx = [i for i, n in enumerate(names) if n not in ("", HUMAN_NAME)][:n_c]
    order = [hum[0]] + idx
    score = np.array([rows.get(str(i), {}).get("score", math.nan) for i in order], dtype=np.float64)
    subnames = sorted({k for v in rows.values() for k in v if k != "score"})
    subs = {k: np.array([rows.get(str(i), {}).get(k, math.nan) for i in order]) for k in subnames}
    return Candidates(traj[idx].astype(np.float32), np.asarray(names)[idx], score, subs)


def _scored_candidates(job: ShardJob, lib: PrimitiveLibrary, scenes: dict, s: int, cfg: DatasetConfig,
                       timings: dict) -> Candidates:
    """Retrieve scene `s`'s candidates from the library and score them (with its human) on its metric cache."""
    from dataset.scores import score_with_scorer
    from scenes.metric_cache import cache_path, load_metric_cache

    token = str(scenes["tokens"][s])
    t = time.perf_counter()
    cache = load_metric_cache(cache_path(job.data_root, job.log_name, token))
    timings["load_cache"] += time.perf_counter() - t
    t = time.perf_counter()
    ret = retrieve_scene(lib, scenes, s, job.log_name, cfg)
    cand, names = lib.trajectories[ret.indices], lib.tokens[ret.indices]
    if cfg.n_perturbed:
        extra = perturbed_humans(scenes["human"][s], cfg.n_perturbed, token_seed(cfg.seed, token, "perturb"))
        cand = np.concatenate([cand, extra]).astype(np.float32)
        names = np.concatenate([names, [f"{PERTURBED_PREFIX}{i}" for i in range(cfg.n_perturbed)]])
    timings["retrieve"] += time.perf_counter() - t
    t = time.perf_counter()
    score, subs = score_with_scorer(cache, np.concatenate([scenes["human"][s][None], cand]), cfg.metric)
    timings["score"] += time.perf_counter() - t
    return Candidates(cand, names, score, subs, ret.cluster, ret.clusters_used, ret.crossed_command, cfg.n_perturbed)


def _metric_subscores(metric: str, csv_scores) -> set[str]:
    """Sub-score columns every shard of a scorer build has (even a shard without scenes)."""
    from scoring.config import METRIC_V1, V1_SUBSCORES, V2_SUBSCORES

    if csv_scores is not None:
        return set()
    return set(V1_SUBSCORES if metric == METRIC_V1 else V2_SUBSCORES)


def _shard_meta(job: ShardJob, n_scenes: int, failures: list, skipped: list) -> dict:
    return {"format": DATASET_FORMAT, "kind": "shard", "fingerprint": job.fingerprint, "split": job.split,
            "log_name": job.log_name, "scenes": n_scenes, "failures": failures, "skipped": skipped,
            "library_version": job.library_version, "label_threshold": None}


def build_shard(job: ShardJob) -> dict:
    """Retrieve, score, sample and label every scene of one log; write its shard and timings; return a summary."""
    cfg = DatasetConfig.from_dict(job.config)
    timings = dict.fromkeys(STAGES, 0.0)
    t = time.perf_counter()
    scenes = read_log_scenes(job.data_root, job.split, job.log_name, cfg)
    timings["read_log"] += time.perf_counter() - t
    lib = PrimitiveLibrary.load(job.library_path) if job.csv_scores is None else None
    if lib is not None and lib.version != job.library_version:
        raise ValueError(f"library {job.library_path} changed during the build "
                         f"({lib.version} != {job.library_version})")
    shard = ShardRows()
    for s, token in enumerate(scenes["tokens"].tolist()):
        human = scenes["human"][s]
        try:
            if lib is not None:
                c = _scored_candidates(job, lib, scenes, s, cfg, timings)
            else:
                t = time.perf_counter()
                c = _csv_candidates(job, token, human, cfg.n_candidates)
                timings["retrieve"] += time.perf_counter() - t
            t = time.perf_counter()
            pick = balanced_sample(c.score[1:], cfg.n_half, cfg.split_threshold, token_seed(cfg.seed, token, "sample"))
        except TooFewCandidates as e:
            shard.skipped.append({"token": token, "reason": str(e)})
            continue
        except (ValueError, FileNotFoundError) as e:
            shard.failures.append({"token": token, "reason": f"{type(e).__name__}: {e}"})
            continue
        shard.rows.append(scene_rows(s, token, human, c, pick, cfg))
        timings["sample_label"] += time.perf_counter() - t
    t = time.perf_counter()
    arrays = shard.arrays(scenes, cfg, _metric_subscores(cfg.metric, job.csv_scores))
    write_npz(job.out_path, arrays, _shard_meta(job, len(shard.rows), shard.failures, shard.skipped))
    timings["write"] += time.perf_counter() - t
    summary = {"log_name": job.log_name, "scenes_in_log": len(scenes["tokens"]), "scenes": len(shard.rows),
               "failed": len(shard.failures), "skipped": len(shard.skipped), "seconds": timings}
    write_json(job.timings_path, summary)
    return summary


def shard_is_done(path: Path, fp: str) -> bool:
    """A shard exists, is readable and was built with this fingerprint."""
    found = read_npz_if_valid(path)
    return found is not None and found[1].get("fingerprint") == fp
