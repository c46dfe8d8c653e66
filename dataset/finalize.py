"""Finish a dataset build: label every shard with the split's human threshold and write `manifest.json`
(`finalize_dataset`), or first gather `--shard i/n` parts built in separate folders (`merge_datasets`).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dataset.config import DATASET_FORMAT
from scenes.atomic import copy_file, read_json, read_npz, write_json, write_npz
from dataset.sampling import FILL_HIGH_SHORT, FILL_LOW_SHORT, SIDE_HIGH, SIDE_HUMAN, SIDE_LOW, confidence_labels
from dataset.scores import human_threshold_from_official
from dataset.shard_rows import shard_is_done
from runtime.manifest import sha256_file
from scenes.dataclasses import COMMAND_NAMES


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
            copy_file(lib, out / "library.npz")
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
                copy_file(s, dst)
                t = src / "timings" / f"{lg}.json"
                if t.is_file():
                    copy_file(t, out / "timings" / f"{lg}.json")
                break
        else:
            raise ValueError(f"no source holds a finished shard for log {lg}")
    return finalize_dataset(out, progress=progress)
