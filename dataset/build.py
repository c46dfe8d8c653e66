"""Build the verification dataset: library -> retrieval -> scoring -> balanced sampling -> labels -> shards.

Layout of a dataset folder `DS`:

    DS/library.npz          the primitive library (unless an existing one was given)
    DS/build.json           the build plan: split, logs, config, library version, score source, label options
    DS/shards/<log>.npz     one shard per log (arrays below); written atomically when the log is done
    DS/timings/<log>.json   seconds per stage of that shard (kept apart so that shards are byte-reproducible)
    DS/manifest.json        written once every log of the plan has its shard: counts, class balance,
                            thresholds, library version, seed, score source, sha256 of every shard

A shard with S scenes and R = N_d = 2 N_half + 1 rows per scene (row 0 = the human trajectory) holds
`tokens` (S,), `command` (S,), `ego_status` (S, 4), `human` (S, 8, 3), `trajectories` (S, R, 8, 3),
`side` (S, R) (0 human, 1 high, 2 low), `source_token` (S, R), `pdms` (S, R), `sub_<name>` (S, R),
`residual` (S, R, 8, 3) = tau_gt - tau, `u_gt` (S, R, 8, 3), `u_mask` (S, R), `p_gt` (S, R) (added when
the manifest is written, since the human threshold needs every shard), and per-scene retrieval and
sampling records (`retrieved_pdms` (S, N_c), `n_retrieved`, `cluster`, `clusters_used`, `crossed_command`,
`n_high`, `n_low`, `fill`).

Every random choice of a scene comes from a stream seeded by (seed, token), so the result does not depend
on the number of workers, on `--shard i/n`, or on interruptions.
"""
from __future__ import annotations

import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from dataset.config import DATASET_FORMAT, DatasetConfig, fingerprint
from scenes.atomic import read_json, read_npz, str_array, write_json, write_npz
from dataset.io import token_seed
from dataset.library import PrimitiveLibrary, build_library, ego_state_features
from dataset.sampling import (
    FILL_HIGH_SHORT,
    FILL_LOW_SHORT,
    SIDE_HIGH,
    SIDE_HUMAN,
    SIDE_LOW,
    TooFewCandidates,
    balanced_sample,
    confidence_labels,
    direction_labels,
)
from dataset.scores import HUMAN_NAME, human_threshold_from_official, read_candidate_csv, read_candidate_file
from drivever.parallel import Parallel, map_logs
from runtime.manifest import sha256_file

COMMAND_NAMES = ("left", "straight", "right", "unknown")
STAGES = ("read_log", "load_cache", "retrieve", "score", "sample_label", "write")


# ----------------------------------------------------------------------------------------------- scenes


def split_logs(data_root: str | os.PathLike, split: str) -> list[str]:
    """Sorted log names of a split (`navsim_logs/<split>/*.pkl`; navtest also `navsim_logs/test`)."""
    from scenes.navsim_io import logs_dir

    d = logs_dir(data_root, split)
    if not d.is_dir():
        raise FileNotFoundError(f"no NAVSIM logs folder for split {split!r}: {d}")
    logs = sorted(p.stem for p in d.glob("*.pkl"))
    if not logs:
        raise ValueError(f"split {split!r} has no logs in {d}")
    return logs


def read_log_scenes(data_root: str | os.PathLike, split: str, log_name: str,
                    config: DatasetConfig = DatasetConfig()) -> dict[str, np.ndarray]:
    """Per-scene inputs of one log: tokens, command, ego_status (vx, vy, ax, ay), state features, human."""
    from scenes.loader import SceneLoader

    loader = SceneLoader(data_root, split, config.scene_filter((log_name,)))
    tokens, cmd, ego, human = [], [], [], []
    for t in loader.tokens:
        scene = loader.get_scene(t)
        es = scene.current_frame.ego_status
        tokens.append(t)
        cmd.append(es.command)
        ego.append(es.as_vector())
        human.append(scene.get_future_trajectory().poses)
    ego_a = np.asarray(ego, dtype=np.float32).reshape(-1, 4)
    return {
        "tokens": np.asarray(tokens, dtype=str), "command": np.asarray(cmd, dtype=np.int64),
        "ego_status": ego_a, "state": ego_state_features(ego_a[:, :2], ego_a[:, 2:]),
        "human": np.asarray(human, dtype=np.float32).reshape(-1, 8, 3),
    }


