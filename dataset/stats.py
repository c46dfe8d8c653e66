"""`drivever dataset-stats`: class balance, score histograms, per-command counts, fill rate, build time."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from dataset.finalize import summarise_arrays
from dataset.reader import load_dataset, read_manifest
from dataset.sampling import SIDE_HUMAN
from dataset.shard_rows import STAGES
from scenes.dataclasses import COMMAND_NAMES

HIST_EDGES = np.linspace(0.0, 1.0, 11)  # PDMS bins of 0.1; the last bin includes 1.0


def histogram(values: np.ndarray) -> list[int]:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return np.histogram(np.clip(v, 0.0, 1.0), bins=HIST_EDGES)[0].astype(int).tolist()


def build_timings(ds_dir: Path, scenes: int) -> dict:
    """Seconds per stage summed over the shards' timing files (CPU-seconds when workers > 1)."""
    total = dict.fromkeys(STAGES, 0.0)
    n = 0
    for p in sorted((ds_dir / "timings").glob("*.json")):
        d = json.loads(p.read_text())
        n += 1
        for k in STAGES:
            total[k] += float(d["seconds"].get(k, 0.0))
    s = sum(total.values())
    return {"shards": n, "seconds": total, "seconds_total": s, "seconds_per_scene": s / max(1, scenes),
            "fraction": {k: v / s if s else 0.0 for k, v in total.items()}}


def dataset_stats(ds_dir: str | os.PathLike) -> dict:
    """Statistics of a finished dataset (recomputed from the shards, not copied from the manifest)."""
    ds_dir = Path(ds_dir)
    m = read_manifest(ds_dir)
    a = load_dataset(ds_dir)
    summary = summarise_arrays([a], m["config"])
    side, pdms = a["side"], a["pdms"]
    cand = side != SIDE_HUMAN
    per_command = summary["per_command"]
    for c, name in enumerate(COMMAND_NAMES):
        rows = a["command"] == c
        per_command[name]["mean_human_pdms"] = float(np.nanmean(pdms[rows, 0])) if rows.any() else None
        per_command[name]["fill_scenes"] = int((a["fill"][rows] != 0).sum())
    subs = {k[4:]: float(np.nanmean(v[cand])) for k, v in a.items() if k.startswith("sub_") and v.size}
    human_subs = {k[4:]: float(np.nanmean(v[:, 0])) for k, v in a.items() if k.startswith("sub_") and v.size}
    S = summary["counts"]["scenes"]
    return {
        "dataset": str(ds_dir), "split": m["split"], "config": m["config"], "library": m["library"],
        "score_source": m["score_source"], "thresholds": m["thresholds"],
        "counts": dict(summary["counts"], logs=m["counts"]["logs"], failed_scenes=m["counts"]["failed_scenes"],
                       skipped_scenes=m["counts"]["skipped_scenes"]),
        "class_balance": summary["class_balance"], "fill": summary["fill"], "retrieval": summary["retrieval"],
        "per_command": per_command,
        "direction": {"masked_candidate_rows": int((~a["u_mask"][cand]).sum()) if S else 0},
        "histograms": {"edges": HIST_EDGES.round(2).tolist(),
                       "human": histogram(pdms[:, 0]) if S else [],
                       "sampled_candidates": histogram(pdms[cand]) if S else [],
                       "retrieved_candidates": histogram(a["retrieved_pdms"]) if S else []},
        "mean_pdms": {"human": float(np.nanmean(pdms[:, 0])) if S else None,
                      "sampled_candidates": float(np.nanmean(pdms[cand])) if S else None,
                      "retrieved_candidates": float(np.nanmean(a["retrieved_pdms"])) if S else None},
        "mean_subscores": {"sampled_candidates": subs, "human": human_subs},
        "build_time": build_timings(ds_dir, S),
    }


def _bar(counts: list[int], width: int = 30) -> list[str]:
    top = max(counts) if counts and max(counts) else 1
    return ["#" * int(round(width * c / top)) for c in counts]


def format_stats(st: dict) -> str:
    """A plain-text report of `dataset_stats`."""
    c, b, f, r, th = st["counts"], st["class_balance"], st["fill"], st["retrieval"], st["thresholds"]
    lines = [
        f"dataset {st['dataset']}  split {st['split']}  library {st['library'].get('version')}  "
        f"score source {st['score_source'].get('kind')} ({st['score_source'].get('metric', '')})",
        f"logs {c['logs']}  scenes {c['scenes']}  rows {c['rows']} ({c['rows_per_scene']} per scene)  "
        f"failed {c['failed_scenes']}  skipped (too few candidates) {c['skipped_scenes']}",
        f"thresholds: split PDMS {th['split_pdms']}, human PDMS {th['human_pdms']['value']:.4f} "
        f"({th['human_pdms']['source']})",
        f"rows: high {b['high_rows']}  low {b['low_rows']}  human {b.get('human_rows', '?')}",
        f"candidate labels: p_gt=0 {b.get('candidate_p_gt_0')}  p_gt=1 {b.get('candidate_p_gt_1')}  "
        f"(p_gt=1 fraction {b.get('candidate_p_gt_1_fraction', float('nan')):.3f})",
        f"fill: {f['scenes_high_short']} scenes short of high, {f['scenes_low_short']} short of low  "
        f"(fill rate {f['fill_rate']:.3f})",
        f"retrieval: widened {r['widened_scenes']} ({r['widened_rate']:.3f}), across commands "
        f"{r['crossed_command_scenes']}, mean clusters {r['mean_clusters_used']:.2f}, short {r['short_scenes']}",
        f"masked direction rows (candidate equals the human): {st['direction']['masked_candidate_rows']}",
        "per command:",
    ]
    for name, e in st["per_command"].items():
        extra = ""
        if e.get("candidate_p_gt_1_fraction") is not None:
            extra = (f"  p_gt=1 fraction {e['candidate_p_gt_1_fraction']:.3f}  mean human PDMS "
                     f"{e['mean_human_pdms']:.3f}  fill {e['fill_scenes']}")
        lines.append(f"  {name:9s} scenes {e['scenes']:6d}{extra}")
    mp = st["mean_pdms"]
    if mp["human"] is not None:
        lines.append(f"mean PDMS: human {mp['human']:.4f}  sampled {mp['sampled_candidates']:.4f}  "
                     f"retrieved {mp['retrieved_candidates']:.4f}")
    lines.append("mean sub-scores (sampled candidates): " +
                 "  ".join(f"{k} {v:.3f}" for k, v in st["mean_subscores"]["sampled_candidates"].items()))
    edges = st["histograms"]["edges"]
    for name in ("human", "sampled_candidates", "retrieved_candidates"):
        h = st["histograms"][name]
        if not h:
            continue
        lines.append(f"PDMS histogram, {name}:")
        for i, (n, bar) in enumerate(zip(h, _bar(h))):
            lines.append(f"  [{edges[i]:.1f}, {edges[i + 1]:.1f}{']' if i == len(h) - 1 else ')'} {n:8d} {bar}")
    bt = st["build_time"]
    if bt["shards"]:
        lines.append(f"build time: {bt['seconds_total']:.1f} s over {bt['shards']} shards, "
                     f"{bt['seconds_per_scene'] * 1000:.1f} ms per scene (summed over workers)")
        lines.append("  " + "  ".join(f"{k} {100 * v:.1f}%" for k, v in bt["fraction"].items()))
    return "\n".join(lines)
