"""The model stages, one function each, taking its options (models.options): `train_planner`, `plan`,
`cache_tokens` and `train_verifier`. A Python caller and `drivever <command>` get the same stage.

The training stages run alone or under torchrun (`torchrun --nproc_per_node N -m drivever.cli train ...`; gloo on
CPU, nccl on GPU); rank 0 alone writes files and prints.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from parallel.threads import ThreadGovernor, fixed_threads
from models.config import PRESETS
from models.ddp import init_distributed, shutdown
from models.options import CacheTokensOptions, PlanOptions, TrainOptions, TrainPlannerOptions
from scenes.scene_filters import resolve_scene_filter

# Fields that must agree between the cached tokens' encoder and the DriveVer config (the tokens' shape and
# the encoder weights' shapes); the encoder's init-only values (layerscale_init, vit_ln_eps) are taken from it.
ENCODER_FIELDS = ("image_size", "patch_size", "vit_dim", "vit_depth", "vit_heads", "vit_mlp_dim", "vit_registers",
                  "scene_registers", "camera_order", "lora_rank", "d_model")
ENCODER_FILE = "encoder.pt"


def _log(ctx):
    return print if ctx.is_main else (lambda *a, **k: None)


# ------------------------------------------------------------------------------------------------ train-planner


def train_planner(options: TrainPlannerOptions) -> list[dict]:
    """Imitation-train a base planner; write `options.out` once the last epoch is done. Returns the metric rows."""
    from models.planners import (build_planner, load_planner, load_planner_data, planner_config, save_planner,
                                 split_by_log)
    from models.planners.train import fit_planner

    o = options
    ctx = init_distributed(o.device)
    log = _log(ctx)
    try:
        pc = planner_config(o.planner, o.config)
        if pc.kind == "mini-drivor":
            pc = replace(pc, bev_weight=o.bev_weight, head_init_std=o.head_init_std,
                         prior="mlp" if o.ego_prior is None else "ego-mlp")
        ego_prior = None if o.ego_prior is None else load_planner(o.ego_prior)  # checked before the data loads
        if ego_prior is not None and ego_prior.config.kind != "ego-mlp":
            raise ValueError(f"--ego-prior {o.ego_prior} is a {ego_prior.config.kind} planner; it must be an ego-mlp")
        images = pc.kind == "mini-drivor"
        t0 = time.time()
        scenes = resolve_scene_filter(o.data, o.split, o.scene_filter)
        log(scenes.describe())
        data = load_planner_data(o.data, o.split, pc.model, with_images=images,
                                 with_bev=images and pc.bev_weight > 0, frame_interval=o.frame_interval,
                                 progress=ctx.is_main and not o.quiet, scene_tokens=scenes.tokens)
        is_val, val_logs = split_by_log(data.log_names, o.val_fraction, o.seed)
        train_data, val_data = data.subset(~is_val), (data.subset(is_val) if is_val.any() else None)
        log(f"{o.split}: {len(train_data)} training scenes, {0 if val_data is None else len(val_data)} held out "
            f"({len(val_logs)} logs); loaded in {time.time() - t0:.1f} s")
        torch.manual_seed(o.seed)
        model = build_planner(pc)
        if ego_prior is not None:
            model.load_ego_prior(ego_prior.model)
            log(f"prior: the ego-mlp {o.ego_prior}, frozen")
        loop = o.loop()
        threads = ThreadGovernor(o.threads, log=log if ctx.is_main else None)
        rows = fit_planner(model, train_data, o.run_directory(), loop, val_data, resume=o.resume,
                           stop_after=o.stop_after, log=log, ctx=ctx, threads=threads)
        if ctx.is_main and rows and rows[-1]["epoch"] == loop.epochs - 1:
            save_planner(o.out, model.cpu(), metrics=rows, options=asdict(loop), val_logs=val_logs,
                         data=str(o.data), split=o.split)
            per_epoch = float(np.mean([r["seconds"] for r in rows]))
            log(f"wrote {o.out} ({pc.kind}, {sum(p.numel() for p in model.parameters())} parameters, "
                f"{per_epoch:.1f} s per epoch)")
        elif ctx.is_main:
            log(f"stopped after epoch {rows[-1]['epoch'] if rows else '-'}; continue with --resume")
        return rows
    finally:
        shutdown(ctx)


# ------------------------------------------------------------------------------------------------ plan


def plan(options: PlanOptions) -> Path:
    """Plan every scene of a split with a base planner; write and return PLANS.npz."""
    from models.planners import plan_split
    from scenes.plans import write_plans

    o = options
    t0 = time.time()
    torch.set_num_threads(fixed_threads(o.threads))
    scenes = resolve_scene_filter(o.data, o.split, o.scene_filter)
    print(scenes.describe())
    tokens, traj = plan_split(o.planner, o.data, o.split, o.batch_size, o.frame_interval, o.device,
                              progress=not o.quiet, scene_tokens=scenes.tokens)
    out = write_plans(o.out, tokens, traj)
    print(f"wrote {o.out}: {len(tokens)} scenes of {o.split} planned by {o.planner} in {time.time() - t0:.1f} s")
    return out


# ------------------------------------------------------------------------------------------------ cache-tokens


class TorchSceneEncoder:
    """The token cache's encoder callable: {camera: RGB uint8} -> (scene tokens, d) float32, via the runtime
    preprocessing, on `threads` torch threads in whichever process it runs (None: that process's setting)."""

    def __init__(self, encoder, device: str = "cpu", threads: int | None = None):
        from models.planners import preprocessing

        self.encoder = encoder.to(device).eval()
        self.device = device
        self.threads = threads
        self.pre = preprocessing(encoder.cfg)

    def __call__(self, images: dict) -> np.ndarray:
        if self.threads is not None and torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
        with torch.no_grad():
            x = torch.from_numpy(self.pre(images))[None].to(self.device)
            return self.encoder(x)[0].float().cpu().numpy()


def cache_tokens(options: CacheTokensOptions) -> dict:
    """Encode every dataset scene once with the frozen encoder; the encoder's weights travel with the tokens (so
    `train_verifier` can put them into DriveVer). Returns the cache summary."""
    from dataset.token_cache import build_token_cache, cache_dir, token_shape
    from models.planners import load_encoder, save_encoder

    o = options
    encoder, checksum = load_encoder(o.encoder)
    cfg = encoder.cfg
    t0 = time.time()
    threads = fixed_threads(o.threads, o.parallel.workers if o.parallel.backend == "local" else 1)
    summary = build_token_cache(o.out, o.data, o.split, TorchSceneEncoder(encoder, o.device, threads), checksum,
                                cameras=tuple(cfg.camera_order), token_shape=token_shape(cfg),
                                progress=not o.quiet, parallel=o.parallel)
    save_encoder(cache_dir(o.out, checksum) / ENCODER_FILE, encoder.cpu(), source=str(o.encoder))
    print(f"token cache {summary['dir']}: {summary['scenes']} scenes ({summary['scenes_encoded']} encoded now, "
          f"{time.time() - t0:.1f} s), encoder checksum {checksum[:16]}")
    return summary


# ------------------------------------------------------------------------------------------------ train (DriveVer)


def find_token_cache(ds: Path, encoder: Path | None) -> tuple[str, Path]:
    """(checksum, cache folder) of the dataset's token cache: the given encoder's, or the only one there."""
    from scenes.atomic import read_json
    from dataset.token_cache import cache_dir

    if encoder is not None:
        from models.planners import load_encoder

        _, checksum = load_encoder(encoder)
        d = cache_dir(ds, checksum)
        if not (d / "index.json").is_file():
            raise FileNotFoundError(f"{ds} has no token cache of encoder {checksum[:16]} ({encoder}); run "
                                    f"`drivever cache-tokens --encoder {encoder} --out {ds} ...` first")
        return checksum, d
    found = sorted((Path(ds) / "token_cache").glob("*/index.json"))
    if len(found) != 1:
        raise ValueError(f"{ds} has {len(found)} token caches; name the encoder with --encoder")
    return read_json(found[0])["encoder_checksum"], found[0].parent


def verifier_config(preset: str, encoder_cfg, target: str):
    """The preset's DriveVer config on the given encoder: encoder shapes must agree; init-only values follow it."""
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


def train_verifier(options: TrainOptions) -> list[dict]:
    """Train DriveVer on a verification dataset and its token cache (the frozen encoder that made the tokens is
    DriveVer's); write `options.out` once the last epoch is done. Returns the metric rows."""
    from models.checkpoint import save_checkpoint
    from models.planners import load_encoder, split_by_log
    from models.train import train
    from models.verifier import DriveVer

    o = options
    ctx = init_distributed(o.device)
    say = _log(ctx)

    def log(msg: str) -> None:  # tagged: the benchmark trains both targets side by side
        say(f"[{o.target}] {msg}")

    try:
        checksum, cdir = find_token_cache(o.dataset, o.encoder)
        encoder, enc_sum = load_encoder(cdir / ENCODER_FILE)
        if enc_sum != checksum:
            raise ValueError(f"{cdir / ENCODER_FILE} has checksum {enc_sum[:16]}, the cache {checksum[:16]}")
        cfg = verifier_config(o.config, encoder.cfg, o.target)
        data, logs = verification_train_data(o.dataset, checksum, o.target)
        is_val, val_logs = split_by_log(logs, o.val_fraction, o.seed)
        train_data = _subset(data, ~is_val)
        val_data = _subset(data, is_val) if is_val.any() else None
        log(f"{o.dataset}: {len(train_data)} training scenes, {0 if val_data is None else len(val_data)} held out "
            f"({len(val_logs)} logs), {data.p_gt.shape[1]} candidates per scene; encoder {checksum[:16]}")
        torch.manual_seed(o.seed)
        model = DriveVer(cfg)
        model.encoder.load_state_dict(encoder.state_dict())
        loop = o.loop()
        info = {"encoder_checksum": checksum, "dataset": str(o.dataset), "val_logs": val_logs}
        threads = ThreadGovernor(o.threads, log=log if ctx.is_main else None)
        rows = train(model, train_data, o.run_directory(), loop, val_data, resume=o.resume,
                     stop_after=o.stop_after, log=log, ctx=ctx, extra=info, threads=threads)
        if ctx.is_main and rows and rows[-1]["epoch"] == loop.epochs - 1:
            save_checkpoint(o.out, model.cpu(), metrics=rows, options=asdict(loop), **info)
            summary = {k: rows[-1].get(k, math.nan) for k in ("val_auroc", "val_acc75", "val_cos")}
            log(f"wrote {o.out}: {json.dumps(summary)}; {np.mean([r['seconds'] for r in rows]):.2f} s per epoch")
        elif ctx.is_main:
            log(f"stopped after epoch {rows[-1]['epoch'] if rows else '-'}; continue with --resume")
        return rows
    finally:
        shutdown(ctx)