def _log_features(args: tuple) -> tuple[str, dict]:
    data_root, split, log, config = args
    return log, read_log_scenes(data_root, split, log, DatasetConfig.from_dict(config))


def library_from_split(data_root, split: str, config: DatasetConfig, workers: int = 1,
                       progress: bool = True, parallel: Parallel | None = None) -> PrimitiveLibrary:
    """Build the primitive library from the human futures of every scene of `split`."""
    logs = split_logs(data_root, split)
    feats = dict(map_logs(_log_features, [(str(data_root), split, lg, config.to_dict()) for lg in logs], logs,
                          parallel or Parallel(workers=workers), desc=f"library {split}", progress=progress))
    parts = [feats[lg] for lg in logs]
    tokens = np.concatenate([p["tokens"] for p in parts])
    log_names = np.concatenate([np.full(len(p["tokens"]), lg) for lg, p in zip(logs, parts)])
    return build_library(tokens, log_names, np.concatenate([p["command"] for p in parts]),
                         np.concatenate([p["state"] for p in parts]), np.concatenate([p["human"] for p in parts]),
                         config, split=split)


# ----------------------------------------------------------------------------------------------- shards


@dataclass(frozen=True)
class _ShardJob:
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


def _shard_meta(job: _ShardJob, n_scenes: int, failures: list, skipped: list) -> dict:
    return {"format": DATASET_FORMAT, "kind": "shard", "fingerprint": job.fingerprint, "split": job.split,
            "log_name": job.log_name, "scenes": n_scenes, "failures": failures, "skipped": skipped,
            "library_version": job.library_version, "label_threshold": None}


def _scene_candidates_csv(job: _ShardJob, token: str, human: np.ndarray, n_c: int):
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
    return traj[idx].astype(np.float32), np.asarray(names)[idx], score, subs


def _metric_subscores(metric: str, csv_scores) -> tuple[str, ...]:
    """Sub-score columns every shard of a scorer build has (even a shard without scenes)."""
    from scoring.config import METRIC_V1, V1_SUBSCORES, V2_SUBSCORES

    if csv_scores is not None:
        return ()
    return V1_SUBSCORES if metric == METRIC_V1 else V2_SUBSCORES


