"""The torch side of a verification dataset's token cache (dataset/token_cache.py): every scene encoded once by a
frozen scene encoder, whose weights travel with the tokens so that DriveVer, trained on them, carries that same
encoder (models/verifier_training.py).

The encoder comes from one file (`load_frozen_encoder`), whose kind is detected and named:
- a DriveVer file: a mini-drivor planner checkpoint or an encoder file (`models.planners.save_encoder`), which
  carries its own config;
- pretrained weights (`models.pretrained`): a DrivoR checkpoint, or DINOv2 ViT-S/14-reg4 weights (timm
  .safetensors, Meta .pth), loaded into a SceneEncoder of a given config; what they lack (a DINOv2 file: the scene
  registers and the neck) keeps that encoder's seeded initial values. Where the weights came from (file name,
  sha256, layout) is recorded in the token cache's index, and from there in DriveVer's checkpoint and its ONNX
  manifest.
"""
from __future__ import annotations

import os
import pickle
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from models.pretrained import EncoderWeights, load_encoder_weights
from models.pretrained_options import PretrainedLoad
from parallel import Parallel
from parallel.threads import fixed_threads

ENCODER_FILE = "encoder.pt"  # the encoder's weights inside its cache folder
# Fields that must agree between an encoder and the DriveVer config it goes into (the tokens' shape and the encoder
# weights' shapes); models/verifier_training.py takes the encoder's init-only values (layerscale_init, vit_ln_eps).
ENCODER_FIELDS = ("image_size", "patch_size", "vit_dim", "vit_depth", "vit_heads", "vit_mlp_dim", "vit_registers",
                  "scene_registers", "camera_order", "lora_rank", "d_model")
DRIVEVER_PLANNER, DRIVEVER_ENCODER = "drivever-planner", "drivever-encoder"
DRIVEVER_KINDS = {DRIVEVER_PLANNER: "DriveVer mini-drivor planner checkpoint",
                  DRIVEVER_ENCODER: "DriveVer encoder file"}


def drivever_kind(path: str | os.PathLike) -> str | None:
    """DRIVEVER_PLANNER or DRIVEVER_ENCODER for a DriveVer file, None for anything else (e.g. pretrained weights,
    which `models.pretrained` reads and names); a missing file is a FileNotFoundError."""
    from models.planners.checkpoint import ENCODER_FORMAT, PLANNER_FORMAT

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"encoder file not found: {path}")
    if path.suffix == ".safetensors":
        return None
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError):  # not a weights-only torch file: not ours
        return None
    fmt = payload.get("format") if isinstance(payload, dict) else None
    return {PLANNER_FORMAT: DRIVEVER_PLANNER, ENCODER_FORMAT: DRIVEVER_ENCODER}.get(fmt)


@dataclass(frozen=True)
class FrozenEncoder:
    """A frozen SceneEncoder, its checksum (what keys the token cache) and where its weights came from."""

    encoder: torch.nn.Module  # models.encoder.SceneEncoder, eval mode, no gradients
    checksum: str
    source: str  # the file's name
    kind: str  # one of DRIVEVER_KINDS or models.pretrained.LAYOUTS
    weights: EncoderWeights | None  # pretrained weights: what was loaded; None for a DriveVer file

    def describe(self) -> str:
        """One line naming the file, its detected kind and, for pretrained weights, what of it landed."""
        if self.weights is not None:
            w = self.weights
            keys = (f"; missing {list(w.missing)}, unexpected {list(w.unexpected)}, mis-shaped {list(w.mismatched)}"
                    if w.partial else "")
            return f"{w.describe()}{keys}; encoder checksum {self.checksum[:16]}"
        return f"encoder {self.source} ({DRIVEVER_KINDS[self.kind]}); encoder checksum {self.checksum[:16]}"

    def provenance(self) -> dict | None:
        """The pretrained weights' record (`EncoderWeights.to_dict()`), None for a DriveVer file."""
        return None if self.weights is None else self.weights.to_dict()


def load_frozen_encoder(path: str | os.PathLike, load: PretrainedLoad = PretrainedLoad()) -> FrozenEncoder:
    """The frozen encoder of `path`, its kind detected: a DriveVer file as it is (its own config; `load` unused),
    or pretrained weights (a DrivoR checkpoint, DINOv2) loaded into SceneEncoder(PRESETS[load.config]()) built
    after torch.manual_seed(load.seed), a partial load refused unless `load.allow_partial` (models.pretrained)."""
    from models.config import PRESETS
    from models.encoder import SceneEncoder
    from models.planners.checkpoint import encoder_checksum, load_encoder

    path = Path(path)
    kind = drivever_kind(path)
    if kind is not None:
        enc, checksum = load_encoder(path)
        return FrozenEncoder(enc, checksum, path.name, kind, None)
    torch.manual_seed(load.seed)  # what the file lacks (a DINOv2 file: registers, neck) is the same on every run
    enc = SceneEncoder(PRESETS[load.config]())
    weights = load_encoder_weights(enc, path, allow_partial=load.allow_partial)
    enc.eval().requires_grad_(False)
    return FrozenEncoder(enc, encoder_checksum(enc), path.name, weights.layout, weights)


