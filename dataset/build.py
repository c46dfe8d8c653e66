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

The jobs live apart: the scene pool and the library (dataset.scene_pool), one log's shard rows
(dataset.shard_rows), labelling, the manifest and merging (dataset.finalize); this module plans a build and
runs the shards over the parallel backend, and exports candidates for an external scorer.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from dataset.config import DATASET_FORMAT, DatasetConfig, fingerprint
from dataset.finalize import finalize_dataset
from scenes.atomic import read_json, read_npz, str_array, write_json, write_npz
from dataset.library import PrimitiveLibrary
from dataset.scene_pool import build_library_once, library_from_split, read_log_scenes, retrieve_scene, split_logs
from dataset.scores import HUMAN_NAME, read_candidate_csv, read_candidate_file
from dataset.shard_rows import ShardJob, build_shard, shard_is_done
from parallel import Parallel, map_logs
from runtime.manifest import sha256_file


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


def _check_inputs(config, human_threshold, human_scores_csv, scores_csv, candidates) -> None:
    if not isinstance(config, DatasetConfig):
        raise ValueError(f"config must be a DatasetConfig, got {type(config).__name__}")
    if config.n_perturbed and scores_csv is not None:
        raise ValueError(f"n_perturbed={config.n_perturbed} needs the built-in scorer: an exported-candidates CSV "
                         f"holds retrieved candidates only (use n_perturbed=0 with scores_csv)")
    if human_threshold is not None and not (math.isfinite(human_threshold) and 0 <= human_threshold <= 1):
        raise ValueError(f"human_threshold must lie in [0, 1] (PDMS scale), got {human_threshold}")
    if human_scores_csv is not None and not Path(human_scores_csv).is_file():
        raise FileNotFoundError(f"official human score CSV not found: {human_scores_csv}")
    for name, p in (("scores_csv", scores_csv), ("candidates", candidates)):
        if p is not None and not Path(p).is_file():
            raise FileNotFoundError(f"{name} file not found: {p}")


def _write_plan(out: Path, split: str, logs: list[str], config: DatasetConfig, lib_info: dict, source: dict,
                human_threshold, human_scores_csv) -> str:
    """Write (or check against) out/build.json; returns the shards' fingerprint."""
    shard_fp = fingerprint({"format": DATASET_FORMAT, "split": split, "config": config.to_dict(),
                            "library_version": lib_info["version"], "score_source": source})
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
    return shard_fp


def _shard_jobs(data_root, split: str, out: Path, todo: list[str], config: DatasetConfig, lib_path: Path,
                lib_version: str, shard_fp: str, scores_csv, candidates) -> list[ShardJob]:
    """One job per log to build; with a CSV score source each carries its scenes' scores and candidates."""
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
        jobs.append(ShardJob(os.path.abspath(data_root), split, lg, os.path.abspath(out / "shards" / f"{lg}.npz"),
                             os.path.abspath(out / "timings" / f"{lg}.json"), config.to_dict(),
                             os.path.abspath(lib_path) if csv_rows is None else "", lib_version, shard_fp, job_csv,
                             job_cand))
    return jobs


def build_dataset(data_root: str | os.PathLike, split: str, out: str | os.PathLike,
                  config: DatasetConfig, *, library: str | os.PathLike | None = None,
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
    _check_inputs(config, human_threshold, human_scores_csv, scores_csv, candidates)
    parallel = parallel or Parallel(workers=workers)
    part, parts = parse_shard(shard) if isinstance(shard, str) else parse_shard(f"{shard[0]}/{shard[1]}")
    out = Path(out)
    logs = split_logs(data_root, split)
    source = _score_source(scores_csv, candidates, config.metric)
    seconds = {}
    t = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    if source["kind"] == "scorer":
        lib, lib_path = build_library_once(out, library, data_root, split, config, parallel, progress)
        lib_info = {"version": lib.version, "entries": len(lib), "clusters": lib.num_clusters,
                    "split": lib.config.get("split"),
                    "file": "library.npz" if library is None else str(lib_path.resolve())}
    else:
        lib_path = Path("")
        lib_info = {"version": read_npz(candidates)[1].get("library_version", "unknown"), "from_candidates_file": True}
    seconds["library"] = time.perf_counter() - t
    shard_fp = _write_plan(out, split, logs, config, lib_info, source, human_threshold, human_scores_csv)

    mine = [lg for k, lg in enumerate(logs) if k % parts == part]
    todo = [lg for lg in mine if not shard_is_done(out / "shards" / f"{lg}.npz", shard_fp)]
    result = BuildResult(out=out, logs_total=len(logs), logs_skipped=[lg for lg in mine if lg not in todo])
    jobs = _shard_jobs(data_root, split, out, todo, config, lib_path, lib_info["version"], shard_fp, scores_csv,
                       candidates)
    t = time.perf_counter()

    def shard_done(_, summary: dict) -> None:
        result.logs_built.append(summary["log_name"])
        if on_shard_done is not None:
            on_shard_done(summary)

    map_logs(build_shard, jobs, [job.log_name for job in jobs], parallel,
             desc=f"dataset {split}" + (f" part {part}/{parts}" if parts > 1 else ""), progress=progress,
             on_result=shard_done)
    seconds["shards"] = time.perf_counter() - t
    result.logs_missing = [lg for lg in logs if not shard_is_done(out / "shards" / f"{lg}.npz", shard_fp)]
    if not result.logs_missing:
        t = time.perf_counter()
        result.manifest = finalize_dataset(out, progress=progress)
        seconds["finalize"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t_start
    result.seconds = seconds
    return result


def export_candidates(data_root, split: str, out_file, config: DatasetConfig, *,
                      library=None, workers: int = 1, progress: bool = True,
                      parallel: Parallel | None = None) -> Path:
    """Write each scene's retrieved candidates (+ its human, last) for an external scorer (`drivever score`).

    `trajectories` (S, N_c + 1, 8, 3), `names` (S, N_c + 1): source tokens, "human", or "" for padding
    (scenes whose retrieval found fewer than N_c; padded with the human, ignored when reading scores back).
    """
    out_file = Path(out_file)
    if config.n_perturbed:
        raise ValueError(f"n_perturbed={config.n_perturbed}: the exported candidates are the retrieved ones only; "
                         f"export with n_perturbed=0")
    if library is None:
        lib = library_from_split(data_root, split, config, workers, progress, parallel)
        lib.save(out_file.with_name(out_file.stem + ".library.npz"))
    else:
        lib = PrimitiveLibrary.load(library)
    toks, trajs, names = [], [], []
    for lg in split_logs(data_root, split):
        sc = read_log_scenes(data_root, split, lg, config)
        for s, token in enumerate(sc["tokens"].tolist()):
            ret = retrieve_scene(lib, sc, s, lg, config)
            n = len(ret.indices)
            pad = config.n_candidates - n
            trajs.append(np.concatenate([lib.trajectories[ret.indices], np.repeat(sc["human"][s][None], pad + 1, 0)]))
            names.append([str(x) for x in lib.tokens[ret.indices]] + [""] * pad + [HUMAN_NAME])
            toks.append(token)
    meta = {"format": "drivever-candidates/1", "split": split, "config": config.to_dict(),
            "library_version": lib.version}
    return write_npz(out_file, {"tokens": str_array(toks), "trajectories": np.asarray(trajs, dtype=np.float32),
                                "names": str_array(np.asarray(names).reshape(-1)).reshape(len(toks), -1)}, meta)
