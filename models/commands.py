"""Argparse wiring of `drivever train-planner`, `plan`, `cache-tokens` and `train` (mounted by drivever/cli.py).

Each command is `add_<cmd>_arguments(parser)` + `main_<cmd>(args) -> exit code`. The training commands run alone
or under torchrun (`torchrun --nproc_per_node N -m drivever.cli train ...`; gloo on CPU, nccl on GPU).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from drivever.argtypes import positive_int
from drivever.parallel import add_parallel_arguments, parallel_from_args
from models.config import PRESETS
from models.const import REFINE_TARGETS
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP, resolve_scene_filter

# Fields that must agree between the cached tokens' encoder and the DriveVer config (the tokens' shape and
# the encoder weights' shapes); the encoder's init-only values (layerscale_init, vit_ln_eps) are taken from it.
ENCODER_FIELDS = ("image_size", "patch_size", "vit_dim", "vit_depth", "vit_heads", "vit_mlp_dim", "vit_registers",
                  "scene_registers", "camera_order", "lora_rank", "d_model")
ENCODER_FILE = "encoder.pt"
MINI_DRIVOR_LAYERSCALE = 0.1  # LayerScale init of an encoder trained from scratch (1e-5 suits pretrained ViTs)


def _fraction(text: str) -> float:
    v = float(text)
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text}")
    return v


def _log(ctx):
    return print if ctx.is_main else (lambda *a, **k: None)


def _run_dir(args) -> Path:
    return Path(args.run_dir) if args.run_dir else Path(str(args.out) + ".run")


# ------------------------------------------------------------------------------------------------ train-planner


def add_train_planner_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/, sensor_blobs/, metric_cache/")
    p.add_argument("--split", default="navtrain", help="split to imitate (default navtrain)")
    p.add_argument("--planner", required=True, choices=("ego-mlp", "mini-drivor"), help="what to train")
    p.add_argument("--config", default="tiny", choices=sorted(PRESETS), help="model size preset (default tiny)")
    p.add_argument("--out", required=True, type=Path, help="the planner checkpoint to write (P.pt)")
    p.add_argument("--run-dir", type=Path, default=None, help="per-epoch checkpoint + metrics.csv (default OUT.run)")
    p.add_argument("--epochs", type=positive_int, default=20, help="default 20")
    p.add_argument("--batch-size", type=positive_int, default=16, help="global batch, scenes (default 16)")
    p.add_argument("--lr", type=float, default=1e-3, help="AdamW peak learning rate, cosine to 0 (default 1e-3)")
    p.add_argument("--weight-decay", type=float, default=0.01)
    p.add_argument("--bev-weight", type=float, default=0.5,
                   help="mini-drivor: weight of the auxiliary BEV loss (0 disables it; default 0.5)")
    p.add_argument("--val-fraction", type=_fraction, default=0.0,
                   help="hold out this fraction of the logs for per-epoch ADE/FDE (default 0: train on all)")
    p.add_argument("--frame-interval", type=positive_int, default=1, help="a scene every K frames (default 1)")
    p.add_argument("--scene-filter", default=DEFAULT_SPEC, help=SPEC_HELP)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR/last.pt")
    p.add_argument("--stop-after", type=positive_int, default=None, help="run at most this many epochs now")
    p.add_argument("--device", choices=("cpu", "cuda"), default=None, help="default: cuda when available")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def main_train_planner(args: argparse.Namespace) -> int:
    import torch

    from models.ddp import init_distributed, shutdown
    from models.planners import (PlannerTrainOptions, build_planner, load_planner_data, planner_config,
                                 save_planner, split_by_log, train_planner)

    ctx = init_distributed(args.device)
    log = _log(ctx)
    try:
        pc = planner_config(args.planner, args.config)
        if args.planner == "mini-drivor":
            pc = replace(pc, bev_weight=args.bev_weight,
                         model=replace(pc.model, layerscale_init=MINI_DRIVOR_LAYERSCALE))
        images = pc.kind == "mini-drivor"
        t0 = time.time()
        scenes = resolve_scene_filter(args.data, args.split, args.scene_filter)
        log(scenes.describe())
        data = load_planner_data(args.data, args.split, pc.model, with_images=images,
                                 with_bev=images and pc.bev_weight > 0, frame_interval=args.frame_interval,
                                 progress=ctx.is_main and not args.quiet, scene_tokens=scenes.tokens)
        is_val, val_logs = split_by_log(data.log_names, args.val_fraction, args.seed)
        train_data, val_data = data.subset(~is_val), (data.subset(is_val) if is_val.any() else None)
        log(f"{args.split}: {len(train_data)} training scenes, {0 if val_data is None else len(val_data)} held out "
            f"({len(val_logs)} logs); loaded in {time.time() - t0:.1f} s")
        torch.manual_seed(args.seed)
        model = build_planner(pc)
        options = PlannerTrainOptions(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                                      weight_decay=args.weight_decay, seed=args.seed)
        rows = train_planner(model, train_data, _run_dir(args), options, val_data, resume=args.resume,
                             stop_after=args.stop_after, log=log, ctx=ctx)
        if ctx.is_main and rows and rows[-1]["epoch"] == options.epochs - 1:
            save_planner(args.out, model.cpu(), metrics=rows, options=vars_of(options), val_logs=val_logs,
                         data=str(args.data), split=args.split)
            per_epoch = float(np.mean([r["seconds"] for r in rows]))
            log(f"wrote {args.out} ({pc.kind}, {sum(p.numel() for p in model.parameters())} parameters, "
                f"{per_epoch:.1f} s per epoch)")
        elif ctx.is_main:
            log(f"stopped after epoch {rows[-1]['epoch'] if rows else '-'}; continue with --resume")
        return 0
    finally:
        shutdown(ctx)


def vars_of(options) -> dict:
    from dataclasses import asdict

    return asdict(options)


# ------------------------------------------------------------------------------------------------ plan


def add_plan_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--planner", required=True,
                   help="a planner checkpoint (train-planner's P.pt) or the built-in constant-velocity")
    p.add_argument("--data", required=True, type=Path, help="data root")
    p.add_argument("--split", required=True, help="split to plan, e.g. navtest")
    p.add_argument("--out", required=True, type=Path, help="PLANS.npz: tokens (S,), trajectories (S, 1, 8, 3)")
    p.add_argument("--batch-size", type=positive_int, default=16)
    p.add_argument("--frame-interval", type=positive_int, default=1, help="a scene every K frames (default 1)")
    p.add_argument("--scene-filter", default=DEFAULT_SPEC, help=SPEC_HELP)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main_plan(args: argparse.Namespace) -> int:
    from models.planners import plan_split
    from scenes.plans import write_plans

    t0 = time.time()
    scenes = resolve_scene_filter(args.data, args.split, args.scene_filter)
    print(scenes.describe())
    tokens, traj = plan_split(args.planner, args.data, args.split, args.batch_size, args.frame_interval,
                              args.device, progress=not args.quiet, scene_tokens=scenes.tokens)
    write_plans(args.out, tokens, traj)
    print(f"wrote {args.out}: {len(tokens)} scenes of {args.split} planned by {args.planner} in "
          f"{time.time() - t0:.1f} s")
    return 0


# ------------------------------------------------------------------------------------------------ cache-tokens


def add_cache_tokens_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--data", required=True, type=Path, help="data root the dataset was built from")
    p.add_argument("--split", required=True, help="the dataset's split")
    p.add_argument("--encoder", required=True, type=Path,
                   help="a mini-drivor planner checkpoint (or an encoder file) whose frozen encoder makes the tokens")
    p.add_argument("--out", required=True, type=Path, help="the verification dataset folder (DS)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_parallel_arguments(p)
    return p


class TorchSceneEncoder:
    """The token cache's encoder callable: {camera: RGB uint8} -> (64, d) float32, via the runtime preprocessing."""

    def __init__(self, encoder, device: str = "cpu"):
        from models.planners import preprocessing

        self.encoder = encoder.to(device).eval()
        self.device = device
        self.pre = preprocessing(encoder.cfg)

    def __call__(self, images: dict) -> np.ndarray:
        import torch

        with torch.no_grad():
            x = torch.from_numpy(self.pre(images))[None].to(self.device)
            return self.encoder(x)[0].float().cpu().numpy()