def _build_shard(job: _ShardJob) -> dict:
    """Retrieve, score, sample and label every scene of one log; write its shard."""
    from scenes.metric_cache import cache_path, load_metric_cache

    from dataset.scores import score_with_scorer

    cfg = DatasetConfig.from_dict(job.config)
    timings = dict.fromkeys(STAGES, 0.0)
    t = time.perf_counter()
    scenes = read_log_scenes(job.data_root, job.split, job.log_name, cfg)
    timings["read_log"] += time.perf_counter() - t
    lib = PrimitiveLibrary.load(job.library_path) if job.csv_scores is None else None
    if lib is not None and lib.version != job.library_version:
        raise ValueError(f"library {job.library_path} changed during the build ({lib.version} != {job.library_version})")
    R, N_c = cfg.n_rows, cfg.n_candidates
    recs: dict[str, list] = {k: [] for k in (
        "keep", "trajectories", "side", "source_token", "pdms", "subs", "residual", "u_gt", "u_mask",
        "retrieved_pdms", "n_retrieved", "cluster", "clusters_used", "crossed_command", "n_high", "n_low", "fill")}
    failures, skipped = [], []
    for s, token in enumerate(scenes["tokens"].tolist()):
        human = scenes["human"][s]
        try:
            t = time.perf_counter()
            if job.csv_scores is None:
                cache = load_metric_cache(cache_path(job.data_root, job.log_name, token))
                timings["load_cache"] += time.perf_counter() - t
                t = time.perf_counter()
                speed, accel = scenes["state"][s]
                ret = lib.retrieve(int(scenes["command"][s]), speed, accel, N_c, token,
                                   token_seed(cfg.seed, token, "retrieve"),
                                   job.log_name if cfg.exclude_same_log else None)
                cand, names = lib.trajectories[ret.indices], lib.tokens[ret.indices]
                retrieval = (ret.cluster, ret.clusters_used, ret.crossed_command)
                timings["retrieve"] += time.perf_counter() - t
                t = time.perf_counter()
                score, subs = score_with_scorer(cache, np.concatenate([human[None], cand]), cfg.metric)
                timings["score"] += time.perf_counter() - t
            else:
                cand, names, score, subs = _scene_candidates_csv(job, token, human, N_c)
                retrieval = (-1, 0, False)
                timings["retrieve"] += time.perf_counter() - t
            t = time.perf_counter()
            pick = balanced_sample(score[1:], cfg.n_half, cfg.split_threshold, token_seed(cfg.seed, token, "sample"))
        except TooFewCandidates as e:
            skipped.append({"token": token, "reason": str(e)})
            continue
        except (ValueError, FileNotFoundError) as e:
            failures.append({"token": token, "reason": f"{type(e).__name__}: {e}"})
            continue
        rows = np.concatenate([[0], pick.indices + 1])  # into [human, candidates...]
        traj = np.concatenate([human[None], cand[pick.indices]]).astype(np.float32)  # (R, 8, 3)
        residual, u, mask = direction_labels(human, traj, cfg.direction_eps)
        mask[0] = False  # the human itself: no direction
        u[0] = 0.0
        r = recs
        r["keep"].append(s)
        r["trajectories"].append(traj)
        r["side"].append(np.concatenate([[SIDE_HUMAN], pick.side]).astype(np.int8))
        r["source_token"].append([token] + [str(x) for x in np.asarray(names)[pick.indices]])
        r["pdms"].append(score[rows])
        r["subs"].append({k: v[rows] for k, v in subs.items()})
        r["residual"].append(residual)
        r["u_gt"].append(u)
        r["u_mask"].append(mask)
        rp = np.full(N_c, np.nan)
        rp[: len(score) - 1] = score[1:]
        r["retrieved_pdms"].append(rp)
        r["n_retrieved"].append(len(cand))
        r["cluster"].append(retrieval[0])
        r["clusters_used"].append(retrieval[1])
        r["crossed_command"].append(retrieval[2])
        r["n_high"].append(pick.n_high)
        r["n_low"].append(pick.n_low)
        r["fill"].append(pick.fill)
        timings["sample_label"] += time.perf_counter() - t
    t = time.perf_counter()
    keep = np.asarray(recs["keep"], dtype=np.int64)
    S = len(keep)
    subnames = sorted({k for d in recs["subs"] for k in d} | set(_metric_subscores(cfg.metric, job.csv_scores)))
    arrays = {
        "tokens": str_array(scenes["tokens"][keep]),
        "command": scenes["command"][keep].astype(np.int8),
        "ego_status": scenes["ego_status"][keep].astype(np.float32),
        "human": scenes["human"][keep].astype(np.float32),
        "trajectories": np.asarray(recs["trajectories"], dtype=np.float32).reshape(S, R, 8, 3),
        "side": np.asarray(recs["side"], dtype=np.int8).reshape(S, R),
        "source_token": str_array(np.asarray(recs["source_token"], dtype=str).reshape(-1)).reshape(S, R),
        "pdms": np.asarray(recs["pdms"], dtype=np.float64).reshape(S, R),
        "residual": np.asarray(recs["residual"], dtype=np.float32).reshape(S, R, 8, 3),
        "u_gt": np.asarray(recs["u_gt"], dtype=np.float32).reshape(S, R, 8, 3),
        "u_mask": np.asarray(recs["u_mask"], dtype=bool).reshape(S, R),
        "retrieved_pdms": np.asarray(recs["retrieved_pdms"], dtype=np.float64).reshape(S, N_c),
        "n_retrieved": np.asarray(recs["n_retrieved"], dtype=np.int32),
        "cluster": np.asarray(recs["cluster"], dtype=np.int32),
        "clusters_used": np.asarray(recs["clusters_used"], dtype=np.int32),
        "crossed_command": np.asarray(recs["crossed_command"], dtype=bool),
        "n_high": np.asarray(recs["n_high"], dtype=np.int32),
        "n_low": np.asarray(recs["n_low"], dtype=np.int32),
        "fill": np.asarray(recs["fill"], dtype=np.int8),
    }
    for k in subnames:
        arrays[f"sub_{k}"] = np.asarray([d.get(k, np.full(R, np.nan)) for d in recs["subs"]],
                                        dtype=np.float64).reshape(S, R)
    write_npz(job.out_path, arrays, _shard_meta(job, S, failures, skipped))
    timings["write"] += time.perf_counter() - t
    summary = {"log_name": job.log_name, "scenes_in_log": len(scenes["tokens"]), "scenes": S,
               "failed": len(failures), "skipped": len(skipped), "seconds": timings}
    write_json(job.timings_path, summary)
    return summary


