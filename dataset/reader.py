"""Read a finished verification dataset (all shards, in manifest order) for training and statistics."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dataset.config import DATASET_FORMAT
from scenes.atomic import read_json, read_npz
from runtime.manifest import sha256_file

# arrays with one entry per scene / per row, concatenated over shards
SCENE_KEYS = ("tokens", "command", "ego_status", "human", "retrieved_pdms", "n_retrieved", "cluster",
              "clusters_used", "crossed_command", "n_high", "n_low", "fill")
ROW_KEYS = ("trajectories", "side", "source_token", "pdms", "residual", "u_gt", "u_mask", "p_gt")


def read_manifest(ds_dir: str | os.PathLike) -> dict:
    p = Path(ds_dir) / "manifest.json"
    if not p.is_file():
        if (Path(ds_dir) / "build.json").is_file():
            raise FileNotFoundError(f"{ds_dir} has no manifest.json: the build is not finished (resume it, or "
                                    f"build the remaining --shard parts / merge them)")
        raise FileNotFoundError(f"{ds_dir} is not a verification dataset (no manifest.json)")
    m = read_json(p)
    if m.get("format") != DATASET_FORMAT:
        raise ValueError(f"{p} has format {m.get('format')!r}, expected {DATASET_FORMAT!r}")
    return m


def load_dataset(ds_dir: str | os.PathLike, verify: bool = False) -> dict[str, np.ndarray]:
    """Every shard's arrays concatenated: scene arrays (S, ...) and row arrays (S, N_d, ...), plus `sub_*`.

    `verify` checks each shard's sha256 against the manifest.
    """
    ds_dir = Path(ds_dir)
    m = read_manifest(ds_dir)
    parts: list[dict] = []
    for s in m["shards"]:
        p = ds_dir / s["file"]
        if verify and sha256_file(p) != s["sha256"]:
            raise ValueError(f"shard {p} does not match its sha256 in the manifest")
        a, meta = read_npz(p)
        if meta.get("fingerprint") != m["fingerprint"]:
            raise ValueError(f"shard {p} belongs to another build (fingerprint {meta.get('fingerprint')})")
        parts.append(a)
    keys = sorted({k for a in parts for k in a})
    out = {}
    R = m["n_rows_per_scene"]
    for k in keys:
        have = [a for a in parts if k in a]
        if any(k not in a and len(a["tokens"]) for a in parts):
            raise ValueError(f"array {k!r} is missing from some shards of {ds_dir}")
        out[k] = np.concatenate([a[k] for a in have])  # shards of logs without scenes may lack sub-scores
    if "side" in out and out["side"].ndim == 2 and out["side"].shape[1] != R:
        raise ValueError(f"{ds_dir}: shards have {out['side'].shape[1]} rows per scene, manifest says {R}")
    return out