def main_cache_tokens(args: argparse.Namespace) -> int:
    from dataset.token_cache import build_token_cache, cache_dir
    from models.planners import load_encoder, save_encoder

    encoder, checksum = load_encoder(args.encoder)
    cfg = encoder.cfg
    t0 = time.time()
    summary = build_token_cache(args.out, args.data, args.split, TorchSceneEncoder(encoder, args.device), checksum,
                                cameras=tuple(cfg.camera_order), token_shape=(cfg.n_scene_tokens, cfg.d_model),
                                progress=not args.quiet, parallel=parallel_from_args(args))
    # the weights that made these tokens travel with them, so `drivever train` can put them into DriveVer
    save_encoder(cache_dir(args.out, checksum) / ENCODER_FILE, encoder.cpu(), source=str(args.encoder))
    dt = time.time() - t0
    print(f"token cache {summary['dir']}: {summary['scenes']} scenes ({summary['scenes_encoded']} encoded now, "
          f"{dt:.1f} s), encoder checksum {checksum[:16]}")
    return 0


# ------------------------------------------------------------------------------------------------ train (DriveVer)


def add_train_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from models.train_options import TrainOptions

    d = TrainOptions()
    p.add_argument("--dataset", required=True, type=Path, help="verification dataset folder with a token cache")
    p.add_argument("--config", default="tiny", choices=sorted(PRESETS), help="DriveVer preset (default tiny)")
    p.add_argument("--out", required=True, type=Path, help="the DriveVer checkpoint to write (V.pt)")
    p.add_argument("--encoder", type=Path, default=None,
                   help="which token cache: the encoder (P.pt) that made it (default: the dataset's only cache)")
    p.add_argument("--target", choices=REFINE_TARGETS, default="direction",
                   help="refinement target: unit direction (cosine loss) or residual (L1) (default direction)")
    p.add_argument("--epochs", type=positive_int, default=d.epochs, help=f"default {d.epochs}")
    p.add_argument("--batch-size", type=positive_int, default=d.batch_size, help=f"global batch (default {d.batch_size})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"AdamW peak learning rate (default {d.lr})")
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--lam", type=float, default=d.lam, help=f"L = lam L_dir + (1 - lam) L_conf (default {d.lam})")
    p.add_argument("--val-fraction", type=_fraction, default=0.1,
                   help="fraction of the logs held out for per-epoch AUROC / accuracy / cosine (default 0.1)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--run-dir", type=Path, default=None, help="per-epoch checkpoint + metrics.csv (default OUT.run)")
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR/last.pt")
    p.add_argument("--stop-after", type=positive_int, default=None, help="run at most this many epochs now")
    p.add_argument("--device", choices=("cpu", "cuda"), default=None, help="default: cuda when available")
    return p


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
    found = sorted((ds / "token_cache").glob("*/index.json"))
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
    """(TrainData over every scene, log name per scene, dataset arrays) from the shards + the token cache."""
    import torch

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
    import torch

    from models.train import TrainData

    idx = torch.from_numpy(np.flatnonzero(keep))
    return TrainData(**{k: v for k, v in data.batch(idx).items()})


def main_train(args: argparse.Namespace) -> int:
    import torch

    from models.checkpoint import save_checkpoint
    from models.ddp import init_distributed, shutdown
    from models.planners import load_encoder, split_by_log
    from models.train import TrainOptions, train
    from models.verifier import DriveVer

    ctx = init_distributed(args.device)
    log = _log(ctx)
    try:
        checksum, cdir = find_token_cache(args.dataset, args.encoder)
        encoder, enc_sum = load_encoder(cdir / ENCODER_FILE)
        if enc_sum != checksum:
            raise ValueError(f"{cdir / ENCODER_FILE} has checksum {enc_sum[:16]}, the cache {checksum[:16]}")
        cfg = verifier_config(args.config, encoder.cfg, args.target)
        data, logs = verification_train_data(args.dataset, checksum, args.target)
        is_val, val_logs = split_by_log(logs, args.val_fraction, args.seed)
        train_data = _subset(data, ~is_val)
        val_data = _subset(data, is_val) if is_val.any() else None
        log(f"{args.dataset}: {len(train_data)} training scenes, {0 if val_data is None else len(val_data)} held out "
            f"({len(val_logs)} logs), {data.p_gt.shape[1]} candidates per scene; encoder {checksum[:16]}")
        torch.manual_seed(args.seed)
        model = DriveVer(cfg)
        model.encoder.load_state_dict(encoder.state_dict())  # the frozen encoder that made the cached tokens
        options = TrainOptions(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                               weight_decay=args.weight_decay, lam=args.lam, seed=args.seed)
        info = {"encoder_checksum": checksum, "dataset": str(args.dataset), "val_logs": val_logs}
        rows = train(model, train_data, _run_dir(args), options, val_data, resume=args.resume,
                     stop_after=args.stop_after, log=log, ctx=ctx, extra=info)
        if ctx.is_main and rows and rows[-1]["epoch"] == options.epochs - 1:
            save_checkpoint(args.out, model.cpu(), metrics=rows, options=vars_of(options), **info)
            last = rows[-1]
            summary = {k: last.get(k, math.nan) for k in ("val_auroc", "val_acc75", "val_cos")}
            log(f"wrote {args.out}: {json.dumps(summary)}; {np.mean([r['seconds'] for r in rows]):.2f} s per epoch")
        elif ctx.is_main:
            log(f"stopped after epoch {rows[-1]['epoch'] if rows else '-'}; continue with --resume")
        return 0
    finally:
        shutdown(ctx)


COMMANDS = {
    "train-planner": (add_train_planner_arguments, main_train_planner,
                      "train a base planner (ego-mlp or mini-drivor) by imitation on a split"),
    "plan": (add_plan_arguments, main_plan, "run a base planner on every scene of a split -> PLANS.npz"),
    "cache-tokens": (add_cache_tokens_arguments, main_cache_tokens,
                     "encode every dataset scene once with a frozen encoder (the token cache)"),
    "train": (add_train_arguments, main_train, "train DriveVer on a verification dataset and its token cache"),
}