def shard_is_done(path: Path, fp: str) -> bool:
    """A shard exists, is readable and was built with this fingerprint."""
    if not path.is_file():
        return False
    try:
        _, meta = read_npz(path)
    except ValueError:
        return False
    return meta.get("fingerprint") == fp


# ----------------------------------------------------------------------------------------------- build


def parse_shard(text: str) -> tuple[int, int]:
    """'i/n' with 0 <= i < n (0-based part index of n parts)."""
    try:
        i, n = (int(v) for v in str(text).split("/"))
    except ValueError:
        raise ValueError(f"shard {text!r} is not 'i/n' (e.g. 0/4 .. 3/4, 0-based)") from None
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"shard {text!r} needs n >= 1 and 0 <= i < n (0-based), got i={i}, n={n}")
    return i, n


@dataclass
class BuildResult:
    out: Path
    logs_total: int
    logs_built: list[str] = field(default_factory=list)  # built in this call
    logs_skipped: list[str] = field(default_factory=list)  # already done (resume)
    logs_missing: list[str] = field(default_factory=list)  # not done yet (other parts of a --shard build)
    manifest: dict | None = None  # set once the dataset is complete
    seconds: dict = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return self.manifest is not None


def _score_source(scores_csv, candidates, metric: str) -> dict:
    if scores_csv is None:
        if candidates is not None:
            raise ValueError("candidates (an exported candidates file) is only used with scores_csv")
        return {"kind": "scorer", "metric": metric}
    if candidates is None:
        raise ValueError("scores_csv needs candidates: the file written by --export-candidates that was scored")
    return {"kind": "csv", "csv_sha256": sha256_file(scores_csv)[:16], "candidates_sha256": sha256_file(candidates)[:16]}


def _library(out: Path, library, data_root, split, config, parallel, progress) -> tuple[PrimitiveLibrary, Path]:
    if library is not None:
        path = Path(library)
        lib = PrimitiveLibrary.load(path)
    else:
        path = out / "library.npz"
        lib = None
        if path.is_file():
            lib = PrimitiveLibrary.load(path)
            want = dict(config.library_dict(), split=split)
            have = {k: lib.config.get(k) for k in want}
            if have != want:
                raise ValueError(f"{path} was built with {have}, this build asks for {want}; use a new --out "
                                 f"or pass the library explicitly")
        if lib is None:
            lib = library_from_split(data_root, split, config, progress=progress, parallel=parallel)
            lib.save(path)
    return lib, path