def load_weights_into(encoder: torch.nn.Module, path: str | os.PathLike, *, allow_partial: bool) -> dict:
    """Overwrite a SceneEncoder's weights with those of `path` (kind detected, as `load_frozen_encoder`): a DriveVer
    file's encoder must have the same architecture (ENCODER_FIELDS and vit_ln_eps); pretrained weights load as
    models.pretrained does. Returns the provenance record (file, sha256, layout, ...)."""
    from models.planners.checkpoint import load_encoder
    from runtime.manifest import sha256_file

    path = Path(path)
    kind = drivever_kind(path)
    if kind is None:
        return load_encoder_weights(encoder, path, allow_partial=allow_partial).to_dict()
    enc, checksum = load_encoder(path)
    diff = [f"{f}: file {getattr(enc.cfg, f)!r} vs model {getattr(encoder.cfg, f)!r}"
            for f in ENCODER_FIELDS + ("vit_ln_eps",) if getattr(enc.cfg, f) != getattr(encoder.cfg, f)]
    if diff:
        raise ValueError(f"the encoder of {path} ({DRIVEVER_KINDS[kind]}) does not fit the model: {'; '.join(diff)}")
    encoder.load_state_dict(enc.state_dict(), strict=True)
    return {"file": path.name, "sha256": sha256_file(path), "layout": kind, "encoder_checksum": checksum}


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


def cache_tokens(*, data: str | os.PathLike, split: str, encoder: str | os.PathLike, out: str | os.PathLike,
                 device: str, threads: int, parallel: Parallel, progress: bool,
                 pretrained: PretrainedLoad = PretrainedLoad(), log: Callable[[str], None] = print) -> dict:
    """Encode every scene of the verification dataset `out` (built from `split` of `data`) once with the frozen
    encoder of the file `encoder` (`load_frozen_encoder`: a DriveVer file, or a DrivoR checkpoint / DINOv2 weights
    loaded as `pretrained` says), resuming per log; write the encoder beside the tokens, and the pretrained
    weights' provenance into the cache's index. `threads`: torch threads of each local worker (0: one per core,
    shared among them). Returns the cache summary (+ "seconds", "encoder_checksum", "encoder_weights")."""
    from dataset.token_cache import build_token_cache, cache_dir, token_shape
    from models.planners import save_encoder

    frozen = load_frozen_encoder(encoder, pretrained)
    log(frozen.describe())
    model, checksum, weights = frozen.encoder, frozen.checksum, frozen.provenance()
    cfg = model.cfg
    t0 = time.time()
    per_worker = fixed_threads(threads, parallel.workers if parallel.backend == "local" else 1)
    summary = build_token_cache(out, data, split, TorchSceneEncoder(model, device, per_worker), checksum,
                                cameras=tuple(cfg.camera_order), token_shape=token_shape(cfg), progress=progress,
                                parallel=parallel, encoder_weights=weights)
    extra = {} if weights is None else {"encoder_weights": weights}  # a DriveVer file's encoder.pt as before
    save_encoder(cache_dir(out, checksum) / ENCODER_FILE, model.cpu(), source=str(encoder), **extra)
    return {**summary, "seconds": time.time() - t0, "encoder_checksum": checksum, "encoder_weights": weights}


def find_token_cache(dataset: str | os.PathLike, encoder: str | os.PathLike | None) -> tuple[str, Path]:
    """(checksum, cache folder) of the dataset's token cache: the given encoder's, or the only one there.

    `encoder` is the file cache-tokens took: a DriveVer file (the cache of its checksum), or pretrained weights
    (the cache whose index records that file's sha256; models/pretrained.py)."""
    from dataset.token_cache import cache_dir
    from scenes.atomic import read_json

    found = sorted((Path(dataset) / "token_cache").glob("*/index.json"))
    if encoder is None:
        if len(found) != 1:
            raise ValueError(f"{dataset} has {len(found)} token caches; name the encoder with --encoder")
        return read_json(found[0])["encoder_checksum"], found[0].parent
    if drivever_kind(encoder) is not None:
        from models.planners import load_encoder

        _, checksum = load_encoder(encoder)
        d = cache_dir(dataset, checksum)
        if not (d / "index.json").is_file():
            raise FileNotFoundError(f"{dataset} has no token cache of encoder {checksum[:16]} ({encoder}); run "
                                    f"`drivever cache-tokens --encoder {encoder} --out {dataset} ...` first")
        return checksum, d
    from runtime.manifest import sha256_file

    sha = sha256_file(encoder)
    matches = [read_json(p) for p in found]
    matches = [(m["encoder_checksum"], cache_dir(dataset, m["encoder_checksum"])) for m in matches
               if (m.get("encoder_weights") or {}).get("sha256") == sha]
    if not matches:
        raise FileNotFoundError(f"{dataset} has no token cache made from {encoder} (sha256 {sha[:12]}); run "
                                f"`drivever cache-tokens --encoder {encoder} --out {dataset} ...` first")
    if len(matches) > 1:
        raise ValueError(f"{dataset} has {len(matches)} token caches made from {encoder} (other --encoder-config or "
                         f"--encoder-seed): pass the one to train on as --encoder {matches[0][1] / ENCODER_FILE} "
                         f"(or another of {[str(d / ENCODER_FILE) for _, d in matches[1:]]})")
    return matches[0]
