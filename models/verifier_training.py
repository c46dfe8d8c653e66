"""Train DriveVer on a verification dataset (dataset/) and its token cache (models/token_encoder.py): the frozen
encoder that made the cached tokens becomes DriveVer's, the heads train on the loop of models/train.py.

Runs alone or under torchrun (`torchrun --nproc_per_node N -m drivever.cli train ...`; gloo on CPU, nccl on GPU);
rank 0 alone writes files and prints.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from models.config import PRESETS
from models.ddp import init_distributed, shutdown
from models.options import VerifierTrainOptions
from models.token_encoder import ENCODER_FIELDS, ENCODER_FILE, find_token_cache


def verifier_config(preset: str, encoder_cfg, target: str):
    """The preset's DriveVer config on the given encoder: encoder shapes (ENCODER_FIELDS) must agree; the encoder's
    init-only values (layerscale_init, vit_ln_eps) are taken from it."""
    cfg = PRESETS[preset]()
    diff = [f"{f}: encoder {getattr(encoder_cfg, f)!r} vs {preset} {getattr(cfg, f)!r}" for f in ENCODER_FIELDS
            if getattr(encoder_cfg, f) != getattr(cfg, f)]
    if diff:
        raise ValueError(f"the cached tokens' encoder does not fit DriveVer's {preset} config: {'; '.join(diff)}")
    return replace(cfg, layerscale_init=encoder_cfg.layerscale_init, vit_ln_eps=encoder_cfg.vit_ln_eps,
                   refine_target=target)


def verification_train_data(ds: Path, checksum: str, target: str):
    """(TrainData over every scene, log name per scene) from the shards + the token cache."""
    from dataset import TokenCache, load_dataset, read_manifest
    from models.train import TrainData

    m = read_manifest(ds)
    a = load_dataset(ds)
    logs = [s["log_name"] for s in m["shards"] for _ in range(int(s["scenes"]))]
    tokens = [str(t) for t in a["tokens"]]
    if len(logs) != len(tokens):
        raise ValueError(f"{ds}: manifest counts {len(logs)} scenes, shards hold {len(tokens)}")
    cache = TokenCache(ds, checksum)
    missing = [t for t in tokens if t not in cache]
    if missing:
        raise ValueError(f"{len(missing)} scenes of {ds} are not in the token cache, e.g. {missing[:3]}; "
                         f"rerun cache-tokens")
    tgt = a["u_gt"] if target == "direction" else a["residual"]
    mask = a["u_mask"].astype(bool) if target == "direction" else np.isfinite(a["residual"]).all(axis=(-1, -2))
    data = TrainData(scene_tokens=torch.from_numpy(cache.stack(tokens).astype(np.float32)),
                     candidates=torch.from_numpy(a["trajectories"].astype(np.float32)),
                     ego_status=torch.from_numpy(a["ego_status"].astype(np.float32)),
                     command=torch.from_numpy(a["command"].astype(np.int64)),
                     p_gt=torch.from_numpy(a["p_gt"].astype(np.float32)),
                     target=torch.from_numpy(np.nan_to_num(tgt).astype(np.float32)),
                     target_mask=torch.from_numpy(mask))
    return data, logs


def _subset(data, keep: np.ndarray):
    from models.train import TrainData

    return TrainData(**data.batch(torch.from_numpy(np.flatnonzero(keep))))


def train_verifier(*, dataset: str | os.PathLike, out: str | os.PathLike, config: str,
                   encoder: str | os.PathLike | None, target: str, loop: VerifierTrainOptions, val_fraction: float,
                   run_dir: str | os.PathLike, resume: bool, stop_after: int | None, device: str | None,
                   threads: int) -> list[dict]:
    """Train DriveVer (preset `config`, refinement `target`) on the dataset and its token cache (`encoder`'s, or the
    only one), holding out `val_fraction` of the logs; per-epoch checkpoint and metrics.csv in `run_dir`; write the
    checkpoint `out` once the last epoch is done. Returns the metric rows. `threads`: parallel.threads."""
    from models.checkpoint import save_checkpoint
    from models.planners import load_encoder, split_by_log
    from models.train import train
    from models.verifier import DriveVer
    from parallel.threads import ThreadGovernor
    from scenes.atomic import read_json

    ctx = init_distributed(device)
    say = print if ctx.is_main else (lambda *a, **k: None)

    def log(msg: str) -> None:  # tagged: the benchmark trains both targets side by side
        say(f"[{target}] {msg}")

    try:
        checksum, cdir = find_token_cache(dataset, encoder)
        enc, enc_sum = load_encoder(cdir / ENCODER_FILE)
        if enc_sum != checksum:
            raise ValueError(f"{cdir / ENCODER_FILE} has checksum {enc_sum[:16]}, the cache {checksum[:16]}")
        cfg = verifier_config(config, enc.cfg, target)
        data, logs = verification_train_data(dataset, checksum, target)
        is_val, val_logs = split_by_log(logs, val_fraction, loop.seed)
        train_data = _subset(data, ~is_val)
        val_data = _subset(data, is_val) if is_val.any() else None
        log(f"{dataset}: {len(train_data)} training scenes, {0 if val_data is None else len(val_data)} held out "
            f"({len(val_logs)} logs), {data.p_gt.shape[1]} candidates per scene; encoder {checksum[:16]}")
        torch.manual_seed(loop.seed)
        model = DriveVer(cfg)
        model.encoder.load_state_dict(enc.state_dict())
        info = {"encoder_checksum": checksum, "dataset": str(dataset), "val_logs": val_logs}
        weights = read_json(cdir / "index.json").get("encoder_weights")  # dataset.token_cache.TokenCache's record
        if weights is not None:  # pretrained weights: where they came from, on to the ONNX manifest
            info["encoder_weights"] = weights
        governor = ThreadGovernor(threads, log=log if ctx.is_main else None)
        rows = train(model, train_data, Path(run_dir), loop, val_data, resume=resume, stop_after=stop_after, log=log,
                     ctx=ctx, extra=info, threads=governor)
        if ctx.is_main and rows and rows[-1]["epoch"] == loop.epochs - 1:
            save_checkpoint(out, model.cpu(), metrics=rows, options=asdict(loop), **info)
            summary = {k: rows[-1].get(k, math.nan) for k in ("val_auroc", "val_acc75", "val_cos")}
            log(f"wrote {out}: {json.dumps(summary)}; {np.mean([r['seconds'] for r in rows]):.2f} s per epoch")
        elif ctx.is_main:
            log(f"stopped after epoch {rows[-1]['epoch'] if rows else '-'}; continue with --resume")
        return rows
    finally:
        shutdown(ctx)