def build_dataset(data_root: str | os.PathLike, split: str, out: str | os.PathLike,
                  config: DatasetConfig = DatasetConfig(), *, library: str | os.PathLike | None = None,
                  workers: int = 1, shard: tuple[int, int] | str = (0, 1), scores_csv=None, candidates=None,
                  human_scores_csv=None, human_threshold: float | None = None, progress: bool = True,
                  on_shard_done: Callable[[dict], None] | None = None,
                  parallel: Parallel | None = None) -> BuildResult:
    """Build (or resume) the verification dataset of `split` into `out`.

    Args:
        library: an existing primitive library (e.g. the train split's, to build a val dataset); by default
            one is built from `split` into `out/library.npz`.
        workers: parallel processes over logs (local backend).
        parallel: the backend (default: local processes, `workers` of them); the shards do not depend on it.
        shard: (i, n) or "i/n": build only the logs with index % n == i; the manifest is written by whichever
            call finds every log done (or by `merge_datasets` when parts were built in separate folders).
        scores_csv, candidates: take scores from a per-(token, candidate) CSV of an exported candidates file
            instead of running the scorer.
        human_scores_csv: official NAVSIM CSV of the human agent; its mean PDMS becomes the label threshold.
        human_threshold: a given label threshold (0..1 scale), overriding both.
        on_shard_done: called with each finished shard's summary (progress hooks, tests).
    """
    t_start = time.perf_counter()
    if not isinstance(config, DatasetConfig):
        raise ValueError(f"config must be a DatasetConfig, got {type(config).__name__}")
    parallel = parallel or Parallel(workers=workers)
    part, parts = parse_shard(shard) if isinstance(shard, str) else parse_shard(f"{shard[0]}/{shard[1]}")
    if human_threshold is not None and not (math.isfinite(human_threshold) and 0 <= human_threshold <= 1):
        raise ValueError(f"human_threshold must lie in [0, 1] (PDMS scale), got {human_threshold}")
    if human_scores_csv is not None and not Path(human_scores_csv).is_file():
        raise FileNotFoundError(f"official human score CSV not found: {human_scores_csv}")
    for name, p in (("scores_csv", scores_csv), ("candidates", candidates)):
        if p is not None and not Path(p).is_file():
            raise FileNotFoundError(f"{name} file not found: {p}")
    out = Path(out)
    logs = split_logs(data_root, split)
    source = _score_source(scores_csv, candidates, config.metric)
    seconds = {}
    t = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    if source["kind"] == "scorer":
        lib, lib_path = _library(out, library, data_root, split, config, parallel, progress)
        lib_version, lib_info = lib.version, {"version": lib.version, "entries": len(lib),
                                              "clusters": lib.num_clusters, "split": lib.config.get("split"),
                                              "file": "library.npz" if library is None else str(lib_path.resolve())}
    else:
        cand_meta = read_npz(candidates)[1]
        lib_path, lib_version = Path(""), cand_meta.get("library_version", "unknown")
        lib_info = {"version": lib_version, "from_candidates_file": True}
    seconds["library"] = time.perf_counter() - t

    shard_fp = fingerprint({"format": DATASET_FORMAT, "split": split, "config": config.to_dict(),
                            "library_version": lib_version, "score_source": source})
    plan_path = out / "build.json"
    plan = {"format": DATASET_FORMAT, "split": split, "logs": logs, "config": config.to_dict(),
            "library": lib_info, "score_source": source, "fingerprint": shard_fp,
            "labels": {"human_threshold": human_threshold,
                       "human_scores_csv": str(Path(human_scores_csv).resolve()) if human_scores_csv else None}}
    if plan_path.is_file():
        old = read_json(plan_path)
        if old.get("fingerprint") != shard_fp or old.get("logs") != logs:
            raise ValueError(f"{out} holds a build with a different split, logs, config, library or score source "
                             f"(fingerprint {old.get('fingerprint')} != {shard_fp}); use a new --out or delete it")
    write_json(plan_path, plan)

    mine = [lg for k, lg in enumerate(logs) if k % parts == part]
    shard_dir, timing_dir = out / "shards", out / "timings"
    todo = [lg for lg in mine if not shard_is_done(shard_dir / f"{lg}.npz", shard_fp)]
    result = BuildResult(out=out, logs_total=len(logs), logs_skipped=[lg for lg in mine if lg not in todo])
    csv_rows = read_candidate_csv(scores_csv) if scores_csv is not None else None
    cand_table = read_candidate_file(candidates) if candidates is not None else None
    jobs = []
    for lg in todo:
        job_csv = job_cand = None
        if csv_rows is not None:
            from scenes.loader import SceneLoader

            toks = SceneLoader(data_root, split, config.scene_filter((lg,))).tokens
            job_csv = {tk: csv_rows.get(tk, {}) for tk in toks}
            job_cand = {tk: cand_table[tk] for tk in toks if tk in cand_table}
        jobs.append(_ShardJob(os.path.abspath(data_root), split, lg, os.path.abspath(shard_dir / f"{lg}.npz"),
                              os.path.abspath(timing_dir / f"{lg}.json"), config.to_dict(),
                              os.path.abspath(lib_path) if csv_rows is None else "", lib_version, shard_fp, job_csv,
                              job_cand))
    t = time.perf_counter()

    def shard_done(_, summary: dict) -> None:
        result.logs_built.append(summary["log_name"])
        if on_shard_done is not None:
            on_shard_done(summary)

    map_logs(_build_shard, jobs, [job.log_name for job in jobs], parallel,
             desc=f"dataset {split}" + (f" part {part}/{parts}" if parts > 1 else ""), progress=progress,
             on_result=shard_done)
    seconds["shards"] = time.perf_counter() - t
    result.logs_missing = [lg for lg in logs if not shard_is_done(shard_dir / f"{lg}.npz", shard_fp)]
    if not result.logs_missing:
        t = time.perf_counter()
        result.manifest = finalize_dataset(out, progress=progress)
        seconds["finalize"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t_start
    result.seconds = seconds
    return result


# ----------------------------------------------------------------------------------------------- finalize


def _human_threshold(plan: dict, shard_data: list[tuple[dict, dict]]) -> dict:
    labels = plan.get("labels", {})
    human = np.concatenate([a["pdms"][:, 0] for a, _ in shard_data]) if shard_data else np.zeros(0)
    if labels.get("human_threshold") is not None:
        return {"value": float(labels["human_threshold"]), "source": "given"}
    if labels.get("human_scores_csv"):
        tokens = [str(t) for a, _ in shard_data for t in a["tokens"]]
        return human_threshold_from_official(labels["human_scores_csv"], tokens)
    finite = human[np.isfinite(human)]
    if len(finite) == 0:
        raise ValueError("no scene has a human PDMS, so the label threshold cannot be computed; "
                         "give human_threshold or human_scores_csv")
    return {"value": float(np.mean(finite)), "source": plan["score_source"]["kind"], "scenes": int(len(finite)),
            "missing": int(len(human) - len(finite))}


def finalize_dataset(out: str | os.PathLike, progress: bool = True) -> dict:
    """Label every shard with the split's human threshold and write `manifest.json` (idempotent)."""
    from tqdm import tqdm

    out = Path(out)
    plan = read_json(out / "build.json")
    fp = plan["fingerprint"]
    shard_data = []
    for lg in plan["logs"]:
        p = out / "shards" / f"{lg}.npz"
        if not shard_is_done(p, fp):
            raise ValueError(f"shard {p} is missing or from another build; the dataset is incomplete")
        shard_data.append(read_npz(p))
    thr = _human_threshold(plan, shard_data)
    shards = []
    for lg, (a, meta) in tqdm(list(zip(plan["logs"], shard_data)), desc="label shards", unit="shard",
                              disable=not progress):
        p = out / "shards" / f"{lg}.npz"
        p_gt = confidence_labels(a["pdms"], thr["value"], a["side"] == SIDE_HUMAN)
        if meta.get("label_threshold") != thr["value"] or "p_gt" not in a or not np.array_equal(a["p_gt"], p_gt):
            a["p_gt"] = p_gt
            meta["label_threshold"] = thr["value"]
            write_npz(p, a, meta)
        shards.append({"file": f"shards/{lg}.npz", "log_name": lg, "scenes": int(len(a["tokens"])),
                       "sha256": sha256_file(p)})
    summary = summarise_arrays([a for a, _ in shard_data], plan["config"])
    failures = [dict(f, log_name=m["log_name"]) for _, m in shard_data for f in m["failures"]]
    skipped = [dict(f, log_name=m["log_name"]) for _, m in shard_data for f in m["skipped"]]
    cfg = plan["config"]
    manifest = {
        "format": DATASET_FORMAT, "split": plan["split"], "config": cfg, "seed": cfg["seed"],
        "n_rows_per_scene": 2 * cfg["n_half"] + 1, "library": plan["library"], "score_source": plan["score_source"],
        "thresholds": {"split_pdms": cfg["split_threshold"], "human_pdms": thr},
        "counts": dict(summary["counts"], logs=len(plan["logs"]), failed_scenes=len(failures),
                       skipped_scenes=len(skipped)),
        "class_balance": summary["class_balance"], "fill": summary["fill"], "retrieval": summary["retrieval"],
        "per_command": summary["per_command"], "fingerprint": fp, "shards": shards,
        "failures": failures[:100], "skipped": skipped[:100],
    }
    write_json(out / "manifest.json", manifest)
    return manifest


def summarise_arrays(shards: list[dict], config: dict) -> dict:
    """Counts, class balance, fill and retrieval rates, per-command counts of labelled shard arrays."""
    def cat(k, empty_shape=(0,)):
        parts = [a[k] for a in shards if k in a]
        return np.concatenate(parts) if parts else np.zeros(empty_shape)

    side, cmd, fill = cat("side", (0, 1)), cat("command"), cat("fill")
    S = len(cmd)
    cand = side != SIDE_HUMAN
    p_gt = cat("p_gt", (0, side.shape[1] if side.ndim == 2 else 1)) if all("p_gt" in a for a in shards) else None
    balance = {"high_rows": int((side == SIDE_HIGH).sum()), "low_rows": int((side == SIDE_LOW).sum())}
    if p_gt is not None and S:
        n0, n1 = int((p_gt[cand] == 0).sum()), int((p_gt[cand] == 1).sum())
        balance.update(candidate_p_gt_0=n0, candidate_p_gt_1=n1, candidate_p_gt_1_fraction=n1 / max(1, n0 + n1),
                       human_rows=int((~cand).sum()))
    hs, ls = int((fill == FILL_HIGH_SHORT).sum()), int((fill == FILL_LOW_SHORT).sum())
    used, crossed, nret = cat("clusters_used"), cat("crossed_command"), cat("n_retrieved")
    per_command = {}
    for c, name in enumerate(COMMAND_NAMES):
        m = cmd == c
        entry = {"scenes": int(m.sum())}
        if p_gt is not None and m.any():
            pc, cc = p_gt[m], cand[m]
            entry["candidate_p_gt_1_fraction"] = float((pc[cc] == 1).mean())
        per_command[name] = entry
    return {
        "counts": {"scenes": S, "rows": int(side.size), "rows_per_scene": int(side.shape[1]) if side.ndim == 2 else 0},
        "class_balance": balance,
        "fill": {"scenes_high_short": hs, "scenes_low_short": ls, "fill_rate": (hs + ls) / max(1, S)},
        "retrieval": {"widened_scenes": int((used > 1).sum()), "widened_rate": float((used > 1).sum() / max(1, S)),
                      "crossed_command_scenes": int(crossed.sum()),
                      "mean_clusters_used": float(used.mean()) if S else 0.0,
                      "short_scenes": int((nret < config["n_candidates"]).sum())},
        "per_command": per_command,
    }


# ----------------------------------------------------------------------------------------------- merge, export


def merge_datasets(sources: list, out: str | os.PathLike, progress: bool = True) -> dict:
    """Merge `--shard i/n` builds made in separate folders into `out`, then write its manifest."""
    if not sources:
        raise ValueError("merge needs at least one source dataset folder")
    out = Path(out)
    plans = []
    for src in sources:
        p = Path(src) / "build.json"
        if not p.is_file():
            raise FileNotFoundError(f"{src} is not a dataset build folder (no build.json)")
        plans.append(read_json(p))
    fp = plans[0]["fingerprint"]
    for src, pl in zip(sources, plans):
        if pl["fingerprint"] != fp or pl["logs"] != plans[0]["logs"]:
            raise ValueError(f"{src} was built with a different split, logs, config, library or score source "
                             f"(fingerprint {pl['fingerprint']} != {fp})")
    out.mkdir(parents=True, exist_ok=True)
    if (out / "build.json").is_file() and read_json(out / "build.json")["fingerprint"] != fp:
        raise ValueError(f"{out} already holds a different build")
    plan = dict(plans[0])
    for src in map(Path, sources):
        lib = src / "library.npz"
        if lib.is_file() and not (out / "library.npz").is_file() and src.resolve() != out.resolve():
            shutil.copyfile(lib, out / "library.npz.tmp")
            os.replace(out / "library.npz.tmp", out / "library.npz")
    if (out / "library.npz").is_file():
        plan["library"] = dict(plan["library"], file="library.npz")
    write_json(out / "build.json", plan)
    for lg in plan["logs"]:
        dst = out / "shards" / f"{lg}.npz"
        if shard_is_done(dst, fp):
            continue
        for src in map(Path, sources):
            s = src / "shards" / f"{lg}.npz"
            if shard_is_done(s, fp):
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(s, dst.with_suffix(".npz.tmp"))
                os.replace(dst.with_suffix(".npz.tmp"), dst)
                t = src / "timings" / f"{lg}.json"
                if t.is_file():
                    (out / "timings").mkdir(exist_ok=True)
                    shutil.copyfile(t, out / "timings" / f"{lg}.json")
                break
        else:
            raise ValueError(f"no source holds a finished shard for log {lg}")
    return finalize_dataset(out, progress=progress)


def export_candidates(data_root, split: str, out_file, config: DatasetConfig = DatasetConfig(), *,
                      library=None, workers: int = 1, progress: bool = True,
                      parallel: Parallel | None = None) -> Path:
    """Write each scene's retrieved candidates (+ its human, last) for an external scorer (`drivever score`).

    `trajectories` (S, N_c + 1, 8, 3), `names` (S, N_c + 1): source tokens, "human", or "" for padding
    (scenes whose retrieval found fewer than N_c; padded with the human, ignored when reading scores back).
    """
    out_file = Path(out_file)
    if library is None:
        lib = library_from_split(data_root, split, config, workers, progress, parallel)
        lib.save(out_file.with_name(out_file.stem + ".library.npz"))
    else:
        lib = PrimitiveLibrary.load(library)
    toks, trajs, names = [], [], []
    for lg in split_logs(data_root, split):
        sc = read_log_scenes(data_root, split, lg, config)
        for s, token in enumerate(sc["tokens"].tolist()):
            speed, accel = sc["state"][s]
            ret = lib.retrieve(int(sc["command"][s]), speed, accel, config.n_candidates, token,
                               token_seed(config.seed, token, "retrieve"), lg if config.exclude_same_log else None)
            n = len(ret.indices)
            pad = config.n_candidates - n
            trajs.append(np.concatenate([lib.trajectories[ret.indices], np.repeat(sc["human"][s][None], pad + 1, 0)]))
            names.append([str(x) for x in lib.tokens[ret.indices]] + [""] * pad + [HUMAN_NAME])
            toks.append(token)
    meta = {"format": "drivever-candidates/1", "split": split, "config": config.to_dict(),
            "library_version": lib.version}
    return write_npz(out_file, {"tokens": str_array(toks), "trajectories": np.asarray(trajs, dtype=np.float32),
                                "names": str_array(np.asarray(names).reshape(-1)).reshape(len(toks), -1)}, meta)
